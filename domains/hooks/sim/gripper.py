"""The parallel-jaw gripper: its model (added to an ``MjSpec``), a handle, and its controller.

A Rethink-style electric parallel-jaw gripper floating free (the arm is not modelled). Its
base is a free body welded to a mocap body ``gripper/target``: moving the mocap target moves
the gripper through a soft weld, so contact forces stay bounded and the gripper yields when it
is pushed, as a compliant arm would. Gravity is compensated on every gripper body, so the weld
only carries contact loads.

Frames. The base body's frame *is* the tool-centre frame ("tip"): its origin is the centre
between the two fingertip pads, ``+z`` points out of the gripper along the approach direction
(palm -> fingertips), ``+y`` is the finger closing axis (the left finger sits at ``+y``), and
``x = y x z``. A top-down grasp has tip quaternion (0, 1, 0, 0) (w, x, y, z): tip z = world -z.

Fingers. Each finger slides along the tip's y axis; joint value ``q`` is its opening from the
closed position where the two pads' inner faces meet at y = 0. With pad half-thickness
``t = pad_half_size[1]``::

    inner gap         g = q_left + q_right
    fingertip distance w = g + 2 t        (pad centre to pad centre)

``w`` is the paper's "finger width" (:meth:`Gripper.finger_width`): a 14 mm bar held square
gives w = 0.022 m; a fully open gripper w = 2 (stroke + t); an empty closed one w = 2 t.
Each finger is driven by a position actuator ``kp (q_ctrl - q)`` clipped to
``+-grip_force`` (``forcerange``), with joint damping and armature: closing towards a target
below zero presses a held bar with the full (bounded) grip force. Pad contacts use
``solref = (0.004, 1)``: with MuJoCo's default 0.02 s a 14 mm bar sinks to 7.4 mm between the
pads; with this and armature 0.1 it closes at 14.1 mm (docs/reference.md, *Grasping measured here*).

Holds. :class:`GripperConfig`'s defaults are the *firm* hold (2 x 20 N on pads of friction 1.0,
about 40 N of pull along a held bar): the gripper the TAGs are grasped and stability-tested
with. :data:`HOLDS` names the holds a run's episodes after the grasp may use (``gam run
--hold``): ``"firm"`` (those defaults) and ``"authors"`` (9 N per finger on pads of friction
0.3, about 5.4 N: the hold at which uniformly random CM actions drop the hook about as often
as the GAM authors' CM agent did; docs/reference.md, *The gripper's hold*), the run's default
(:data:`DEFAULT_HOLD`). :func:`hold_config` builds one.

Every geom is in ``GRIPPER_GROUP`` (the top camera hides it) and every name is prefixed
``gripper/``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any, Literal

import mujoco
import numpy as np
from pydantic import Field, model_validator

from domains.hooks.config import FrozenConfig
from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.geometry import GRIPPER_GROUP, PLATE_TOP_Z

__all__ = [
    "DEFAULT_HOLD",
    "HOLDS",
    "PREFIX",
    "TOP_DOWN_QUAT",
    "Gripper",
    "GripperConfig",
    "HoldName",
    "add_gripper",
    "hold_config",
    "interpolate_poses",
]

PREFIX = "gripper/"
TOP_DOWN_QUAT = (0.0, 1.0, 0.0, 0.0)
"""Tip orientation pointing straight down (tip z = world -z, tip y = world -y)."""


class GripperConfig(FrozenConfig):
    """Parameters of the gripper model and of its controller (SI units).

    Raises :class:`InvalidConfigError` (a ``ValueError``) on a bad value.
    """


    pad_half_size: tuple[float, float, float] = (0.004, 0.004, 0.0185)
    pad_solref: tuple[float, float] = (0.004, 1.0)
    pad_friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    pad_condim: int = Field(4, description="3 = sliding friction; 4 adds torsional friction")
    finger_link_half_length: float = Field(0.02, gt=0.0, description="finger above the pad (m)")
    finger_mass: float = Field(0.05, gt=0.0)
    finger_armature: float = Field(0.1, ge=0.0)
    finger_damping: float = Field(20.0, ge=0.0, description="N s/m")
    finger_stroke: float = Field(0.02, gt=0.0, description="max opening of each finger (m)")
    finger_kp: float = Field(2000.0, gt=0.0, description="position gain (N/m)")
    grip_force: float = Field(20.0, gt=0.0, description="actuator force bound per finger (N)")
    close_target: float = Field(-0.004, description="finger target when closing (m, below 0)")
    ramp_steps: int = Field(40, ge=1, description="physics steps of an open/close ramp")
    settle_steps: int = Field(30, ge=0, description="steps held after a ramp")
    palm_half_size: tuple[float, float, float] = (0.02, 0.045, 0.02)
    palm_mass: float = Field(0.5, gt=0.0)
    weld_solref: tuple[float, float] = (0.005, 1.0)
    weld_solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    park_position: tuple[float, float, float] = (0.0, 0.0, 1.0)
    chunk_steps: int = Field(10, ge=1, description="physics steps between control updates")
    max_position_lag: float = Field(0.015, gt=0.0, description="tip behind its target: blocked (m)")
    max_rotation_lag: float = Field(0.35, gt=0.0, description="tip orientation lag: blocked (rad)")
    max_force: float = Field(30.0, gt=0.0, description="weld force that blocks a motion (N)")
    max_torque: float = Field(3.0, gt=0.0, description="weld torque about the tip that blocks a motion (N m)")

    @model_validator(mode="after")
    def _check(self) -> GripperConfig:
        for name in ("pad_half_size", "palm_half_size"):
            if min(getattr(self, name)) <= 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.pad_solref[0] <= 0.0 or self.pad_solref[1] <= 0.0:
            raise ValueError(f"pad_solref must be (timeconst > 0, dampratio > 0), got {self.pad_solref}")
        if self.weld_solref[0] <= 0.0 or self.weld_solref[1] <= 0.0:
            raise ValueError(f"weld_solref must be (timeconst > 0, dampratio > 0), got {self.weld_solref}")
        if self.close_target >= 0.0:
            raise ValueError(f"close_target must be below 0 (press the pads), got {self.close_target}")
        if self.pad_condim not in (1, 3, 4, 6):
            raise ValueError(f"pad_condim must be 1, 3, 4 or 6, got {self.pad_condim}")
        if self.park_position[2] <= PLATE_TOP_Z + 0.3:
            raise ValueError(f"park_position must be > 0.3 m above the plate, got {self.park_position}")
        return self

    @property
    def open_width(self) -> float:
        """Fingertip distance of the fully open gripper (m)."""
        return 2.0 * (self.finger_stroke + self.pad_half_size[1])

    @property
    def closed_width(self) -> float:
        """Fingertip distance of the empty, closed gripper (m)."""
        return 2.0 * self.pad_half_size[1]


HoldName = Literal["authors", "firm"]
"""A named hold (:data:`HOLDS`)."""

HOLDS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    "authors": MappingProxyType({"grip_force": 9.0, "pad_friction": (0.3, 0.005, 0.0001)}),
    "firm": MappingProxyType({}),
})
"""The named holds, as :class:`GripperConfig` overrides: ``"firm"`` is the config's defaults
(2 x 20 N x 1.0 = 40 N); ``"authors"`` squeezes with 9 N per finger on pads of sliding friction
0.3 (torsional and rolling friction as the defaults), 2 x 9 N x 0.3 = 5.4 N, the hold whose
unfiltered CM drops are in the range the GAM authors report (docs/reference.md)."""

DEFAULT_HOLD: HoldName = "authors"
"""The hold of a run's episodes after the grasp when none is named (``RunConfig.hold``)."""


