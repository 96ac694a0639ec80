"""The gripper model, handle and controller."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from gripper_scenes import BAR_Z, apart, make_scene

from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.geometry import GRIPPER_GROUP
from domains.hooks.sim.gripper import (
    PREFIX,
    TOP_DOWN_QUAT,
    Gripper,
    GripperConfig,
    add_gripper,
    interpolate_poses,
)
from domains.hooks.sim.scene import HookScene


@pytest.fixture(scope="module")
def lone():
    scene, gripper, meas = make_scene("2C")
    apart(scene, gripper)
    return scene, gripper, meas, scene.get_state()


def test_config_rejects_bad_values_with_named_errors():
    with pytest.raises(InvalidConfigError, match="close_target must be below 0"):
        GripperConfig(close_target=0.01)
    with pytest.raises(InvalidConfigError, match="grip_force"):
        GripperConfig(grip_force=-1.0)
    with pytest.raises(InvalidConfigError, match=r"gripforce = 20\.0: unknown field"):
        GripperConfig(gripforce=20.0)


def test_model_names_groups_and_limits():
    scene, gripper, _ = make_scene("2C")
    m = scene.model
    ids = gripper.geom_ids
    assert len(ids) == 5  # palm, 2 links, 2 pads
    for g in ids:
        assert m.geom(g).name.startswith(PREFIX)
        assert m.geom_group[g] == GRIPPER_GROUP
    pad = gripper.pad_geoms[0]
    np.testing.assert_allclose(m.geom_size[pad], (0.004, 0.004, 0.0185))
    np.testing.assert_allclose(m.geom_solref[pad], (0.004, 1.0))
    for a in gripper.actuators:
        np.testing.assert_allclose(m.actuator_forcerange[a], (-20.0, 20.0))
    for j in gripper.finger_joints:
        assert m.dof_armature[m.jnt_dofadr[j]] == pytest.approx(0.1)
        assert m.dof_damping[m.jnt_dofadr[j]] == pytest.approx(20.0)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "gripper/tip") == gripper.tip_site


def test_handle_requires_the_gripper():
    scene = HookScene.build("2C", with_gripper=False)
    with pytest.raises(InvalidConfigError, match="gripper/target"):
        Gripper(scene.model, scene.data)


def test_park_opens_far_above_the_plate(lone):
    scene, gripper, _, state = lone
    scene.set_state(state)
    gripper.park()
    pos, quat = gripper.tip_pose()
    assert pos[2] > 0.5
    np.testing.assert_allclose(quat, TOP_DOWN_QUAT, atol=1e-9)
    assert gripper.finger_width() == pytest.approx(gripper.config.open_width)


def test_closing_on_a_14mm_bar_stops_at_its_width(lone):
    scene, gripper, meas, state = lone
    scene.set_state(state)
    gripper.teleport(np.array([0.0, 0.0, 0.06]), np.array(TOP_DOWN_QUAT), finger_q=0.02)
    gripper.drive(80, pos=np.array([0.0, 0.0, 0.0195]))
    gripper.close()
    gap = gripper.finger_width() - gripper.config.closed_width  # between the pads' faces
    assert 0.0130 < gap < 0.0142  # 14 mm bar, stiff pads: under 1 mm squeeze in total
    assert meas.grasped_hook() == 0


def test_close_and_open_are_ramps(lone):
    scene, gripper, _, state = lone
    scene.set_state(state)
    gripper.park()
    cfg = gripper.config
    gripper.drive(20, finger=cfg.close_target, finger_steps=cfg.ramp_steps)
    halfway = gripper.finger_command()
    assert cfg.close_target < halfway < cfg.finger_stroke  # not snapped
    assert halfway == pytest.approx(cfg.finger_stroke + 0.5 * (cfg.close_target - cfg.finger_stroke))
    gripper.close()
    assert gripper.finger_width() < 0.0163 + 1e-9  # empty and closed: below the drop bound
    gripper.open()
    assert gripper.finger_width() == pytest.approx(cfg.open_width, abs=5e-4)


def test_drive_reaches_pose_and_stops_when_asked(lone):
    scene, gripper, _, state = lone
    scene.set_state(state)
    gripper.teleport(np.array([0.0, 0.0, 0.2]), np.array(TOP_DOWN_QUAT), finger_q=0.02)
    goal = np.array([0.03, -0.02, 0.15])
    gripper.drive(100, pos=goal)
    gripper.drive(20)
    assert np.linalg.norm(gripper.tip_pose()[0] - goal) < 5e-4
    calls = []
    steps = gripper.drive(100, pos=goal + 0.05, stop=lambda: calls.append(1) or len(calls) >= 3)
    assert steps == 3 * gripper.config.chunk_steps


def test_blocked_motion_bounds_the_push(lone):
    """Pushing the fingers down onto a hook lying on the plate stops on the force guard."""
    scene, gripper, _, state = lone
    scene.set_state(state)
    gripper.teleport(np.array([0.0, 0.0, 0.06]), np.array(TOP_DOWN_QUAT), finger_q=0.0)
    gripper.drive(150, pos=np.array([0.0, 0.0, BAR_Z]))  # closed pads onto the bar
    assert gripper.blocked
    gripper.drive(20)  # hold where it was stopped: the push relaxes
    force, _ = gripper.weld_wrench()
    assert force < gripper.config.max_force
    assert gripper.tip_pose()[0][2] > 0.014 + 0.0185  # pad bottoms stay on the bar's top
    depth = -float(scene.data.contact.dist.min())
    assert depth < 0.003


def test_interpolation_is_linear_and_slerp():
    p0, p1 = np.zeros(3), np.array([1.0, 2.0, 3.0])
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    q1 = np.array([np.cos(0.5), 0.0, 0.0, np.sin(0.5)])  # 1 rad about z
    pos, quat = interpolate_poses(p0, q0, p1, -q1, np.array([0.0, 0.25, 1.0]))  # -q1: same rotation
    np.testing.assert_allclose(pos[1], 0.25 * p1)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0)
    np.testing.assert_allclose(quat[1], [np.cos(0.125), 0.0, 0.0, np.sin(0.125)], atol=1e-12)
    np.testing.assert_allclose(np.abs(quat[2]), np.abs(q1), atol=1e-12)


def test_add_gripper_to_a_bare_spec():
    spec = mujoco.MjSpec()
    add_gripper(spec, GripperConfig(grip_force=5.0))
    model = spec.compile()
    g = Gripper(model, mujoco.MjData(model), GripperConfig(grip_force=5.0))
    np.testing.assert_allclose(model.actuator_forcerange[g.actuators[0]], (-5.0, 5.0))


def test_weld_wrench_fast_path_matches_the_general_one(lone):
    scene, gripper, _, state = lone
    scene.set_state(state)
    gripper.teleport(np.array([0.0, 0.0, 0.06]), np.array(TOP_DOWN_QUAT), finger_q=0.0)
    gripper.drive(30, pos=np.array([0.0, 0.0, 0.03]))
    fast = gripper.weld_wrench()
    gripper._weld_only = False
    try:
        general = gripper.weld_wrench()
    finally:
        gripper._weld_only = True
    assert fast[0] > 0.0
    np.testing.assert_allclose(fast, general)
