"""Action primitives: the CM and HM action spaces, open/close, and the scripted lifts.

An action space maps an action index and the current commanded tip pose (p, q) to a target
tip pose; :func:`execute` moves the gripper there through the mocap target
(:meth:`Gripper.drive`: positions linear, orientations slerp, smoothstep profile, control
updated every ``chunk_steps`` physics steps) and then holds it, stopping early when the hook
drops or the physics goes unstable.

* **CM** (Cartesian movement, 12): ``+-d`` along world x, y, z (target ``p + d e_i``, same q),
  then ``+-delta`` about the tip's *own* x, y, z (target ``q (x) quat(e_i, +-delta)``, same p:
  the tip point stays put). d = 0.05 m, delta = 30 deg.
* **HM** (hemisphere movement, 25, after Moosmann et al.): translate by ``r u_k`` in the world,
  ``u = (cos el cos az, cos el sin az, sin el)`` for 8 azimuths (0, 45, ..., 315 deg) x
  elevations (0, 19.47, 41.81 deg), plus straight up; r = 0.035 m; orientation unchanged.
* **lift**: straight up along world z (0.1 m after an episode; the SLM baseline 0.15 m).

Targets are clamped so that no gripper box is commanded below the plate (the weld would
otherwise press the fingers into the plate with a large force, which no real arm would do).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable

import mujoco
import numpy as np
from pydantic import Field

from domains.hooks.config import FrozenConfig
from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.geometry import PLATE_TOP_Z
from domains.hooks.sim.gripper import Gripper

__all__ = [
    "ACTION_SPACES",
    "ActionSpace",
    "CartesianActions",
    "HemisphereActions",
    "MotionConfig",
    "axis_angle_quat",
    "execute",
    "lift",
    "make_action_space",
    "move_to",
]

_EPS = 1e-12


def axis_angle_quat(axis: np.ndarray, angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by ``angle`` (rad) about unit ``axis``."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2.0)], math.sin(angle / 2.0) * axis])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


class MotionConfig(FrozenConfig):
    """Step budgets of the primitives (physics steps of ``PhysicsConfig.timestep``).

    One RL action runs ``move_steps + hold_steps`` steps (default 120 + 40 = 160, 0.32 s at
    0.002 s; the authors' code ran about 400).
    """


    move_steps: int = Field(120, ge=1, le=400)
    hold_steps: int = Field(40, ge=0, le=400)
    lift_height: float = Field(0.1, gt=0.0, le=0.3, description="final lift (m)")
    lift_steps: int = Field(150, ge=1, le=1000)
    lift_hold_steps: int = Field(50, ge=0, le=1000)
    plate_clearance: float = Field(0.001, ge=0.0, description="lowest gripper point above the plate (m)")

    @property
    def action_steps(self) -> int:
        """Physics steps of one RL action."""
        return self.move_steps + self.hold_steps


class ActionSpace(ABC):
    """A discrete set of named tip motions."""

    name: str
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)

    @abstractmethod
    def target(self, index: int, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Target tip position (3,) and quaternion (4,) of action ``index`` from pose (pos, quat)."""

    def check_index(self, index: int) -> int:
        i = int(index)
        if not 0 <= i < len(self.names) or i != index:
            raise InvalidConfigError(
                f"action index {index!r} out of range for {self.name} (expected 0..{len(self.names) - 1})"
            )
        return i


class CartesianActions(ActionSpace):
    """CM: 6 world translations of ``distance`` then 6 rotations of ``angle_deg`` about the
    tip's own axes. Order: +x, -x, +y, -y, +z, -z, +rx, -rx, +ry, -ry, +rz, -rz."""

    name = "CM"

    def __init__(self, distance: float = 0.05, angle_deg: float = 30.0) -> None:
        if not (distance > 0.0 and math.isfinite(distance)):
            raise InvalidConfigError(f"CM distance must be > 0 m, got {distance}")
        if not 0.0 < angle_deg <= 180.0:
            raise InvalidConfigError(f"CM angle_deg must be in (0, 180], got {angle_deg}")
        self.distance = float(distance)
        self.angle = math.radians(angle_deg)
        self.names = tuple(f"{s}{a}" for a in ("x", "y", "z") for s in "+-") + tuple(
            f"{s}r{a}" for a in ("x", "y", "z") for s in "+-")
        # per action, computed once: the world offset (translations) or the rotation
        # quaternion about the tip's own axis (rotations)
        axes = np.eye(3)
        self._moves = [(1.0 if i % 2 == 0 else -1.0) * self.distance * axes[i // 2] for i in range(6)]
        self._turns = [axis_angle_quat(axes[i // 2], (1.0 if i % 2 == 0 else -1.0) * self.angle)
                       for i in range(6)]

    def target(self, index: int, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = self.check_index(index)
        if i < 6:
            return np.asarray(pos, dtype=float) + self._moves[i], np.asarray(quat, dtype=float)
        return np.asarray(pos, dtype=float), _quat_mul(quat, self._turns[i - 6])


class HemisphereActions(ActionSpace):
    """HM: translations of ``radius`` towards 25 directions of the upper hemisphere."""

    name = "HM"

    def __init__(self, radius: float = 0.035, n_azimuths: int = 8,
                 elevations_deg: tuple[float, ...] = (0.0, 19.47, 41.81)) -> None:
        if not (radius > 0.0 and math.isfinite(radius)):
            raise InvalidConfigError(f"HM radius must be > 0 m, got {radius}")
        if n_azimuths < 1:
            raise InvalidConfigError(f"HM n_azimuths must be >= 1, got {n_azimuths}")
        if not all(0.0 <= e < 90.0 for e in elevations_deg):
            raise InvalidConfigError(f"HM elevations must be in [0, 90) deg, got {elevations_deg}")
        self.radius = float(radius)
        dirs, names = [], []
        for el in elevations_deg:
            for k in range(n_azimuths):
                az = 2.0 * math.pi * k / n_azimuths
                e = math.radians(el)
                dirs.append((math.cos(e) * math.cos(az), math.cos(e) * math.sin(az), math.sin(e)))
                names.append(f"az{round(math.degrees(az)):03d}_el{el:05.2f}")
        dirs.append((0.0, 0.0, 1.0))
        names.append("up")
        self.directions = np.array(dirs)  # (25, 3) unit vectors
        self.names = tuple(names)

    def target(self, index: int, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = self.check_index(index)
        return np.asarray(pos, dtype=float) + self.radius * self.directions[i], np.asarray(quat, dtype=float)


ACTION_SPACES: dict[str, Callable[[], ActionSpace]] = {"CM": CartesianActions, "HM": HemisphereActions}


def make_action_space(name: str) -> ActionSpace:
    """``"CM"`` or ``"HM"`` with the paper's parameters."""
    try:
        return ACTION_SPACES[name]()
    except KeyError:
        raise InvalidConfigError(
            f"unknown action space {name!r}; expected one of {', '.join(map(repr, ACTION_SPACES))}"
        ) from None


def _lowest_point_offset(gripper: Gripper, quat: np.ndarray) -> float:
    """min over gripper box corners of their world z relative to the tip, at orientation ``quat``
    with the current finger opening: tip_z + offset is the lowest gripper point."""
    model, data = gripper.model, gripper.data
    flat = np.empty(9)
    mujoco.mju_quat2Mat(flat, quat)
    rot = flat.reshape(3, 3)
    base_rot_inv = data.xmat[gripper.base_body].reshape(3, 3).T
    base_pos = data.xpos[gripper.base_body]
    lowest = 0.0
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])  # (8, 3)
    for g in gripper.geom_ids:
        # geom pose in the base (tip) frame from the current kinematics
        centre = base_rot_inv @ (data.geom_xpos[g] - base_pos)
        grot = base_rot_inv @ data.geom_xmat[g].reshape(3, 3)
        corners = centre + (signs * model.geom_size[g]) @ grot.T  # (8, 3) tip frame
        lowest = min(lowest, float((corners @ rot.T)[:, 2].min()))
    return lowest


def _lowest_point_estimate(gripper: Gripper, quat: np.ndarray) -> float:
    """:func:`_lowest_point_offset` on Python floats, arranged differently (rounding differs;
    it agrees to ~1e-16 m): the corner z of a box with centre c, axes R and half-sizes h at
    orientation ``quat`` is ``u . (c - base) +- sum_k |h_k (R^T u)_k|`` for the world
    direction ``u = R_base R(quat)^T e_z``."""
    data, base, ids = gripper.data, gripper.base_body, gripper.geom_ids
    w, x, y, z = np.asarray(quat, dtype=float).tolist()
    # the last row of mju_quat2Mat(quat), as MuJoCo forms it (for any norm, like the exact offset)
    r0, r1, r2 = 2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z
    b = data.xmat[base].tolist()
    u0, u1, u2 = (b[0] * r0 + b[1] * r1 + b[2] * r2, b[3] * r0 + b[4] * r1 + b[5] * r2,
                  b[6] * r0 + b[7] * r1 + b[8] * r2)
    bx, by, bz = data.xpos[base].tolist()
    lowest = 0.0
    for (cx, cy, cz), m, (h0, h1, h2) in zip(data.geom_xpos[ids].tolist(), data.geom_xmat[ids].tolist(),
                                             gripper.model.geom_size[ids].tolist(), strict=True):
        low = ((cx - bx) * u0 + (cy - by) * u1 + (cz - bz) * u2
               - abs(h0 * (m[0] * u0 + m[3] * u1 + m[6] * u2))
               - abs(h1 * (m[1] * u0 + m[4] * u1 + m[7] * u2))
               - abs(h2 * (m[2] * u0 + m[5] * u1 + m[8] * u2)))
        lowest = min(lowest, low)
    return lowest


_CLAMP_MARGIN = 1e-9
"""m: how far above the estimated floor a target must be for the clamp to be inactive for
certain (the estimate and the exact offset differ by rounding, ~1e-16 m)."""


def clamp_above_plate(gripper: Gripper, pos: np.ndarray, quat: np.ndarray,
                      clearance: float) -> np.ndarray:
    """``pos`` raised (if needed) so no gripper box is below ``PLATE_TOP_Z + clearance``.

    A target clearly above the floor is returned as it is, after a cheap estimate of the
    lowest point; only a target near or below it needs the exact offset, whose rounding sets
    the raised height (the trajectory is bitwise that of always computing it)."""
    pos = np.array(pos, dtype=float)
    if pos[2] > PLATE_TOP_Z + clearance - _lowest_point_estimate(gripper, quat) + _CLAMP_MARGIN:
        return pos
    floor = PLATE_TOP_Z + clearance - _lowest_point_offset(gripper, quat)
    pos[2] = max(pos[2], floor)
    return pos


def move_to(gripper: Gripper, pos: np.ndarray, quat: np.ndarray, move_steps: int, hold_steps: int,
            *, clearance: float = 0.001, stop: Callable[[], bool] | None = None) -> int:
    """Move the commanded tip to (pos, quat) over ``move_steps`` then hold for ``hold_steps``.

    Returns the physics steps run (fewer when ``stop()`` ended it early). A motion blocked by
    contact (:attr:`Gripper.blocked`, see :meth:`Gripper.drive`) ends where it was stopped and
    is still held for ``hold_steps``.
    """
    pos = clamp_above_plate(gripper, pos, quat, clearance)
    steps = gripper.drive(move_steps, pos=pos, quat=quat, stop=stop)
    blocked = gripper.blocked
    if (steps < move_steps and not blocked) or hold_steps == 0:
        return steps  # stopped by ``stop()``
    steps += gripper.drive(hold_steps, stop=stop)
    gripper.blocked = blocked or gripper.blocked
    return steps


def execute(space: ActionSpace, index: int, gripper: Gripper, config: MotionConfig | None = None,
            stop: Callable[[], bool] | None = None) -> int:
    """Run action ``index`` of ``space`` from the commanded tip pose; returns physics steps."""
    cfg = config or MotionConfig()
    pos0, quat0 = gripper.target_pose()
    pos, quat = space.target(index, pos0, quat0)
    return move_to(gripper, pos, quat, cfg.move_steps, cfg.hold_steps,
                   clearance=cfg.plate_clearance, stop=stop)


def lift(gripper: Gripper, height: float | None = None, config: MotionConfig | None = None,
         stop: Callable[[], bool] | None = None) -> int:
    """Straight lift of the commanded tip by ``height`` (default ``config.lift_height``) along
    world z, orientation kept; the step budget scales with the height. Returns steps run."""
    cfg = config or MotionConfig()
    h = cfg.lift_height if height is None else float(height)
    if not (h > 0.0 and math.isfinite(h)):
        raise InvalidConfigError(f"lift height must be > 0 m, got {height}")
    pos0, quat0 = gripper.target_pose()
    steps = max(1, round(cfg.lift_steps * h / cfg.lift_height))
    return move_to(gripper, pos0 + np.array([0.0, 0.0, h]), quat0, steps, cfg.lift_hold_steps,
                   clearance=cfg.plate_clearance, stop=stop)
