"""Synthetic top-view point clouds for the grasping tests: boxes on a plate seen by a pinhole
camera looking straight down (exact ray casting, no simulator)."""

from __future__ import annotations

import numpy as np


def look_down_pose(height: float = 0.6) -> np.ndarray:
    """World from camera (4, 4): camera at (0, 0, height), optical axis (camera +z) = world -z,
    camera x = world x, camera y = world -y (OpenCV-style camera frame)."""
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = (0.0, 0.0, height)
    return pose


def render_boxes(
    boxes: list[tuple[tuple[float, float, float], tuple[float, float, float], float]],
    *,
    width: int = 160,
    height: int = 120,
    fovy_deg: float = 30.0,
    cam_height: float = 0.6,
    plate_z: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Cloud (N, 3) in the camera frame and the camera pose, for boxes given as
    ``(centre, half_size, yaw)`` lying on the plane ``z = plate_z``."""
    pose = look_down_pose(cam_height)
    f = (height / 2.0) / np.tan(np.deg2rad(fovy_deg) / 2.0)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    dirs_c = np.stack([(u - width / 2.0) / f, (v - height / 2.0) / f, np.ones_like(u)], axis=-1).reshape(-1, 3)
    dirs_w = dirs_c @ pose[:3, :3].T  # (P, 3)
    origin = pose[:3, 3]
    t_best = (plate_z - origin[2]) / dirs_w[:, 2]  # the plate
    for centre, half, yaw in boxes:
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        o = (origin - np.asarray(centre)) @ rot  # ray origin in the box frame
        d = dirs_w @ rot
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-np.asarray(half) - o) / d
            t2 = (np.asarray(half) - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmin > 0)
        t_best = np.where(hit & (tmin < t_best), tmin, t_best)
    pts_w = origin + t_best[:, None] * dirs_w
    pts_c = (pts_w - origin) @ pose[:3, :3]
    return pts_c, pose


def bar_scene(yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A 14 mm square bar, 0.1 m long, lying on the plate at the origin, turned by ``yaw``."""
    return render_boxes([((0.0, 0.0, 0.007), (0.05, 0.007, 0.007), yaw)])


def small_feature_generator():
    """A user-defined TAG generator for the collection tests: the antipodal one with an 8 x 8
    height map and its own name (any object with name, feature_dim, generate would do)."""
    from domains.hooks.grasping import AntipodalConfig, AntipodalGenerator, HeightMapConfig

    gen = AntipodalGenerator(AntipodalConfig(features=HeightMapConfig(cells=8)))
    gen.name = "antipodal-8x8"
    return gen
