"""Point-cloud processing for grasping on a top view: frames, table removal, normals, depth edges.

A camera looking down sees the tops of the hooks and almost none of their side faces, so k-NN
PCA normals nearly all point up and antipodal pairs almost never exist (docs/reference.md,
*Grasping measured here*). :func:`edge_normals` restores the missing faces: a point with an xy-neighbour more
than ``drop`` lower (another hook's top or the table) sits on the upper rim of an unobserved
side face, whose outward normal is horizontal and points towards the lower neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from affordance.errors import NonFiniteError, ShapeError

__all__ = [
    "EdgeInfo",
    "check_cloud",
    "edge_normals",
    "estimate_normals",
    "transform_points",
    "voxel_downsample",
]


def check_cloud(points: np.ndarray, name: str = "cloud") -> np.ndarray:
    """``points`` as a finite (N, 3) float64 array; raises ShapeError / NonFiniteError."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ShapeError(f"{name} must be (N, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise NonFiniteError(f"{name} holds NaN or infinity; drop invalid pixels first")
    return pts


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply the (4, 4) transform ``pose`` to ``points`` (N, 3): ``R p + t``."""
    return points @ pose[:3, :3].T + pose[:3, 3]  # (N, 3)


def voxel_downsample(points: np.ndarray, size: float) -> np.ndarray:
    """Indices (sorted) of one point per occupied ``size``-metre voxel: the lowest index in
    each voxel, so the choice is deterministic and independent of any random state."""
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    keys = np.floor(points / size).astype(np.int64)  # (N, 3)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def estimate_normals(points: np.ndarray, viewpoint: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals (N, 3) by k-NN PCA, oriented towards ``viewpoint`` (3,).

    For each point the normal is the eigenvector of the smallest eigenvalue of the covariance
    ``C = 1/k sum_j (p_j - pbar)(p_j - pbar)^T`` of its ``k`` nearest neighbours (itself
    included), flipped so that ``n . (viewpoint - p) >= 0``.
    """
    n = points.shape[0]
    if n == 0:
        return np.zeros((0, 3))
    kk = min(k, n)
    _, idx = cKDTree(points).query(points, k=kk)
    idx = np.asarray(idx).reshape(n, kk)
    nb = points[idx]  # (N, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / kk  # (N, 3, 3)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]  # (N, 3), smallest eigenvalue first
    flip = np.einsum("ni,ni->n", normals, viewpoint - points) < 0.0
    normals[flip] *= -1.0
    return normals


@dataclass(frozen=True)
class EdgeInfo:
    """Depth-edge analysis of the object points.

    ``is_edge`` (n,) bool; ``normal`` (n, 3): horizontal outward unit normal at edge points
    (zero elsewhere); ``face_drop`` (n,): height of the unobserved face below the point, the
    drop to the highest lower neighbour (zero elsewhere), metres.
    """

    is_edge: np.ndarray
    normal: np.ndarray
    face_drop: np.ndarray


def edge_normals(
    object_points: np.ndarray,
    all_points: np.ndarray,
    *,
    radius: float = 0.004,
    drop: float = 0.004,
    detect_radius: float | None = None,
    max_neighbours: int = 32,
) -> EdgeInfo:
    """Find depth-edge points and give them horizontal outward normals.

    A point ``p`` of ``object_points`` (n, 3, world frame, z up) is an edge point when some
    point ``q`` of ``all_points`` (m, 3; table included) lies within ``detect_radius`` of it in
    xy and ``q_z < p_z - drop`` (default ``1.5 x`` the median xy spacing of the cloud, so only
    the outermost ring of pixels is an edge and the contact width is not underestimated). Its normal is the horizontal direction from the centroid of the other
    (not lower) neighbours to the centroid of the lower ones,
    ``n = normalise_xy(mean(q_lower) - mean(q_other))``: on a straight rim this is the rim's
    outward normal to within the pixel quantisation. Points whose lower neighbours surround them
    evenly (the centroid difference is under a quarter of ``radius``) are not edges.
    """
    n = object_points.shape[0]
    is_edge = np.zeros(n, dtype=bool)
    normal = np.zeros((n, 3))
    face_drop = np.zeros(n)
    if n == 0 or all_points.shape[0] == 0:
        return EdgeInfo(is_edge, normal, face_drop)
    tree = cKDTree(all_points[:, :2])
    kk = min(max_neighbours, all_points.shape[0])
    dist, idx = tree.query(object_points[:, :2], k=kk, distance_upper_bound=radius)
    dist = np.asarray(dist).reshape(n, kk)
    idx = np.asarray(idx).reshape(n, kk)
    valid = np.isfinite(dist)  # (n, k); missing neighbours have dist = inf, idx = m
    safe = np.where(valid, idx, 0)
    nb = all_points[safe]  # (n, k, 3)
    dz = nb[:, :, 2] - object_points[:, None, 2]  # (n, k)
    lower = valid & (dz < -drop)
    if detect_radius is None:
        spacing = dist[:, 1][np.isfinite(dist[:, 1])] if kk > 1 else np.zeros(0)
        detect_radius = 1.5 * float(np.median(spacing)) if spacing.size else radius
    near_lower = np.any(lower & (dist <= detect_radius), axis=1)
    other = valid & ~lower
    n_low = lower.sum(axis=1)
    n_other = other.sum(axis=1)
    mean_low = (nb[:, :, :2] * lower[:, :, None]).sum(axis=1) / np.maximum(n_low, 1)[:, None]
    mean_other = (nb[:, :, :2] * other[:, :, None]).sum(axis=1) / np.maximum(n_other, 1)[:, None]
    diff = mean_low - mean_other  # (n, 2)
    length = np.linalg.norm(diff, axis=1)
    ok = near_lower & (n_other > 0) & (length > 0.25 * radius)
    is_edge[ok] = True
    normal[ok, :2] = diff[ok] / length[ok, None]
    highest_lower = np.where(lower, nb[:, :, 2], -np.inf).max(axis=1)  # (n,)
    face_drop[ok] = object_points[ok, 2] - highest_lower[ok]
    return EdgeInfo(is_edge, normal, face_drop)
