"""The stability test on a real tangled scene: exact step counts, bitwise replay from recorded
states, frame conversion, and rejection of a grasp on nothing."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from domains.hooks.grasping import AntipodalGenerator
from domains.hooks.grasping.stability import StabilityConfig, StabilityTest, grasp_to_tip
from domains.hooks.sim.camera import DepthCamera
from domains.hooks.sim.gripper import Gripper
from domains.hooks.sim.scene import HookScene
from domains.hooks.sim.tangles import make_tangle


@pytest.fixture(scope="module")
def setup():
    scene = HookScene.build("3C")
    gripper = Gripper(scene.model, scene.data)
    rng = np.random.default_rng(np.random.SeedSequence([0, 3]))
    tangle = make_tangle(scene, rng)
    cam = DepthCamera(scene, "top", backend="raycast")
    cloud = cam.point_cloud(frame="camera")
    grasps = AntipodalGenerator().generate(cloud.points, cam.world_from_camera(), k=10, rng=rng)
    test = StabilityTest(scene, gripper)
    results = [test.run(tangle.state, grasps.position_world[i], grasps.rotation_world[i], grasps.width[i])
               for i in range(len(grasps))]
    return scene, gripper, tangle, grasps, test, results


def test_budget_and_exact_step_counts(setup):
    _, _, _, grasps, test, results = setup
    assert test.max_steps == 55 + 70 + 70 + 12 * 60  # approach, close, lift, 12 motions
    assert len(results) == len(grasps) > 0
    assert any(r.stable for r in results)
    for r in results:
        assert 0 < r.physics_steps <= test.max_steps
        if r.stable:
            assert r.hook is not None and r.post_grasp_state is not None


def test_steps_are_counted_exactly(setup, monkeypatch):
    """The reported steps equal the simulated time advanced, divided by the timestep."""
    scene, _, tangle, grasps, test, results = setup
    dt = scene.model.opt.timestep
    i = next(k for k, r in enumerate(results) if r.stable)
    scene.set_state(tangle.state)
    r = test.grasp(tangle.state, grasps.position_world[i], grasps.rotation_world[i], grasps.width[i])
    assert r.physics_steps == round((scene.data.time - tangle.state[0]) / dt)
    # the motions restart from the post-grasp state: add up the time run before each restore
    t_post = r.post_grasp_state[0]  # mjSTATE_INTEGRATION starts with the time
    elapsed = []
    original = scene.set_state

    def recording_set_state(state):
        elapsed.append(scene.data.time - t_post)
        original(state)

    monkeypatch.setattr(scene, "set_state", recording_set_state)
    failed, steps = test.motions(r.post_grasp_state, r.hook)
    elapsed.append(scene.data.time - t_post)
    assert failed is None
    assert steps == round(sum(elapsed[1:]) / dt)


def test_recorded_state_replays_bitwise(setup):
    scene, _, tangle, grasps, test, results = setup
    i = next(k for k, r in enumerate(results) if r.stable)
    again = test.grasp(tangle.state, grasps.position_world[i], grasps.rotation_world[i], grasps.width[i])
    np.testing.assert_array_equal(again.post_grasp_state, results[i].post_grasp_state)
    finals = []
    for _ in range(2):
        failed, steps = test.motions(results[i].post_grasp_state, results[i].hook)
        assert failed is None and 0 < steps <= 12 * 60
        finals.append(scene.get_state())
    np.testing.assert_array_equal(finals[0], finals[1])
    # each motion is independent of what ran before it: the last one alone ends the same
    held, _ = test.motion(results[i].post_grasp_state, results[i].hook, 11)
    assert held
    np.testing.assert_array_equal(scene.get_state(), finals[0])
    # the recorded state is the whole integration state, and holds the hook
    assert results[i].post_grasp_state.shape == (mujoco.mj_stateSize(scene.model, mujoco.mjtState.mjSTATE_INTEGRATION),)
    scene.set_state(results[i].post_grasp_state)
    assert test.measurements.grasped_hook() == results[i].hook and test.measurements.holds()


def test_grasp_frame_to_tip_frame(setup):
    _, gripper, tangle, grasps, test, _ = setup
    pos, rot = grasps.position_world[0], grasps.rotation_world[0]
    tip_pos, tip_quat = grasp_to_tip(pos, rot)
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, tip_quat)
    mat = mat.reshape(3, 3)
    np.testing.assert_allclose(mat[:, 1], rot[:, 0], atol=1e-12)  # tip y = closing axis
    np.testing.assert_allclose(mat[:, 2], rot[:, 2], atol=1e-12)  # tip z = approach
    test.scene.set_state(tangle.state)
    gripper.teleport(tip_pos, tip_quat, finger_q=0.015)
    got_pos, got_quat = gripper.tip_pose()
    np.testing.assert_allclose(got_pos, pos, atol=1e-9)
    assert abs(abs(float(np.dot(got_quat, tip_quat))) - 1.0) < 1e-9


def test_grasp_on_nothing_fails_at_the_grasp_stage(setup):
    _, _, tangle, _, test, _ = setup
    down = np.stack([np.array([1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0])], axis=1)
    r = test.run(tangle.state, np.array([0.13, 0.13, 0.0195]), down, 0.014)
    assert r.stage == "grasp" and r.hook is None and r.post_grasp_state is None
    assert r.physics_steps == 55 + 70


def test_config_is_validated():
    from domains.hooks.errors import InvalidConfigError

    with pytest.raises(InvalidConfigError, match="approach_steps"):
        StabilityConfig(approach_steps=0)
