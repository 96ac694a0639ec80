"""Measurements on scripted scenarios: clean lift, drop, dragging, workspace, instability."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from gripper_scenes import apart, crossed, make_scene

from domains.hooks.sim.actions import CartesianActions, execute, lift, move_to
from domains.hooks.sim.grasp_script import scripted_grasp
from domains.hooks.sim.gripper import TOP_DOWN_QUAT
from domains.hooks.sim.measurements import DROP_WIDTH, GRASP_WIDTH, HookPoses, movement


@pytest.fixture(scope="module")
def apart_2c():
    scene, gripper, meas = make_scene("2C")
    apart(scene, gripper)
    grasp = scripted_grasp(scene, gripper, 0)
    assert grasp is not None and grasp.hook == 0
    return scene, gripper, meas, grasp.state


def test_clean_lift_of_a_lone_hook_succeeds(apart_2c):
    scene, gripper, meas, state = apart_2c
    scene.set_state(state)
    scene.wake()
    assert meas.grasped_hook() == 0 and meas.holds() and not meas.dropped()
    before = meas.hook_poses()
    baseline = meas.warning_counts()
    lift(gripper, 0.1, stop=meas.stop_predicate(baseline))
    assert scene.hook_positions()[0, 2] > 0.09
    assert meas.success(0)
    assert not meas.unstable(baseline)
    moved = movement(before, meas.hook_poses(), 0)
    assert moved.translation < 1e-4 and moved.rotation < 1e-3


def test_success_needs_the_hook_held(apart_2c):
    scene, _gripper, meas, state = apart_2c
    scene.set_state(state)
    assert not meas.success(0)  # on the plate: the plate touches the hook
    assert not meas.success(1)  # not grasped


def test_opening_the_fingers_is_a_drop(apart_2c):
    scene, gripper, meas, state = apart_2c
    scene.set_state(state)
    lift(gripper, 0.05)
    gripper.open()
    mujoco.mj_step(scene.model, scene.data, 100)
    assert gripper.finger_width() > DROP_WIDTH[1]
    assert meas.dropped() and not meas.holds()
    assert meas.grasped_hook() is None
    assert not meas.success(0)


def test_closing_on_nothing_is_a_drop(apart_2c):
    scene, gripper, meas, state = apart_2c
    scene.set_state(state)
    gripper.teleport(np.array([0.0, -0.06, 0.1]), np.array(TOP_DOWN_QUAT), finger_q=0.02)
    gripper.close()
    assert gripper.finger_width() < GRASP_WIDTH[0]
    assert meas.dropped() and meas.grasped_hook() is None


def test_leaving_the_workspace(apart_2c):
    scene, gripper, meas, state = apart_2c
    scene.set_state(state)
    assert not meas.out_of_workspace()
    lift(gripper, 0.05)
    move_to(gripper, np.array([0.16, 0.0, 0.07]), gripper.target_pose()[1], 200, 20)
    assert meas.out_of_workspace()
    scene.set_state(state)
    lift(gripper, 0.29)  # tip at about 0.31 m: above the workspace
    assert meas.out_of_workspace()


def test_dragging_a_tangled_hook_moves_the_other():
    scene, gripper, meas = make_scene("2C")
    crossed(scene, gripper)
    scene.wake()  # two sleeping hooks have no contacts in the data
    mujoco.mj_forward(scene.model, scene.data)
    assert 1 in meas.hooks_touching(0).tolist()
    grasp = scripted_grasp(scene, gripper, 0)
    assert grasp is not None
    before = meas.hook_poses()
    cm = CartesianActions()
    execute(cm, cm.names.index("+z"), gripper)
    execute(cm, cm.names.index("+y"), gripper)
    moved = movement(before, meas.hook_poses(), 0)
    assert moved.translation > 0.005
    assert moved.paper > moved.translation  # it adds the quaternion change on top
    z_other = scene.hook_positions()[1, 2]
    lift(gripper, 0.1)
    # the other hook comes along (carried on the grasped one): held, but not a success
    assert 1 in meas.hooks_touching(0).tolist()
    assert scene.hook_positions()[1, 2] - z_other > 0.05
    assert meas.holds() and not meas.success(0)


def test_grasped_hook_is_order_independent(apart_2c):
    scene, _gripper, meas, state = apart_2c
    scene.set_state(state)
    owners = meas.contact_owners()
    assert meas.grasped_hook() == 0
    # the same contacts listed with the sides swapped give the same answer
    d = scene.data
    d.contact.geom[:] = d.contact.geom[:, ::-1].copy()
    assert meas.contact_owners().tolist() == owners[:, ::-1].tolist()
    assert meas.grasped_hook() == 0


def test_movement_separates_translation_and_rotation():
    q0 = np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [1.0, 0, 0, 0]])
    turn = np.array([math.cos(0.25), 0.0, 0.0, math.sin(0.25)])  # 0.5 rad about z
    before = HookPoses(np.zeros((3, 3)), q0)
    after = HookPoses(np.array([[5.0, 0, 0], [0.03, 0.04, 0], [0, 0, 0]]),
                      np.stack([q0[0], q0[1], -turn]))  # -q: the same rotation
    m = movement(before, after, grasped=0)
    assert m.translation == pytest.approx(0.025)  # (0.05 + 0) / 2; the grasped hook ignored
    assert m.rotation == pytest.approx(0.25)  # (0 + 0.5) / 2
    combined = (0.05 + np.linalg.norm(-turn - q0[2])) / 2
    assert m.paper == pytest.approx(combined)
    assert movement(before, before, None).translation == 0.0
    lone = HookPoses(np.zeros((1, 3)), q0[:1])
    assert movement(lone, lone, 0).rotation == 0.0


def test_instability_is_flagged(apart_2c):
    scene, _gripper, meas, state = apart_2c
    scene.set_state(state)
    baseline = meas.warning_counts()
    assert not meas.unstable(baseline)
    scene.data.qvel[scene.hook_qvel_adr[1]] = 1e12  # MuJoCo warns (bad qvel) and resets
    mujoco.mj_step(scene.model, scene.data, 1)
    assert meas.unstable(baseline)
    scene.set_state(state)
    scene.data.qpos[scene.hook_qpos_adr[1]] = np.nan
    assert meas.unstable(meas.warning_counts())
