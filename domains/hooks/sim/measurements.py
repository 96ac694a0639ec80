"""Measurements of the hook scene: read the simulator state, never change it.

The episode outcome is defined from these readings (docs/reference.md, *Workspace and gripper thresholds* and *RL*):

* **finger width** ``w``: fingertip distance, pad centre to pad centre
  (:meth:`domains.hooks.sim.gripper.Gripper.finger_width`); a 14 mm bar held square: 0.022 m.
* **holds** (the paper's "grasped" by width): ``GRASP_WIDTH[0] < w < GRASP_WIDTH[1]``.
* **dropped**: ``w`` outside ``[DROP_WIDTH[0], DROP_WIDTH[1]]`` (fingers closed on nothing, or
  pushed open).
* **grasped hook**: the hook touched by a geom of *each* finger (contacts, order-independent);
  the one with most finger contacts if several, else ``None``.
* **out of workspace**: the tip leaves ``|x|, |y| < WORKSPACE_HALF_SIZE`` around the plate
  centre or rises more than ``WORKSPACE_MAX_HEIGHT`` above the plate.
* **success** (after the final lift): the hook is held by width and touched by both fingers,
  every contact of the grasped hook is with the gripper and every contact of the gripper is
  with the grasped hook (the paper's "exist and only exist": no other hook, nor the plate).
* **non-grasped object movement** (NGOM) between two snapshots, over the non-grasped hooks:
  translation ``mean_i ||c_i' - c_i||`` (m) and rotation ``mean_i 2 acos |<q_i, q_i'>|``
  (rad), kept apart; the paper's combined ``mean_i ||[c_i' - c_i, q_i' - q_i]||`` (metres and
  raw quaternion components added, its authors' code) only for comparison.
* Contacts are those of the last step. With MuJoCo's sleeping on, two bodies that are both
  asleep have no contact listed; the grasped hook is always awake (it touches the gripper),
  so the grasp and success readings are unaffected.
* **unstable**: MuJoCo raised a bad-qpos/qvel/qacc or buffer-full warning since a baseline,
  ``qpos``/``qvel``/``qacc`` is not finite, or a contact penetrates deeper than
  ``MAX_PENETRATION``. (MuJoCo resets the data itself on a bad qacc, so the warning counter,
  not a NaN, is what usually shows it.)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from domains.hooks.sim.geometry import PLATE_TOP_Z, WORKSPACE_HALF_SIZE
from domains.hooks.sim.gripper import Gripper
from domains.hooks.sim.scene import HookScene

__all__ = [
    "DROP_WIDTH",
    "GRASP_WIDTH",
    "MAX_PENETRATION",
    "UNSTABLE_WARNINGS",
    "WORKSPACE_MAX_HEIGHT",
    "HookMeasurements",
    "HookPoses",
    "Movement",
    "movement",
]

GRASP_WIDTH = (0.0163, 0.036)
"""A hook is held while the fingertip distance is strictly inside this range (m)."""
DROP_WIDTH = (0.0163, 0.038)
"""The hook is dropped when the fingertip distance leaves this closed range (m)."""
WORKSPACE_MAX_HEIGHT = 0.3
"""The tip rising more than this above the plate top is out of the workspace (m)."""
MAX_PENETRATION = 0.008
"""A contact deeper than this (m; more than half a 14 mm bar) counts as unstable physics."""
UNSTABLE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_CONTACTFULL,
    mujoco.mjtWarning.mjWARN_CNSTRFULL,
)

# owner codes of geoms that are not hooks (hooks own codes 0 .. n-1)
_WORLD, _LEFT, _RIGHT, _GRIPPER = -1, -2, -3, -4


@dataclass(frozen=True)
class HookPoses:
    """A snapshot of every hook's pose: positions (n, 3) and quaternions (n, 4) (w, x, y, z)."""

    positions: np.ndarray
    quaternions: np.ndarray


