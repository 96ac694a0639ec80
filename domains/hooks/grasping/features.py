"""Latent scene features at a grasp: a grasp-aligned local height map.

For a grasp at ``g`` (world) whose closing axis projects onto the table plane as the unit
vector ``u`` (yaw frame: ``u``, ``v = (-u_y, u_x)``), the feature is an ``n x n`` grid of cells of
side ``extent / n`` centred on ``g``. Cell ``(r, c)`` covers
``a = (p - g) . u in [-L/2 + c L/n, -L/2 + (c+1) L/n)`` and the same along ``v`` for row ``r``,
and holds ``max z_p - g_z`` over the cloud points ``p`` in it, clipped to
``[clip_low, clip_high]``; a cell no point falls into holds ``table_z - g_z`` (the top view
sees the table wherever nothing lies on it). Flattened row-major (row = ``v`` bin), float32.

The default ``n = 16`` gives 256 features, the size of the paper's GraspNet latent, over a
0.096 m square (6 mm cells): it shows the grasped bar, how high it lies, and whether other
hooks lie next to or over the grasp. Deterministic (no randomness) and cheap (one KD-tree
query per grasp).
"""

from __future__ import annotations

import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from domains.hooks.config import FrozenConfig
from domains.hooks.sim.geometry import PLATE_TOP_Z

__all__ = ["HeightMapConfig", "HeightMapFeatures", "yaw_axes"]


class HeightMapConfig(FrozenConfig):
    """Grid size, metric extent and clipping of the grasp-aligned height map."""

    cells: int = Field(16, ge=2, le=64, description="cells per side; feature_dim = cells**2")
    extent: float = Field(0.096, gt=0.0, le=1.0, description="side of the square (m)")
    clip_low: float = Field(-0.06, lt=0.0, description="lowest relative height kept (m)")
    clip_high: float = Field(0.10, gt=0.0, description="highest relative height kept (m)")
    table_z: float = Field(PLATE_TOP_Z, description="world height of the work surface (m)")


def yaw_axes(rotation: np.ndarray) -> np.ndarray:
    """Unit xy vectors ``u`` (k, 2) of the grasps' yaw frames: the closing axis projected onto
    the table plane, or the pad axis ``y`` where the closing axis is near vertical."""
    x = rotation[:, :2, 0]  # (k, 2)
    y = rotation[:, :2, 1]
    use_y = np.linalg.norm(x, axis=1) < 1e-3
    u = np.where(use_y[:, None], y, x)
    return u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)


class HeightMapFeatures:
    """Callable feature extractor: ``features(points_world, positions, rotations) -> (k, d)``."""

    name = "heightmap"

    def __init__(self, config: HeightMapConfig | None = None) -> None:
        self.config = config or HeightMapConfig()

    @property
    def feature_dim(self) -> int:
        return self.config.cells**2

    def __call__(
        self,
        points_world: np.ndarray,
        positions: np.ndarray,
        rotations: np.ndarray,
        tree: cKDTree | None = None,
    ) -> np.ndarray:
        """Height maps for ``k`` grasps: positions (k, 3), rotations (k, 3, 3), world frame;
        ``points_world`` (N, 3) the whole cloud (table included). ``tree`` may pass a prebuilt
        ``cKDTree`` over ``points_world[:, :2]``."""
        cfg = self.config
        n, half = cfg.cells, cfg.extent / 2.0
        k = positions.shape[0]
        out = np.empty((k, n * n), dtype=np.float32)
        if k == 0:
            return out
        if tree is None:
            tree = cKDTree(points_world[:, :2]) if points_world.shape[0] else None
        u = yaw_axes(rotations)  # (k, 2)
        v = np.stack([-u[:, 1], u[:, 0]], axis=1)  # (k, 2)
        cell = cfg.extent / n
        for i in range(k):
            g = positions[i]
            grid = np.full(n * n, -np.inf)
            if tree is not None:
                idx = np.asarray(tree.query_ball_point(g[:2], r=half * np.sqrt(2.0)), dtype=np.int64)
                if idx.size:
                    rel = points_world[idx] - g  # (m, 3)
                    a = rel[:, :2] @ u[i]
                    b = rel[:, :2] @ v[i]
                    col = np.floor((a + half) / cell).astype(np.int64)
                    row = np.floor((b + half) / cell).astype(np.int64)
                    inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
                    np.maximum.at(grid, row[inside] * n + col[inside], rel[inside, 2])
            grid[np.isneginf(grid)] = cfg.table_z - g[2]
            out[i] = np.clip(grid, cfg.clip_low, cfg.clip_high)
        return out
