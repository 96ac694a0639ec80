"""The TAG generator protocol: the conformance check passes the default generator and catches
each kind of broken generator; the grasp containers validate what they hold."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from grasping_scenes import bar_scene

from affordance.errors import CheckFailedError, NonFiniteError, ShapeError
from domains.hooks.grasping import (
    AntipodalGenerator,
    GraspSet,
    TAGGenerator,
    as_pose_matrix,
    check_tag_generator,
)


@pytest.fixture(scope="module")
def scene():
    return bar_scene(0.4)


def test_default_generator_conforms(scene):
    cloud, pose = scene
    gen = AntipodalGenerator()
    assert isinstance(gen, TAGGenerator)
    out = check_tag_generator(gen, cloud, pose, k=5)
    assert 1 <= len(out) <= 5
    assert out.features.shape == (len(out), 512)


class _Wrapped:
    """A generator that post-processes the antipodal one's output (to break it on purpose)."""

    name = "wrapped"
    feature_dim = 512

    def __init__(self, edit):
        self.inner = AntipodalGenerator()
        self.edit = edit
        self.calls = 0

    def generate(self, cloud, camera_pose, *, k=10, rng=None, normals=None):
        self.calls += 1
        return self.edit(self, self.inner.generate(cloud, camera_pose, k=k, rng=rng), cloud)


def _replace(gs, **kw):
    return dataclasses.replace(gs, **kw)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda g, gs, c: _replace(gs, features=gs.features[:, :10]), "features have 10 columns"),
        (lambda g, gs, c: _replace(gs, features=gs.features.astype(np.float64)), "must be float32"),
        (lambda g, gs, c: _replace(gs, score=gs.score[::-1].copy()), "non-increasing"),
        (lambda g, gs, c: _replace(gs, position_world=gs.position_world + 0.01), "poses disagree"),
        (lambda g, gs, c: _replace(gs, width=-gs.width), "widths must be positive"),
        (lambda g, gs, c: (c.__setitem__((0, 0), 5.0), gs)[1], "modified the input cloud"),
        (lambda g, gs, c: "not grasps", "must return a GraspSet"),
    ],
)
def test_checker_catches_broken_generators(scene, edit, message):
    cloud, pose = scene
    with pytest.raises(CheckFailedError, match=message):
        check_tag_generator(_Wrapped(edit), cloud, pose, k=4)


def test_checker_catches_nondeterminism(scene):
    cloud, pose = scene

    def shift(g, gs, c):
        r = g.calls * 1e-4
        return GraspSet.from_world(gs.position_world + r, gs.rotation_world, gs.width, gs.score, gs.features, pose)

    with pytest.raises(CheckFailedError, match="not deterministic"):
        check_tag_generator(_Wrapped(shift), cloud, pose, k=4)


def test_checker_catches_too_many_and_missing_attributes(scene):
    cloud, pose = scene

    class TooMany(_Wrapped):
        def generate(self, cloud, camera_pose, *, k=10, rng=None, normals=None):
            return self.inner.generate(cloud, camera_pose, k=k + 2, rng=rng)

    with pytest.raises(CheckFailedError, match="at most k=3 grasps, got 5"):
        check_tag_generator(TooMany(None), cloud, pose, k=3)
    with pytest.raises(CheckFailedError, match="lacks name / feature_dim / generate"):
        check_tag_generator(object(), cloud, pose)


def test_graspset_camera_world_consistency_and_pose_vectors(scene):
    cloud, pose = scene
    gs = AntipodalGenerator().generate(cloud, pose, k=3)
    back = gs.position_camera @ pose[:3, :3].T + pose[:3, 3]
    np.testing.assert_allclose(back, gs.position_world, atol=1e-12)
    vec = gs.pose_vectors("camera")
    assert vec.shape == (len(gs), 12)
    np.testing.assert_array_equal(vec[:, 3:].reshape(-1, 3, 3), gs.rotation_camera)
    g = gs[0]
    np.testing.assert_array_equal(g.approach_world, gs.rotation_world[0][:, 2])
    np.testing.assert_array_equal(g.closing_world, gs.rotation_world[0][:, 0])


def test_graspset_validation():
    eye = np.eye(3)[None]
    good = dict(position_world=np.zeros((1, 3)), rotation_world=eye, width=np.ones(1),
                score=np.ones(1), features=np.zeros((1, 4)), camera_pose=np.eye(4))
    GraspSet.from_world(**good)
    with pytest.raises(ShapeError, match="not a proper rotation"):
        GraspSet.from_world(**{**good, "rotation_world": np.diag([1.0, 1.0, -1.0])[None]})
    with pytest.raises(NonFiniteError, match="score holds NaN"):
        GraspSet.from_world(**{**good, "score": np.array([np.nan])})
    with pytest.raises(ShapeError, match=r"features must be \(k=1, d\)"):
        GraspSet.from_world(**{**good, "features": np.zeros((2, 4))})
    assert len(GraspSet.empty(7)) == 0 and GraspSet.empty(7).features.shape == (0, 7)


def test_as_pose_matrix_forms():
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    mat = as_pose_matrix((np.array([1.0, 2.0, 3.0]), rot))
    np.testing.assert_array_equal(mat[:3, :3], rot)
    np.testing.assert_array_equal(as_pose_matrix(mat), mat)
    with pytest.raises(ShapeError, match=r"must be \(4, 4\)"):
        as_pose_matrix(np.eye(3))
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(ShapeError, match="last row"):
        as_pose_matrix(bad)
