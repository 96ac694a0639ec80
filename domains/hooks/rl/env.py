"""``HookDisentangleEnv``: the paper's hook-separation MDP as a gymnasium environment.

An episode starts with a hook grasped (a recorded :class:`GraspStart`, or a fresh tangle and
the built-in top-down grasp). The agent then takes ``max_actions`` (N, 3 in the paper)
discrete CM or HM actions; after the N-th a scripted straight lift of 0.1 m decides success.

Reward of step t (paper section 4.4): ``R_t = sigma d_t + r_t``, with d_t the mean centre
displacement of the non-grasped hooks during the action (m; ``movement="paper"`` uses the
authors' metres-plus-quaternion variant instead) and

* ``r_t = r_fail`` (-10) if the hook dropped (finger width outside [0.0163, 0.038] m) or the
  tip left the workspace: terminated;
* after the N-th action and the lift: ``r_t = r_success`` (+10) on success, else 0 (the paper:
  "a failed attempt will result in zero rewards"): terminated;
* otherwise 0.

The movement term covers the agent's action only; the lift's own NGOM is reported separately
(``info["lift_ngom_translation"]``). A simulation that turns unstable terminates the episode
with ``info["unstable"] = True``, zero reward and a finite observation.

Observation (float32, clipped to its Box), ``observation="world"`` (the paper's state): per
hook its k keypoints (world, m) and its centre quaternion (w >= 0), then the tip position and
quaternion (w >= 0), the finger width (m) and a one-hot of the grasped hook. Quaternions are
sign-canonicalised so q and -q map to one point.

``observation="egocentric"`` carries the same information in the frame the actions act in:
the grasped hook first, then the others in index order (so no one-hot), each hook's keypoints
relative to the tip position (world axes, m: CM and HM translate along world axes) and its
quaternion, then the tip position and quaternion and the finger width. A policy then need
not learn one function per grasped index nor subtract the tip from every keypoint itself;
docs/results/agents.md gives the measured effect on learning.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium
import mujoco
import numpy as np

from domains.hooks.errors import InvalidConfigError, TangleGenerationError
from domains.hooks.sim.actions import MotionConfig, execute, lift, make_action_space
from domains.hooks.sim.camera import DepthCamera, depth_to_image
from domains.hooks.sim.config import PhysicsConfig, SceneConfig
from domains.hooks.sim.geometry import get_task, hook_keypoints
from domains.hooks.sim.grasp_script import GraspScriptConfig, scripted_grasp
from domains.hooks.sim.gripper import Gripper, GripperConfig, add_gripper
from domains.hooks.sim.measurements import HookMeasurements, HookPoses, Movement, movement
from domains.hooks.sim.scene import SIDE_CAMERA, HookScene, build_spec
from domains.hooks.sim.tangles import TangleConfig, make_tangle

__all__ = ["OBSERVATIONS", "GraspStart", "HookDisentangleEnv"]

OBSERVATIONS = ("world", "egocentric")

_POS_BOUND = 2.0  # observation bound on positions (m); the table is 0.8 m wide
_WIDTH_BOUND = 0.1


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


def _canonical(quat: list[float]) -> list[float]:
    """q or -q, whichever has w >= 0, of one quaternion (w, x, y, z) given as floats."""
    return [-v for v in quat] if quat[0] < 0.0 else quat


class HookDisentangleEnv(gymnasium.Env):
    """Separate the grasped hook from a tangle with N discrete gripper motions (module doc)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 (gymnasium API)

    def __init__(
        self,
        task: str = "3C",
        action_space: Literal["CM", "HM"] = "CM",
        max_actions: int = 3,
        physics: PhysicsConfig | None = None,
        sigma: float = -1.0,
        r_success: float = 10.0,
        r_fail: float = -10.0,
        initial_states: Sequence[GraspStart] | StartProvider | None = None,
        render_mode: str | None = None,
        *,
        movement_measure: Literal["translation", "paper"] = "translation",
        motion: MotionConfig | None = None,
        gripper: GripperConfig | None = None,
        tangle: TangleConfig | None = None,
        grasp: GraspScriptConfig | None = None,
        scene: SceneConfig | None = None,
        max_start_attempts: int = 20,
        render_size: tuple[int, int] = (320, 240),
        observation: Literal["world", "egocentric"] = "world",
    ) -> None:
        self.task = get_task(task)
        if observation not in OBSERVATIONS:
            raise InvalidConfigError(
                f"observation must be one of {', '.join(map(repr, OBSERVATIONS))}, got {observation!r}")
        self.observation = observation
        if not (isinstance(max_actions, int) and max_actions >= 1):
            raise InvalidConfigError(f"max_actions must be an int >= 1, got {max_actions!r}")
        for name, value in (("sigma", sigma), ("r_success", r_success), ("r_fail", r_fail)):
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise InvalidConfigError(f"{name} must be a finite number, got {value!r}")
        if movement_measure not in ("translation", "paper"):
            raise InvalidConfigError(
                f"movement_measure must be 'translation' or 'paper', got {movement_measure!r}")
        if render_mode not in (None, "rgb_array"):
            raise InvalidConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not (isinstance(max_start_attempts, int) and max_start_attempts >= 1):
            raise InvalidConfigError(f"max_start_attempts must be an int >= 1, got {max_start_attempts!r}")
        self.actions = make_action_space(action_space)
        self.max_actions = max_actions
        self.sigma, self.r_success, self.r_fail = float(sigma), float(r_success), float(r_fail)
        self.movement_measure = movement_measure
        self.render_mode = render_mode
        self.render_size = render_size
        self.motion = motion or MotionConfig()
        self.gripper_config = gripper or GripperConfig()
        self.tangle_config = tangle or TangleConfig()
        self.grasp_config = grasp or GraspScriptConfig()
        self.max_start_attempts = max_start_attempts
        if initial_states is not None and not callable(initial_states):
            initial_states = tuple(initial_states)
            if not initial_states:
                raise InvalidConfigError("initial_states must not be empty (pass None to generate starts)")
        self._starts = initial_states

        spec = build_spec(self.task, physics, scene, with_gripper=False)
        add_gripper(spec, self.gripper_config)
        self.scene = HookScene(spec, self.task, physics, scene)
        self.gripper = Gripper(self.scene.model, self.scene.data, self.gripper_config)
        self.measure = HookMeasurements(self.scene, self.gripper)
        self._state_size = mujoco.mj_stateSize(self.scene.model, HookScene.STATE_SPEC)
        if isinstance(self._starts, tuple):
            for s in self._starts:
                self._check_start(s)

        n = self.task.n_hooks
        self._n_keypoints = [len(hook_keypoints(t)) for t in self.task.hook_types]
        lo, hi = [], []
        bound = _POS_BOUND if observation == "world" else 2.0 * _POS_BOUND  # relative positions span twice
        for k in self._n_keypoints:
            lo += [-bound] * (3 * k) + [-1.0] * 4
            hi += [bound] * (3 * k) + [1.0] * 4
        one_hot = n if observation == "world" else 0
        lo += [-_POS_BOUND] * 3 + [-1.0] * 4 + [0.0] + [0.0] * one_hot
        hi += [_POS_BOUND] * 3 + [1.0] * 4 + [_WIDTH_BOUND] + [1.0] * one_hot
        self._obs_low = np.array(lo, dtype=np.float32)
        self._obs_high = np.array(hi, dtype=np.float32)
        self.observation_space = gymnasium.spaces.Box(self._obs_low, self._obs_high, dtype=np.float32)
        self.action_space = gymnasium.spaces.Discrete(len(self.actions))

        self._start: GraspStart | None = None
        self._grasped = 0
        self._t = 0
        self._baseline: tuple[int, ...] = ()
        self._renderer: Any = None

    # -- episode start ----------------------------------------------------------------------
    def _check_start(self, start: GraspStart) -> None:
        if not isinstance(start, GraspStart):
            raise InvalidConfigError(f"a start must be a GraspStart, got {type(start).__name__}")
        state = np.asarray(start.state)
        if state.shape != (self._state_size,):
            raise InvalidConfigError(
                f"GraspStart.state must have shape ({self._state_size},) for task "
                f"{self.task.name!r}, got {state.shape}")
        if not np.all(np.isfinite(state)):
            raise InvalidConfigError("GraspStart.state contains non-finite values")
        if not 0 <= int(start.hook) < self.task.n_hooks:
            raise InvalidConfigError(
                f"GraspStart.hook must be in 0..{self.task.n_hooks - 1}, got {start.hook}")

    def _generate_start(self, rng: np.random.Generator) -> tuple[GraspStart, int]:
        """A fresh tangle and a scripted grasp on a random hook; retries with new tangles."""
        for attempt in range(1, self.max_start_attempts + 1):
            tangle = make_tangle(self.scene, rng, self.tangle_config)
            self.gripper.park()
            settled = self.scene.get_state()
            for hook in rng.permutation(self.task.n_hooks).tolist():
                self.scene.set_state(settled)
                grasp = scripted_grasp(self.scene, self.gripper, hook, self.grasp_config, self.motion)
                if grasp is not None:
                    meta = {"tangle_seed": tangle.attempt_seed, "grasp_steps": grasp.physics_steps}
                    return GraspStart(grasp.state, hook, "generated", meta), attempt
        raise TangleGenerationError(
            f"no scripted grasp held in {self.max_start_attempts} fresh tangles of task "
            f"{self.task.name!r}")

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"start"}
        if unknown:
            raise InvalidConfigError(f"unknown reset options {sorted(unknown)}; expected 'start'")
        attempts = 0
        if options.get("start") is not None:
            start = options["start"]
            self._check_start(start)
        elif callable(self._starts):
            start = self._starts(self.np_random)
            self._check_start(start)
        elif self._starts is not None:
            start = self._starts[int(self.np_random.integers(len(self._starts)))]
        else:
            start, attempts = self._generate_start(self.np_random)
        self.scene.set_state(np.asarray(start.state, dtype=np.float64))
        # sleeping is not part of mjSTATE_INTEGRATION: wake every tree so a restored start
        # continues the same way whatever ran before
        self.scene.wake()
        self.gripper.wake()
        mujoco.mj_forward(self.scene.model, self.scene.data)
        self._grasped = int(start.hook)
        self._t = 0
        self._baseline = self.measure.watch_warnings()
        self._start = start
        info = {"grasped_hook": self._grasped, "start_source": start.source,
                "start_attempts": attempts, **start.meta}
        return self._observation(), info

    @property
    def current_start(self) -> GraspStart:
        """The start of the current episode (recordable with its state)."""
        if self._start is None:
            raise InvalidConfigError("no episode yet: call reset() first")
        return self._start

    # -- step -------------------------------------------------------------------------------
    def _movement(self, before: HookPoses) -> Movement:
        return movement(before, self.measure.hook_poses(), self._grasped)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._start is None:
            raise InvalidConfigError("step() before reset(): call reset() first")
        if not self.action_space.contains(action):
            raise InvalidConfigError(
                f"action {action!r} is not in Discrete({len(self.actions)})")
        index = int(action)
        meas = self.measure
        before = meas.hook_poses()
        stop = meas.stop_predicate(self._baseline)
        steps = execute(self.actions, index, self.gripper, self.motion, stop=stop)
        self._t += 1
        unstable = meas.unstable(self._baseline)
        moved = Movement(0.0, 0.0, 0.0) if unstable else self._movement(before)
        dropped = (not unstable) and meas.dropped()
        out = (not unstable) and meas.out_of_workspace()
        success = False
        lifted = False
        lift_moved = Movement(0.0, 0.0, 0.0)
        outcome = 0.0
        terminated = unstable or dropped or out
        if dropped or out:
            outcome = self.r_fail
        elif not unstable and self._t >= self.max_actions:
            lifted = True
            before_lift = meas.hook_poses()
            steps += lift(self.gripper, self.motion.lift_height, self.motion, stop=stop)
            unstable = meas.unstable(self._baseline)
            if not unstable:
                success = meas.success(self._grasped)
                lift_moved = self._movement(before_lift)
            outcome = self.r_success if success else 0.0
            terminated = True
        d = moved.translation if self.movement_measure == "translation" else moved.paper
        reward_movement = 0.0 if unstable else self.sigma * d
        reward = reward_movement + (0.0 if unstable else outcome)
        info = {
            "action_name": self.actions.names[index],
            "reward_movement": reward_movement,
            "reward_outcome": 0.0 if unstable else outcome,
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
            "grasped_hook": self._grasped,
            "physics_steps": steps,
            "actions_taken": self._t,
        }
        return self._observation(), float(reward), bool(terminated), False, info

    # -- observation ------------------------------------------------------------------------
    def _observation(self) -> np.ndarray:
        # Built as one list of Python floats (a few dozen values, after every step) and cast
        # once; every value is the double the array form computed before its float32 cast.
        scene, gripper, grasped = self.scene, self.gripper, self._grasped
        n = scene.n_hooks
        poses = scene.data.qpos[scene.hook_qpos_idx]  # (n, 7): position, quaternion
        keypoints = scene.keypoints_at(poses[:, :3], poses[:, 3:])  # (n, k, 3) (all hooks of a task share k)
        tip_pos, tip_quat = gripper.tip_pose()
        if self.observation == "world":
            order = list(range(n))
        else:  # egocentric: grasped hook first, keypoints relative to the tip
            order = [grasped] + [i for i in range(n) if i != grasped]
            keypoints = keypoints[order] - tip_pos
        per_hook = keypoints.reshape(n, -1).tolist()  # (n, 3k) in the order of ``order``
        quats = poses[:, 3:].tolist()
        values: list[float] = []
        for row, i in zip(per_hook, order, strict=True):
            values += row
            values += _canonical(quats[i])
        values += tip_pos.tolist()
        values += _canonical(tip_quat.tolist())
        values.append(gripper.finger_width())
        if self.observation == "world":
            values += [1.0 if i == grasped else 0.0 for i in range(n)]
        obs = np.array(values, dtype=np.float32)
        if not np.isfinite(obs).all():  # (nan_to_num leaves finite values as they are)
            obs = np.nan_to_num(obs, nan=0.0, posinf=_POS_BOUND, neginf=-_POS_BOUND)
        # np.clip's arithmetic (no NaN is left) without its Python wrapper
        return np.minimum(np.maximum(obs, self._obs_low, out=obs), self._obs_high, out=obs)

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
