"""CM / HM action spaces, the motion primitives and the lifts."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from gripper_scenes import apart, make_scene

from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.actions import (
    CartesianActions,
    HemisphereActions,
    MotionConfig,
    axis_angle_quat,
    execute,
    lift,
    make_action_space,
    move_to,
)
from domains.hooks.sim.grasp_script import scripted_grasp
from domains.hooks.sim.gripper import TOP_DOWN_QUAT


def _angle(q0: np.ndarray, q1: np.ndarray) -> float:
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q0, q1)))))


@pytest.fixture(scope="module")
def free_gripper():
    """A gripper in free space above the plate (hooks apart, out of the way)."""
    scene, gripper, _meas = make_scene("2C")
    apart(scene, gripper)
    gripper.teleport(np.array([0.0, -0.05, 0.15]), np.array(TOP_DOWN_QUAT), finger_q=0.02)
    return scene, gripper, scene.get_state()


def test_cm_targets():
    cm = CartesianActions()
    assert len(cm) == 12 and cm.names[:2] == ("+x", "-x") and cm.names[-1] == "-rz"
    p, q = np.array([0.01, 0.02, 0.03]), np.array(TOP_DOWN_QUAT)
    pos, quat = cm.target(cm.names.index("-y"), p, q)
    np.testing.assert_allclose(pos, p + np.array([0.0, -0.05, 0.0]))
    np.testing.assert_allclose(quat, q)
    pos, quat = cm.target(cm.names.index("+rz"), p, q)
    np.testing.assert_allclose(pos, p)
    assert _angle(quat, q) == pytest.approx(math.radians(30))
    # about the tip's own z axis (world -z for a top-down tip), not the world's
    expected = np.empty(4)
    mujoco.mju_mulQuat(expected, axis_angle_quat(np.array([0, 0, -1.0]), math.radians(30)), q)
    np.testing.assert_allclose(np.abs(np.dot(quat, expected)), 1.0, atol=1e-12)


def test_hm_targets_cover_the_upper_hemisphere():
    hm = HemisphereActions()
    assert len(hm) == 25 and hm.names[-1] == "up"
    np.testing.assert_allclose(np.linalg.norm(hm.directions, axis=1), 1.0)
    elevations = np.degrees(np.arcsin(hm.directions[:, 2]))
    np.testing.assert_allclose(sorted(set(np.round(elevations, 2))), [0.0, 19.47, 41.81, 90.0])
    p, q = np.zeros(3), np.array(TOP_DOWN_QUAT)
    pos, quat = hm.target(24, p, q)
    np.testing.assert_allclose(pos, [0, 0, 0.035])
    np.testing.assert_allclose(quat, q)


def test_invalid_actions_and_spaces_are_named():
    with pytest.raises(InvalidConfigError, match=r"out of range for CM \(expected 0..11\)"):
        CartesianActions().target(12, np.zeros(3), np.array(TOP_DOWN_QUAT))
    with pytest.raises(InvalidConfigError, match="unknown action space 'XM'"):
        make_action_space("XM")
    with pytest.raises(InvalidConfigError, match="move_steps"):
        MotionConfig(move_steps=401)


def test_rotation_keeps_the_tip_point(free_gripper):
    scene, gripper, state = free_gripper
    cm = CartesianActions()
    for name in ("+rx", "-ry", "+rz"):
        scene.set_state(state)
        p0, q0 = gripper.tip_pose()
        steps = execute(cm, cm.names.index(name), gripper)
        p1, q1 = gripper.tip_pose()
        assert steps == MotionConfig().action_steps
        assert np.linalg.norm(p1 - p0) < 1e-3
        assert _angle(q0, q1) == pytest.approx(math.radians(30), abs=math.radians(0.5))


def test_translation_and_lift_reach_their_targets(free_gripper):
    scene, gripper, state = free_gripper
    scene.set_state(state)
    p0, q0 = gripper.tip_pose()
    execute(CartesianActions(), 0, gripper)  # +x
    np.testing.assert_allclose(gripper.tip_pose()[0], p0 + np.array([0.05, 0, 0]), atol=1e-3)
    execute(HemisphereActions(), 2, gripper)  # azimuth 90 deg, elevation 0: +y
    np.testing.assert_allclose(gripper.tip_pose()[0], p0 + np.array([0.05, 0.035, 0]), atol=1e-3)
    lift(gripper)
    np.testing.assert_allclose(gripper.tip_pose()[0], p0 + np.array([0.05, 0.035, 0.1]), atol=1e-3)
    assert _angle(gripper.tip_pose()[1], q0) < 1e-3


def test_targets_below_the_plate_are_raised(free_gripper):
    scene, gripper, state = free_gripper
    scene.set_state(state)
    move_to(gripper, np.array([0.0, -0.05, -0.05]), np.array(TOP_DOWN_QUAT), 100, 20)
    pad_bottom = gripper.tip_pose()[0][2] - gripper.config.pad_half_size[2]
    assert 0.0 < pad_bottom < 0.003


def test_stop_predicate_ends_a_motion_early():
    scene, gripper, meas = make_scene("2C")
    apart(scene, gripper)
    grasp = scripted_grasp(scene, gripper, 0)
    assert grasp is not None
    gripper.drive(60, finger=gripper.config.finger_stroke)  # let go: the width leaves the range
    steps = execute(CartesianActions(), 4, gripper, stop=meas.stop_predicate(meas.warning_counts()))
    assert steps == gripper.config.chunk_steps
    assert meas.dropped()
