"""Depth camera and point clouds of the hook scene, with a no-OpenGL fallback.

Pinhole model of a MuJoCo camera with vertical field of view ``fovy`` and an image of
``W x H`` pixels (square pixels, principal point at the image centre)::

    f = (H / 2) / tan(fovy / 2)
    pixel (row v, column u) centre -> optical-frame ray (x, y, z) = ((u + 0.5 - W/2) / f,
                                                               (v + 0.5 - H/2) / f, 1)

The *optical* camera frame (returned by ``point_cloud(frame="camera")``) is the computer-vision
convention: x right, y down, z forward along the view. MuJoCo's own camera frame has x right,
y up and looks along -z; ``R_world_optical = R_world_mujoco @ diag(1, -1, -1)``. Depth is metric
*z-depth* (distance along the optical axis), so a pixel's point is ``depth * ray``.

Backends: ``"gl"`` renders depth with ``mujoco.Renderer`` (headless: ``MUJOCO_GL=egl``, which
this module sets as the default when no display is present and MuJoCo has not been imported
yet); ``"raycast"`` casts one ``mj_multiRay`` ray per pixel and needs no OpenGL. ``"auto"``
uses GL and falls back to raycasting when a GL context cannot be created. Both backends hide the
geom groups in ``hidden_groups`` (the gripper's by default) and agree to float32 precision.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from typing import Literal

if "DISPLAY" not in os.environ and "WAYLAND_DISPLAY" not in os.environ:
    os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from domains.hooks.errors import InvalidConfigError, RenderingUnavailableError
from domains.hooks.sim.geometry import GRIPPER_GROUP
from domains.hooks.sim.scene import TOP_CAMERA, HookScene

__all__ = [
    "OPTICAL_FROM_MUJOCO",
    "CameraIntrinsics",
    "DepthCamera",
    "PointCloud",
    "depth_to_image",
    "render_rgb",
]

Backend = Literal["auto", "gl", "raycast"]
Frame = Literal["world", "camera"]

OPTICAL_FROM_MUJOCO = np.diag([1.0, -1.0, -1.0])
"""Maps MuJoCo camera-frame axes (x right, y up, -z forward) to optical axes (x right,
y down, z forward); ``R_world_optical = R_world_mujoco @ OPTICAL_FROM_MUJOCO``."""

_N_GROUPS = 6


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels: focal lengths ``fx = fy`` and principal point
    ``(cx, cy)`` (pixel-edge coordinates: pixel centres are at integer + 0.5)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fovy(cls, fovy_deg: float, width: int, height: int) -> CameraIntrinsics:
        f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
        return cls(width, height, f, f, width / 2.0, height / 2.0)

    def matrix(self) -> np.ndarray:
        """The 3 x 3 matrix K mapping optical rays to homogeneous pixel-edge coordinates."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rays(self) -> np.ndarray:
        """Optical-frame rays with z = 1 through every pixel centre: (H, W, 3)."""
        u = (np.arange(self.width) + 0.5 - self.cx) / self.fx  # (W,)
        v = (np.arange(self.height) + 0.5 - self.cy) / self.fy  # (H,)
        uu, vv = np.meshgrid(u, v)  # (H, W)
        return np.stack([uu, vv, np.ones_like(uu)], axis=-1)


@dataclass(frozen=True)
class PointCloud:
    """Points of the valid pixels: ``points`` (N, 3) in ``frame``, ``pixels`` (N, 2) their
    (row, column), ``valid`` (H, W) the mask they came from."""

    points: np.ndarray
    pixels: np.ndarray
    valid: np.ndarray
    frame: str


def _group_mask(hidden_groups: tuple[int, ...]) -> np.ndarray:
    mask = np.asarray(mujoco.MjvOption().geomgroup, dtype=np.uint8).copy()  # (6,)
    for group in hidden_groups:
        if not 0 <= group < _N_GROUPS:
            raise InvalidConfigError(f"geom group {group} out of range 0..{_N_GROUPS - 1}")
        mask[group] = 0
    return mask


