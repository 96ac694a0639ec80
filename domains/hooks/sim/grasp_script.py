"""A simple built-in top-down grasp of a chosen hook, so episodes can start without a TAG set.

For hook ``h`` every bar of the hook is a candidate whose long axis is within
``max_tilt_deg`` of horizontal, highest bar first (it is the least likely to be covered).
For a candidate bar with centre ``c`` and horizontal long-axis direction ``b``:

1. teleport the open gripper to ``c + approach_height e_z``, pointing down, yawed so that the
   tip x axis lies along ``b`` (the fingers close across the bar);
2. descend in ``descend_steps`` to the tip at ``c`` (raised if needed so that no finger
   touches the plate);
3. close (a 40-step ramp, :meth:`Gripper.close`);
4. accept if ``h`` is the grasped hook (touched by both fingers) and the width holds; with
   ``test_lift > 0`` the grasp must also survive a lift of that height, after which the state
   of step 3 is restored (``mjSTATE_INTEGRATION``, exact), so the episode starts at the grasp.

The result carries the full integration state of the accepted grasp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.actions import MotionConfig, lift, move_to
from domains.hooks.sim.geometry import hook_boxes
from domains.hooks.sim.gripper import TOP_DOWN_QUAT, Gripper
from domains.hooks.sim.measurements import HookMeasurements
from domains.hooks.sim.scene import HookScene, quat_to_mat

__all__ = ["GraspScriptConfig", "ScriptedGrasp", "grasp_candidates", "scripted_grasp"]


class GraspScriptConfig(BaseModel):
    """Parameters of the scripted top-down grasp (SI units, physics steps)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)  # finite numbers only

    approach_height: float = Field(0.06, gt=0.0, description="start above the bar centre (m)")
    descend_steps: int = Field(80, ge=1)
    hold_steps: int = Field(10, ge=0)
    max_tilt_deg: float = Field(35.0, ge=0.0, le=90.0, description="bar axis vs horizontal")
    test_lift: float = Field(0.03, ge=0.0, description="stability test lift (m); 0 = none")
    along_bar: tuple[float, ...] = Field(
        (0.0, -0.6, 0.6), description="grasp points along a bar, fractions of its free half-length")

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as err:
            raise InvalidConfigError(f"invalid GraspScriptConfig: {err}") from err


@dataclass(frozen=True)
class ScriptedGrasp:
    """An accepted grasp: hook index, tip pose (3,), (4,), and the integration state."""

    hook: int
    tip_position: np.ndarray
    tip_quaternion: np.ndarray
    state: np.ndarray
    physics_steps: int


def _yaw_quat(yaw: float) -> np.ndarray:
    """Top-down tip orientation rotated by ``yaw`` about world z: q_z(yaw) (x) q_down."""
    c, s = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    w0, x0, y0, z0 = TOP_DOWN_QUAT
    # (c, 0, 0, s) (x) (w0, x0, y0, z0)
    return np.array([c * w0 - s * z0, c * x0 - s * y0, c * y0 + s * x0, c * z0 + s * w0])


def grasp_candidates(scene: HookScene, hook: int, max_tilt_deg: float = 35.0,
                     along_bar: tuple[float, ...] = (0.0,),
                     margin: float = 0.012) -> list[tuple[np.ndarray, np.ndarray]]:
    """Top-down grasp poses (tip position (3,), quaternion (4,)) on the bars of ``hook``.

    Per bar whose long axis is within ``max_tilt_deg`` of horizontal, one pose per fraction
    f of ``along_bar``: the point ``c + f (L - margin) a`` (c centre, L half-length, a the
    axis), yaw along a. Ordered bar by bar, highest bar first, then in ``along_bar`` order.
    """
    if not 0 <= hook < scene.n_hooks:
        raise InvalidConfigError(f"hook index {hook} out of range 0..{scene.n_hooks - 1}")
    pos = scene.hook_positions()[hook]
    rot = quat_to_mat(scene.hook_quaternions()[hook])  # (3, 3)
    out = []
    for box in hook_boxes(scene.task.hook_types[hook]):
        long_axis = int(np.argmax(box.half_size))
        axis = rot[:, long_axis]
        horizontal = math.hypot(axis[0], axis[1])
        if math.degrees(math.atan2(abs(axis[2]), horizontal)) > max_tilt_deg:
            continue
        centre = pos + rot @ np.asarray(box.pos)
        quat = _yaw_quat(math.atan2(axis[1], axis[0]))
        free = max(0.0, box.half_size[long_axis] - margin)
        out.append([(centre + f * free * axis, quat) for f in along_bar])
    out.sort(key=lambda bar: -bar[0][0][2])
    return [pose for bar in out for pose in bar]


def scripted_grasp(scene: HookScene, gripper: Gripper, hook: int,
                   config: GraspScriptConfig | None = None,
                   motion: MotionConfig | None = None) -> ScriptedGrasp | None:
    """Try the candidates of :func:`grasp_candidates` from the current state; the first that
    holds is returned (the simulator is left in its grasped state), else None (the simulator
    is left in the state it started from)."""
    cfg = config or GraspScriptConfig()
    motion = motion or MotionConfig()
    meas = HookMeasurements(scene, gripper)
    start = scene.get_state()
    steps = 0
    for centre, quat in grasp_candidates(scene, hook, cfg.max_tilt_deg, cfg.along_bar):
        scene.set_state(start)
        gripper.teleport(centre + np.array([0.0, 0.0, cfg.approach_height]), quat,
                         finger_q=gripper.config.finger_stroke)
        scene.wake()
        steps += move_to(gripper, centre, quat, cfg.descend_steps, cfg.hold_steps,
                         clearance=motion.plate_clearance)
        steps += gripper.close()
        if meas.grasped_hook() != hook or not meas.holds():
            continue
        grasped = scene.get_state()
        if cfg.test_lift > 0.0:
            baseline = meas.watch_warnings()
            steps += lift(gripper, cfg.test_lift, motion, stop=meas.stop_predicate(baseline))
            ok = meas.holds() and meas.grasped_hook() == hook and not meas.unstable(baseline)
            scene.set_state(grasped)
            if not ok:
                continue
        tip_pos, tip_quat = gripper.tip_pose()
        return ScriptedGrasp(hook, tip_pos, tip_quat, grasped, steps)
    scene.set_state(start)
    return None