def hold_config(hold: str, **overrides: Any) -> GripperConfig:
    """The :class:`GripperConfig` of the named ``hold`` (:data:`HOLDS`) with ``overrides`` on
    top; an unknown name raises :class:`InvalidConfigError` listing the holds."""
    if hold not in HOLDS:
        raise InvalidConfigError(f"unknown hold {hold!r}; expected one of {', '.join(sorted(HOLDS))}")
    return GripperConfig(**{**HOLDS[hold], **overrides})


def add_gripper(spec: mujoco.MjSpec, config: GripperConfig | None = None) -> None:
    """Add the gripper (parked, open) to ``spec``: mocap target, welded base, two fingers.

    Bodies ``gripper/target`` (mocap), ``gripper/base`` (free, the tip frame),
    ``gripper/left_finger`` / ``gripper/right_finger``; joints ``gripper/left`` /
    ``gripper/right``; actuators of the same names; pad geoms ``gripper/left_pad`` /
    ``gripper/right_pad``; site ``gripper/tip``; equality ``gripper/weld``.
    """
    cfg = config or GripperConfig()
    box = mujoco.mjtGeom.mjGEOM_BOX
    px, py, pz = cfg.pad_half_size
    park = list(cfg.park_position)

    spec.worldbody.add_body(name=PREFIX + "target", mocap=True, pos=park, quat=list(TOP_DOWN_QUAT))
    base = spec.worldbody.add_body(name=PREFIX + "base", pos=park, quat=list(TOP_DOWN_QUAT),
                                   gravcomp=1.0)
    base.add_freejoint(name=PREFIX + "free")
    base.add_site(name=PREFIX + "tip", size=[0.003, 0.0, 0.0], group=GRIPPER_GROUP,
                  rgba=[1.0, 0.0, 0.0, 1.0])
    link_hz = cfg.finger_link_half_length
    palm_z = -(pz + 2.0 * link_hz + cfg.palm_half_size[2])
    base.add_geom(name=PREFIX + "palm", type=box, size=list(cfg.palm_half_size), pos=[0, 0, palm_z],
                  mass=cfg.palm_mass, group=GRIPPER_GROUP, solref=list(cfg.pad_solref),
                  priority=1, rgba=[0.25, 0.25, 0.28, 1.0])

    for side, sign in (("left", 1.0), ("right", -1.0)):
        finger = base.add_body(name=f"{PREFIX}{side}_finger", pos=[0.0, sign * py, 0.0],
                               gravcomp=1.0)
        finger.add_joint(name=f"{PREFIX}{side}", type=mujoco.mjtJoint.mjJNT_SLIDE,
                         axis=[0.0, sign, 0.0], range=[0.0, cfg.finger_stroke], limited=1,
                         damping=cfg.finger_damping, armature=cfg.finger_armature)
        finger.add_geom(name=f"{PREFIX}{side}_pad", type=box, size=[px, py, pz],
                        mass=0.3 * cfg.finger_mass, group=GRIPPER_GROUP,
                        solref=list(cfg.pad_solref), friction=list(cfg.pad_friction),
                        condim=cfg.pad_condim, priority=1, rgba=[0.1, 0.1, 0.1, 1.0])
        finger.add_geom(name=f"{PREFIX}{side}_link", type=box, size=[px, py, link_hz],
                        pos=[0.0, 0.0, -(pz + link_hz)], mass=0.7 * cfg.finger_mass,
                        group=GRIPPER_GROUP, solref=list(cfg.pad_solref), priority=1,
                        rgba=[0.35, 0.35, 0.38, 1.0])
        act = spec.add_actuator(name=f"{PREFIX}{side}", target=f"{PREFIX}{side}",
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=cfg.finger_kp)
        act.forcelimited = 1
        act.forcerange = [-cfg.grip_force, cfg.grip_force]
        act.ctrllimited = 1
        act.ctrlrange = [cfg.close_target, cfg.finger_stroke]

    # pads meet at y = 0 when closed: their contact with each other is not wanted
    spec.add_exclude(bodyname1=PREFIX + "left_finger", bodyname2=PREFIX + "right_finger")
    weld = spec.add_equality(name=PREFIX + "weld", type=mujoco.mjtEq.mjEQ_WELD,
                             objtype=mujoco.mjtObj.mjOBJ_BODY,
                             name1=PREFIX + "base", name2=PREFIX + "target")
    data = np.zeros(len(weld.data))
    data[6] = 1.0  # relpose quaternion: identity (the base frame coincides with the target)
    data[10] = 1.0  # torquescale
    weld.data = data
    weld.solref = list(cfg.weld_solref)
    weld.solimp = list(cfg.weld_solimp)


