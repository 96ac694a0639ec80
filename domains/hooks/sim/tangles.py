"""Tangled starts: random, entangled, non-penetrating hook piles, and how entangled they are.

Generator ("separate", measured best: docs/reference.md, *Tangled starts measured here*), one attempt:

1. reset the model (the gripper, if any, stands at its default parked pose, its contacts are
   switched off for the whole generation); pose every hook at ``centre`` + a uniform offset in a
   ball of radius ``spread`` with a uniformly random orientation: the hooks interpenetrate;
2. *separate*: with gravity and sleeping off, step and zero all hook velocities after each
   step until the deepest hook contact is shallower than ``separation_depth`` (the stiff contacts
   push the bars apart along the shortest way out, leaving them interleaved); give up after
   ``max_separation_steps``;
3. *drop and settle*: gravity on, hook speeds capped at ``max_speed`` (so the stiff contacts do
   not let bars sink into each other on impact), until the keypoints drift less than
   ``settle_drift`` in each of ``settle_windows`` consecutive windows of ``settle_window``
   seconds (a per-step velocity threshold rarely triggers: piles jitter);
4. accept if settled, every hook is on the plate, and no hook-hook contact is deeper than
   ``max_penetration``; otherwise resample (new attempt).

Every attempt draws its own seed from the caller's generator, so
``tangle_from_attempt_seed(scene, result.attempt_seed, config)`` replays a result in one attempt.

:func:`entanglement` lifts each hook alone (position prescribed, orientation fixed) and counts
the hooks whose lift drags another hook up.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from domains.hooks.errors import InvalidConfigError, TangleGenerationError
from domains.hooks.sim.geometry import PLATE_HALF_SIZE, PLATE_TOP_Z
from domains.hooks.sim.scene import HookScene

__all__ = [
    "EntanglementResult",
    "TangleConfig",
    "TangleResult",
    "entanglement",
    "hook_penetration",
    "make_tangle",
    "random_quaternions",
    "tangle_from_attempt_seed",
]


_PENETRATION_EVERY = 4
"""The drop's deepest hook-hook contact is sampled every this many steps (statistics only;
acceptance checks the settled state exactly)."""


class TangleConfig(BaseModel):
    """Parameters of the tangled-start generator (SI units)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)  # finite numbers only

    centre_height: float = Field(default=0.1, gt=0.0, le=0.5, description="pile centre above the plate (m)")
    spread: float = Field(default=0.01, ge=0.0, le=0.1, description="radius of the start-offset ball (m)")
    separation_depth: float = Field(default=1e-4, gt=0.0, description="separated when deepest contact < this (m)")
    max_separation_steps: int = Field(default=300, ge=1)
    max_speed: float = Field(default=0.3, gt=0.0, description="hook speed cap while settling (m/s)")
    max_angular_speed: float = Field(default=6.0, gt=0.0, description="hook angular speed cap while settling (rad/s)")
    settle_window: float = Field(default=0.1, gt=0.0, description="drift window (s)")
    settle_drift: float = Field(default=3e-4, gt=0.0, description="max keypoint drift over a window when settled (m)")
    settle_windows: int = Field(default=2, ge=1, description="consecutive quiet windows needed to be settled")
    min_settle_time: float = Field(default=0.3, ge=0.0, description="simulated time before settling may end (s)")
    max_settle_time: float = Field(default=4.0, gt=0.0, description="give the attempt up after this (s)")
    max_penetration: float = Field(default=1e-3, gt=0.0, description="deepest hook-hook contact accepted (m)")
    plate_margin: float = Field(default=0.01, ge=0.0, description="hook centres stay this far inside the plate edge (m)")
    max_attempts: int = Field(default=50, ge=1)


@dataclass(frozen=True)
class TangleResult:
    """A settled tangled start.

    ``state`` is :meth:`HookScene.get_state` of the settled scene; ``hook_pos`` (n, 3) and
    ``hook_quat`` (n, 4) its hook poses. ``attempt_seed`` reproduces it
    (:func:`tangle_from_attempt_seed`).
    """

    task: str
    state: np.ndarray
    hook_pos: np.ndarray
    hook_quat: np.ndarray
    attempts: int
    attempt_seed: int
    max_penetration: float
    max_drop_penetration: float  # sampled every few steps of the drop
    separation_steps: int
    settle_time: float
    wall_time: float
    config: TangleConfig
    rejections: tuple[int, ...] = ()
    """Failure code of each rejected attempt: 1 not separated, 2 non-finite, 3 not settled,
    4 off the plate, 5 penetration."""


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniformly distributed unit quaternions (w, x, y, z), w >= 0: (n, 4)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0.0, -1.0, 1.0)


