"""The antipodal generator on synthetic top-view clouds (exact ray casting, no simulator)."""

from __future__ import annotations

import numpy as np
import pytest
from grasping_scenes import bar_scene, render_boxes

from affordance.errors import ShapeError
from domains.hooks.grasping import AntipodalConfig, AntipodalGenerator
from domains.hooks.grasping.antipodal import _rotation_angle
from domains.hooks.grasping.cloud import edge_normals, transform_points

HI_RES = dict(width=320, height=240)


@pytest.mark.parametrize("yaw", [0.0, 0.5, 1.3])
def test_bar_grasps_are_across_the_bar_on_opposite_side_faces(yaw):
    cloud, pose = render_boxes([((0.0, 0.0, 0.007), (0.05, 0.007, 0.007), yaw)], **HI_RES)
    gen = AntipodalGenerator()
    gs, stats = gen.generate_with_stats(cloud, pose, k=10, rng=np.random.default_rng(0))
    assert len(gs) >= 5, stats
    along = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    across = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    closing = gs.rotation_world[:, :, 0]
    approach = gs.rotation_world[:, :, 2]
    # within the friction cone (20 deg) of the true face normal, plus pixel quantisation
    assert np.all(np.abs(closing @ along) < np.sin(np.deg2rad(22.0)))
    assert np.median(np.abs(closing @ along)) < np.sin(np.deg2rad(10.0))
    assert np.all(approach[:, 2] < -np.cos(np.deg2rad(45.0)))
    lateral = gs.contacts_world @ across  # (k, 2) contact offsets across the bar
    assert np.all(lateral[:, 0] * lateral[:, 1] < 0.0), "contacts on the same face"
    assert np.all((np.abs(lateral) > 0.004) & (np.abs(lateral) < 0.0085))
    assert np.all(np.abs(gs.contacts_world[:, :, 2] - 0.007) < 1e-9)  # half-way down the side faces
    assert np.all((gs.width > 0.011) & (gs.width < 0.0155))
    assert np.all(np.abs(gs.position_world @ along) < 0.05)
    # the pads (half-length 18.5 mm along the approach) clear the plate
    fz = gen.config.gripper.pad_half_size[2]
    assert np.all(gs.position_world[:, 2] + fz * approach[:, 2] > 0.0)
    assert np.all(np.diff(gs.score) <= 0.0)


def test_without_depth_edge_normals_no_pair_is_antipodal():
    """docs/reference.md, *Grasping measured here*: PCA normals of a top view point up; the edges make the pairs."""
    cloud, pose = bar_scene(0.3)
    no_edges = AntipodalGenerator(AntipodalConfig(edge_drop=1.0))
    gs, stats = no_edges.generate_with_stats(cloud, pose)
    assert len(gs) == 0 and stats.n_antipodal == 0
    assert len(AntipodalGenerator().generate(cloud, pose)) > 0


def test_edge_normals_point_outward_horizontally():
    cloud, pose = render_boxes([((0.0, 0.0, 0.007), (0.05, 0.007, 0.007), 0.0)], **HI_RES)
    pw = transform_points(pose, cloud)
    obj = pw[pw[:, 2] > 0.002]
    info = edge_normals(obj, pw)
    side = info.is_edge & (np.abs(obj[:, 0]) < 0.04)  # long faces, away from the bar ends
    assert side.sum() > 20
    np.testing.assert_allclose(info.normal[side, 2], 0.0)
    outward = np.sign(obj[side, 1])
    assert np.all(info.normal[side, 1] * outward > 0.95)
    np.testing.assert_allclose(info.face_drop[side], 0.014, atol=1e-6)


def test_never_closes_on_two_bars_at_once():
    # two 10 mm bars 5 mm apart: both together (25 mm) would fit the stroke
    boxes = [((0.0, -0.0075, 0.005), (0.05, 0.005, 0.005), 0.0), ((0.0, 0.0075, 0.005), (0.05, 0.005, 0.005), 0.0)]
    cloud, pose = render_boxes(boxes, **HI_RES)
    without_gap_test = AntipodalGenerator(AntipodalConfig(gap_tolerance=1.0)).generate(cloud, pose, k=10)
    assert len(without_gap_test) > 0 and np.all(without_gap_test.width > 0.02)
    gs = AntipodalGenerator().generate(cloud, pose, k=10)
    assert np.all(gs.width < 0.012)


def test_fingers_do_not_collide_with_a_neighbour():
    # a tall block 10 mm beside the bar: a finger on that side would hit it
    boxes = [((0.0, 0.0, 0.007), (0.05, 0.007, 0.007), 0.0), ((0.0, 0.02, 0.02), (0.05, 0.006, 0.02), 0.0)]
    cloud, pose = render_boxes(boxes, **HI_RES)
    gen = AntipodalGenerator()
    gs = gen.generate(cloud, pose, k=10)
    pw = transform_points(pose, cloud)
    fx, fy, fz = gen.config.gripper.pad_half_size
    for i in range(len(gs)):
        q = (pw - gs.position_world[i]) @ gs.rotation_world[i]
        inner = gs.width[i] / 2.0 + gen.config.gripper.open_clearance
        in_finger = (np.abs(q[:, 0]) > inner) & (np.abs(q[:, 0]) < inner + 2 * fx) & (np.abs(q[:, 1]) < fy) & (np.abs(q[:, 2]) < fz)
        assert not in_finger.any()


def test_grasps_are_deduplicated_and_deterministic():
    cloud, pose = bar_scene(0.2)
    gen = AntipodalGenerator()
    a = gen.generate(cloud, pose, k=10, rng=np.random.default_rng(5))
    b = gen.generate(cloud, pose, k=10, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a.position_world, b.position_world)
    cfg = gen.config
    for i in range(len(a)):
        for j in range(i):
            near = np.linalg.norm(a.position_world[i] - a.position_world[j]) <= cfg.nms_distance
            same = _rotation_angle(a.rotation_world[i], a.rotation_world[j:j + 1])[0] <= np.deg2rad(cfg.nms_angle_deg)
            assert not (near and same)


def test_degenerate_clouds():
    gen = AntipodalGenerator()
    table_only, pose = render_boxes([])
    assert len(gen.generate(table_only, pose)) == 0
    assert len(gen.generate(np.zeros((0, 3)), pose)) == 0
    with pytest.raises(ShapeError, match=r"cloud must be \(N, 3\)"):
        gen.generate(np.zeros((4, 2)), pose)
    with pytest.raises(ShapeError, match="k must be >= 0"):
        gen.generate(table_only, pose, k=-1)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_candidates_equal_the_recorded_reference(seed):
    """The generator's output on fixed scenes equals the one recorded before its stages were
    split into functions (seeds 1 and 3 have more antipodal pairs than max_pairs: the random
    subsampling is covered): the same grasps, in the same order, to a few ulps. Bit for bit
    held with the libraries of the recording; a later numpy (2.4.6) moved one score of seed 0
    by 1 ulp (1.1e-16), and a refactoring error would move far more, or reorder the grasps."""
    from antipodal_reference import REFERENCE, generate

    ref = np.load(REFERENCE)
    got = generate(seed)
    for name, value in got.items():
        want = ref[f"{seed}_{name}"]
        assert value.shape == want.shape and value.dtype == want.dtype, name
        rtol = 1e-6 if value.dtype == np.float32 else 1e-12
        np.testing.assert_allclose(value, want, rtol=rtol, atol=0.0, err_msg=name)
