"""The executor (:mod:`domains.hooks.parallel`): the same results for any worker count and
backend, a killed worker's item retried exactly once-recorded, clear errors."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from parallel_tasks import KILL_MARKER_VAR, SeededSums

from domains.hooks.errors import HookDomainError, InvalidConfigError
from domains.hooks.grasping.collect import CollectConfig, collect, dataset_path
from domains.hooks.grasping.dataset import TAGDataset
from domains.hooks.parallel import (
    ExecutorOptions,
    RayUnavailableError,
    WorkerFailedError,
    WorkerPool,
    imap,
)

ITEMS = list(range(12))


def _expected(seed: int = 0) -> dict[int, float]:
    return {i: float(np.random.default_rng([seed, i]).random(1000).sum()) for i in ITEMS}


def _values(pairs) -> dict[int, float]:
    out: dict[int, float] = {}
    for index, (_pid, value) in pairs:
        assert index not in out, f"item {index} yielded twice"
        out[index] = value
    return out


def test_one_and_two_workers_give_the_same_results():
    one = _values(imap(SeededSums(seed=4), ITEMS))
    two = _values(imap(SeededSums(seed=4), ITEMS, ExecutorOptions(workers=2)))
    assert one == two == _expected(4)


def test_a_killed_worker_costs_only_its_item(tmp_path):
    task = SeededSums(kill_item=5, kill_marker=str(tmp_path / "killed"))
    with WorkerPool(task, ExecutorOptions(workers=2)) as pool:
        first = set(pool.pids)
        got = _values(pool.imap(ITEMS))
        after = set(pool.pids)
    assert (tmp_path / "killed").exists()  # a worker really died mid-item
    assert got == _expected(0)  # every item once, with its own result
    assert len(first - after) == 1 and len(after - first) == 1  # one worker replaced, one kept


def test_a_worker_dying_on_every_attempt_ends_in_a_clear_error(tmp_path):
    task = SeededSums(kill_item=2, kill_marker=str(tmp_path / "m"), always_kill=True)
    with pytest.raises(WorkerFailedError, match=r"work item 2 lost its worker 2 times \(retry limit 1\)"):
        list(imap(task, ITEMS, ExecutorOptions(workers=2, max_retries=1)))


@pytest.mark.parametrize("workers", [1, 2])
def test_an_error_in_run_is_raised_as_it_was_and_not_retried(workers):
    with pytest.raises(ValueError, match="negative item -3"):
        list(imap(SeededSums(), [0, 1, -3, 4], ExecutorOptions(workers=workers)))


def test_workers_keep_their_state_between_maps_and_stop_early():
    with WorkerPool(SeededSums(), ExecutorOptions(workers=2)) as pool:
        pids = set(pool.pids)
        stream = pool.imap(iter(range(1000)))  # lazy: only what idle workers ask for is read
        first = [next(stream) for _ in range(3)]
        stream.close()
        again = _values(pool.imap(ITEMS))
        assert {pid for _, (pid, _) in first} <= pids
        assert again == _expected(0)


def test_options_are_validated():
    with pytest.raises(InvalidConfigError, match="workers must be an integer >= 1, got 0"):
        ExecutorOptions(workers=0)
    with pytest.raises(InvalidConfigError, match="backend must be one of local, ray, got 'dask'"):
        ExecutorOptions(backend="dask")  # type: ignore[arg-type]
    with pytest.raises(InvalidConfigError, match="add --backend ray"):
        ExecutorOptions(address="auto")


def test_asking_for_ray_without_ray_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(RayUnavailableError, match=r"pip install 'gam\[ray\]'") as info:
        list(imap(SeededSums(), ITEMS, ExecutorOptions(workers=2, backend="ray")))
    assert isinstance(info.value, HookDomainError) and isinstance(info.value, ImportError)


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
