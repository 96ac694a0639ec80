"""The grasp-aligned height-map feature: size, determinism, and that it carries scene context."""

from __future__ import annotations

import numpy as np
from grasping_scenes import render_boxes

from domains.hooks.grasping import AntipodalGenerator, HeightMapConfig, HeightMapFeatures
from domains.hooks.grasping.cloud import transform_points
from domains.hooks.grasping.features import DEFAULT_FEATURES

HI_RES = dict(width=320, height=240)
BAR = ((0.0, 0.0, 0.007), (0.05, 0.007, 0.007), 0.0)
NEIGHBOUR = ((0.0, 0.03, 0.007), (0.05, 0.007, 0.007), 0.0)  # a parallel bar 30 mm away


def _top_down(yaw: float) -> np.ndarray:
    """Grasp rotation: closing axis at ``yaw`` in the plane, approach straight down."""
    x = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([x, np.cross(z, x), z], axis=1)[None]


def _world_cloud(boxes):
    cloud, pose = render_boxes(boxes, **HI_RES)
    return transform_points(pose, cloud)


def test_shape_dtype_determinism_and_empty_cells():
    feat = HeightMapFeatures()
    assert feat.feature_dim == 256
    pw = _world_cloud([BAR])
    pos = np.array([[0.0, 0.0, 0.0195]])
    a = feat(pw, pos, _top_down(np.pi / 2))
    assert a.shape == (1, 256) and a.dtype == np.float32
    np.testing.assert_array_equal(a, feat(pw, pos, _top_down(np.pi / 2)))
    grid = a.reshape(16, 16)
    # closing axis along world y: the bar (along world x) runs along the rows' v axis
    np.testing.assert_allclose(grid[:, 7], 0.014 - 0.0195, atol=1e-6)  # the bar's top
    np.testing.assert_allclose(grid[:, 0], 0.0 - 0.0195, atol=1e-6)  # the plate
    assert HeightMapFeatures(HeightMapConfig(cells=8)).feature_dim == 64
    assert feat(pw, np.zeros((0, 3)), np.zeros((0, 3, 3))).shape == (0, 256)


def test_feature_distinguishes_a_grasp_next_to_another_object():
    feat = HeightMapFeatures()
    pos = np.array([[0.0, 0.0, 0.0195]])
    rot = _top_down(np.pi / 2)
    alone = feat(_world_cloud([BAR]), pos, rot)[0].reshape(16, 16)
    beside = feat(_world_cloud([BAR, NEIGHBOUR]), pos, rot)[0].reshape(16, 16)
    changed = np.abs(beside - alone) > 0.005
    assert changed.sum() >= 16  # a whole column of cells shows the neighbour's top
    assert not changed[:, 5:11].any()  # the grasped bar's own cells are the same
    # and through the generator: the best grasps' features differ the same way
    gen = AntipodalGenerator()
    c1, p1 = render_boxes([BAR], **HI_RES)
    c2, p2 = render_boxes([BAR, NEIGHBOUR], **HI_RES)
    f1 = gen.generate(c1, p1, k=5).features
    f2 = gen.generate(c2, p2, k=5).features
    cells_at_bar_height = [(f > -0.015).sum(axis=1) for f in (f1, f2)]
    assert cells_at_bar_height[1].min() >= cells_at_bar_height[0].max() + 10


def test_feature_follows_the_grasp_yaw():
    feat = HeightMapFeatures()
    pos = np.array([[0.0, 0.0, 0.0195]])
    a = feat(_world_cloud([BAR, NEIGHBOUR]), pos, _top_down(np.pi / 2))
    turned = [((0.0, 0.0, 0.007), (0.05, 0.007, 0.007), np.pi / 2), ((-0.03, 0.0, 0.007), (0.05, 0.007, 0.007), np.pi / 2)]
    b = feat(_world_cloud(turned), pos, _top_down(np.pi))
    assert np.mean(np.abs(a - b) < 0.002) > 0.9


FAR_NEIGHBOUR = ((0.0, 0.08, 0.007), (0.05, 0.007, 0.007), 0.0)  # a parallel bar 80 mm away


def test_the_context_map_sees_a_hook_beyond_the_local_map_and_leaves_the_local_part_alone():
    local = HeightMapFeatures()
    both = HeightMapFeatures(DEFAULT_FEATURES)
    assert both.feature_dim == 512 and DEFAULT_FEATURES.grids == ((16, 0.096), (16, 0.24))
    pos, rot = np.array([[0.0, 0.0, 0.0195]]), _top_down(np.pi / 2)
    alone, beside = (both(_world_cloud(boxes), pos, rot)[0] for boxes in ([BAR], [BAR, FAR_NEIGHBOUR]))
    # the local part is the single map's, bit for bit, and does not reach 80 mm
    np.testing.assert_array_equal(alone[:256], local(_world_cloud([BAR]), pos, rot)[0])
    np.testing.assert_array_equal(beside[:256], alone[:256])
    # the context (15 mm cells over 0.24 m) shows the far bar in the columns at a = +80 mm: for this
    # yaw the closing axis u is world +y, and column c covers a in [-0.12 + 0.015 c, -0.12 + 0.015 (c + 1))
    changed = np.abs(beside[256:] - alone[256:]).reshape(16, 16) > 0.005
    assert changed.sum() >= 4
    cols = np.flatnonzero(changed.any(axis=0))
    centre = (0.08 + 0.12) / 0.015
    assert np.all(np.abs(cols + 0.5 - centre) <= 1.0)
    # the generator's default carries both maps; its first 256 features are the local map's
    grasps = AntipodalGenerator().generate(*render_boxes([BAR, FAR_NEIGHBOUR], **HI_RES), k=3)
    assert grasps.features.shape[1] == 512
    cloud = _world_cloud([BAR, FAR_NEIGHBOUR])
    np.testing.assert_array_equal(grasps.features[:, :256],
                                  local(cloud, grasps.position_world, grasps.rotation_world))
