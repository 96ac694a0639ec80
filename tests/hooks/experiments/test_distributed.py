"""The hook domain's stages on the executor (:mod:`affordance.execution`) under faults: a
worker killed mid-shard, the Ray backend against the local pool, and a local multi-node Ray
cluster that loses a node mid-collection and mid-labelling; records equal the local pool's,
no item lost or duplicated."""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from parallel_tasks import KILL_MARKER_VAR, NODE_LOSS_VAR, NodeLosingRolloutTask, Sleeper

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


@pytest.mark.slow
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


@pytest.mark.slow
def test_ray_backend_records_equal_the_local_pool_byte_for_byte(local_records, tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    collect(_config(), tmp_path, TARGET, workers=ExecutorOptions(workers=2, backend="ray"), progress=False)
    got = _records(dataset_path(tmp_path))
    assert got.keys() == local_records.keys()
    assert all(got[k] == local_records[k] for k in got)


# -- a local multi-node Ray cluster that loses nodes ---------------------------------------------
LOOPBACK = "127.0.0.1"
NODE = {"num_cpus": 1, "node_ip_address": LOOPBACK, "object_store_memory": 80 * 1024 * 1024}
FAST_HEALTH = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 500,
               "health_check_timeout_ms": 500, "health_check_failure_threshold": 2}
"""The head's health checks of the nodes: a lost node is declared dead (and its actors with it)
after about a second, not after Ray's default of several missed 3 s checks."""


class _Cluster:
    """A Ray cluster on loopback: a head node without CPUs, so that no worker runs there (the
    driver is connected to it, it is never lost), and worker nodes of one CPU each, started
    with :data:`parallel_tasks.NODE_LOSS_VAR`: any worker may lose its node, and the pool's two
    actors always have a spare node to be replaced on."""

    def __init__(self, cluster, folder: Path) -> None:
        self.cluster, self.folder = cluster, folder

    def ensure_nodes(self, n: int) -> None:
        """At least ``n`` live worker nodes (a lost one is replaced, as an autoscaler would)."""
        while len(self.cluster.worker_nodes) < n:
            self.cluster.add_node(**NODE)
        self.cluster.wait_for_nodes()

    @contextlib.contextmanager
    def losing_a_node(self, phase: str):
        """While the body runs, the first worker to reach its trigger loses its node: a thread
        kills the node (all its processes, no grace) as soon as the worker names it. Yields a
        dict that holds the lost node's id once it is gone."""
        (self.folder / "phase").write_text(phase)
        lost: dict[str, object] = {}
        stop = threading.Event()

        def kill() -> None:
            marker = self.folder / f"{phase}.node"
            while not stop.is_set() and not marker.exists():
                time.sleep(0.02)
            if stop.is_set():
                return
            node_id = marker.read_text()
            node = next(n for n in self.cluster.worker_nodes if n.node_id == node_id)
            self.cluster.remove_node(node, allow_graceful=False)
            lost["node"] = node_id

        thread = threading.Thread(target=kill, daemon=True)
        thread.start()
        try:
            yield lost
        finally:
            stop.set()
            thread.join(60)
            (self.folder / "phase").unlink()


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    import ray._private.ray_constants as ray_constants
    from ray.cluster_utils import Cluster

    folder = tmp_path_factory.mktemp("node-loss")
    here = Path(__file__).resolve().parent
    path = os.pathsep.join([str(here), str(here.parents[2]), *filter(None, [os.environ.get("PYTHONPATH")])])
    with pytest.MonkeyPatch.context() as mp:
        # Ray replaces a loopback address by the machine's address when a driver joins a
        # cluster, unless multi-node mode is off; the nodes here are all on loopback
        mp.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        mp.setattr(ray_constants, "ENABLE_RAY_CLUSTER", False)
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            mp.setenv(var, "1")
        mp.setenv("PYTHONPATH", path)  # the nodes' workers import parallel_tasks
        cluster = Cluster(initialize_head=True, enable_token_auth=False,
                          head_node_args={**NODE, "num_cpus": 0, "include_dashboard": False,
                                          "_system_config": FAST_HEALTH})
        try:
            mp.setenv(NODE_LOSS_VAR, str(folder))  # only nodes started from now on may be lost
            state = _Cluster(cluster, folder)
            state.ensure_nodes(3)
            ray.init(address=cluster.address, log_to_driver=False, configure_logging=False)
            yield state
        finally:
            ray.shutdown()
            cluster.shutdown()