def _slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Shortest-arc spherical interpolation of unit quaternions at fractions ``s`` (m,).

    q(s) = q0 sin((1-s) theta)/sin(theta) + q1 sin(s theta)/sin(theta), cos(theta) = |q0.q1|.
    """
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        out = q0[None, :] + s[:, None] * (q1 - q0)[None, :]  # (m, 4)
    else:
        theta = np.arccos(dot)
        out = (np.sin((1.0 - s) * theta)[:, None] * q0 + np.sin(s * theta)[:, None] * q1) / np.sin(theta)
    # np.linalg.norm's arithmetic (sqrt of add.reduce of x * x) without its Python wrapper
    return out / np.sqrt(np.add.reduce(out * out, axis=1, keepdims=True))


def interpolate_poses(p0: np.ndarray, q0: np.ndarray, p1: np.ndarray, q1: np.ndarray,
                      s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses along a motion: positions linearly, orientations by slerp, separately.

    ``s`` (m,) in [0, 1]; returns positions (m, 3) and unit quaternions (m, 4).
    """
    pos = p0[None, :] + s[:, None] * (p1 - p0)[None, :]  # (m, 3)
    return pos, _slerp(q0, q1, s)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    """s(t) = 3 t^2 - 2 t^3: zero velocity at both ends of a motion."""
    return t * t * (3.0 - 2.0 * t)


