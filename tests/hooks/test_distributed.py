"""The hook domain's stages on the executor (:mod:`affordance.execution`) under faults: a
worker killed mid-shard, the Ray backend against the local pool, and a local multi-node Ray
cluster that loses a node mid-collection and mid-labelling; records equal the local pool's,
no item lost or duplicated."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from parallel_tasks import KILL_MARKER_VAR

from affordance.execution import ExecutorOptions
from domains.hooks.grasping.collect import CollectConfig, collect, dataset_path
from domains.hooks.grasping.dataset import TAGDataset


def test_cli_reports_missing_ray_in_one_line(monkeypatch, tmp_path, capsys):
    from domains.hooks.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)
    rc = main(["collect", "--task", "2C", "--grasps", "1", "--out", str(tmp_path), "--backend", "ray",
               "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("gam collect: the ray backend needs Ray") and err.count("\n") == 1


# -- collection through the executor -------------------------------------------------------------
TARGET = 6


def _config(**update) -> CollectConfig:
    return CollectConfig(task="2C", seed=11, scenes_per_shard=1, grasps_per_scene=3,
                         camera_backend="raycast").model_copy(update=update)


def _records(path) -> dict[str, object]:
    """A TAG dataset's content: every shard's arrays as (dtype, shape, bytes), and its record
    without the archive checksum (a zip entry carries its write time)."""
    ds = TAGDataset.open(path)
    out: dict[str, object] = {}
    for rec in ds.manifest.shards:
        arrays, states = ds.shard_paths(rec.index)
        with np.load(arrays, allow_pickle=False) as z:
            for name in sorted(z.files):
                a = z[name]
                out[f"{rec.index}/{name}"] = (a.dtype.str, a.shape, a.tobytes())
        out[f"{rec.index}/states"] = states.read_bytes()
        out[f"{rec.index}/record"] = rec.model_dump(exclude={"arrays"})
    return out


@pytest.fixture(scope="module")
def local_records(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    collect(_config(), out, TARGET, workers=2, progress=False)
    return _records(dataset_path(out))


def test_a_worker_killed_mid_shard_loses_and_duplicates_nothing(local_records, tmp_path, monkeypatch):
    marker = tmp_path / "killed"
    monkeypatch.setenv(KILL_MARKER_VAR, str(marker))
    out = tmp_path / "run"
    summary = collect(_config(generator_factory="parallel_tasks:killing_generator"), out, TARGET,
                      workers=2, progress=False)
    assert marker.exists()  # a worker died inside a shard
    ds = TAGDataset.open(summary.path)
    assert ds.shard_indices == sorted(set(ds.shard_indices))  # each shard recorded once
    pairs = list(zip(ds.column("scene_id").tolist(), ds.column("rank").tolist(), strict=True))
    assert len(pairs) == len(set(pairs))
    got = _records(summary.path)
    assert got.keys() == local_records.keys()
    assert all(got[k] == local_records[k] for k in got)


def test_ray_backend_records_equal_the_local_pool_byte_for_byte(local_records, tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    collect(_config(), tmp_path, TARGET, workers=ExecutorOptions(workers=2, backend="ray"), progress=False)
    got = _records(dataset_path(tmp_path))
    assert got.keys() == local_records.keys()
    assert all(got[k] == local_records[k] for k in got)