@dataclass(frozen=True)
class Movement:
    """Non-grasped object movement between two snapshots (see the module docstring)."""

    translation: float
    """mean centre displacement of the non-grasped hooks (m)"""
    rotation: float
    """mean geodesic rotation angle of the non-grasped hooks (rad)"""
    paper: float
    """the paper's metres-plus-quaternion-components variant; for comparison only"""


def movement(before: HookPoses, after: HookPoses, grasped: int | None) -> Movement:
    """NGOM of the hooks other than ``grasped`` (all hooks if None); zeros if there are none."""
    n = before.positions.shape[0]
    keep = np.ones(n, dtype=bool)
    if grasped is not None:
        keep[grasped] = False
    if not keep.any():
        return Movement(0.0, 0.0, 0.0)
    dp = after.positions[keep] - before.positions[keep]  # (m, 3)
    q0, q1 = before.quaternions[keep], after.quaternions[keep]  # (m, 4)
    cos_half = np.clip(np.abs(np.sum(q0 * q1, axis=1)), 0.0, 1.0)  # (m,)
    angle = 2.0 * np.arccos(cos_half)  # (m,)
    combined = np.linalg.norm(np.concatenate([dp, q1 - q0], axis=1), axis=1)  # (m,)
    return Movement(float(np.linalg.norm(dp, axis=1).mean()), float(angle.mean()),
                    float(combined.mean()))


