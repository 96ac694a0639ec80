"""Kinematic sweeps of the CM actions: where would the grasped hook run into the others?

For a state with a grasped hook, :class:`ActionSweep` moves the gripper and the grasped hook
*rigidly* along each action of the action space, repeated ``repeats`` times (an episode's
constant sequence) and followed by the final straight lift, with every other hook held where
it is, and reads MuJoCo's collision detection at ``substeps`` poses per motion. Nothing is
simulated: the poses are set on a scratch ``MjData`` of the same model
(``mj_kinematics`` + ``mj_collision``), so the physics being observed is never touched and an
episode runs bit for bit as without the sweep.

Per action, 10 features (``FEATURES``; metres, or a fraction):

* ``pen_max``, ``pen_sum``: the deepest penetration of a moving geom (the gripper's or the
  grasped hook's) into another hook over the whole path, and its sum over the path's poses;
* ``contact_frac``: the fraction of the poses where the moving set penetrates another hook;
* ``pen_first``: the deepest penetration during the first repetition (what the next step does);
* ``pen_moves``, ``pen_lift``: the same over the repetitions alone and over the lift alone;
* ``pen_final``: the penetration at the last pose (the end of the lift, where success is read);
* ``clear_final``: the distance between the moving set and the other hooks at the last pose,
  capped at ``CLEAR_CAP`` (``mj_geomDistance``; negative when they overlap);
* ``plate_max``, ``plate_sum``: the same as the first two for the plate.

The interpolation is the motion primitives' path without their timing (positions linear,
orientations slerp, :mod:`domains.hooks.sim.actions`); the plate clamp of the real motion is
not applied, so a motion into the plate shows as plate penetration. The other hooks do not
move, so a penetration stands for "this motion would push that hook": in a tangle nearly every
motion touches another hook, and it is the pattern over the 12 actions, not one number, that a
learner reads. Why these features: docs/hooks.md, *Kinematic sweeps*.

`EgocentricSweepObservation` (the observation ``"egocentric-sweep"``) appends the 12 x 10
features to the egocentric observation.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.observations import EgocentricObservation
from domains.hooks.rl.physics import HookPhysics

__all__ = ["CLEAR_CAP", "FEATURES", "ActionSweep", "EgocentricSweepObservation"]

FEATURES = ("pen_max", "pen_sum", "contact_frac", "pen_first", "pen_moves", "pen_lift", "pen_final",
            "clear_final", "plate_max", "plate_sum")
"""The per-action feature names, in column order."""

CLEAR_CAP = 0.1
"""The final clearance is measured up to this distance (m)."""

PEN_BOUND = 0.2
"""Observation bound of one penetration (m) and of a penetration sum's mean per pose."""


def _quat_mat(q: np.ndarray) -> np.ndarray:
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def _quats_mats(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of unit quaternions (n, 4) (w, x, y, z)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)], axis=1)


