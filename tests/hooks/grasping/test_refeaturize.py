"""``gam features``: a run folder's TAG features recomputed from the recorded scene states, with
its labels carried over. A round trip (context off, then on again) must give back the original
folder's features and label inputs bit for bit, and a dataset the collector accepts as its own."""

from __future__ import annotations

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.cli import main
from domains.hooks.experiments.refeaturize import refeaturize_run
from domains.hooks.grasping.collect import CollectConfig, collect
from domains.hooks.grasping.dataset import TAGDataset, TAGDatasetError
from domains.hooks.grasping.features import DEFAULT_FEATURES, HeightMapConfig
from domains.hooks.grasping.protocol import POSE_DIM
from tests.hooks.tiny_run import tiny_run


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory):
    root, _ = tiny_run()
    tmp = tmp_path_factory.mktemp("refeaturize")
    local = refeaturize_run(root / "tiny", tmp / "local", HeightMapConfig(), progress=False)
    back = refeaturize_run(tmp / "local", tmp / "back", DEFAULT_FEATURES, progress=False)
    return root / "tiny", local, back


def test_the_local_only_copy_keeps_rows_states_and_outcomes(round_trip):
    original, local, _ = round_trip
    a, b = TAGDataset.open(original / "tags"), TAGDataset.open(local.path / "tags")
    assert a.manifest.feature_dim == 512 and b.manifest.feature_dim == 256 == local.feature_dim
    np.testing.assert_array_equal(b.column("features"), a.column("features")[:, :256])
    for name in ("scene_id", "rank", "hook", "position_world", "rotation_camera"):
        np.testing.assert_array_equal(a.column(name), b.column(name))
    np.testing.assert_array_equal(a.states(), b.states())
    assert set(local.labels) == {"SLM", "RandomCM", "CM", "HM"}
    for policy in local.labels:
        la = AffordanceDataset.load(original / "labels" / f"{policy}.npz")
        lb = AffordanceDataset.load(local.path / "labels" / f"{policy}.npz")
        np.testing.assert_array_equal(la.Y, lb.Y)
        np.testing.assert_array_equal(lb.X, np.concatenate([la.X[:, :POSE_DIM + 256]], axis=1))
        assert lb.metadata["features_recomputed_from"] == "tiny"
    assert sorted(p.name for p in (local.path / "agents").iterdir()) == sorted(
        p.name for p in (original / "agents").iterdir())


def test_the_round_trip_gives_back_the_original_bit_for_bit(round_trip):
    original, _, back = round_trip
    a, c = TAGDataset.open(original / "tags"), TAGDataset.open(back.path / "tags")
    np.testing.assert_array_equal(a.column("features"), c.column("features"))
    assert a.manifest.identity() == c.manifest.identity()
    for policy in back.labels:
        la = AffordanceDataset.load(original / "labels" / f"{policy}.npz")
        lc = AffordanceDataset.load(back.path / "labels" / f"{policy}.npz")
        np.testing.assert_array_equal(la.X, lc.X)
    # the collector sees its own dataset: nothing to do
    config = CollectConfig.model_validate(a.manifest.collect_config)
    assert collect(config, back.path, len(a), progress=False).new_shards == 0


def test_a_rerun_writes_nothing_and_a_foreign_output_is_refused(round_trip, tmp_path):
    original, local, back = round_trip
    again = refeaturize_run(local.path, back.path, DEFAULT_FEATURES, progress=False)
    assert again.rows == back.rows
    from domains.hooks.grasping.refeaturize import refeaturize_tags

    assert refeaturize_tags(local.path / "tags", back.path / "tags", DEFAULT_FEATURES,
                            progress=False).new_shards == 0
    with pytest.raises(TAGDatasetError, match="another dataset"):
        refeaturize_tags(original / "tags", back.path / "tags", HeightMapConfig(cells=8), progress=False)
    with pytest.raises(TAGDatasetError, match="is the source"):
        refeaturize_tags(original / "tags", original / "tags", HeightMapConfig(), progress=False)


def test_features_that_do_not_reproduce_are_refused(round_trip, tmp_path, monkeypatch):
    from domains.hooks.sim.camera import DepthCamera, PointCloud

    original, _, _ = round_trip
    real = DepthCamera.point_cloud

    def shifted(self, *args, **kwargs):  # a renderer that sees the scene 1 mm higher
        cloud = real(self, *args, **kwargs)
        return PointCloud(points=cloud.points + np.array([0.0, 0.0, 0.001]), pixels=cloud.pixels,
                          valid=cloud.valid, frame=cloud.frame)

    monkeypatch.setattr(DepthCamera, "point_cloud", shifted)
    with pytest.raises(TAGDatasetError, match="not reproduced"):
        refeaturize_run(original, tmp_path / "x", HeightMapConfig(), progress=False)


def test_the_command_line(round_trip, tmp_path, capsys):
    _, local, _ = round_trip
    assert main(["features", "--run", str(local.path), "--out", str(tmp_path / "cli"), "--context-cells", "4",
                 "--context-extent", "0.2", "--no-progress"]) == 0
    assert "272 features" in capsys.readouterr().out
    assert TAGDataset.open(tmp_path / "cli" / "tags").manifest.generator_config["features"]["context_cells"] == 4
    assert main(["features", "--run", str(local.path), "--out", str(tmp_path / "bad"), "--context-cells", "-1"]) != 0
    err = capsys.readouterr().err
    assert "context_cells" in err and "Traceback" not in err
    assert main(["features", "--run", str(tmp_path / "nothing"), "--out", str(tmp_path / "y")]) != 0
    assert "not a run folder" in capsys.readouterr().err


def test_collecting_into_a_folder_of_other_features_names_the_fix(round_trip):
    _, local, _ = round_trip
    config = CollectConfig.model_validate(TAGDataset.open(local.path / "tags").manifest.collect_config)
    default = config.model_copy(update={"generator": config.generator.model_copy(update={"features": DEFAULT_FEATURES})})
    with pytest.raises(TAGDatasetError, match="gam features"):
        collect(default, local.path, 1, progress=False)