def hook_penetration(scene: HookScene, data: mujoco.MjData | None = None) -> float:
    """Depth of the deepest hook-hook contact in ``data`` (default ``scene.data``), >= 0 (m).

    Reads the contacts of the last forward pass / step.
    """
    d = scene.data if data is None else data
    ncon = d.ncon
    if ncon == 0:
        return 0.0
    dist = d.contact.dist[:ncon]
    if dist.min() >= 0.0:
        return 0.0
    hooks = scene.hook_of_geom[d.contact.geom[:ncon]]  # (ncon, 2)
    mask = (hooks[:, 0] >= 0) & (hooks[:, 1] >= 0) & (hooks[:, 0] != hooks[:, 1])
    if not mask.any():
        return 0.0
    return float(max(0.0, -dist[mask].min()))


def _deepest_hook_contact(scene: HookScene) -> float:
    """Deepest contact involving a hook (hook-hook or hook-world), >= 0 (m)."""
    d = scene.data
    if d.ncon == 0:
        return 0.0
    hooks = scene.hook_of_geom[d.contact.geom[: d.ncon]]
    mask = (hooks[:, 0] >= 0) | (hooks[:, 1] >= 0)
    if not np.any(mask):
        return 0.0
    return float(max(0.0, -d.contact.dist[: d.ncon][mask].min()))


class _Switches:
    """Temporarily change model options (gravity, sleep) and switch off non-hook, non-world
    contacts (the gripper's); restores everything on exit."""

    def __init__(self, scene: HookScene) -> None:
        m = scene.model
        self.m = m
        world_body = 0
        other = (scene.hook_of_geom < 0) & (m.geom_bodyid != world_body)
        self.other_geoms = np.flatnonzero(other)
        self.saved = (m.opt.gravity.copy(), int(m.opt.enableflags),
                      m.geom_contype[self.other_geoms].copy(),
                      m.geom_conaffinity[self.other_geoms].copy())

    def __enter__(self) -> _Switches:
        self.m.geom_contype[self.other_geoms] = 0
        self.m.geom_conaffinity[self.other_geoms] = 0
        return self

    def set(self, *, gravity: bool, sleep: bool) -> None:
        self.m.opt.gravity[:] = self.saved[0] if gravity else 0.0
        bit = int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        flags = self.saved[1]
        self.m.opt.enableflags = (flags | bit) if (sleep and flags & bit) else (flags & ~bit)

    def __exit__(self, *exc: object) -> None:
        gravity, flags, contype, conaffinity = self.saved
        self.m.opt.gravity[:] = gravity
        self.m.opt.enableflags = flags
        self.m.geom_contype[self.other_geoms] = contype
        self.m.geom_conaffinity[self.other_geoms] = conaffinity


def _cap_speeds(scene: HookScene, max_speed: float, max_angular_speed: float) -> None:
    """Scale down each hook's linear / angular velocity to at most the caps."""
    qvel = scene.data.qvel
    idx = scene.hook_qvel_idx  # (n, 6)
    v = qvel[idx]  # (n, 6)
    lin2 = np.einsum("ij,ij->i", v[:, :3], v[:, :3])  # (n,)
    ang2 = np.einsum("ij,ij->i", v[:, 3:], v[:, 3:])
    if lin2.max() <= max_speed**2 and ang2.max() <= max_angular_speed**2:
        return
    v[:, :3] *= np.minimum(1.0, max_speed / np.sqrt(np.maximum(lin2, 1e-24)))[:, None]
    v[:, 3:] *= np.minimum(1.0, max_angular_speed / np.sqrt(np.maximum(ang2, 1e-24)))[:, None]
    qvel[idx] = v