def _mats_quats(r: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions (w >= 0) of rotation matrices (n, 3, 3) (``mju_mat2Quat`` each)."""
    out = np.empty((r.shape[0], 4))
    for i, mat in enumerate(r):
        mujoco.mju_mat2Quat(out[i], np.ascontiguousarray(mat).reshape(9))
    return out


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    th = float(np.arccos(d))
    return (np.sin((1.0 - s) * th) * q0 + np.sin(s * th) * q1) / np.sin(th)


class ActionSweep:
    """The sweep features of every action from the physics' current state (module docstring).

    ``sweep(grasped)`` returns a float64 array (n_actions, 10). ``repeats``: how often each
    action is repeated (the episode's length, 3 for the paper's CM episodes); ``substeps``:
    poses per motion; ``lift``: the final lift's height (m; the motion's ``lift_height`` when
    None).
    """

    def __init__(self, physics: HookPhysics, repeats: int = 3, substeps: int = 5,
                 lift: float | None = None) -> None:
        if int(repeats) != repeats or repeats < 1:
            raise InvalidConfigError(f"ActionSweep repeats must be an integer >= 1, got {repeats!r}")
        if int(substeps) != substeps or substeps < 1:
            raise InvalidConfigError(f"ActionSweep substeps must be an integer >= 1, got {substeps!r}")
        height = physics.motion.lift_height if lift is None else float(lift)
        if not (height >= 0.0 and np.isfinite(height)):
            raise InvalidConfigError(f"ActionSweep lift must be a height >= 0 m, got {lift!r}")
        self.physics = physics
        self.repeats, self.substeps, self.lift = int(repeats), int(substeps), height
        scene, grip = physics.scene, physics.gripper
        # a scratch copy of the model whose collision bits let only the moving set (the gripper
        # and the grasped hook: contype 1, conaffinity 2) meet the rest (contype 2, conaffinity
        # 1): the pairs the features read, without the rest's contacts among themselves
        self.model = copy.copy(scene.model)
        if not (np.all(self.model.geom_contype == 1) and np.all(self.model.geom_conaffinity == 1)):
            raise InvalidConfigError("ActionSweep expects every geom of the scene to collide with every other "
                                     "(contype = conaffinity = 1)")
        self.scratch = mujoco.MjData(self.model)
        self._bits_for: int | None = None
        self._gripper_geoms = np.asarray(grip.geom_ids, dtype=np.intp)
        self._plate = int(scene.plate_geom_id)
        self._fromto = np.zeros(6)
        fractions = np.arange(1, self.substeps + 1) / self.substeps
        self._fractions = [float(s) for s in fractions]

    @property
    def n_actions(self) -> int:
        return len(self.physics.actions)

    def _path(self, action: int, p0: np.ndarray, q0: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        acts = self.physics.actions
        poses: list[tuple[np.ndarray, np.ndarray]] = []
        p, q = p0.copy(), q0.copy()
        for _ in range(self.repeats):
            p1, q1 = acts.target(action, p, q)
            turn = not np.array_equal(q, q1)
            poses += [(p + s * (p1 - p), _slerp(q, q1, s) if turn else q) for s in self._fractions]
            p, q = p1, q1
        if self.lift > 0.0:
            up = np.array([0.0, 0.0, self.lift])
            poses += [(p + s * up, q) for s in self._fractions]
        return poses

    def sweep(self, grasped: int) -> np.ndarray:
        """(n_actions, 10) features of every action from the current state; the physics' data
        is read, never written."""
        scene, grip = self.physics.scene, self.physics.gripper
        n = scene.n_hooks
        if isinstance(grasped, bool) or int(grasped) != grasped or not 0 <= grasped < n:
            raise InvalidConfigError(f"grasped hook must be an index in 0..{n - 1}, got {grasped!r}")
        g = int(grasped)
        m, d, src = self.model, self.scratch, scene.data
        moving = np.zeros(m.ngeom, dtype=bool)
        moving[self._gripper_geoms] = True
        moving[scene.hook_geom_ids[g]] = True
        if self._bits_for != g:
            m.geom_contype[:] = np.where(moving, 1, 2)
            m.geom_conaffinity[:] = np.where(moving, 2, 1)
            self._bits_for = g
        other = (scene.hook_of_geom >= 0) & (scene.hook_of_geom != g)
        other_ids = [int(i) for i in np.flatnonzero(other)]
        moving_ids = [int(i) for i in np.flatnonzero(moving)]
        qpos0 = src.qpos.copy()
        p0 = src.mocap_pos[grip.mocap_id].copy()
        q0 = src.mocap_quat[grip.mocap_id].copy()
        ga, ha = grip.free_qpos, int(scene.hook_qpos_adr[g])
        # every pose of every action's path, then the gripper's and the hook's free-joint qpos at
        # each: the rigid motion x -> R (x - p0) + p_t with R = R_t R_0^T
        paths = [self._path(a, p0, q0) for a in range(self.n_actions)]
        n_poses = len(paths[0])
        tip_pos = np.array([p for path in paths for p, _ in path])  # (A * P, 3)
        rel = _quats_mats(np.array([q for path in paths for _, q in path])) @ _quat_mat(q0).T  # (A * P, 3, 3)
        rows = []
        for adr in (ga, ha):
            pos0, rot0 = qpos0[adr:adr + 3], _quat_mat(qpos0[adr + 3:adr + 7])
            rows.append(np.concatenate([rel @ (pos0 - p0) + tip_pos, _mats_quats(rel @ rot0)], axis=1))
        gripper_rows, hook_rows = rows
        d.qpos[:] = qpos0
        d.mocap_pos[:] = src.mocap_pos
        d.mocap_quat[:] = src.mocap_quat
        pen = np.zeros(len(tip_pos))
        plate = np.zeros(len(tip_pos))
        contact = d.contact
        clear = np.full(self.n_actions, CLEAR_CAP)
        k_moves = self.repeats * self.substeps
        for j in range(len(tip_pos)):
            d.qpos[ga:ga + 7] = gripper_rows[j]
            d.qpos[ha:ha + 7] = hook_rows[j]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            nc = d.ncon
            if nc:
                geoms = contact.geom[:nc]
                depth = np.maximum(-contact.dist[:nc], 0.0)
                partner = np.where(moving[geoms[:, 0]], geoms[:, 1], geoms[:, 0])  # every pair is a cross pair
                hit = other[partner]
                if hit.any():
                    pen[j] = depth[hit].max()
                hit = partner == self._plate
                if hit.any():
                    plate[j] = depth[hit].max()
            if j % n_poses == n_poses - 1:  # a path's last pose: its final clearance
                cleared = CLEAR_CAP
                for gm in moving_ids:
                    for go in other_ids:
                        cleared = min(cleared, mujoco.mj_geomDistance(m, d, gm, go, CLEAR_CAP, self._fromto))
                clear[j // n_poses] = cleared
        pa, pl = pen.reshape(self.n_actions, n_poses), plate.reshape(self.n_actions, n_poses)
        s_ = self.substeps
        lift_part = pa[:, k_moves:] if n_poses > k_moves else np.zeros((self.n_actions, 1))
        out = np.stack([pa.max(1), pa.sum(1), (pa > 0.0).mean(1), pa[:, :s_].max(1), pa[:, :k_moves].max(1),
                        lift_part.max(1), pa[:, -1], clear, pl.max(1), pl.sum(1)], axis=1)
        return out


class EgocentricSweepObservation:
    """The egocentric observation, then every action's 10 sweep features (module docstring),
    action-major: ``obs[base_size + 10 a + f]`` is feature f of action a."""

    def __init__(self, physics: HookPhysics, with_grasp: bool) -> None:
        self.base = EgocentricObservation(physics, with_grasp)
        self.sweeper = ActionSweep(physics)
        self.base_size = int(self.base.low.size)
        a = self.sweeper.n_actions
        n_poses = self.sweeper.repeats * self.sweeper.substeps + (self.sweeper.substeps if self.sweeper.lift > 0 else 0)
        lo = np.zeros(len(FEATURES))
        hi = np.array([PEN_BOUND, PEN_BOUND * n_poses, 1.0, PEN_BOUND, PEN_BOUND, PEN_BOUND, PEN_BOUND,
                       CLEAR_CAP, PEN_BOUND, PEN_BOUND * n_poses])
        lo[FEATURES.index("clear_final")] = -PEN_BOUND
        self.low = np.concatenate([self.base.low, np.tile(lo, a)]).astype(np.float32)
        self.high = np.concatenate([self.base.high, np.tile(hi, a)]).astype(np.float32)

    def __call__(self, grasped: int | None) -> np.ndarray:
        base = self.base(grasped)
        if grasped is None:
            raise InvalidConfigError("observation 'egocentric-sweep' needs a grasped hook")
        extra = self.sweeper.sweep(grasped).astype(np.float32).ravel()
        obs = np.concatenate([base, extra])
        if not np.isfinite(obs).all():
            obs = np.nan_to_num(obs, nan=0.0, posinf=PEN_BOUND, neginf=-PEN_BOUND)
        return np.minimum(np.maximum(obs, self.low, out=obs), self.high, out=obs)
