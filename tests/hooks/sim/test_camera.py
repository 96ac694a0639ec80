"""Depth camera: metric depth against mj_ray, point clouds, gripper masking, GL vs raycast."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import mujoco
import numpy as np
import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.camera import CameraIntrinsics, DepthCamera, depth_to_image
from domains.hooks.sim.geometry import GRIPPER_GROUP, PLATE_TOP_Z
from domains.hooks.sim.scene import HookScene
from domains.hooks.sim.tangles import make_tangle

W, H = 80, 60


@pytest.fixture(scope="module")
def tangled() -> HookScene:
    scene = HookScene.build("3C")
    make_tangle(scene, np.random.default_rng(0))
    return scene


def _park_hooks_away(scene: HookScene) -> None:
    n = scene.n_hooks
    far = np.stack([np.full(n, 5.0), np.arange(n, dtype=float), np.full(n, 1.0)], axis=1)
    scene.set_hook_poses(far, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)))


def test_intrinsics_from_fovy() -> None:
    k = CameraIntrinsics.from_fovy(30.0, 320, 240)
    assert k.fx == k.fy == pytest.approx(120.0 / np.tan(np.radians(15.0)))
    assert (k.cx, k.cy) == (160.0, 120.0)
    rays = k.rays()
    assert rays.shape == (240, 320, 3) and np.all(rays[..., 2] == 1.0)
    # the top ray of the image spans half the vertical field of view
    assert np.degrees(np.arctan(-(rays[0, 0, 1] - 0.5 / k.fy))) == pytest.approx(15.0)


def test_raycast_depth_matches_mj_ray(tangled: HookScene) -> None:
    cam = DepthCamera(tangled, width=W, height=H, backend="raycast")
    depth = cam.depth()
    assert depth.dtype == np.float32 and depth.shape == (H, W)
    pos, rot = cam.pose()
    geom = np.zeros(1, dtype=np.int32)
    group = np.array([1, 1, 0, 0, 0, 0], dtype=np.uint8)
    rng = np.random.default_rng(0)
    for v, u in zip(rng.integers(0, H, 40), rng.integers(0, W, 40), strict=True):
        ray = cam.intrinsics.rays()[v, u]  # optical, z = 1
        direction = rot @ ray
        dist = mujoco.mj_ray(tangled.model, tangled.data, pos, direction / np.linalg.norm(direction),
                             group, 1, -1, geom)
        z_depth = dist / np.linalg.norm(ray)  # distance along the ray -> along the optical axis
        assert depth[v, u] == pytest.approx(z_depth, abs=1e-6)


def test_empty_plate_cloud_is_flat_at_plate_height() -> None:
    scene = HookScene.build("2C", with_gripper=False)
    _park_hooks_away(scene)
    cam = DepthCamera(scene, width=W, height=H, backend="raycast")
    cloud = cam.point_cloud()
    assert cloud.points.shape == (W * H, 3) and cloud.valid.all()
    on_plate = np.all(np.abs(cloud.points[:, :2]) < 0.145, axis=1)
    assert on_plate.sum() > 0.5 * W * H
    np.testing.assert_allclose(cloud.points[on_plate, 2], PLATE_TOP_Z, atol=1e-6)
    # optical frame: z is the depth itself, camera 0.6 m above the plate
    local = cam.point_cloud(frame="camera")
    np.testing.assert_allclose(local.points[on_plate, 2], 0.6, atol=1e-6)
    np.testing.assert_array_equal(cloud.pixels, local.pixels)


def test_point_cloud_back_projects_pixels(tangled: HookScene) -> None:
    cam = DepthCamera(tangled, width=W, height=H, backend="raycast")
    depth = cam.depth()
    cloud = cam.point_cloud(depth, frame="camera", max_depth=0.59)
    assert 0 < len(cloud.points) < W * H  # hooks only: the plate is 0.6 m away
    k = cam.intrinsics.matrix()
    uvw = cloud.points @ k.T
    cols = uvw[:, 0] / uvw[:, 2] - 0.5
    rows = uvw[:, 1] / uvw[:, 2] - 0.5
    np.testing.assert_allclose(cols, cloud.pixels[:, 1], atol=1e-9)
    np.testing.assert_allclose(rows, cloud.pixels[:, 0], atol=1e-9)
    world = cam.point_cloud(depth, frame="world", max_depth=0.59).points
    transform = cam.world_from_camera()
    np.testing.assert_allclose(cloud.points @ transform[:3, :3].T + transform[:3, 3], world, atol=1e-12)
    assert np.all(world[:, 2] > PLATE_TOP_Z)


def test_gripper_hidden_from_depth() -> None:
    scene = HookScene.build("2C")
    _park_hooks_away(scene)
    m, d = scene.model, scene.data
    base = m.body("gripper/base").id
    qadr = m.jnt_qposadr[m.body_jntadr[base]]
    d.qpos[qadr: qadr + 3] = [0.0, 0.0, 0.3]  # right under the camera
    mujoco.mj_forward(m, d)
    hidden = DepthCamera(scene, width=W, height=H, backend="raycast").depth()
    shown = DepthCamera(scene, width=W, height=H, backend="raycast", hidden_groups=()).depth()
    assert np.all(hidden[H // 2 - 2: H // 2 + 2, W // 2 - 2: W // 2 + 2] == pytest.approx(0.6, abs=1e-5))
    assert shown.min() < 0.35  # the gripper is there when not masked
    assert GRIPPER_GROUP == 2


def test_errors(tangled: HookScene) -> None:
    with pytest.raises(InvalidConfigError, match=r"unknown camera 'front'; the scene has \['top', 'side'\]"):
        DepthCamera(tangled, "front")
    with pytest.raises(InvalidConfigError, match="backend must be"):
        DepthCamera(tangled, backend="vulkan")  # type: ignore[arg-type]
    cam = DepthCamera(tangled, width=W, height=H, backend="raycast")
    with pytest.raises(InvalidConfigError, match=r"depth must have shape \(60, 80\)"):
        cam.point_cloud(np.zeros((H, W + 1)))
    with pytest.raises(InvalidConfigError, match="frame must be"):
        cam.point_cloud(frame="body")  # type: ignore[arg-type]
    picture = depth_to_image(cam.depth())
    assert picture.shape == (H, W, 3) and picture.dtype == np.uint8 and picture.max() > picture.min()


_GL_SCRIPT = textwrap.dedent("""
    import json, numpy as np
    from domains.hooks.sim.camera import DepthCamera, render_rgb
    from domains.hooks.errors import RenderingUnavailableError
    from domains.hooks.sim.scene import HookScene
    from domains.hooks.sim.tangles import make_tangle
    scene = HookScene.build("3S")
    make_tangle(scene, np.random.default_rng(1))
    gl = DepthCamera(scene, backend="auto")
    if gl.backend != "gl":
        print(json.dumps({"gl": False})); raise SystemExit(0)
    a, b = gl.depth(), DepthCamera(scene, backend="raycast").depth()
    diff = np.abs(a.astype(np.float64) - b)
    rgb = render_rgb(scene, "side", 160, 120)
    print(json.dumps({"gl": True, "median": float(np.median(diff)),
                      "p999": float(np.quantile(diff, 0.999)), "finite": bool(np.isfinite(a).all()),
                      "rgb_shape": list(rgb.shape), "rgb_std": float(rgb.std())}))
""")


@pytest.mark.slow
def test_gl_depth_agrees_with_raycast() -> None:
    """Run in a fresh interpreter so that MUJOCO_GL=egl is set before MuJoCo is imported."""
    env = dict(os.environ, MUJOCO_GL="egl")
    out = subprocess.run([sys.executable, "-c", _GL_SCRIPT], env=env, capture_output=True,
                         text=True, timeout=120, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if not result["gl"]:
        pytest.skip("no EGL on this machine: the raycast backend was selected (tested above)")
    assert result["finite"]
    assert result["median"] < 1e-6  # float32 depth buffer vs float64 rays
    assert result["p999"] < 1e-4  # a few silhouette-edge pixels may differ
    assert result["rgb_shape"] == [120, 160, 3] and result["rgb_std"] > 5.0
