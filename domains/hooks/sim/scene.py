"""The hook scene: an ``MjSpec`` builder and :class:`HookScene`, the handles into its model.

Layout (SI units, world z up):

* a table box whose top is at ``PLATE_TOP_Z - 2 * PLATE_HALF_THICKNESS``;
* the 0.3 m x 0.3 m work plate ``"plate"``, its top surface (the work surface) at
  ``PLATE_TOP_Z = 0`` so heights above the plate are world z;
* hooks ``"hook{i}"`` (i = 0 .. n-1) on free joints ``"hook{i}/free"`` with box geoms
  ``"hook{i}/bar{j}"`` (geom group ``geometry.HOOK_GROUP``) and keypoint sites ``"hook{i}/kp{j}"``;
* a camera ``"top"`` on its own body ``"top_camera"`` ``camera_height`` above the plate centre,
  looking straight down (image x = world x, image up = world +y), and a camera ``"side"``
  for pictures. (A camera on the world body does not see world-body geoms in depth rays,
  hence the bodies.)
* optionally the gripper (``domains.hooks.sim.gripper.add_gripper``; names ``"gripper/..."``,
  geom group ``geometry.GRIPPER_GROUP``).

World geoms are in ``geometry.WORLD_GROUP``. Keypoint sites are in site group 4 (hidden by default).
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.config import PhysicsConfig, SceneConfig
from domains.hooks.sim.geometry import (
    HOOK_GROUP,
    PLATE_HALF_SIZE,
    PLATE_HALF_THICKNESS,
    PLATE_TOP_Z,
    TABLE_HALF_SIZE,
    WORLD_GROUP,
    TaskSpec,
    get_task,
    hook_boxes,
    hook_keypoints,
)

__all__ = [
    "KEYPOINT_SITE_GROUP",
    "SIDE_CAMERA",
    "TOP_CAMERA",
    "HookScene",
    "build_spec",
    "hook_rest_positions",
    "quat_to_mat",
]

KEYPOINT_SITE_GROUP = 4
TOP_CAMERA = "top"
SIDE_CAMERA = "side"

_INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
_SOLVERS = {
    "PGS": mujoco.mjtSolver.mjSOL_PGS,
    "CG": mujoco.mjtSolver.mjSOL_CG,
    "Newton": mujoco.mjtSolver.mjSOL_NEWTON,
}


def hook_rest_positions(n_hooks: int) -> np.ndarray:
    """Non-overlapping default positions of ``n_hooks`` hooks, stacked above the plate
    centre 0.15 m apart (the compiled model's ``qpos0``): (n, 3)."""
    z = PLATE_TOP_Z + 0.2 + 0.15 * np.arange(n_hooks)
    return np.stack([np.zeros(n_hooks), np.zeros(n_hooks), z], axis=1)  # (n, 3)


def _look_at_xyaxes(pos: np.ndarray, target: np.ndarray) -> list[float]:
    """Camera ``xyaxes`` looking from ``pos`` at ``target`` with world z up in the image.

    MuJoCo cameras look along their -z axis; x points right and y up in the image.
    """
    forward = target - pos
    forward /= np.linalg.norm(forward)
    x_axis = np.cross(forward, [0.0, 0.0, 1.0])
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(x_axis, forward)
    return [*x_axis.tolist(), *y_axis.tolist()]


def _set_options(spec: mujoco.MjSpec, physics: PhysicsConfig) -> None:
    opt = spec.option
    opt.timestep = physics.timestep
    opt.integrator = _INTEGRATORS[physics.integrator]
    opt.cone = _CONES[physics.cone]
    opt.impratio = physics.impratio
    opt.solver = _SOLVERS[physics.solver]
    opt.iterations = physics.iterations
    opt.ls_iterations = physics.ls_iterations
    opt.tolerance = physics.tolerance
    opt.gravity = list(physics.gravity)
    opt.sleep_tolerance = physics.sleep_tolerance
    sleep_bit = int(mujoco.mjtEnableBit.mjENBL_SLEEP)
    if physics.sleep:
        opt.enableflags |= sleep_bit
    else:
        opt.enableflags &= ~sleep_bit


def _add_world(spec: mujoco.MjSpec, scene: SceneConfig) -> None:
    world = spec.worldbody
    table_top = PLATE_TOP_Z - 2.0 * PLATE_HALF_THICKNESS
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(TABLE_HALF_SIZE),
        pos=[0.0, 0.0, table_top - TABLE_HALF_SIZE[2]],
        rgba=[0.93, 0.93, 0.93, 1.0],
        group=WORLD_GROUP,
    )
    world.add_geom(
        name="plate",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[PLATE_HALF_SIZE, PLATE_HALF_SIZE, PLATE_HALF_THICKNESS],
        pos=[0.0, 0.0, PLATE_TOP_Z - PLATE_HALF_THICKNESS],
        rgba=[0.6, 0.6, 0.64, 1.0],
        group=WORLD_GROUP,
    )
    world.add_light(
        name="key", pos=[0.3, -0.3, 1.5], dir=[-0.2, 0.2, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        diffuse=[0.45, 0.45, 0.45], specular=[0.1, 0.1, 0.1], castshadow=False,
    )
    world.add_light(
        name="fill", pos=[-0.3, 0.3, 1.5], dir=[0.2, -0.2, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        diffuse=[0.2, 0.2, 0.2], specular=[0.0, 0.0, 0.0], castshadow=False,
    )
    top = world.add_body(name="top_camera", pos=[0.0, 0.0, PLATE_TOP_Z + scene.camera_height])
    top.add_camera(
        name=TOP_CAMERA, fovy=scene.fovy,
        resolution=[scene.camera_width, scene.camera_height_px],
    )
    elevation = math.radians(scene.side_camera_elevation)
    side_pos = np.array([
        0.0,
        -scene.side_camera_distance * math.cos(elevation),
        PLATE_TOP_Z + scene.side_camera_distance * math.sin(elevation),
    ])
    side = world.add_body(name="side_camera", pos=side_pos.tolist())
    side.add_camera(
        name=SIDE_CAMERA, fovy=35.0,
        xyaxes=_look_at_xyaxes(side_pos, np.array([0.0, 0.0, PLATE_TOP_Z + 0.02])),
        resolution=[scene.camera_width, scene.camera_height_px],
    )
    spec.visual.global_.offwidth = max(640, scene.camera_width)
    spec.visual.global_.offheight = max(480, scene.camera_height_px)
    spec.visual.map.znear = 0.01  # relative to the model extent; depth precision near the plate
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.2, 0.2, 0.2]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]


