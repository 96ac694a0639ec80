"""The MjSpec scene builder and HookScene handles."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from domains.hooks.errors import InvalidConfigError, UnknownTaskError
from domains.hooks.sim.config import PhysicsConfig, SceneConfig
from domains.hooks.sim.geometry import (
    GRIPPER_GROUP,
    HOOK_GROUP,
    PLATE_HALF_SIZE,
    PLATE_TOP_Z,
    TASKS,
    WORLD_GROUP,
    hook_boxes,
    hook_keypoints,
)
from domains.hooks.sim.scene import (
    HookScene,
    build_spec,
    quat_to_mat,
)
from domains.hooks.sim.tangles import random_quaternions


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("with_gripper", [False, True])
def test_every_task_compiles_with_named_elements(task: str, with_gripper: bool) -> None:
    scene = HookScene.build(task, with_gripper=with_gripper)
    m = scene.model
    n = TASKS[task].n_hooks
    assert scene.n_hooks == n and m.nbody >= 3 + n
    for i, hook_type in enumerate(TASKS[task].hook_types):
        assert m.body(f"hook{i}").id == scene.hook_body_ids[i]
        assert m.joint(f"hook{i}/free").type == mujoco.mjtJoint.mjJNT_FREE
        for j in range(len(hook_boxes(hook_type))):
            assert m.geom_group[m.geom(f"hook{i}/bar{j}").id] == HOOK_GROUP
        assert scene.keypoint_site_ids.shape == (n, len(hook_keypoints(hook_type)))
    assert m.geom_group[m.geom("plate").id] == WORLD_GROUP
    gripper_geoms = [g for g in range(m.ngeom) if m.geom(g).name.startswith("gripper/")]
    assert bool(gripper_geoms) == with_gripper
    assert all(m.geom_group[g] == GRIPPER_GROUP for g in gripper_geoms)
    # default poses do not overlap: no contact at all in the compiled model
    assert scene.data.ncon == 0


def test_hook_masses_compile_as_specified() -> None:
    scene = HookScene.build("3C+", with_gripper=False)
    for i in range(3):
        assert scene.model.body_mass[scene.hook_body_ids[i]] == pytest.approx(0.06)


def test_plate_top_is_the_work_surface() -> None:
    scene = HookScene.build("2C", with_gripper=False)
    scene.set_hook_poses(np.array([[5.0, 5.0, 1.0], [5.0, -5.0, 1.0]]), np.tile([1.0, 0, 0, 0], (2, 1)))
    geom = np.zeros(1, dtype=np.int32)
    for xy in ([0.0, 0.0], [0.14, -0.14]):
        dist = mujoco.mj_ray(scene.model, scene.data, np.array([*xy, 0.5]), np.array([0, 0, -1.0]),
                             None, 1, -1, geom)
        assert 0.5 - dist == pytest.approx(PLATE_TOP_Z, abs=1e-12)
        assert geom[0] == scene.plate_geom_id
    size = scene.model.geom_size[scene.plate_geom_id]
    assert size[0] == size[1] == PLATE_HALF_SIZE


def test_top_camera_on_own_body_looking_down() -> None:
    scene = HookScene.build("3C", scene=SceneConfig(camera_height=0.5), with_gripper=False)
    m, d = scene.model, scene.data
    cam = m.camera("top").id
    assert m.cam_bodyid[cam] != 0
    np.testing.assert_allclose(d.cam_xpos[cam], [0, 0, PLATE_TOP_Z + 0.5])
    np.testing.assert_allclose(d.cam_xmat[cam].reshape(3, 3)[:, 2], [0, 0, 1])  # looks along -z
    assert m.cam_fovy[cam] == 30.0
    side = m.camera("side").id
    forward = -d.cam_xmat[side].reshape(3, 3)[:, 2]
    to_plate = -d.cam_xpos[side] / np.linalg.norm(d.cam_xpos[side])
    assert forward @ to_plate > 0.99


def test_physics_options_applied() -> None:
    m = HookScene.build("2C", PhysicsConfig(timestep=0.001, sleep=False), with_gripper=False).model
    assert m.opt.timestep == 0.001 and m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.impratio == 10 and m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert not m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP
    m = HookScene.build("2C", with_gripper=False).model
    assert m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP
    np.testing.assert_allclose(m.geom_solref[m.geom("hook0/bar0").id], (0.004, 1.0))


def test_physics_config_validation() -> None:
    with pytest.raises(InvalidConfigError, match=r"timestep must be in \(0, 0.004\] s, got 0.005"):
        PhysicsConfig(timestep=0.005)
    with pytest.raises(ValueError, match="timestep"):
        PhysicsConfig(timestep=0.0)
    with pytest.raises(InvalidConfigError, match=r"time_step = 0\.002: unknown field"):
        PhysicsConfig(time_step=0.002)
    with pytest.raises(InvalidConfigError, match="hook_solref"):
        PhysicsConfig(hook_solref=(0.0, 1.0))
    config = PhysicsConfig(timestep=0.004)
    assert PhysicsConfig.model_validate_json(config.model_dump_json()) == config


def test_unknown_task_rejected() -> None:
    with pytest.raises(UnknownTaskError, match="unknown task '3X'"):
        build_spec("3X")


def test_poses_and_keypoints_round_trip() -> None:
    scene = HookScene.build("3S", with_gripper=False)
    rng = np.random.default_rng(1)
    pos = rng.uniform(-0.1, 0.1, size=(3, 3)) + np.array([0.0, 0.0, 0.3])
    quat = random_quaternions(rng, 3)
    scene.set_hook_poses(pos, 2.0 * quat)  # normalised on the way in
    np.testing.assert_allclose(scene.hook_positions(), pos)
    np.testing.assert_allclose(scene.hook_quaternions(), quat)
    np.testing.assert_allclose(scene.keypoints(), scene.data.site_xpos[scene.keypoint_site_ids],
                               atol=1e-12)
    np.testing.assert_allclose(quat_to_mat(quat), scene.data.xmat[scene.hook_body_ids].reshape(3, 3, 3),
                               atol=1e-12)
    with pytest.raises(InvalidConfigError, match=r"expected pos \(n, 3\) and quat \(n, 4\) with n = 3"):
        scene.set_hook_poses(pos[:2], quat[:2])
    with pytest.raises(InvalidConfigError, match="finite"):
        scene.set_hook_poses(pos, np.zeros((3, 4)))


def _drop(scene: HookScene) -> None:
    rng = np.random.default_rng(0)
    scene.set_hook_poses(np.array([[0, 0, 0.03], [0, 0, 0.08], [0.01, 0.02, 0.13]]),
                         random_quaternions(rng, 3))


@pytest.mark.parametrize("sleep", [False, True])
def test_state_round_trip_is_bitwise(sleep: bool) -> None:
    scene = HookScene.build("3C", PhysicsConfig(sleep=sleep), with_gripper=False)
    _drop(scene)
    scene.step(150)  # mid-drop, every hook awake and in contact
    state = scene.get_state()
    scene.step(400)
    original = scene.data.qpos.copy()
    scene.set_state(state)
    scene.step(400)
    np.testing.assert_array_equal(scene.data.qpos, original)
    other = HookScene.build("3C", PhysicsConfig(sleep=sleep), with_gripper=False)
    other.set_state(state)
    other.step(400)
    np.testing.assert_array_equal(other.data.qpos, original)


def test_restore_of_sleeping_pile_is_deterministic() -> None:
    scene = HookScene.build("3C", with_gripper=False)
    _drop(scene)
    scene.step(1500)
    assert np.all(scene.data.tree_asleep >= 0)  # the pile went to sleep
    state = scene.get_state()
    runs = []
    for prior_steps in (0, 700):
        fresh = HookScene.build("3C", with_gripper=False)
        _drop(fresh)
        fresh.step(prior_steps)  # different sleep flags before the restore
        fresh.set_state(state)
        fresh.step(300)
        runs.append(fresh.data.qpos.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    with pytest.raises(InvalidConfigError, match="state must have shape"):
        scene.set_state(state[:-1])


def test_moving_a_sleeping_hook_wakes_it() -> None:
    scene = HookScene.build("3C", with_gripper=False)
    _drop(scene)
    scene.step(1500)
    assert np.all(scene.data.tree_asleep >= 0)
    pos = scene.hook_positions() + np.array([0.0, 0.0, 0.05])
    scene.set_hook_poses(pos, scene.hook_quaternions())
    scene.step(50)  # 0.1 s of free fall: 4.9 cm
    assert np.all(scene.hook_positions()[:, 2] < pos[:, 2] - 0.03)