class HookMeasurements:
    """Named readings of a :class:`HookScene` with its :class:`Gripper` (no side effects)."""

    def __init__(self, scene: HookScene, gripper: Gripper) -> None:
        self.scene = scene
        self.gripper = gripper
        model = scene.model
        owner = scene.hook_of_geom.astype(np.intp).copy()  # (ngeom,) hook index or -1
        owner[owner < 0] = _WORLD
        owner[gripper.geom_ids] = _GRIPPER
        owner[gripper.left_geoms] = _LEFT
        owner[gripper.right_geoms] = _RIGHT
        self._owner = owner
        self._n = scene.n_hooks
        self._model = model
        self._data = scene.data

    # -- gripper -----------------------------------------------------------------------------
    def finger_width(self) -> float:
        """Fingertip distance (m)."""
        return self.gripper.finger_width()

    def holds(self) -> bool:
        """The paper's "grasped" by width: ``GRASP_WIDTH[0] < w < GRASP_WIDTH[1]``."""
        w = self.gripper.finger_width()
        return GRASP_WIDTH[0] < w < GRASP_WIDTH[1]

    def dropped(self) -> bool:
        """``w`` outside ``[DROP_WIDTH[0], DROP_WIDTH[1]]``."""
        w = self.gripper.finger_width()
        return not DROP_WIDTH[0] <= w <= DROP_WIDTH[1]

    def out_of_workspace(self) -> bool:
        """Tip outside ``|x|, |y| < WORKSPACE_HALF_SIZE`` or above ``WORKSPACE_MAX_HEIGHT``."""
        x, y, z = self._data.site_xpos[self.gripper.tip_site]
        return bool(abs(x) >= WORKSPACE_HALF_SIZE or abs(y) >= WORKSPACE_HALF_SIZE
                    or z - PLATE_TOP_Z > WORKSPACE_MAX_HEIGHT)

    # -- contacts ----------------------------------------------------------------------------
    def contact_owners(self) -> np.ndarray:
        """Owners of both sides of every active contact: (ncon, 2) int (hook index >= 0;
        -1 world; -2 left finger; -3 right finger; -4 rest of the gripper)."""
        geoms = self._data.contact.geom  # (ncon, 2)
        return self._owner[geoms]

    def _finger_touches(self, owners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per hook, the number of contacts with the left and with the right finger: (n,), (n,)."""
        left = np.zeros(self._n, dtype=np.intp)
        right = np.zeros(self._n, dtype=np.intp)
        for side, counts in ((_LEFT, left), (_RIGHT, right)):
            for a, b in ((0, 1), (1, 0)):
                hit = (owners[:, a] == side) & (owners[:, b] >= 0)
                np.add.at(counts, owners[hit, b], 1)
        return left, right

    def grasped_hook(self) -> int | None:
        """The hook touched by both fingers (most finger contacts, lowest index on a tie)."""
        left, right = self._finger_touches(self.contact_owners())
        both = (left > 0) & (right > 0)
        if not both.any():
            return None
        return int(np.argmax(np.where(both, left + right, -1)))

    def hooks_touching(self, hook: int) -> np.ndarray:
        """Indices of the other hooks in contact with ``hook``: sorted (m,) int."""
        owners = self.contact_owners()
        other = np.concatenate([owners[owners[:, 0] == hook, 1], owners[owners[:, 1] == hook, 0]])
        return np.unique(other[(other >= 0) & (other != hook)])

    def success(self, hook: int) -> bool:
        """Held by width, touched by both fingers, and no contact of the hook or the gripper
        with anything else (the paper's "exist and only exist" rule)."""
        if not self.holds():
            return False
        owners = self.contact_owners()
        left, right = self._finger_touches(owners)
        if left[hook] == 0 or right[hook] == 0:
            return False
        gripper_side = owners <= _LEFT  # (ncon, 2): left, right or other gripper geom
        hook_side = owners == hook
        involves_hook = hook_side.any(axis=1)
        involves_gripper = gripper_side.any(axis=1)
        hook_with_gripper = (hook_side[:, 0] & gripper_side[:, 1]) | (hook_side[:, 1] & gripper_side[:, 0])
        gripper_self = gripper_side.all(axis=1)
        clean = np.where(involves_hook | involves_gripper, hook_with_gripper | gripper_self, True)
        return bool(clean.all())

    # -- hooks -------------------------------------------------------------------------------
    def hook_poses(self) -> HookPoses:
        """Snapshot of every hook's centre position and quaternion (copies)."""
        return HookPoses(self.scene.hook_positions(), self.scene.hook_quaternions())

    # -- physics health ----------------------------------------------------------------------
    def warning_counts(self) -> tuple[int, ...]:
        """The counters of :data:`UNSTABLE_WARNINGS` (a baseline for :meth:`unstable`)."""
        return tuple(int(self._data.warning[w].number) for w in UNSTABLE_WARNINGS)

    def unstable(self, baseline: tuple[int, ...]) -> bool:
        """A new instability warning since ``baseline``, non-finite state, or a contact
        deeper than ``MAX_PENETRATION``."""
        if self.warning_counts() != baseline:
            return True
        d = self._data
        if not (math.isfinite(float(d.qpos.sum())) and math.isfinite(float(d.qvel.sum()))
                and math.isfinite(float(d.qacc.sum()))):
            return True
        return bool(d.ncon and d.contact.dist.min() < -MAX_PENETRATION)

    def stop_predicate(self, baseline: tuple[int, ...]) -> Callable[[], bool]:
        """A cheap check for the motion controller: dropped, or a new instability warning, or
        non-finite ``qacc`` (evaluated between physics chunks)."""
        data, gripper = self._data, self.gripper
        warnings = [data.warning[w] for w in UNSTABLE_WARNINGS]
        lo, hi = DROP_WIDTH
        # views made once (it runs after every control chunk); the same sums as
        # Gripper.finger_width and ndarray.sum, so the same decisions
        qpos, qacc, add = data.qpos, data.qacc, np.add.reduce
        (left, right), pad = gripper.finger_qpos, 2.0 * gripper.config.pad_half_size[1]

        def stop() -> bool:
            w = float(qpos[left] + qpos[right] + pad)
            if not lo <= w <= hi:
                return True
            if tuple(x.number for x in warnings) != baseline:
                return True
            return not math.isfinite(float(add(qacc)))

        return stop