def _add_hooks(spec: mujoco.MjSpec, task: TaskSpec, physics: PhysicsConfig,
               scene: SceneConfig) -> None:
    rest = hook_rest_positions(task.n_hooks)
    for i, hook_type in enumerate(task.hook_types):
        body = spec.worldbody.add_body(name=f"hook{i}", pos=rest[i].tolist())
        body.add_freejoint(name=f"hook{i}/free")
        body.first_joint().damping = [physics.hook_joint_damping, 0.0, 0.0]  # linear coefficient first
        rgba = list(scene.hook_rgba[i % len(scene.hook_rgba)])
        for j, box in enumerate(hook_boxes(hook_type)):
            body.add_geom(
                name=f"hook{i}/bar{j}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=list(box.pos),
                size=list(box.half_size),
                mass=box.mass,
                rgba=rgba,
                group=HOOK_GROUP,
                solref=list(physics.hook_solref),
                solimp=list(physics.hook_solimp),
                friction=list(physics.friction),
            )
        for j, point in enumerate(hook_keypoints(hook_type)):
            body.add_site(
                name=f"hook{i}/kp{j}", pos=point.tolist(), size=[0.004, 0.004, 0.004],
                rgba=[1.0, 1.0, 1.0, 1.0], group=KEYPOINT_SITE_GROUP,
            )


