"""Observation builders of the hook environments, registered by name.

A builder is made for one :class:`~domains.hooks.rl.physics.HookPhysics` and one task; it
knows its bounds (``low``, ``high``: a float32 ``Box``) and reads an observation from the
physics with ``builder(grasped)`` (``grasped``: the task's grasped hook, or None for a task
without one, such as end to end). Every observation is float32, finite and clipped to its box.

* ``"world"`` (the paper's state): per hook its k keypoints (world, m) and centre quaternion,
  then the tip position and quaternion, the finger width, and, for a task with a grasped
  hook, a one-hot of it. Quaternions are sign-canonicalised (w >= 0) so q and -q map to one
  point.
* ``"egocentric"``: the same information in the frame the actions act in: the grasped hook
  first, then the others in index order (so no one-hot), each hook's keypoints relative to the
  tip position (world axes: CM and HM translate along them), its quaternion, then the tip pose
  and the finger width. Needs a grasped hook.
* ``"egocentric-sweep"``: the egocentric observation, then, per action, 10 features of a
  kinematic sweep of the grasped hook along the action (:mod:`domains.hooks.rl.sweep`).
* ``"egocentric-step"``: the egocentric observation, then the fraction of the episode's
  actions already taken, t / N (0 at the start, 1 - 1/N before the last action). The episode
  lifts after its N-th action whatever the state, so the value of an action depends on how many
  actions remain; without t two decision points with the same poses share one value (the
  "time limits" argument of Pardo et al., ICML 2018, for a horizon that is part of the task).

:func:`register_observation` adds a builder (a class taking ``(physics, with_grasp)``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Protocol

import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.physics import HookPhysics

__all__ = ["OBSERVATIONS", "EgocentricObservation", "EgocentricStepObservation", "ObservationBuilder",
           "WorldObservation", "make_observation", "register_observation"]

POS_BOUND = 2.0  # observation bound on positions (m); the table is 0.8 m wide
WIDTH_BOUND = 0.1


class ObservationBuilder(Protocol):
    """What the environment asks of an observation builder."""

    low: np.ndarray
    high: np.ndarray

    def __call__(self, grasped: int | None) -> np.ndarray: ...


def _canonical(quat: list[float]) -> list[float]:
    """q or -q, whichever has w >= 0, of one quaternion (w, x, y, z) given as floats."""
    return [-v for v in quat] if quat[0] < 0.0 else quat


class WorldObservation:
    """The paper's state (module docstring); the one-hot only when ``with_grasp``."""

    relative = False

    def __init__(self, physics: HookPhysics, with_grasp: bool) -> None:
        self.physics = physics
        self.one_hot = with_grasp and not self.relative
        n = physics.n_hooks
        lo: list[float] = []
        hi: list[float] = []
        bound = 2.0 * POS_BOUND if self.relative else POS_BOUND  # relative positions span twice
        for k in physics.n_keypoints:
            lo += [-bound] * (3 * k) + [-1.0] * 4
            hi += [bound] * (3 * k) + [1.0] * 4
        extra = n if self.one_hot else 0
        lo += [-POS_BOUND] * 3 + [-1.0] * 4 + [0.0] + [0.0] * extra
        hi += [POS_BOUND] * 3 + [1.0] * 4 + [WIDTH_BOUND] + [1.0] * extra
        self.low = np.array(lo, dtype=np.float32)
        self.high = np.array(hi, dtype=np.float32)

    def __call__(self, grasped: int | None) -> np.ndarray:
        # Built as one list of Python floats (a few dozen values, after every step) and cast
        # once; every value is the double the array form computed before its float32 cast.
        scene, gripper = self.physics.scene, self.physics.gripper
        n = scene.n_hooks
        poses = scene.data.qpos[scene.hook_qpos_idx]  # (n, 7): position, quaternion
        keypoints = scene.keypoints_at(poses[:, :3], poses[:, 3:])  # (n, k, 3) (all hooks of a task share k)
        tip_pos, tip_quat = gripper.tip_pose()
        if not self.relative:
            order = list(range(n))
        else:  # egocentric: grasped hook first, keypoints relative to the tip
            assert grasped is not None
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
        if self.one_hot:
            values += [1.0 if i == grasped else 0.0 for i in range(n)]
        obs = np.array(values, dtype=np.float32)
        if not np.isfinite(obs).all():  # (nan_to_num leaves finite values as they are)
            obs = np.nan_to_num(obs, nan=0.0, posinf=POS_BOUND, neginf=-POS_BOUND)
        # np.clip's arithmetic (no NaN is left) without its Python wrapper
        return np.minimum(np.maximum(obs, self.low, out=obs), self.high, out=obs)