def _make_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
        raise InvalidConfigError(
            f"image {width}x{height} exceeds the offscreen buffer "
            f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}; raise SceneConfig's "
            "camera_width / camera_height_px so build_spec sizes the buffer")
    try:
        with warnings.catch_warnings():  # GLFW warns on stderr before failing without a display
            warnings.simplefilter("ignore")
            return mujoco.Renderer(model, height=height, width=width)
    except Exception as err:  # GL missing: mujoco raises FatalError, RuntimeError, ImportError...
        raise RenderingUnavailableError(
            f"could not create an OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}): "
            f"{err}; set MUJOCO_GL=egl before importing mujoco, or use backend='raycast'"
        ) from err


class DepthCamera:
    """Metric depth images and point clouds from a named camera of a :class:`HookScene`.

    ``width`` / ``height`` default to the scene config's camera resolution. ``backend``
    ``"auto"`` (GL, else raycast), ``"gl"`` or ``"raycast"``; the one in use is ``.backend``.
    """

    def __init__(self, scene: HookScene, camera: str = TOP_CAMERA, width: int | None = None,
                 height: int | None = None, *, backend: Backend = "auto",
                 hidden_groups: tuple[int, ...] = (GRIPPER_GROUP,)) -> None:
        self.scene = scene
        model = scene.model
        self.camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.camera_id < 0:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise InvalidConfigError(f"unknown camera {camera!r}; the scene has {names}")
        self.camera = camera
        width = scene.scene_config.camera_width if width is None else width
        height = scene.scene_config.camera_height_px if height is None else height
        if width < 1 or height < 1:
            raise InvalidConfigError(f"image size must be positive, got {width}x{height}")
        self.intrinsics = CameraIntrinsics.from_fovy(float(model.cam_fovy[self.camera_id]),
                                                     width, height)
        self.hidden_groups = tuple(hidden_groups)
        self._geomgroup = _group_mask(self.hidden_groups)
        self._rays = self.intrinsics.rays()  # (H, W, 3) optical frame, z = 1
        self._renderer: mujoco.Renderer | None = None
        if backend not in ("auto", "gl", "raycast"):
            raise InvalidConfigError(f"backend must be 'auto', 'gl' or 'raycast', got {backend!r}")
        if backend in ("auto", "gl"):
            try:
                self._renderer = _make_renderer(model, width, height)
            except RenderingUnavailableError:
                if backend == "gl":
                    raise
        self.backend: str = "gl" if self._renderer is not None else "raycast"
        if self._renderer is not None:
            self._option = mujoco.MjvOption()
            self._option.geomgroup[:] = self._geomgroup
            self._option.sitegroup[:] = 0
            self._renderer.enable_depth_rendering()

    # -- pose -------------------------------------------------------------------------------
    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera position (3,) and optical-frame rotation R_world_optical (3, 3), from the
        last forward pass."""
        d = self.scene.data
        rot = d.cam_xmat[self.camera_id].reshape(3, 3) @ OPTICAL_FROM_MUJOCO
        return d.cam_xpos[self.camera_id].copy(), rot

    def world_from_camera(self) -> np.ndarray:
        """Homogeneous 4 x 4 transform from optical camera coordinates to world."""
        pos, rot = self.pose()
        out = np.eye(4)
        out[:3, :3] = rot
        out[:3, 3] = pos
        return out

    # -- depth ------------------------------------------------------------------------------
    def depth(self) -> np.ndarray:
        """Metric z-depth image (H, W) float32; ``inf`` where nothing is hit."""
        if self._renderer is not None:
            self._renderer.update_scene(self.scene.data, camera=self.camera_id,
                                        scene_option=self._option)
            depth = np.asarray(self._renderer.render(), dtype=np.float32).copy()
            extent = self.scene.model.stat.extent
            far = self.scene.model.vis.map.zfar * extent
            depth[depth >= far * (1.0 - 1e-6)] = np.inf
            return depth
        return self._raycast_depth()

    def _raycast_depth(self) -> np.ndarray:
        m, d = self.scene.model, self.scene.data
        pos, rot = self.pose()
        h, w = self.intrinsics.height, self.intrinsics.width
        # world directions with unit optical z: the hit parameter is the z-depth itself
        vec = (self._rays.reshape(-1, 3) @ rot.T).reshape(-1)  # (H*W*3,)
        geomid = np.empty(h * w, dtype=np.int32)
        dist = np.empty(h * w, dtype=np.float64)
        mujoco.mj_multiRay(m, d, pos, vec, self._geomgroup, 1, -1, geomid, dist, None,
                           h * w, mujoco.mjMAXVAL)
        dist[geomid < 0] = np.inf
        return dist.reshape(h, w).astype(np.float32)

    # -- point cloud ------------------------------------------------------------------------
    def point_cloud(self, depth: np.ndarray | None = None, frame: Frame = "world", *,
                    max_depth: float | None = None) -> PointCloud:
        """Back-project ``depth`` (default: a new :meth:`depth`) to points.

        p_optical = depth(v, u) * ray(v, u); p_world = R_world_optical p_optical + t.
        Pixels with non-finite depth (or beyond ``max_depth``) are dropped.
        """
        if frame not in ("world", "camera"):
            raise InvalidConfigError(f"frame must be 'world' or 'camera', got {frame!r}")
        depth = self.depth() if depth is None else np.asarray(depth)
        shape = (self.intrinsics.height, self.intrinsics.width)
        if depth.shape != shape:
            raise InvalidConfigError(f"depth must have shape {shape}, got {depth.shape}")
        valid = np.isfinite(depth) & (depth > 0)
        if max_depth is not None:
            valid &= depth <= max_depth
        pixels = np.argwhere(valid)  # (N, 2) row, column
        points = self._rays[valid] * depth[valid].astype(np.float64)[:, None]  # (N, 3)
        if frame == "world":
            pos, rot = self.pose()
            points = points @ rot.T + pos
        return PointCloud(points=points, pixels=pixels, valid=valid, frame=frame)

    def close(self) -> None:
        """Free the GL context (if any)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> DepthCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def render_rgb(scene: HookScene, camera: str = TOP_CAMERA, width: int | None = None,
               height: int | None = None, *, hidden_groups: tuple[int, ...] = ()) -> np.ndarray:
    """A colour picture (H, W, 3) uint8 from ``camera``. Needs OpenGL: raises
    :class:`RenderingUnavailableError` without it (:func:`depth_to_image` of a raycast depth
    image is the GL-free picture)."""
    width = scene.scene_config.camera_width if width is None else width
    height = scene.scene_config.camera_height_px if height is None else height
    renderer = _make_renderer(scene.model, width, height)
    try:
        option = mujoco.MjvOption()
        option.geomgroup[:] = _group_mask(hidden_groups)
        renderer.update_scene(scene.data, camera=camera, scene_option=option)
        return np.asarray(renderer.render(), dtype=np.uint8).copy()
    finally:
        renderer.close()


def depth_to_image(depth: np.ndarray, near: float | None = None,
                   far: float | None = None) -> np.ndarray:
    """Shade a depth image for viewing: near is bright, far dark; (H, W, 3) uint8.
    ``near`` / ``far`` default to the finite depth range."""
    finite = np.isfinite(depth)
    if not np.any(finite):
        return np.zeros((*depth.shape, 3), dtype=np.uint8)
    lo = float(depth[finite].min()) if near is None else near
    hi = float(depth[finite].max()) if far is None else far
    scaled = np.clip((hi - np.where(finite, depth, hi)) / max(hi - lo, 1e-9), 0.0, 1.0)
    grey = (40 + 215 * scaled).astype(np.uint8)
    grey[~finite] = 0
    return np.repeat(grey[..., None], 3, axis=-1)
