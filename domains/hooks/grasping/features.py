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
hooks lie next to or over the grasp.

An optional second map, the *context* (``context_cells > 0``), is built the same way around the
same centre and axes over a wider square (``context_extent``, e.g. 0.24 m: the whole tangle of
three C-hooks, which spans about 0.1-0.2 m). Its cells follow the local map's in the feature
vector: ``[local (n*n), context (m*m)]``. A single local map cannot see a hook lying 5-12 cm from
the grasp that will snag on the lift; the context can (what it buys on held-out scenes is
measured in docs/results/signal.md, "A wider view"). ``HeightMapConfig()`` alone has no context (the format of datasets
recorded before the context existed); the TAG generator's default turns it on.

Deterministic (no randomness) and cheap (one KD-tree query per grasp).
"""

from __future__ import annotations

import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from domains.hooks.config import FrozenConfig
from domains.hooks.sim.geometry import PLATE_TOP_Z

__all__ = ["DEFAULT_FEATURES", "HeightMapConfig", "HeightMapFeatures", "yaw_axes"]


class HeightMapConfig(FrozenConfig):
    """Grid size, metric extent and clipping of the grasp-aligned height map."""

    cells: int = Field(16, ge=2, le=64, description="cells per side of the local map")
    extent: float = Field(0.096, gt=0.0, le=1.0, description="side of the square (m)")
    clip_low: float = Field(-0.06, lt=0.0, description="lowest relative height kept (m)")
    clip_high: float = Field(0.10, gt=0.0, description="highest relative height kept (m)")
    table_z: float = Field(PLATE_TOP_Z, description="world height of the work surface (m)")
    context_cells: int = Field(0, ge=0, le=64, description="cells per side of the wider context map; 0 = none")
    context_extent: float = Field(0.24, gt=0.0, le=1.0, description="side of the context square (m)")

    @property
    def grids(self) -> tuple[tuple[int, float], ...]:
        """The (cells, extent) of every map in feature order: the local map, then the context."""
        local = ((self.cells, self.extent),)
        return (*local, (self.context_cells, self.context_extent)) if self.context_cells else local

    @property
    def feature_dim(self) -> int:
        return sum(n * n for n, _ in self.grids)


DEFAULT_FEATURES = HeightMapConfig(context_cells=16, context_extent=0.24)
"""The TAG generator's default: the 16 x 16 local map over 0.096 m and a 16 x 16 context over
0.24 m (512 features)."""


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
        return self.config.feature_dim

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
        k = positions.shape[0]
        out = np.empty((k, cfg.feature_dim), dtype=np.float32)
        if k == 0:
            return out
        if tree is None:
            tree = cKDTree(points_world[:, :2]) if points_world.shape[0] else None
        u = yaw_axes(rotations)  # (k, 2)
        v = np.stack([-u[:, 1], u[:, 0]], axis=1)  # (k, 2)
        reach = max(extent for _, extent in cfg.grids) / 2.0 * np.sqrt(2.0)
        for i in range(k):
            g = positions[i]
            rel = np.zeros((0, 3))
            if tree is not None:
                idx = np.asarray(tree.query_ball_point(g[:2], r=reach), dtype=np.int64)
                rel = points_world[idx] - g  # (m, 3)
            a, b = rel[:, :2] @ u[i], rel[:, :2] @ v[i]
            start = 0
            for n, extent in cfg.grids:
                half, cell = extent / 2.0, extent / n
                grid = np.full(n * n, -np.inf)
                col = np.floor((a + half) / cell).astype(np.int64)
                row = np.floor((b + half) / cell).astype(np.int64)
                inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
                np.maximum.at(grid, row[inside] * n + col[inside], rel[inside, 2])
                grid[np.isneginf(grid)] = cfg.table_z - g[2]
                out[i, start:start + n * n] = np.clip(grid, cfg.clip_low, cfg.clip_high)
                start += n * n
        return out
