"""The end-to-end task (``EndToEndTask``, registered here as ``"end_to_end"``) and its
recorded start (``SceneStart``): the episode, reward and observation are described in
:mod:`domains.hooks.rl.end_to_end`, whose ``EndToEndHookEnv`` runs it and which re-exports
every name defined here.

The task lives below the environments (it imports :mod:`domains.hooks.rl.tasks`, never
:mod:`domains.hooks.rl.env`), so :mod:`domains.hooks.rl.env` imports it and both built-in tasks
are registered whenever an environment can be built.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.env_config import EndToEndTaskConfig, StartsConfig
from domains.hooks.rl.physics import HookPhysics
from domains.hooks.rl.tasks import (
    NO_MOVEMENT,
    StepOutcome,
    check_state,
    register_task,
    tuple_of_starts,
)
from domains.hooks.sim.geometry import PLATE_TOP_Z
from domains.hooks.sim.gripper import TOP_DOWN_QUAT
from domains.hooks.sim.measurements import movement
from domains.hooks.sim.tangles import make_tangle

__all__ = ["END_TO_END_ACTIONS", "EndToEndTask", "SceneStart", "SceneStartProvider"]

END_TO_END_ACTIONS = ("open", "close")
"""Names of the two finger actions appended to the CM or HM actions (in this order)."""
_RAISE_STEP = 0.01
_MAX_START_HEIGHT = 0.25


@dataclass(frozen=True)
class SceneStart:
    """A recorded end-to-end start: an ``mjSTATE_INTEGRATION`` state of the task's model with
    the gripper (its pose does not matter: it is moved to the start pose). ``source`` says
    where it came from ("tag-scene": a TAG dataset's settled scene)."""

    state: np.ndarray
    source: str = "recorded"
    meta: dict[str, Any] = field(default_factory=dict)


SceneStartProvider = Callable[[np.random.Generator], SceneStart]


class EndToEndTask:
    """Grasp and separate one hook in N = 30 CM/HM/open/close actions (module docstring):
    registered as ``"end_to_end"``."""

    name = "end_to_end"
    with_grasp = False  # no hook is grasped at the start: no one-hot in the observation

    def __init__(self, physics: HookPhysics, config: EndToEndTaskConfig, starts: StartsConfig,
                 initial_states: Sequence[SceneStart] | SceneStartProvider | None = None) -> None:
        if not isinstance(config, EndToEndTaskConfig):
            raise InvalidConfigError(f"the end-to-end task needs an EndToEndTaskConfig, got {type(config).__name__}")
        self.physics = physics
        self.config = config
        self.starts_config = starts
        self.max_actions = config.max_actions
        self.grasp_reward = float(config.grasp_reward)
        self.start_height = float(config.start_height)
        self.action_names = (*physics.actions.names, *END_TO_END_ACTIONS)
        self._starts = tuple_of_starts(initial_states, self.check_start, "tangles")
        self._start: SceneStart | None = None
        self._held: int | None = None
        self._t = 0
        self._baseline: tuple[int, ...] = ()

    @property
    def grasped(self) -> None:
        return None

    @property
    def baseline(self) -> tuple[int, ...]:
        return self._baseline

    @property
    def current_start(self) -> SceneStart | None:
        return self._start

    @property
    def held(self) -> int | None:
        """The hook held after the last action (None: none)."""
        return self._held

    # -- episode start ----------------------------------------------------------------------
    def check_start(self, start: Any) -> None:
        if not isinstance(start, SceneStart):
            raise InvalidConfigError(f"an end-to-end start must be a SceneStart, got {type(start).__name__}")
        check_state(self.physics, start.state, "SceneStart")

    @property
    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The gripper's start tip pose: position (3,) ``start_height`` above the plate centre
        and the top-down quaternion (4,)."""
        return np.array([0.0, 0.0, PLATE_TOP_Z + self.start_height]), np.array(TOP_DOWN_QUAT)

    def _gripper_touches(self) -> bool:
        return bool((self.physics.measure.contact_owners() <= -2).any())  # left, right or other gripper geom

    def _place_gripper(self) -> float:
        """Teleport the open gripper to :attr:`start_pose`; while it would touch anything (a
        hook standing up in a tall pile), raise it by ``_RAISE_STEP``. Returns the tip's height
        above the plate."""
        p = self.physics
        pos, quat = self.start_pose
        while True:
            p.gripper.teleport(pos, quat, finger_q=p.gripper_config.finger_stroke)  # open
            p.scene.wake()
            p.forward()
            if not self._gripper_touches() or pos[2] - PLATE_TOP_Z >= _MAX_START_HEIGHT:
                return float(pos[2] - PLATE_TOP_Z)
            pos = pos + np.array([0.0, 0.0, _RAISE_STEP])

    def initialize_episode(self, rng: np.random.Generator, start: SceneStart | None) -> dict[str, Any]:
        p = self.physics
        if start is not None:
            self.check_start(start)
        elif callable(self._starts):
            start = self._starts(rng)
            self.check_start(start)
        elif self._starts is not None:
            start = self._starts[int(rng.integers(len(self._starts)))]
        else:
            tangle = make_tangle(p.scene, rng, self.starts_config.tangle)
            start = SceneStart(tangle.state, "generated", {"tangle_seed": tangle.attempt_seed})
        p.set_state(start.state)
        height = self._place_gripper()
        self._t = 0
        self._baseline = p.measure.watch_warnings()
        self._start = start
        self._held = self._held_hook()
        return {"held_hook": -1 if self._held is None else self._held, "start_source": start.source,
                "start_height": height, **start.meta}

    # -- step -------------------------------------------------------------------------------
    def _held_hook(self) -> int | None:
        """The hook held now: width in the grasped range and touched by both fingers."""
        meas = self.physics.measure
        return meas.grasped_hook() if meas.holds() else None

    def _unstable_stop(self) -> Callable[[], bool]:
        """Stop a motion on a new instability warning (not on the finger width: an open gripper
        is not a drop here). A non-finite qacc always comes with one: see
        :meth:`~domains.hooks.sim.measurements.HookMeasurements.stop_predicate`."""
        counts, baseline = self.physics.measure.warning_counts, self._baseline

        def stop() -> bool:
            return counts() != baseline

        return stop

    def _run_action(self, index: int) -> int:
        p = self.physics
        stop = self._unstable_stop()
        n_base = len(p.actions)
        if index < n_base:
            return p.move(index, stop)
        if index == n_base:
            return p.open_fingers(stop)
        return p.close_fingers(stop)

    def step(self, index: int) -> StepOutcome:
        p, cfg = self.physics, self.config
        meas = p.measure
        held_before = self._held
        before = meas.hook_poses()
        steps = self._run_action(index)
        self._t += 1
        unstable = meas.unstable(self._baseline)
        held = None if unstable else self._held_hook()
        charged = held if held is not None else held_before
        moved = NO_MOVEMENT
        if charged is not None and not unstable:
            moved = movement(before, meas.hook_poses(), charged)
        out = (not unstable) and meas.out_of_workspace()
        dropped = held_before is not None and held is None and not unstable
        success, lifted, lost = False, False, False
        lift_moved = NO_MOVEMENT
        outcome = 0.0
        terminated = unstable or out
        if out:
            outcome = cfg.r_fail
        elif not unstable and self._t >= self.max_actions:
            lifted = True
            before_lift = meas.hook_poses()
            steps += p.lift(p.motion.lift_height, self._unstable_stop())
            unstable = meas.unstable(self._baseline)
            if not unstable:
                after_lift = self._held_hook()
                success = after_lift is not None and meas.success(after_lift)
                lift_moved = movement(before_lift, meas.hook_poses(), after_lift)
                lost = held is not None and after_lift is None
            outcome = cfg.r_success if success else 0.0
            terminated = True
        self._held = held
        d = moved.translation if cfg.movement_measure == "translation" else moved.paper
        reward_movement = 0.0 if unstable else cfg.sigma * d
        reward_grasp = self.grasp_reward if (held is not None and not unstable) else 0.0
        reward_outcome = 0.0 if unstable else outcome
        return StepOutcome(
            action_name=self.action_names[index], reward=reward_movement + reward_grasp + reward_outcome,
            reward_movement=reward_movement, reward_outcome=reward_outcome, terminated=terminated,
            dropped=dropped, out_of_workspace=out, success=success, lifted=lifted, unstable=unstable,
            moved=moved, lift_moved=lift_moved, finger_width=meas.finger_width(), physics_steps=steps,
            actions_taken=self._t, lost_in_lift=lost, held_hook=held, reward_grasp=reward_grasp)

    def info(self, step: StepOutcome) -> dict[str, Any]:
        return {
            "action_name": step.action_name,
            "reward_movement": step.reward_movement,
            "reward_grasp": step.reward_grasp,
            "reward_outcome": step.reward_outcome,
            "held": step.held_hook is not None,
            "held_hook": -1 if step.held_hook is None else step.held_hook,
            "dropped": step.dropped,
            "out_of_workspace": step.out_of_workspace,
            "success": step.success,
            "lifted": step.lifted,
            "unstable": step.unstable,
            "ngom_translation": step.moved.translation,
            "ngom_rotation": step.moved.rotation,
            "ngom_paper": step.moved.paper,
            "lift_ngom_translation": step.lift_moved.translation,
            "lift_ngom_rotation": step.lift_moved.rotation,
            "finger_width": step.finger_width,
            "physics_steps": step.physics_steps,
            "actions_taken": step.actions_taken,
        }


register_task("end_to_end", EndToEndTask)
