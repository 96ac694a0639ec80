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
import operator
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
_UNSTABLE_INDEX = [int(w) for w in UNSTABLE_WARNINGS]
_PICK_UNSTABLE = operator.itemgetter(*_UNSTABLE_INDEX)
"""the counts of :data:`UNSTABLE_WARNINGS` (a tuple: there are several) out of all counts"""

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
    keep = [i for i in range(n) if i != grasped]
    if not keep:
        return Movement(0.0, 0.0, 0.0)
    # On Python floats (this runs after every action, on a few hooks), in the order of the
    # array form it replaces: per hook, sums of squares left to right, then the mean over
    # hooks (tests/hooks/rl/test_drive_bitwise.py checks the two agree bitwise).
    p0, p1 = before.positions.tolist(), after.positions.tolist()
    q0, q1 = before.quaternions.tolist(), after.quaternions.tolist()
    translation = rotation = paper = 0.0
    for i in keep:
        (x0, y0, z0), (x1, y1, z1) = p0[i], p1[i]
        (a0, a1, a2, a3), (b0, b1, b2, b3) = q0[i], q1[i]
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        e0, e1, e2, e3 = b0 - a0, b1 - a1, b2 - a2, b3 - a3
        cos_half = min(max(abs(a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3), 0.0), 1.0)
        squared = dx * dx + dy * dy + dz * dz
        translation += math.sqrt(squared)
        rotation += 2.0 * math.acos(cos_half)
        paper += math.sqrt(squared + e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3)
    m = len(keep)
    return Movement(translation / m, rotation / m, paper / m)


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
        self._warning_numbers = scene.data.warning.number  # (mjNWARNING,) a view of every counter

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
        # one pass over the contacts on Python ints (this runs after every episode):
        # every contact that involves the hook or a gripper geom must be hook-gripper or
        # gripper-gripper, and the hook must touch both fingers
        touches_left = touches_right = False
        for a, b in self.contact_owners().tolist():
            a_gripper, b_gripper = a <= _LEFT, b <= _LEFT
            if (a == hook or b == hook or a_gripper or b_gripper) and not (
                    (a == hook and b_gripper) or (b == hook and a_gripper) or (a_gripper and b_gripper)):
                return False
            if (a == hook and b == _LEFT) or (b == hook and a == _LEFT):
                touches_left = True
            if (a == hook and b == _RIGHT) or (b == hook and a == _RIGHT):
                touches_right = True
        return touches_left and touches_right

    # -- hooks -------------------------------------------------------------------------------
    def hook_poses(self) -> HookPoses:
        """Snapshot of every hook's centre position and quaternion (copies)."""
        return HookPoses(self.scene.hook_positions(), self.scene.hook_quaternions())

    # -- physics health ----------------------------------------------------------------------
    def warning_counts(self) -> tuple[int, ...]:
        """The counters of :data:`UNSTABLE_WARNINGS`, as they are."""
        return _PICK_UNSTABLE(self._warning_numbers.tolist())

    def watch_warnings(self) -> tuple[int, ...]:
        """Zero the counters of :data:`UNSTABLE_WARNINGS` and return them: the baseline for
        :meth:`unstable` and :meth:`stop_predicate` from here on.

        Zeroed because MuJoCo's automatic reset after a bad ``qpos``, ``qvel`` or ``qacc``
        (``mj_resetData``) sets every counter to zero and then the one it raises to 1: from a
        baseline in which that warning had counted once and nothing else had, the counters
        after the reset would equal the baseline and the instability would pass unseen.
        """
        self._warning_numbers[_UNSTABLE_INDEX] = 0
        return self.warning_counts()

    def unstable(self, baseline: tuple[int, ...]) -> bool:
        """A new instability warning since ``baseline``, non-finite state, or a contact
        deeper than ``MAX_PENETRATION``."""
        if self.warning_counts() != baseline:
            return True
        d, total = self._data, np.add.reduce
        if not (math.isfinite(float(total(d.qpos))) and math.isfinite(float(total(d.qvel)))
                and math.isfinite(float(total(d.qacc)))):
            return True
        return bool(d.ncon and np.minimum.reduce(d.contact.dist) < -MAX_PENETRATION)

    def stop_predicate(self, baseline: tuple[int, ...]) -> Callable[[], bool]:
        """A cheap check for the motion controller, evaluated between physics chunks: dropped,
        or a new instability warning.

        Non-finite accelerations need no test of their own here: ``mj_step`` checks ``qacc``
        after computing it (``mj_checkAcc``: any NaN, inf or |x| > 1e10), and a bad one raises
        ``mjWARN_BADQACC`` (one of :data:`UNSTABLE_WARNINGS`) and resets the state, so the
        ``qacc`` it leaves is finite. :meth:`unstable` still checks it after each motion.
        """
        data, gripper = self._data, self.gripper
        counts, pick, before = self._warning_numbers.tolist, _PICK_UNSTABLE, tuple(baseline)
        lo, hi = DROP_WIDTH
        # views made once (it runs after every control chunk); the same double additions as
        # Gripper.finger_width, on Python floats, so the same decisions
        item = data.qpos.item
        (left, right), pad = gripper.finger_qpos, 2.0 * gripper.config.pad_half_size[1]
        left, right = int(left), int(right)

        def stop() -> bool:
            w = item(left) + item(right) + pad
            if not lo <= w <= hi:
                return True
            return pick(counts()) != before  # the counts, read in C

        return stop