def _attempt(scene: HookScene, rng: np.random.Generator, config: TangleConfig,
             switches: _Switches) -> tuple[bool, dict[str, float]]:
    m, d = scene.model, scene.data
    n = scene.n_hooks
    mujoco.mj_resetData(m, d)
    # uniform offsets in a ball: direction uniform, radius ~ spread * U^(1/3)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = config.spread * rng.random((n, 1)) ** (1.0 / 3.0)
    centre = np.array([0.0, 0.0, PLATE_TOP_Z + config.centre_height])
    switches.set(gravity=False, sleep=False)
    scene.set_hook_poses(centre + direction * radius, random_quaternions(rng, n))

    # 2. separate: quasi-static push-out with gravity off
    separation_steps = 0
    while _deepest_hook_contact(scene) >= config.separation_depth:
        if separation_steps >= config.max_separation_steps:
            return False, {"reason": 1.0}
        mujoco.mj_step(m, d)
        d.qvel[scene.hook_qvel_idx] = 0.0
        mujoco.mj_forward(m, d)
        separation_steps += 1

    # 3. drop and settle
    switches.set(gravity=True, sleep=True)
    d.time = 0.0
    window = max(1, round(config.settle_window / m.opt.timestep))
    max_steps = round(config.max_settle_time / m.opt.timestep)
    min_steps = round(config.min_settle_time / m.opt.timestep)
    reference = scene.keypoints()
    max_drop_penetration = 0.0
    settled_step = -1
    quiet = 0
    for step in range(1, max_steps + 1):
        mujoco.mj_step(m, d)
        _cap_speeds(scene, config.max_speed, config.max_angular_speed)
        if step % _PENETRATION_EVERY == 0:
            max_drop_penetration = max(max_drop_penetration, hook_penetration(scene))
        if step % window == 0:
            if not np.all(np.isfinite(d.qpos)):
                return False, {"reason": 2.0}
            current = scene.keypoints()
            drift = float(np.linalg.norm(current - reference, axis=-1).max())
            reference = current
            quiet = quiet + 1 if drift < config.settle_drift else 0
            if step >= min_steps and quiet >= config.settle_windows:
                settled_step = step
                break
    if settled_step < 0:
        return False, {"reason": 3.0}

    # 4. accept: on the plate, no deep hook-hook contact (checked with every tree awake)
    pos = scene.hook_positions()
    inside = PLATE_HALF_SIZE - config.plate_margin
    if np.any(np.abs(pos[:, :2]) > inside) or np.any(pos[:, 2] < PLATE_TOP_Z):
        return False, {"reason": 4.0}
    check = mujoco.MjData(m)
    mujoco.mj_copyData(check, m, d)
    switches.set(gravity=True, sleep=False)
    mujoco.mj_forward(m, check)
    penetration = hook_penetration(scene, check)
    if penetration > config.max_penetration:
        return False, {"reason": 5.0}
    return True, {
        "max_penetration": penetration,
        "max_drop_penetration": max_drop_penetration,
        "separation_steps": float(separation_steps),
        "settle_time": settled_step * m.opt.timestep,
    }


def make_tangle(scene: HookScene, rng: np.random.Generator,
                config: TangleConfig | None = None) -> TangleResult:
    """Generate a settled, entangled, non-penetrating start and leave ``scene`` in it.

    Deterministic given the generator's state: attempt k runs on
    ``np.random.default_rng(seed_k)`` with ``seed_k`` drawn from ``rng``; the accepted one is
    ``result.attempt_seed`` (:func:`tangle_from_attempt_seed` replays it). Raises
    :class:`TangleGenerationError` when ``config.max_attempts`` attempts all fail.
    """
    if not isinstance(rng, np.random.Generator):
        raise InvalidConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    config = config if config is not None else TangleConfig()
    seeds = [int(rng.integers(0, 2**63 - 1)) for _ in range(config.max_attempts)]
    return _generate(scene, seeds, config)


def tangle_from_attempt_seed(scene: HookScene, attempt_seed: int,
                             config: TangleConfig | None = None) -> TangleResult:
    """Replay the single attempt ``attempt_seed`` (a :attr:`TangleResult.attempt_seed`)."""
    config = config if config is not None else TangleConfig()
    return _generate(scene, [int(attempt_seed)], config)