def build_spec(
    task: str | TaskSpec,
    physics: PhysicsConfig | None = None,
    scene: SceneConfig | None = None,
    *,
    with_gripper: bool = True,
) -> mujoco.MjSpec:
    """The scene of ``task`` as an editable ``MjSpec`` (compile with ``spec.compile()``).

    Raises :class:`~domains.hooks.errors.UnknownTaskError` for an unknown task.
    """
    task_spec = get_task(task)
    physics = physics if physics is not None else PhysicsConfig()
    scene = scene if scene is not None else SceneConfig()
    spec = mujoco.MjSpec()
    spec.modelname = f"hooks_{task_spec.name.replace('+', 'plus')}"
    _set_options(spec, physics)
    _add_world(spec, scene)
    _add_hooks(spec, task_spec, physics, scene)
    if with_gripper:
        from domains.hooks.sim.gripper import add_gripper

        add_gripper(spec)
    return spec


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions (w, x, y, z): (..., 4) -> (..., 3, 3).

    A few quaternions (every step's observation: one per hook) are done on Python floats,
    more as arrays; each entry is the same double operations either way, so the results are
    bitwise the same (tests/hooks/rl/test_drive_bitwise.py)."""
    q = np.asarray(quat, dtype=np.float64)
    if q.ndim == 2 and q.shape[0] <= _FEW_QUATERNIONS and q.shape[1] == 4:
        rows = [_quat_rows(w, x, y, z) for w, x, y, z in q.tolist()]
        return np.array(rows, dtype=np.float64).reshape(q.shape[0], 3, 3)
    w, x, y, z = np.moveaxis(q, -1, 0)
    out = np.empty((*q.shape[:-1], 3, 3))
    for (i, j), entry in zip(_ENTRIES, _quat_rows(w, x, y, z), strict=True):
        out[..., i, j] = entry
    return out


_FEW_QUATERNIONS = 32
_ENTRIES = [(i, j) for i in range(3) for j in range(3)]


def _quat_rows(w: Any, x: Any, y: Any, z: Any) -> list[Any]:
    """The nine entries of R(q), row by row, of floats or of arrays alike."""
    return [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]


class HookScene:
    """A compiled hook scene with its data and handles computed once.

    Attributes: ``model``, ``data``, ``task``, ``spec``; ``n_hooks``; per hook
    ``hook_body_ids`` (n,), ``hook_qpos_adr`` / ``hook_qvel_adr`` (n,) (start of the free
    joint's 7 qpos / 6 qvel) and ``hook_qpos_idx`` (n, 7) / ``hook_qvel_idx`` (n, 6) all of
    them, ``hook_geom_ids`` (n, b), ``keypoint_site_ids`` (n, k);
    ``hook_of_geom`` (ngeom,) the hook index of each geom or -1; ``plate_geom_id``.
    """

    def __init__(self, spec: mujoco.MjSpec, task: str | TaskSpec,
                 physics: PhysicsConfig | None = None, scene: SceneConfig | None = None) -> None:
        self.task = get_task(task)
        self.physics = physics if physics is not None else PhysicsConfig()
        self.scene_config = scene if scene is not None else SceneConfig()
        self.spec = spec
        self.model: mujoco.MjModel = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        n = self.task.n_hooks
        self.n_hooks = n
        name = mujoco.mjtObj
        self.hook_body_ids = np.array(
            [mujoco.mj_name2id(m, name.mjOBJ_BODY, f"hook{i}") for i in range(n)], dtype=np.intp)
        if np.any(self.hook_body_ids < 0):
            raise InvalidConfigError(
                f"spec lacks hook bodies for task {self.task.name!r}: expected 'hook0'..'hook{n-1}'")
        joints = [mujoco.mj_name2id(m, name.mjOBJ_JOINT, f"hook{i}/free") for i in range(n)]
        self.hook_qpos_adr = np.array([m.jnt_qposadr[j] for j in joints], dtype=np.intp)
        self.hook_qvel_adr = np.array([m.jnt_dofadr[j] for j in joints], dtype=np.intp)
        self.hook_geom_ids = np.array([
            [mujoco.mj_name2id(m, name.mjOBJ_GEOM, f"hook{i}/bar{j}")
             for j in range(len(hook_boxes(t)))]
            for i, t in enumerate(self.task.hook_types)], dtype=np.intp)  # (n, b)
        self.keypoint_site_ids = np.array([
            [mujoco.mj_name2id(m, name.mjOBJ_SITE, f"hook{i}/kp{j}")
             for j in range(len(hook_keypoints(t)))]
            for i, t in enumerate(self.task.hook_types)], dtype=np.intp)  # (n, k)
        self._keypoints_local = np.stack([hook_keypoints(t) for t in self.task.hook_types])
        self.hook_of_geom = np.full(m.ngeom, -1, dtype=np.intp)
        for i in range(n):
            self.hook_of_geom[self.hook_geom_ids[i]] = i
        self.plate_geom_id = mujoco.mj_name2id(m, name.mjOBJ_GEOM, "plate")
        # qpos / qvel indices of every hook's free joint: (n, 7) and (n, 6)
        self.hook_qpos_idx = self.hook_qpos_adr[:, None] + np.arange(7)
        self.hook_qvel_idx = self.hook_qvel_adr[:, None] + np.arange(6)
        mujoco.mj_forward(m, self.data)

    @classmethod
    def build(cls, task: str | TaskSpec, physics: PhysicsConfig | None = None,
              scene: SceneConfig | None = None, *, with_gripper: bool = True) -> HookScene:
        """``HookScene(build_spec(task, physics, scene, with_gripper=...), task, ...)``."""
        spec = build_spec(task, physics, scene, with_gripper=with_gripper)
        return cls(spec, task, physics, scene)

    # -- hook state -------------------------------------------------------------------------
    def hook_positions(self) -> np.ndarray:
        """Hook body origins in the world frame: (n, 3) copy."""
        return self.data.qpos[self.hook_qpos_idx[:, :3]].copy()

    def hook_quaternions(self) -> np.ndarray:
        """Hook orientations (w, x, y, z), world frame: (n, 4) copy."""
        return self.data.qpos[self.hook_qpos_idx[:, 3:]].copy()

    def hook_velocities(self) -> np.ndarray:
        """Free-joint velocities (linear world frame, angular body frame): (n, 6) copy."""
        return self.data.qvel[self.hook_qvel_idx].copy()

    def keypoints(self) -> np.ndarray:
        """Keypoints of every hook in the world frame, from ``qpos``: (n, k, 3).

        p_world = p_hook + R(q_hook) p_local.
        """
        return self.keypoints_at(self.hook_positions(), self.hook_quaternions())

    def keypoints_at(self, positions: np.ndarray, quaternions: np.ndarray) -> np.ndarray:
        """Keypoints of every hook at the given poses, positions (n, 3) and unit quaternions
        (n, 4): (n, k, 3), as :meth:`keypoints` computes them."""
        rot = quat_to_mat(quaternions)  # (n, 3, 3)
        return positions[:, None, :] + np.einsum("nij,nkj->nki", rot, self._keypoints_local)

    def set_hook_poses(self, pos: np.ndarray, quat: np.ndarray, *, forward: bool = True) -> None:
        """Place every hook (positions (n, 3), quaternions (n, 4), normalised here), zero their
        velocities, wake the model and recompute kinematics."""
        pos = np.asarray(pos, dtype=np.float64)
        quat = np.asarray(quat, dtype=np.float64)
        n = self.n_hooks
        if pos.shape != (n, 3) or quat.shape != (n, 4):
            raise InvalidConfigError(
                f"expected pos (n, 3) and quat (n, 4) with n = {n}, got {pos.shape} and {quat.shape}")
        norms = np.linalg.norm(quat, axis=1, keepdims=True)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)) and np.all(norms > 1e-9)):
            raise InvalidConfigError("hook poses must be finite with non-zero quaternions")
        self.data.qpos[self.hook_qpos_idx[:, :3]] = pos
        self.data.qpos[self.hook_qpos_idx[:, 3:]] = quat / norms
        self.data.qvel[self.hook_qvel_idx] = 0.0
        self.wake()
        if forward:
            mujoco.mj_forward(self.model, self.data)

    def wake(self) -> None:
        """Wake every sleeping tree (after writing ``qpos`` / ``qvel`` by hand)."""
        # MuJoCo wakes every tree in a forward pass made with sleeping disabled; writing
        # ``tree_asleep`` alone leaves stale per-body flags and the trees stay frozen.
        opt = self.model.opt
        sleep_bit = int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        if opt.enableflags & sleep_bit:
            opt.enableflags &= ~sleep_bit
            try:
                mujoco.mj_forward(self.model, self.data)
            finally:
                opt.enableflags |= sleep_bit
            self.data.tree_asleep[:] = -(mujoco.mjMINAWAKE + 1)  # the countdown of a fresh MjData

    # -- exact state --------------------------------------------------------------------------
    STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

    def get_state(self) -> np.ndarray:
        """The integration state (``mjSTATE_INTEGRATION``: time, qpos, qvel, actuation, mocap,
        solver warm start...): (size,) float64.

        :meth:`set_state` of it then stepping gives the same trajectory bitwise, every time and
        in any :class:`HookScene` of the same model. MuJoCo's sleep flags are not part of the
        state and a restore wakes every tree, so the restored run equals the *original*
        continuation bitwise when no tree was asleep at :meth:`get_state` (always with
        ``PhysicsConfig(sleep=False)``); from a pile with sleeping hooks the woken hooks may
        settle by a fraction of a millimetre more.
        """
        state = np.empty(mujoco.mj_stateSize(self.model, self.STATE_SPEC), dtype=np.float64)
        mujoco.mj_getState(self.model, self.data, state, self.STATE_SPEC)
        return state

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state`, wake every tree and recompute derived
        quantities (the result does not depend on what the data held before)."""
        state = np.asarray(state, dtype=np.float64)
        size = mujoco.mj_stateSize(self.model, self.STATE_SPEC)
        if state.shape != (size,):
            raise InvalidConfigError(
                f"state must have shape ({size},) for this model, got {state.shape}")
        mujoco.mj_setState(self.model, self.data, state, self.STATE_SPEC)
        self.wake()
        mujoco.mj_forward(self.model, self.data)

    @property
    def sleep_enabled(self) -> bool:
        """Whether MuJoCo's sleeping (``mjENBL_SLEEP``) is on in this model."""
        return bool(self.model.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_SLEEP))

    def step(self, n_steps: int = 1) -> None:
        """Advance the physics ``n_steps`` steps."""
        mujoco.mj_step(self.model, self.data, n_steps)