@pytest.mark.slow
def test_a_ray_node_lost_mid_collection_loses_and_duplicates_nothing(ray_cluster, local_records, tmp_path):
    ray_cluster.ensure_nodes(3)
    with ray_cluster.losing_a_node("collect") as lost:
        summary = collect(_config(generator_factory="parallel_tasks:node_losing_generator"), tmp_path, TARGET,
                          workers=ExecutorOptions(workers=2, backend="ray"), progress=False)
    assert "node" in lost  # a node really went down inside a shard
    ds = TAGDataset.open(summary.path)
    assert ds.shard_indices == sorted(set(ds.shard_indices))  # each shard recorded once
    got = _records(summary.path)
    assert got.keys() == local_records.keys()
    assert all(got[k] == local_records[k] for k in got)


def _rollout_work(tags: Path):
    from domains.hooks.experiments.labels import RolloutJob, load_tags

    table = load_tags(tags)
    job = RolloutJob(tags_path=str(tags), task=table.task, policy="RandomCM", slm_lift_height=0.15,
                     max_actions=3, n_rollouts=2, seed=5)
    return [(job, [i]) for i in range(len(table))]


def _rollouts(work, workers) -> dict[int, list[tuple[str, tuple[int, ...], bytes]]]:
    from domains.hooks.experiments.labels import run_rollouts

    out: dict[int, list[tuple[str, tuple[int, ...], bytes]]] = {}

    def keep(k: int, result) -> None:
        assert k not in out, f"chunk {k} handed back twice"
        rows, Y, Y_std, flags = result
        out[k] = [(a.dtype.str, a.shape, a.tobytes()) for a in (rows, Y, Y_std, *(flags[f] for f in sorted(flags)))]

    run_rollouts(work, keep, workers=workers, progress=False)
    return out


@pytest.mark.slow
def test_a_ray_node_lost_mid_labelling_loses_and_duplicates_nothing(ray_cluster, tmp_path, monkeypatch):
    from domains.hooks.experiments import labels

    collect(_config(), tmp_path, TARGET, workers=1, progress=False)
    work = _rollout_work(dataset_path(tmp_path))
    local = _rollouts(work, 1)
    ray_cluster.ensure_nodes(3)
    monkeypatch.setattr(labels, "RolloutTask", NodeLosingRolloutTask)  # its chunks may lose their node
    with ray_cluster.losing_a_node("label") as lost:
        got = _rollouts(work, ExecutorOptions(workers=2, backend="ray"))
    assert "node" in lost  # a node really went down inside a chunk
    assert sorted(got) == list(range(len(work)))  # every chunk once
    assert got == local


@pytest.mark.slow
def test_a_hung_item_on_ray_is_timed_out_and_its_actor_killed(ray_cluster):
    from affordance.errors import WorkerTimeoutError
    from affordance.execution import WorkerPool

    ray_cluster.ensure_nodes(2)
    with WorkerPool(Sleeper(hang=(2,)), ExecutorOptions(workers=2, backend="ray", item_timeout=2.0,
                                                        max_retries=1)) as pool:
        started = set(pool.pids)
        with pytest.raises(WorkerTimeoutError, match=r"work item 2 ran past its timeout of 2 s on 2 attempt"):
            list(pool.imap(range(6)))
    deadline = time.monotonic() + 30
    while any(_alive(pid) for pid in started) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in started if _alive(pid)]  # Ray ended the actors' processes


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[0] not in ("Z", "X")
