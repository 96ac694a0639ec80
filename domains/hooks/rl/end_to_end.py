"""``EndToEndHookEnv``: the paper's end-to-end baseline (section 4.4, "End-to-end baselines").

The agent must grasp *and* separate: an episode starts from a settled tangle with the gripper
open, pointing straight down (tip quaternion ``TOP_DOWN_QUAT``) with its tip ``start_height``
(default 0.15 m, :data:`DEFAULT_START_HEIGHT`) above the plate centre (x = y = 0), no hook
held; should the gripper touch anything there (a taller pile) it is raised in 1 cm steps
until it does not (up to 0.25 m; ``info["start_height"]`` says where it started). The action space is CM (12)
or HM (25) followed by two finger actions, ``open`` (:meth:`Gripper.open`) and ``close``
(:meth:`Gripper.close`): 14 or 27 actions. An episode has N = ``max_actions`` (30) actions;
after the N-th the scripted straight lift of 0.1 m decides success.

"Held" after an action: the finger width is in the grasped range (``HookMeasurements.holds``)
and both fingers touch one hook (``HookMeasurements.grasped_hook``); h_t is that hook or none.

Reward of step t: ``R_t = sigma d_t + c [h_t exists] + r_t`` with

* d_t the mean centre displacement (m) during the action of the hooks other than the held one
  (h_t, else h_{t-1}); zero when no hook is held before or after the action;
* c = ``grasp_reward`` (default 0.1) per step that ends with a hook held;
* r_t = ``r_fail`` (-10) when the tip leaves the workspace (terminated); after the N-th action
  and the lift ``r_success`` (+10) if the hook held after the lift passes the normal env's
  success test (:meth:`HookMeasurements.success`), else 0 (terminated); 0 otherwise.

Dropping a held hook does not terminate (nor costs anything beyond the lost c); unstable
physics terminates with zero reward, as in :class:`HookDisentangleEnv`.

Why c = 0.1: 30 held steps earn at most 3, below the +10 of a success, so holding never
outweighs separating; and 0.1 is above the movement cost of a typical held step (a few
centimetres of NGOM at sigma = -1), so a grasp is worth keeping. The paper does not give c.

Observation: :class:`HookDisentangleEnv`'s without the one-hot of the grasped hook (per hook
keypoints and quaternion, tip position and quaternion, finger width; 2C: 2 x (9 + 4) + 8 = 34).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium
import mujoco
import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.env import HookDisentangleEnv
from domains.hooks.sim.actions import MotionConfig, execute, lift
from domains.hooks.sim.config import PhysicsConfig, SceneConfig
from domains.hooks.sim.geometry import PLATE_TOP_Z
from domains.hooks.sim.gripper import TOP_DOWN_QUAT, GripperConfig
from domains.hooks.sim.measurements import Movement, movement
from domains.hooks.sim.tangles import TangleConfig, make_tangle

__all__ = ["DEFAULT_GRASP_REWARD", "DEFAULT_START_HEIGHT", "END_TO_END_ACTIONS", "EndToEndHookEnv", "SceneStart"]

END_TO_END_ACTIONS = ("open", "close")
"""Names of the two finger actions appended to the CM or HM actions (in this order)."""
DEFAULT_GRASP_REWARD = 0.1
"""c, the reward per step that ends with a hook held (module docstring: why 0.1)."""
DEFAULT_START_HEIGHT = 0.15
"""Start height of the tip above the plate (m): its pads (0.037 m long) then clear every 2C
pile of the fresh tangles of seeds 0-49, whose tallest hook box reaches 0.122 m (the 90th
percentile 0.100 m); at 0.10 m the gripper touched a hook in 5 of those 50."""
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


class EndToEndHookEnv(HookDisentangleEnv):
    """Grasp and separate one hook in N = 30 CM/HM/open/close actions (module docstring)."""

    def __init__(
        self,
        task: str = "2C",
        action_space: Literal["CM", "HM"] = "CM",
        max_actions: int = 30,
        physics: PhysicsConfig | None = None,
        sigma: float = -1.0,
        r_success: float = 10.0,
        r_fail: float = -10.0,
        initial_states: Sequence[SceneStart] | SceneStartProvider | None = None,
        render_mode: str | None = None,
        *,
        grasp_reward: float = DEFAULT_GRASP_REWARD,
        start_height: float = DEFAULT_START_HEIGHT,
        movement_measure: Literal["translation", "paper"] = "translation",
        motion: MotionConfig | None = None,
        gripper: GripperConfig | None = None,
        tangle: TangleConfig | None = None,
        scene: SceneConfig | None = None,
        render_size: tuple[int, int] = (320, 240),
    ) -> None:
        super().__init__(task=task, action_space=action_space, max_actions=max_actions, physics=physics,
                         sigma=sigma, r_success=r_success, r_fail=r_fail, initial_states=None,
                         render_mode=render_mode, movement_measure=movement_measure, motion=motion,
                         gripper=gripper, tangle=tangle, scene=scene, render_size=render_size)
        if not (isinstance(grasp_reward, int | float) and math.isfinite(grasp_reward)):
            raise InvalidConfigError(f"grasp_reward must be a finite number, got {grasp_reward!r}")
        if not (isinstance(start_height, int | float) and 0.03 <= start_height <= 0.25):
            raise InvalidConfigError(
                f"start_height must be in [0.03, 0.25] m above the plate, got {start_height!r}")
        self.grasp_reward = float(grasp_reward)
        self.start_height = float(start_height)
        if initial_states is not None and not callable(initial_states):
            initial_states = tuple(initial_states)
            if not initial_states:
                raise InvalidConfigError("initial_states must not be empty (pass None to generate tangles)")
            for s in initial_states:
                self._check_scene_start(s)
        self._scene_starts = initial_states
        n_base = len(self.actions)
        self.action_names = (*self.actions.names, *END_TO_END_ACTIONS)
        self.action_space = gymnasium.spaces.Discrete(n_base + len(END_TO_END_ACTIONS))
        # the parent's bounds (self._obs_low/high, with the one-hot) stay as they are: its
        # _observation clips with them; this env's space drops the last n_hooks entries
        self._obs_size = self._obs_low.shape[0] - self.task.n_hooks
        self.observation_space = gymnasium.spaces.Box(
            self._obs_low[:self._obs_size], self._obs_high[:self._obs_size], dtype=np.float32)
        self._scene_start: SceneStart | None = None
        self._held: int | None = None

    # -- episode start ----------------------------------------------------------------------
    def _check_scene_start(self, start: SceneStart) -> None:
        if not isinstance(start, SceneStart):
            raise InvalidConfigError(f"an end-to-end start must be a SceneStart, got {type(start).__name__}")
        state = np.asarray(start.state)
        if state.shape != (self._state_size,):
            raise InvalidConfigError(
                f"SceneStart.state must have shape ({self._state_size},) for task "
                f"{self.task.name!r}, got {state.shape}")
        if not np.all(np.isfinite(state)):
            raise InvalidConfigError("SceneStart.state contains non-finite values")

    @property
    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The gripper's start tip pose: position (3,) ``start_height`` above the plate centre
        and the top-down quaternion (4,)."""
        return np.array([0.0, 0.0, PLATE_TOP_Z + self.start_height]), np.array(TOP_DOWN_QUAT)

    def _gripper_touches(self) -> bool:
        return bool((self.measure.contact_owners() <= -2).any())  # left, right or other gripper geom

    def _place_gripper(self) -> float:
        """Teleport the open gripper to :attr:`start_pose`; while it would touch anything (a
        hook standing up in a tall pile), raise it by ``_RAISE_STEP``. Returns the tip's height
        above the plate."""
        pos, quat = self.start_pose
        while True:
            self.gripper.teleport(pos, quat, finger_q=self.gripper_config.finger_stroke)  # open
            self.scene.wake()
            mujoco.mj_forward(self.scene.model, self.scene.data)
            if not self._gripper_touches() or pos[2] - PLATE_TOP_Z >= _MAX_START_HEIGHT:
                return float(pos[2] - PLATE_TOP_Z)
            pos = pos + np.array([0.0, 0.0, _RAISE_STEP])

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        gymnasium.Env.reset(self, seed=seed)
        options = options or {}
        unknown = set(options) - {"start"}
        if unknown:
            raise InvalidConfigError(f"unknown reset options {sorted(unknown)}; expected 'start'")
        if options.get("start") is not None:
            start = options["start"]
            self._check_scene_start(start)
        elif callable(self._scene_starts):
            start = self._scene_starts(self.np_random)
            self._check_scene_start(start)
        elif self._scene_starts is not None:
            start = self._scene_starts[int(self.np_random.integers(len(self._scene_starts)))]
        else:
            tangle = make_tangle(self.scene, self.np_random, self.tangle_config)
            start = SceneStart(tangle.state, "generated", {"tangle_seed": tangle.attempt_seed})
        self.scene.set_state(np.asarray(start.state, dtype=np.float64))
        height = self._place_gripper()
        self._t = 0
        self._baseline = self.measure.watch_warnings()
        self._scene_start = start
        self._held = self._held_hook()
        info = {"held_hook": -1 if self._held is None else self._held, "start_source": start.source,
                "start_height": height, **start.meta}
        return self._observation(), info

    @property
    def current_start(self) -> SceneStart:  # type: ignore[override]
        """The start of the current episode (a :class:`SceneStart`)."""
        if self._scene_start is None:
            raise InvalidConfigError("no episode yet: call reset() first")
        return self._scene_start

    # -- step -------------------------------------------------------------------------------
    def _held_hook(self) -> int | None:
        """The hook held now: width in the grasped range and touched by both fingers."""
        return self.measure.grasped_hook() if self.measure.holds() else None

    def _unstable_stop(self) -> Callable[[], bool]:
        """Stop a motion on a new instability warning (not on the finger width: an open gripper
        is not a drop here). A non-finite qacc always comes with one: see
        :meth:`~domains.hooks.sim.measurements.HookMeasurements.stop_predicate`."""
        counts, baseline = self.measure.warning_counts, self._baseline

        def stop() -> bool:
            return counts() != baseline

        return stop

    def _run_action(self, index: int) -> int:
        stop = self._unstable_stop()
        n_base = len(self.actions)
        if index < n_base:
            return execute(self.actions, index, self.gripper, self.motion, stop=stop)
        if index == n_base:
            return self.gripper.open(stop=stop)
        return self.gripper.close(stop=stop)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._scene_start is None:
            raise InvalidConfigError("step() before reset(): call reset() first")
        if not self.action_space.contains(action):
            raise InvalidConfigError(f"action {action!r} is not in Discrete({self.action_space.n})")
        index = int(action)
        meas = self.measure
        held_before = self._held
        before = meas.hook_poses()
        steps = self._run_action(index)
        self._t += 1
        unstable = meas.unstable(self._baseline)
        held = None if unstable else self._held_hook()
        charged = held if held is not None else held_before
        moved = Movement(0.0, 0.0, 0.0)
        if charged is not None and not unstable:
            moved = movement(before, meas.hook_poses(), charged)
        out = (not unstable) and meas.out_of_workspace()
        dropped = held_before is not None and held is None and not unstable
        success, lifted = False, False
        lift_moved = Movement(0.0, 0.0, 0.0)
        outcome = 0.0
        terminated = unstable or out
        if out:
            outcome = self.r_fail
        elif not unstable and self._t >= self.max_actions:
            lifted = True
            before_lift = meas.hook_poses()
            steps += lift(self.gripper, self.motion.lift_height, self.motion, stop=self._unstable_stop())
            unstable = meas.unstable(self._baseline)
            if not unstable:
                after_lift = self._held_hook()
                success = after_lift is not None and meas.success(after_lift)
                lift_moved = movement(before_lift, meas.hook_poses(), after_lift)
            outcome = self.r_success if success else 0.0
            terminated = True
        self._held = held
        d = moved.translation if self.movement_measure == "translation" else moved.paper
        reward_movement = 0.0 if unstable else self.sigma * d
        reward_grasp = self.grasp_reward if (held is not None and not unstable) else 0.0
        reward_outcome = 0.0 if unstable else outcome
        reward = reward_movement + reward_grasp + reward_outcome
        info = {
            "action_name": self.action_names[index],
            "reward_movement": reward_movement,
            "reward_grasp": reward_grasp,
            "reward_outcome": reward_outcome,
            "held": held is not None,
            "held_hook": -1 if held is None else held,
            "dropped": dropped,
            "out_of_workspace": out,
            "success": success,
            "lifted": lifted,
            "unstable": unstable,
            "ngom_translation": moved.translation,
            "ngom_rotation": moved.rotation,
            "ngom_paper": moved.paper,
            "lift_ngom_translation": lift_moved.translation,
            "lift_ngom_rotation": lift_moved.rotation,
            "finger_width": meas.finger_width(),
            "physics_steps": steps,
            "actions_taken": self._t,
        }
        return self._observation(), float(reward), bool(terminated), False, info

    # -- observation ------------------------------------------------------------------------
    def _observation(self) -> np.ndarray:
        """The parent's observation without its trailing one-hot: (obs_size,) float32."""
        return super()._observation()[:self._obs_size].copy()