class EgocentricObservation(WorldObservation):
    """The world observation in the tip's frame, grasped hook first (module docstring)."""

    relative = True

    def __init__(self, physics: HookPhysics, with_grasp: bool) -> None:
        if not with_grasp:
            raise InvalidConfigError("observation 'egocentric' orders the hooks by the grasped one: "
                                     "this task has no grasped hook (use 'world')")
        super().__init__(physics, with_grasp)


class _EpisodeProgress(Protocol):
    max_actions: int

    @property
    def actions_taken(self) -> int: ...


class EgocentricStepObservation:
    """The egocentric observation and the step fraction t / N (module docstring). The
    environment binds its task (``bind_task``); the last column is in ``unscaled_columns``, since
    at the training starts it is always 0 and has no spread to standardise by."""

    def __init__(self, physics: HookPhysics, with_grasp: bool) -> None:
        self.base = EgocentricObservation(physics, with_grasp)
        self.low = np.append(self.base.low, np.float32(0.0))
        self.high = np.append(self.base.high, np.float32(1.0))
        self.unscaled_columns = (int(self.base.low.size),)
        self._task: _EpisodeProgress | None = None

    def bind_task(self, task: _EpisodeProgress) -> None:
        if not hasattr(task, "actions_taken"):
            raise InvalidConfigError(f"observation 'egocentric-step' reads the episode's actions taken; task "
                                     f"{type(task).__name__} does not count them")
        self._task = task

    def __call__(self, grasped: int | None) -> np.ndarray:
        if self._task is None:
            raise InvalidConfigError("observation 'egocentric-step' has no task bound (HookDisentangleEnv binds it)")
        fraction = min(1.0, self._task.actions_taken / max(1, int(self._task.max_actions)))
        return np.append(self.base(grasped), np.float32(fraction))


def _egocentric_sweep(physics: HookPhysics, with_grasp: bool) -> ObservationBuilder:
    # domains.hooks.rl.sweep builds on this module, so it is found by name when first asked for
    # (no import of it here: the modules stay a one-way chain)
    factory: ObservationFactory = importlib.import_module("domains.hooks.rl.sweep").EgocentricSweepObservation
    return factory(physics, with_grasp)


ObservationFactory = Callable[[HookPhysics, bool], ObservationBuilder]
OBSERVATIONS: dict[str, ObservationFactory] = {"world": WorldObservation, "egocentric": EgocentricObservation,
                                               "egocentric-sweep": _egocentric_sweep,
                                               "egocentric-step": EgocentricStepObservation}
"""The registered observation builders by name (``EnvConfig.observation``)."""


def register_observation(name: str, factory: ObservationFactory) -> None:
    """Register a builder under ``name``; a name taken raises :class:`InvalidConfigError`."""
    if not isinstance(name, str) or not name:
        raise InvalidConfigError(f"an observation name must be a non-empty string, got {name!r}")
    if name in OBSERVATIONS:
        raise InvalidConfigError(f"observation {name!r} is already registered")
    OBSERVATIONS[name] = factory


def make_observation(name: str, physics: HookPhysics, with_grasp: bool) -> ObservationBuilder:
    try:
        factory = OBSERVATIONS[name]
    except KeyError:
        raise InvalidConfigError(
            f"observation must be one of {', '.join(map(repr, OBSERVATIONS))}, got {name!r}") from None
    return factory(physics, with_grasp)
