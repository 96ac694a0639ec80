"""The on-disk TAG dataset: round trip, lazy memory-mapped states, integrity errors, splits."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordance.errors import DatasetIntegrityError
from domains.hooks.errors import HookDomainError, InvalidConfigError
from domains.hooks.grasping.dataset import (
    MANIFEST_NAME,
    ShardData,
    TAGDataset,
    TAGDatasetError,
    TAGIntegrityError,
    TAGManifest,
    row_columns,
    scene_columns,
)
from domains.hooks.grasping.split import SPLITS, SplitConfig, assign_splits

FEAT, STATE, SPS = 8, 5, 4


def _manifest(**kw: object) -> TAGManifest:
    base = dict(task="3C", seed=7, generator="antipodal", feature_dim=FEAT, state_size=STATE,
                mujoco_version="4.0.1", scenes_per_shard=SPS, grasps_per_scene=3)
    base.update(kw)
    return TAGManifest(**base)


def _shard(index: int, rng: np.random.Generator, per_scene: int = 2) -> ShardData:
    start = index * SPS
    ids = np.repeat(np.arange(start, start + SPS), per_scene)
    n = ids.size
    rows = {}
    for name, (dtype, shape) in row_columns(FEAT).items():
        rows[name] = rng.normal(size=(n, *shape)).astype(dtype)
    rows["scene_id"] = ids.astype(np.int64)
    scenes = {name: rng.normal(size=(SPS, *shape)).astype(dtype)
              for name, (dtype, shape) in scene_columns(STATE).items()}
    scenes["scene_id"] = np.arange(start, start + SPS, dtype=np.int64)
    scenes["n_candidates"] = np.full(SPS, 3, dtype=np.int32)
    scenes["physics_steps"] = np.full(SPS, 100, dtype=np.int64)
    return ShardData(index, start, start + SPS, rows, scenes, rng.normal(size=(n, STATE)))


@pytest.fixture()
def dataset(tmp_path):
    rng = np.random.default_rng(0)
    ds = TAGDataset.create(tmp_path / "tags", _manifest())
    shards = [_shard(i, rng) for i in range(3)]
    for s in shards:
        ds.write_shard(s)
    return ds, shards


def test_round_trip_and_lazy_states(dataset):
    ds, shards = dataset
    again = TAGDataset.open(ds.path)
    assert len(again) == sum(s.n_rows for s in shards) == 24
    assert again.shard_indices == [0, 1, 2]
    assert again._cache == {}  # nothing read before it is asked for
    loaded = again.load_shard(1)
    assert isinstance(loaded.states, np.memmap)
    np.testing.assert_array_equal(loaded.states, shards[1].states)
    for name, arr in shards[1].rows.items():
        np.testing.assert_array_equal(loaded.rows[name], arr)
        assert loaded.rows[name].dtype == arr.dtype
    np.testing.assert_array_equal(again.column("features"), np.concatenate([s.rows["features"] for s in shards]))
    np.testing.assert_array_equal(again.states(), np.concatenate([s.states for s in shards]))
    assert again.scene_table()["scene_id"].tolist() == list(range(12))
    assert again.bytes_on_disk() > 0


def test_manifest_lists_checksums_and_rows(dataset):
    ds, _ = dataset
    raw = json.loads((ds.path / MANIFEST_NAME).read_text())
    assert raw["format"] == "gam-tags" and raw["format_version"] == 1
    assert [s["rows"] for s in raw["shards"]] == [8, 8, 8]
    assert all(len(s["arrays"]["sha256"]) == 64 for s in raw["shards"])
    assert raw["split"] == SplitConfig().model_dump(mode="json")


def test_flipped_byte_is_detected(dataset):
    ds, _ = dataset
    path = ds.shard_paths(1)[1]
    data = bytearray(path.read_bytes())
    data[-3] ^= 0x01
    path.write_bytes(bytes(data))
    again = TAGDataset.open(ds.path)
    again.load_shard(0)
    with pytest.raises(DatasetIntegrityError, match=r"shard 1: shard-000001\.states\.npy SHA-256"):
        again.load_shard(1)


def test_truncated_shard_is_detected(dataset):
    ds, _ = dataset
    path = ds.shard_paths(2)[0]
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(TAGIntegrityError, match="truncated or replaced"):
        TAGDataset.open(ds.path).verify()


def test_truncation_without_checksums_still_fails_cleanly(dataset):
    ds, _ = dataset
    path = ds.shard_paths(0)[0]
    size = path.stat().st_size
    path.write_bytes(path.read_bytes()[: size // 2] + b"\0" * (size - size // 2))
    with pytest.raises(TAGIntegrityError, match="shard 0: cannot read"):
        TAGDataset.open(ds.path, verify=False).load_shard(0)


def test_missing_shard_file(dataset):
    ds, _ = dataset
    ds.shard_paths(1)[0].unlink()
    with pytest.raises(TAGIntegrityError, match=r"shard 1: file shard-000001\.npz .* is missing"):
        TAGDataset.open(ds.path).verify()


def test_version_mismatch_and_bad_manifest(dataset):
    ds, _ = dataset
    mpath = ds.path / MANIFEST_NAME
    raw = json.loads(mpath.read_text())
    raw["format_version"] = 99
    mpath.write_text(json.dumps(raw))
    with pytest.raises(TAGDatasetError, match="format_version 99; this gam reads version 1"):
        TAGDataset.open(ds.path)
    mpath.write_text("{not json")
    with pytest.raises(TAGIntegrityError, match="not valid JSON"):
        TAGDataset.open(ds.path)


def test_errors_are_one_catchable_family(tmp_path):
    with pytest.raises(HookDomainError):
        TAGDataset.open(tmp_path)
    assert issubclass(TAGIntegrityError, DatasetIntegrityError)
    assert issubclass(TAGIntegrityError, HookDomainError)


def test_duplicate_and_malformed_shards_are_refused(dataset):
    ds, shards = dataset
    with pytest.raises(TAGDatasetError, match="shard 1 is already"):
        ds.write_shard(shards[1])
    bad = _shard(5, np.random.default_rng(1))
    bad.rows["features"] = bad.rows["features"].astype(np.float64)
    with pytest.raises(TAGDatasetError, match="column 'features' must be float32"):
        ds.write_shard(bad)
    with pytest.raises(TAGDatasetError, match="already holds a TAG dataset"):
        TAGDataset.create(ds.path, _manifest())


def test_remove_shards_updates_manifest_first(dataset):
    ds, _ = dataset
    ds.remove_shards([2])
    assert TAGDataset.open(ds.path).shard_indices == [0, 1]
    assert not ds.shard_paths(2)[0].exists()


def test_split_is_by_scene_and_never_leaks(dataset):
    ds, _ = dataset
    ids = {name: set(ds.split(name).scene_ids.tolist()) for name in SPLITS}
    assert ids["train"].isdisjoint(ids["test"]) and ids["train"].isdisjoint(ids["validation"])
    assert ids["validation"].isdisjoint(ids["test"])
    assert set().union(*ids.values()) == set(range(12))
    assert sum(len(ds.split(n)) for n in SPLITS) == len(ds)
    train = ds.split("train")
    assert train.pose_vectors("camera").shape == (len(train), 12)
    assert train.states().shape == (len(train), STATE)
    assert train.inputs().shape == (len(train), 12 + FEAT)
    with pytest.raises(InvalidConfigError, match="unknown split 'holdout'"):
        ds.split("holdout")


def test_split_function_is_deterministic_and_fractional():
    ids = np.arange(20000)
    cfg = SplitConfig(train=0.7, validation=0.2, test=0.1, seed=3)
    a = assign_splits(ids, cfg)
    np.testing.assert_array_equal(a, assign_splits(ids, cfg))
    np.testing.assert_array_equal(a[5000:6000], assign_splits(ids[5000:6000], cfg))  # no table
    share = np.bincount(a, minlength=3) / ids.size
    np.testing.assert_allclose(share, [0.7, 0.2, 0.1], atol=0.015)
    other = assign_splits(ids, SplitConfig(train=0.7, validation=0.2, test=0.1, seed=4))
    assert (other != a).mean() > 0.3
    with pytest.raises(InvalidConfigError, match="must sum to 1"):
        SplitConfig(train=0.8, validation=0.1, test=0.2)


def test_scene_splits_equal_those_recorded_before_the_split_moved_to_the_core():
    # assign_splits as it was at d1398e0 (its own sha256 loop) gave these; it now calls
    # affordance.splits.group_assignment (more ids and seeds: tests/affordance/test_splits.py)
    assert assign_splits(np.arange(16), SplitConfig(seed=0)).tolist() == \
        [0, 0, 2, 1, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 1, 0]
    five = assign_splits(np.arange(16), SplitConfig.leaving_test(0.5, 0.25, seed=5))
    assert five.dtype == np.int8 and five.tolist() == [2, 0, 0, 1, 0, 2, 1, 1, 0, 0, 2, 0, 0, 0, 0, 2]