@functools.lru_cache(maxsize=64)
def _chunk_schedule(n_steps: int, chunk: int) -> tuple[tuple[int, ...], np.ndarray]:
    """Of a drive of ``n_steps`` in chunks of ``chunk``: the steps done after each chunk (m,)
    and the smoothstep fraction of the motion there (m,), read-only (a motion repeats the
    same few budgets, so they are computed once)."""
    ends = np.minimum(np.arange(chunk, n_steps + chunk, chunk), n_steps)  # (m,) steps done
    profile = _smoothstep(ends / n_steps)  # (m,) smoothstep of the fraction after each chunk
    profile.flags.writeable = False
    return tuple(ends.tolist()), profile


class Gripper:
    """Handle on the gripper of a compiled model: ids, readings, and the motion controller.

    ``Gripper(model, data, config)`` must be given the config the model was built with (its
    widths and targets are read from it).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 config: GripperConfig | None = None) -> None:
        self.model = model
        self.data = data
        self.config = config or GripperConfig()

        def _id(obj: mujoco.mjtObj, name: str) -> int:
            i = mujoco.mj_name2id(model, obj, PREFIX + name)
            if i < 0:
                raise InvalidConfigError(
                    f"model has no {obj.name} named {PREFIX + name!r}: build it with add_gripper"
                )
            return int(i)

        B, J, A, G = (mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT,
                      mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_GEOM)
        self.target_body = _id(B, "target")
        self.mocap_id = int(model.body_mocapid[self.target_body])
        self.base_body = _id(B, "base")
        self.free_joint = _id(J, "free")
        self.free_qpos = int(model.jnt_qposadr[self.free_joint])
        self.free_dof = int(model.jnt_dofadr[self.free_joint])
        self.finger_joints = (_id(J, "left"), _id(J, "right"))
        self.finger_qpos = tuple(int(model.jnt_qposadr[j]) for j in self.finger_joints)
        self.finger_dof = tuple(int(model.jnt_dofadr[j]) for j in self.finger_joints)
        self.actuators = (_id(A, "left"), _id(A, "right"))
        self.pad_geoms = (_id(G, "left_pad"), _id(G, "right_pad"))
        self.tip_site = _id(mujoco.mjtObj.mjOBJ_SITE, "tip")
        self.weld = _id(mujoco.mjtObj.mjOBJ_EQUALITY, "weld")
        self._weld_only = model.neq == 1
        bodies = {self.base_body, _id(B, "left_finger"), _id(B, "right_finger")}
        self.geom_ids = np.flatnonzero(np.isin(model.geom_bodyid, sorted(bodies)))  # (g,)
        left_body, right_body = _id(B, "left_finger"), _id(B, "right_finger")
        self.left_geoms = np.flatnonzero(model.geom_bodyid == left_body)
        self.right_geoms = np.flatnonzero(model.geom_bodyid == right_body)
        self.tree = int(model.body_treeid[self.base_body])
        self.blocked = False
        """Whether the last :meth:`drive` ended because the tip was blocked."""
        self._pad_t2 = 2.0 * self.config.pad_half_size[1]

    # -- readings (no side effects) -------------------------------------------------------
    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (3,) and quaternion (4,) (w, x, y, z) in the world, after the last step."""
        pos = self.data.site_xpos[self.tip_site].copy()
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self.tip_site])
        return pos, quat

    def target_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The commanded (mocap) tip pose: position (3,), quaternion (4,)."""
        return (self.data.mocap_pos[self.mocap_id].copy(), self.data.mocap_quat[self.mocap_id].copy())

    def finger_width(self) -> float:
        """Fingertip distance w = q_left + q_right + 2 t (m), pad centre to pad centre."""
        qpos = self.data.qpos
        return float(qpos[self.finger_qpos[0]] + qpos[self.finger_qpos[1]] + self._pad_t2)

    def finger_command(self) -> float:
        """The current finger position target (m per finger)."""
        return float(self.data.ctrl[self.actuators[0]])

    # -- commands -------------------------------------------------------------------------
    def set_target(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Set the mocap target at once (no physics step)."""
        self.data.mocap_pos[self.mocap_id] = pos
        self.data.mocap_quat[self.mocap_id] = quat

    def teleport(self, pos: np.ndarray, quat: np.ndarray, finger_q: float | None = None) -> None:
        """Put the gripper (base and mocap target) at a tip pose with zero velocity, at once.

        ``finger_q`` (per finger, m) also sets the fingers' opening and command. Calls
        ``mj_forward``. For placing the gripper before any contact, never during one.
        """
        q = np.asarray(quat, dtype=float)
        q = q / np.linalg.norm(q)
        self.set_target(np.asarray(pos, dtype=float), q)
        a = self.free_qpos
        self.data.qpos[a:a + 3] = pos
        self.data.qpos[a + 3:a + 7] = q
        self.data.qvel[self.free_dof:self.free_dof + 6] = 0.0
        if finger_q is not None:
            for adr, dof, act in zip(self.finger_qpos, self.finger_dof, self.actuators, strict=True):
                self.data.qpos[adr] = finger_q
                self.data.qvel[dof] = 0.0
                self.data.ctrl[act] = finger_q
        self.wake()
        mujoco.mj_forward(self.model, self.data)

    def wake(self) -> None:
        """Wake the gripper's kinematic tree if MuJoCo's sleeping is enabled."""
        if self.model.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_SLEEP):
            self.data.tree_asleep[self.tree] = -(mujoco.mjMINAWAKE + 1)

    def park(self) -> None:
        """Move the gripper, open, far above the plate (out of the camera's and hooks' way)."""
        self.teleport(np.asarray(self.config.park_position), np.asarray(TOP_DOWN_QUAT),
                      finger_q=self.config.finger_stroke)

    def drive(self, n_steps: int, *, pos: np.ndarray | None = None, quat: np.ndarray | None = None,
              finger: float | None = None, finger_steps: int | None = None,
              stop: Callable[[], bool] | None = None) -> int:
        """Move the commanded pose and/or the finger target over ``n_steps`` physics steps.

        The mocap target goes from its current pose to (``pos``, ``quat``) along a smoothstep
        profile (position linear, orientation slerp; never added together); the finger
        target ramps linearly to ``finger`` over ``finger_steps`` (default: ``n_steps``) steps
        and then holds (a drive shorter than the ramp leaves it part-way). Control is updated every ``config.chunk_steps`` steps and the physics runs
        in between in one ``mujoco.mj_step(model, data, k)`` call. ``stop()`` is called after
        each chunk; when it returns True the motion ends early. Returns the steps run.
        """
        if n_steps < 0:
            raise InvalidConfigError(f"n_steps must be >= 0, got {n_steps}")
        if n_steps == 0:
            return 0
        ends, profile = _chunk_schedule(n_steps, self.config.chunk_steps)
        mocap_path = None
        if pos is not None or quat is not None:
            p0, q0 = self.target_pose()
            p1 = p0 if pos is None else np.asarray(pos, dtype=float)
            if quat is None:
                q1 = q0
            else:  # np.linalg.norm's arithmetic (sqrt of x.dot(x)) without its wrapper
                q1 = np.asarray(quat, dtype=float)
                q1 = q1 / math.sqrt(q1.dot(q1))
            mocap_path = interpolate_poses(p0, q0, p1, q1, profile)
        finger_path = None
        if finger is not None:
            f0 = self.finger_command()
            fs = n_steps if finger_steps is None else max(1, finger_steps)
            finger_path = f0 + np.minimum(np.asarray(ends) / fs, 1.0) * (float(finger) - f0)  # (m,)
        # The loop body sets controls, steps, and checks the motion in plain Python floats.
        # Between two chunked ``mj_step`` calls (which run in C and evict the interpreter's
        # caches) every numpy call costs several microseconds, so the checks read each array
        # once (``tolist``) and do their few multiplications on floats. Row views of MjData's
        # fixed-size arrays are made once (each ``data.<field>`` access builds a new array
        # object): they read and write the same memory, so the states, and the trajectory, are
        # those of indexing ``data`` every time (tests/hooks/rl/test_drive_bitwise.py).
        model, data, (a0, a1) = self.model, self.data, self.actuators
        mocap_pos, mocap_quat = data.mocap_pos[self.mocap_id], data.mocap_quat[self.mocap_id]  # (3,), (4,)
        tip_pos, base_quat = data.site_xpos[self.tip_site], data.xquat[self.base_body]  # (3,), (4,)
        ctrl = data.ctrl
        # per chunk: the target rows written to the mocap, and the same values as floats
        moves: list[tuple[np.ndarray, np.ndarray, list[float], list[float]]] | None = None
        if mocap_path is not None:
            moves = list(zip(mocap_path[0], mocap_path[1], mocap_path[0].tolist(),
                             mocap_path[1].tolist(), strict=True))
        goal_pos, goal_quat = mocap_pos.tolist(), mocap_quat.tolist()
        fingers = finger_path.tolist() if finger_path is not None else None
        step = mujoco.mj_step
        cfg = self.config
        max_lag2 = cfg.max_position_lag ** 2
        min_cos = math.cos(cfg.max_rotation_lag / 2.0)
        max_force, max_torque = cfg.max_force, cfg.max_torque
        weld_rows_first = self._weld_only
        self.blocked = False
        done = 0
        back_pos, back_quat = tip_pos.tolist(), base_quat.tolist()
        for k, end in enumerate(ends):
            if moves is not None:
                row_pos, row_quat, goal_pos, goal_quat = moves[k]
                mocap_pos[:] = row_pos
                mocap_quat[:] = row_quat
            if fingers is not None:
                ctrl[a0] = ctrl[a1] = fingers[k]
            step(model, data, end - done)
            done = end
            # blocked: the tip lags its target by more than max_position_lag, or the base's
            # orientation by more than max_rotation_lag (cos of half the angle, |<q, q'>|), or
            # the weld's force or torque exceeds its limit (weld_wrench's reading, inlined:
            # a method call per chunk costs 0.5 % of env.step here). The sums round as
            # Python floats, where numpy's dot products may use fused multiply-adds: a
            # comparison could only differ within a rounding of its limit.
            tx, ty, tz = tip_pos.tolist()
            qw, qx, qy, qz = base_quat.tolist()
            dx, dy, dz = tx - goal_pos[0], ty - goal_pos[1], tz - goal_pos[2]
            blocked = (dx * dx + dy * dy + dz * dz > max_lag2
                       or abs(qw * goal_quat[0] + qx * goal_quat[1] + qy * goal_quat[2]
                              + qz * goal_quat[3]) < min_cos)
            if not blocked:
                if weld_rows_first and data.ne == 6:
                    f0, f1, f2, f3, f4, f5 = data.efc_force[:6].tolist()
                    blocked = (math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) > max_force
                               or math.sqrt(f3 * f3 + f4 * f4 + f5 * f5) > max_torque)
                else:
                    blocked = self._weld_overloaded()
            if blocked:
                mocap_pos[:] = back_pos
                mocap_quat[:] = back_quat
                self.blocked = True
                break
            if stop is not None and stop():
                break
            back_pos, back_quat = [tx, ty, tz], [qw, qx, qy, qz]
        return done

    def weld_wrench(self) -> tuple[float, float]:
        """Magnitudes of the weld's constraint force (N) and torque (N m) after the last step.

        Equality rows come first in MuJoCo's constraint arrays, so when the weld is the
        model's only equality its 6 rows (3 force, 3 torque) are rows 0-5: read directly
        (this runs after every control chunk).
        """
        d = self.data
        if self._weld_only and d.ne == 6:
            f = d.efc_force[:6].tolist()
        else:
            rows = np.flatnonzero((d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
                                  & (d.efc_id == self.weld))  # (6,) when the weld is active
            if rows.size < 6:
                return 0.0, 0.0
            f = d.efc_force[rows].tolist()
        return (math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]),
                math.sqrt(f[3] * f[3] + f[4] * f[4] + f[5] * f[5]))

    def _weld_overloaded(self) -> bool:
        force, torque = self.weld_wrench()
        return force > self.config.max_force or torque > self.config.max_torque

    def open(self, stop: Callable[[], bool] | None = None) -> int:
        """Open the fingers fully: a ``ramp_steps`` ramp then ``settle_steps``; steps run."""
        cfg = self.config
        return self.drive(cfg.ramp_steps + cfg.settle_steps, finger=cfg.finger_stroke,
                          finger_steps=cfg.ramp_steps, stop=stop)

    def close(self, stop: Callable[[], bool] | None = None) -> int:
        """Close the fingers (target ``close_target`` < 0, so a held object feels the full grip
        force): a ``ramp_steps`` ramp then ``settle_steps``; returns the steps run."""
        cfg = self.config
        return self.drive(cfg.ramp_steps + cfg.settle_steps, finger=cfg.close_target,
                          finger_steps=cfg.ramp_steps, stop=stop)
