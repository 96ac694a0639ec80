"""``HookDisentangleEnv``: the hook environments as gymnasium environments, and the paper's
hook-separation episode (:class:`SeparationTask`).

The environment is built the way dm_control builds one: a physics
(:class:`~domains.hooks.rl.physics.HookPhysics`: scene, gripper, measurements, motion
primitives), a task run on it (:mod:`domains.hooks.rl.tasks`: ``"separation"`` here,
``"end_to_end"`` in :mod:`domains.hooks.rl.end_to_end`) and an observation builder
(:mod:`domains.hooks.rl.observations`: ``"world"``, ``"egocentric"``), all named by one
:class:`~domains.hooks.rl.env_config.EnvConfig`. ``HookDisentangleEnv(config=EnvConfig(...))``
or the keyword form ``HookDisentangleEnv(task="3C", action_space="CM", max_actions=3, ...)``
(every keyword is a field of the config; None keeps its default).

The separation task (paper section 4.4): an episode starts with a hook grasped (a recorded
:class:`GraspStart`, or a fresh tangle and the built-in top-down grasp). The agent then takes
``max_actions`` (N, 3 in the paper) discrete CM or HM actions; after the N-th a scripted
straight lift of 0.1 m decides success.

Reward of step t: ``R_t = sigma d_t + r_t``, with d_t the mean centre displacement of the
non-grasped hooks during the action (m; ``movement_measure="paper"`` uses the authors'
metres-plus-quaternion variant instead) and

* ``r_t = r_fail`` (-10) if the hook dropped (finger width outside [0.0163, 0.038] m) or the
  tip left the workspace: terminated;
* after the N-th action and the lift: ``r_t = r_success`` (+10) on success, else 0 (the paper:
  "a failed attempt will result in zero rewards"): terminated;
* otherwise 0.

The movement term covers the agent's action only; the lift's own NGOM is reported separately
(``info["lift_ngom_translation"]``). A simulation that turns unstable terminates the episode
with ``info["unstable"] = True``, zero reward and a finite observation.

Observation: ``observation="world"`` (the paper's state) or ``"egocentric"`` (the same
information in the frame the actions act in); :mod:`domains.hooks.rl.observations` defines
both; docs/results/agents.md gives the measured effect of the egocentric one on learning.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium
import mujoco
import numpy as np

from domains.hooks.errors import InvalidConfigError, TangleGenerationError
from domains.hooks.rl.end_to_end_task import EndToEndTask  # noqa: F401 (registers "end_to_end")
from domains.hooks.rl.env_config import EnvConfig, SeparationTaskConfig, StartsConfig, env_config
from domains.hooks.rl.observations import OBSERVATIONS, make_observation
from domains.hooks.rl.physics import HookPhysics
from domains.hooks.rl.tasks import (
    NO_MOVEMENT,
    EpisodeOutcome,
    EpisodeTask,
    StepOutcome,
    check_state,
    make_task,
    register_task,
)
from domains.hooks.rl.tasks import tuple_of_starts as _tuple_of_starts
from domains.hooks.sim.actions import MotionConfig
from domains.hooks.sim.camera import DepthCamera, depth_to_image
from domains.hooks.sim.config import PhysicsConfig, SceneConfig
from domains.hooks.sim.grasp_script import GraspScriptConfig, scripted_grasp
from domains.hooks.sim.gripper import GripperConfig
from domains.hooks.sim.measurements import HookPoses, Movement, movement
from domains.hooks.sim.scene import SIDE_CAMERA
from domains.hooks.sim.tangles import TangleConfig, make_tangle

__all__ = ["OBSERVATIONS", "EnvConfig", "GraspStart", "HookDisentangleEnv", "SeparationTask"]


@dataclass(frozen=True)
class GraspStart:
    """A recorded episode start: an ``mjSTATE_INTEGRATION`` state of this task's model (with
    the gripper) in which hook ``hook`` is grasped. ``source`` says where it came from."""

    state: np.ndarray
    hook: int
    source: str = "recorded"
    meta: dict[str, Any] = field(default_factory=dict)


StartProvider = Callable[[np.random.Generator], GraspStart]


_GL_FAILED = False


def _gl_possible() -> bool:
    """Headless GL needs ``MUJOCO_GL=egl``/``osmesa``; GLFW (the default) needs a display."""
    backend = os.environ.get("MUJOCO_GL", "").lower()
    return backend in ("egl", "osmesa") or bool(
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class SeparationTask:
    """The paper's episode on a :class:`HookPhysics` (module docstring): registered as
    ``"separation"``."""

    name = "separation"
    with_grasp = True

    def __init__(self, physics: HookPhysics, config: SeparationTaskConfig, starts: StartsConfig,
                 initial_states: Sequence[GraspStart] | StartProvider | None = None) -> None:
        if not isinstance(config, SeparationTaskConfig):
            raise InvalidConfigError(f"the separation task needs a SeparationTaskConfig, got {type(config).__name__}")
        self.physics = physics
        self.config = config
        self.starts_config = starts
        self.max_actions = config.max_actions
        self.action_names = physics.actions.names
        self._starts = _tuple_of_starts(initial_states, self.check_start, "starts")
        self._start: GraspStart | None = None
        self._grasped = 0
        self._t = 0
        self._baseline: tuple[int, ...] = ()

    @property
    def grasped(self) -> int:
        return self._grasped

    @property
    def actions_taken(self) -> int:
        """The actions taken so far in this episode (0 after a reset)."""
        return self._t

    @property
    def baseline(self) -> tuple[int, ...]:
        return self._baseline

    @property
    def current_start(self) -> GraspStart | None:
        return self._start

    # -- episode start ----------------------------------------------------------------------
    def check_start(self, start: Any) -> None:
        if not isinstance(start, GraspStart):
            raise InvalidConfigError(f"a start must be a GraspStart, got {type(start).__name__}")
        check_state(self.physics, start.state, "GraspStart")
        n = self.physics.n_hooks
        if not 0 <= int(start.hook) < n:
            raise InvalidConfigError(f"GraspStart.hook must be in 0..{n - 1}, got {start.hook}")

    def _generate_start(self, rng: np.random.Generator) -> tuple[GraspStart, int]:
        """A fresh tangle and a scripted grasp on a random hook; retries with new tangles."""
        p, cfg = self.physics, self.starts_config
        for attempt in range(1, cfg.max_start_attempts + 1):
            tangle = make_tangle(p.scene, rng, cfg.tangle)
            p.gripper.park()
            settled = p.scene.get_state()
            for hook in rng.permutation(p.n_hooks).tolist():
                p.scene.set_state(settled)
                grasp = scripted_grasp(p.scene, p.gripper, hook, cfg.grasp, p.motion)
                if grasp is not None:
                    meta = {"tangle_seed": tangle.attempt_seed, "grasp_steps": grasp.physics_steps}
                    return GraspStart(grasp.state, hook, "generated", meta), attempt
        raise TangleGenerationError(
            f"no scripted grasp held in {cfg.max_start_attempts} fresh tangles of task {p.task.name!r}")

    def initialize_episode(self, rng: np.random.Generator, start: GraspStart | None) -> dict[str, Any]:
        attempts = 0
        if start is not None:
            self.check_start(start)
        elif callable(self._starts):
            start = self._starts(rng)
            self.check_start(start)
        elif self._starts is not None:
            start = self._starts[int(rng.integers(len(self._starts)))]
        else:
            start, attempts = self._generate_start(rng)
        p = self.physics
        p.set_state(start.state)
        # sleeping is not part of mjSTATE_INTEGRATION: wake every tree so a restored start
        # continues the same way whatever ran before
        p.scene.wake()
        p.gripper.wake()
        p.forward()
        self._grasped = int(start.hook)
        self._t = 0
        self._baseline = p.measure.watch_warnings()
        self._start = start
        return {"grasped_hook": self._grasped, "start_source": start.source, "start_attempts": attempts,
                **start.meta}

    # -- step -------------------------------------------------------------------------------
    def _movement(self, before: HookPoses) -> Movement:
        return movement(before, self.physics.measure.hook_poses(), self._grasped)

    def step(self, index: int) -> StepOutcome:
        p, cfg = self.physics, self.config
        meas = p.measure
        before = meas.hook_poses()
        stop = meas.stop_predicate(self._baseline)
        steps = p.move(index, stop)
        self._t += 1
        unstable = meas.unstable(self._baseline)
        moved = NO_MOVEMENT if unstable else self._movement(before)
        dropped = (not unstable) and meas.dropped()
        out = (not unstable) and meas.out_of_workspace()
        success = False
        lifted = False
        lift_moved = NO_MOVEMENT
        outcome = 0.0
        terminated = unstable or dropped or out
        if dropped or out:
            outcome = cfg.r_fail
        elif not unstable and self._t >= self.max_actions:
            lifted = True
            before_lift = meas.hook_poses()
            steps += p.lift(p.motion.lift_height, stop)
            unstable = meas.unstable(self._baseline)
            if not unstable:
                success = meas.success(self._grasped)
                lift_moved = self._movement(before_lift)
            outcome = cfg.r_success if success else 0.0
            terminated = True
        d = moved.translation if cfg.movement_measure == "translation" else moved.paper
        reward_movement = 0.0 if unstable else cfg.sigma * d
        reward = reward_movement + (0.0 if unstable else outcome)
        return StepOutcome(
            action_name=self.action_names[index], reward=reward, reward_movement=reward_movement,
            reward_outcome=0.0 if unstable else outcome, terminated=terminated, dropped=dropped,
            out_of_workspace=out, success=success, lifted=lifted, unstable=unstable, moved=moved,
            lift_moved=lift_moved, finger_width=meas.finger_width(), physics_steps=steps, actions_taken=self._t,
            lost_in_lift=lifted and not unstable and meas.dropped(), grasped_hook=self._grasped)

    def info(self, step: StepOutcome) -> dict[str, Any]:
        return {
            "action_name": step.action_name,
            "reward_movement": step.reward_movement,
            "reward_outcome": step.reward_outcome,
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
            "grasped_hook": step.grasped_hook,
            "physics_steps": step.physics_steps,
            "actions_taken": step.actions_taken,
        }


register_task("separation", SeparationTask)


class HookDisentangleEnv(gymnasium.Env):
    """A hook environment: physics, a task and an observation builder (module docstring).

    ``initial_states``: recorded starts of the task (a sequence drawn with the env's generator,
    or a callable ``rng -> start``); None generates them (``config.starts``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 (gymnasium API)
    _task_name = "separation"  # the task of the keyword form

    def __init__(
        self,
        task: str | None = None,
        action_space: Literal["CM", "HM"] | None = None,
        max_actions: int | None = None,
        physics: PhysicsConfig | None = None,
        sigma: float | None = None,
        r_success: float | None = None,
        r_fail: float | None = None,
        initial_states: Sequence[GraspStart] | StartProvider | None = None,
        render_mode: str | None = None,
        *,
        config: EnvConfig | None = None,
        movement_measure: Literal["translation", "paper"] | None = None,
        motion: MotionConfig | None = None,
        gripper: GripperConfig | None = None,
        tangle: TangleConfig | None = None,
        grasp: GraspScriptConfig | None = None,
        scene: SceneConfig | None = None,
        max_start_attempts: int | None = None,
        render_size: tuple[int, int] | None = None,
        observation: str | None = None,
    ) -> None:
        cfg = env_config(config, task_name=self._task_name, task=task, action_space=action_space,
                         max_actions=max_actions, physics=physics, sigma=sigma, r_success=r_success, r_fail=r_fail,
                         render_mode=render_mode, movement_measure=movement_measure, motion=motion, gripper=gripper,
                         tangle=tangle, grasp=grasp, scene=scene, max_start_attempts=max_start_attempts,
                         render_size=render_size, observation=observation)
        self._build(cfg, initial_states)

    def _build(self, config: EnvConfig, initial_states: Any) -> None:
        self.config = config
        self.physics = HookPhysics(config.physics)
        self.episode_task: EpisodeTask = make_task(config.task.name, self.physics, config.task, config.starts,
                                                   initial_states)
        self._observe = make_observation(config.observation, self.physics, self.episode_task.with_grasp)
        bind = getattr(self._observe, "bind_task", None)
        if bind is not None:  # a builder that reads the episode's progress (e.g. "egocentric-step")
            bind(self.episode_task)
        self.observation_space = gymnasium.spaces.Box(self._observe.low, self._observe.high, dtype=np.float32)
        self.action_space = gymnasium.spaces.Discrete(len(self.episode_task.action_names))
        self.render_mode = config.render_mode
        self.render_size = config.render_size
        self._episode = EpisodeOutcome()
        self._started = False
        self._renderer: Any = None

    # -- the parts, by their earlier names ----------------------------------------------------
    @property
    def task(self) -> Any:
        """The hook set (:class:`~domains.hooks.sim.geometry.HookTask`); the episode's task is
        :attr:`episode_task`."""
        return self.physics.task

    @property
    def scene(self) -> Any:
        return self.physics.scene

    @property
    def gripper(self) -> Any:
        return self.physics.gripper

    @property
    def measure(self) -> Any:
        return self.physics.measure

    @property
    def actions(self) -> Any:
        return self.physics.actions

    @property
    def motion(self) -> MotionConfig:
        return self.physics.motion

    @property
    def gripper_config(self) -> GripperConfig:
        return self.physics.gripper_config

    @property
    def tangle_config(self) -> TangleConfig:
        return self.config.starts.tangle

    @property
    def grasp_config(self) -> GraspScriptConfig:
        return self.config.starts.grasp

    @property
    def max_start_attempts(self) -> int:
        return self.config.starts.max_start_attempts

    @property
    def observation(self) -> str:
        return self.config.observation

    @property
    def action_names(self) -> tuple[str, ...]:
        return self.episode_task.action_names

    @property
    def sigma(self) -> float:
        return float(self.config.task.sigma)

    @property
    def r_success(self) -> float:
        return float(self.config.task.r_success)

    @property
    def r_fail(self) -> float:
        return float(self.config.task.r_fail)

    @property
    def movement_measure(self) -> str:
        return self.config.task.movement_measure

    @property
    def max_actions(self) -> int:
        return self.episode_task.max_actions

    @max_actions.setter
    def max_actions(self, value: int) -> None:
        task = self.config.task
        new_task = type(task)(**{**task.model_dump(), "max_actions": value})  # validated
        self.config = EnvConfig(**{**dict(self.config), "task": new_task})
        self.episode_task.max_actions = new_task.max_actions

    @property
    def unscaled_columns(self) -> tuple[int, ...]:
        """Observation columns a learner must not standardise by their spread at the starts (where
        they are constant): the step fraction of ``"egocentric-step"``; empty for the others."""
        return tuple(getattr(self._observe, "unscaled_columns", ()))

    @property
    def _obs_low(self) -> np.ndarray:
        return self._observe.low

    @property
    def _obs_high(self) -> np.ndarray:
        return self._observe.high

    @property
    def _n_keypoints(self) -> list[int]:
        return self.physics.n_keypoints

    @property
    def _state_size(self) -> int:
        return self.physics.state_size

    @property
    def _grasped(self) -> int | None:
        return self.episode_task.grasped

    @property
    def _baseline(self) -> tuple[int, ...]:
        return self.episode_task.baseline

    # -- gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"start"}
        if unknown:
            raise InvalidConfigError(f"unknown reset options {sorted(unknown)}; expected 'start'")
        info = self.episode_task.initialize_episode(self.np_random, options.get("start"))
        self._episode = EpisodeOutcome()
        self._started = True
        return self._observation(), info

    @property
    def current_start(self) -> Any:
        """The start of the current episode (recordable with its state)."""
        start = self.episode_task.current_start
        if start is None:
            raise InvalidConfigError("no episode yet: call reset() first")
        return start

    @property
    def episode_outcome(self) -> EpisodeOutcome:
        """The current episode's outcome so far (:class:`~domains.hooks.rl.tasks.EpisodeOutcome`)."""
        return self._episode

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise InvalidConfigError("step() before reset(): call reset() first")
        if not self.action_space.contains(action):
            raise InvalidConfigError(f"action {action!r} is not in Discrete({len(self.episode_task.action_names)})")
        outcome = self.episode_task.step(int(action))
        self._episode = self._episode.after_step(outcome)
        info = self.episode_task.info(outcome)
        return self._observation(), float(outcome.reward), bool(outcome.terminated), False, info

    def _observation(self) -> np.ndarray:
        return self._observe(self.episode_task.grasped)

    # -- rendering --------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """An RGB picture (H, W, 3) uint8 when ``render_mode="rgb_array"``.

        With OpenGL (``MUJOCO_GL=egl`` headless): a colour view of the plate and the air above
        it from the front. Without: a shaded raycast depth image from the scene's side camera.
        """
        if self.render_mode is None:
            return None
        width, height = self.render_size
        if self._renderer is None:
            global _GL_FAILED
            if not _GL_FAILED and _gl_possible():
                try:
                    with warnings.catch_warnings():  # GLFW warns before failing
                        warnings.simplefilter("ignore")
                        self._renderer = mujoco.Renderer(self.scene.model, height=height, width=width)
                except Exception:  # no OpenGL here: mujoco raises FatalError, RuntimeError...
                    _GL_FAILED = True  # a second failed GLFW start can abort the process
            if self._renderer is None:
                self._renderer = DepthCamera(self.scene, SIDE_CAMERA, width, height,
                                             backend="raycast", hidden_groups=())
        if isinstance(self._renderer, DepthCamera):
            return depth_to_image(self._renderer.depth())
        self._renderer.update_scene(self.scene.data, camera=self._view_camera())
        return np.asarray(self._renderer.render(), dtype=np.uint8).copy()

    @staticmethod
    def _view_camera() -> mujoco.MjvCamera:
        """A free camera framing the plate and 0.3 m above it, from the front (-y), 20 deg up."""
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = (0.0, 0.0, 0.08)
        cam.distance = 0.55
        cam.azimuth = 90.0
        cam.elevation = -20.0
        return cam

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