def _generate(scene: HookScene, seeds: list[int], config: TangleConfig) -> TangleResult:
    start = time.perf_counter()
    reasons: list[int] = []
    with _Switches(scene) as switches:
        for attempt, attempt_seed in enumerate(seeds, start=1):  # noqa: B007 (used below)
            ok, info = _attempt(scene, np.random.default_rng(attempt_seed), config, switches)
            if ok:
                break
            reasons.append(int(info["reason"]))
        else:
            raise TangleGenerationError(
                f"no acceptable tangle for task {scene.task.name!r} in {len(seeds)} "
                f"attempts (failure codes {reasons}: 1 not separated, 2 non-finite, 3 not settled, "
                "4 off the plate, 5 penetration)")
    mujoco.mj_forward(scene.model, scene.data)
    return TangleResult(
        task=scene.task.name,
        state=scene.get_state(),
        hook_pos=scene.hook_positions(),
        hook_quat=scene.hook_quaternions(),
        attempts=attempt,
        attempt_seed=attempt_seed,
        max_penetration=info["max_penetration"],
        max_drop_penetration=info["max_drop_penetration"],
        separation_steps=int(info["separation_steps"]),
        settle_time=info["settle_time"],
        wall_time=time.perf_counter() - start,
        config=config,
        rejections=tuple(reasons),
    )


@dataclass(frozen=True)
class EntanglementResult:
    """Per lifted hook i: the rise of every hook's centre (n, n) (row i: lift of hook i;
    the diagonal is the prescribed 0.1 m) and whether each other hook is left hanging from
    it. ``fraction``: share of hooks whose lift raises another hook's centre by more than
    ``threshold``; ``strict_fraction``: share whose lift leaves another hook raised *and
    hanging*: its centre of mass below the highest point where it touches the lifted hook (or a
    hook carried with it), i.e. held from above rather than lying on top."""

    rise: np.ndarray
    hanging: np.ndarray
    threshold: float
    fraction: float
    strict_fraction: float


def _hanging(scene: HookScene, carried: np.ndarray) -> np.ndarray:
    """(n,) bool: hooks whose centre of mass is below the highest point where they touch a
    carried hook (held from above, as on a peg) rather than resting on top of it."""
    d = scene.data
    com_z = d.xipos[scene.hook_body_ids, 2]  # (n,)
    support_z = np.full(scene.n_hooks, -np.inf)
    for c in range(d.ncon):
        a, b = scene.hook_of_geom[d.contact.geom[c]]
        if a < 0 or b < 0 or a == b:
            continue
        z = d.contact.pos[c, 2]
        if carried[b]:
            support_z[a] = max(support_z[a], z)
        if carried[a]:
            support_z[b] = max(support_z[b], z)
    return com_z < support_z


def entanglement(scene: HookScene, settled_state: np.ndarray, *, lift_height: float = 0.1,
                 lift_time: float = 0.5, threshold: float = 0.02) -> EntanglementResult:
    """Lift each hook alone from ``settled_state`` and see what comes along.

    Hook i's pose is prescribed every step: p_i(t) = p_i(0) + (0, 0, lift_height t / lift_time),
    orientation fixed, velocity set to match; every other hook is simulated. After
    ``lift_time``, hook j counts as dragged if its centre rose by more than ``threshold``.
    The scene is left in ``settled_state``.
    """
    m, d = scene.model, scene.data
    n = scene.n_hooks
    steps = max(1, round(lift_time / m.opt.timestep))
    speed = lift_height / (steps * m.opt.timestep)
    rise = np.zeros((n, n))
    hanging = np.zeros((n, n), dtype=bool)
    for i in range(n):
        scene.set_state(settled_state)
        scene.wake()
        start = scene.hook_positions()  # (n, 3)
        qpos_i = scene.hook_qpos_idx[i]
        qvel_i = scene.hook_qvel_idx[i]
        pose = d.qpos[qpos_i].copy()
        for k in range(1, steps + 1):
            d.qpos[qpos_i] = pose
            d.qpos[qpos_i[2]] = start[i, 2] + speed * (k - 1) * m.opt.timestep
            d.qvel[qvel_i] = 0.0
            d.qvel[qvel_i[2]] = speed
            mujoco.mj_step(m, d)
        d.qpos[qpos_i] = pose
        d.qpos[qpos_i[2]] = start[i, 2] + lift_height
        mujoco.mj_forward(m, d)
        end = scene.hook_positions()
        rise[i] = end[:, 2] - start[:, 2]
        carried = rise[i] > threshold
        carried[i] = True
        hanging[i] = _hanging(scene, carried) & (rise[i] > threshold)
        hanging[i, i] = False
    scene.set_state(settled_state)
    dragged = (rise > threshold) & ~np.eye(n, dtype=bool)
    return EntanglementResult(
        rise=rise, hanging=hanging, threshold=threshold,
        fraction=float(np.mean(dragged.any(axis=1))),
        strict_fraction=float(np.mean(hanging.any(axis=1))),
    )
