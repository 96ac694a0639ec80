"""estimate_consequences for real jobs: chunked, parallel (processes, Ray), resumable after
SIGKILL, byte-identical for any worker count, and honest about label noise."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset, estimate_consequences
from affordance.consequences import rollout_outcome
from affordance.errors import InvalidInputError
from affordance.labelling import LabelNoiseWarning, label_noise
from affordance.policies import CallablePolicy
from affordance.store import ChunkStore
from tests.affordance.labelling_fakes import (
    COIN_MEASUREMENTS,
    CoinSimulator,
    featurize,
    make_coin,
    zero_policy,
)

ROOT = Path(__file__).resolve().parents[2]
POLICY = CallablePolicy(zero_policy, name="zero")
STATES = [0.05 * (i % 7) for i in range(23)]
ACTIONS = [0.1 * (i % 3) for i in range(23)]


def _estimate(**kw: object) -> AffordanceDataset:
    args: dict[str, object] = dict(simulator=CoinSimulator(), policy=POLICY, states=STATES, actions=ACTIONS,
                                   featurize=featurize, measurements=COIN_MEASUREMENTS, n_rollouts=4, seed=7,
                                   progress=False, groups=[i // 4 for i in range(23)])
    args.update(kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LabelNoiseWarning)
        return estimate_consequences(**args)  # type: ignore[arg-type]


def test_each_row_is_the_mean_of_its_own_seeded_rollouts():
    ds = _estimate(chunk_rows=5)
    sim = CoinSimulator()
    for i in (0, 6, 22):
        outs = [rollout_outcome(sim, POLICY, STATES[i], ACTIONS[i], COIN_MEASUREMENTS,
                                np.random.default_rng(np.random.SeedSequence(7, spawn_key=(i, r))))
                for r in range(4)]
        np.testing.assert_allclose(ds.Y[i], np.mean(outs, axis=0), rtol=0, atol=1e-12)
        np.testing.assert_allclose(ds.extras["Y_std"][i], np.std(outs, axis=0), rtol=0, atol=1e-12)


def test_chunking_workers_and_store_give_byte_identical_datasets(tmp_path):
    plain = _estimate()
    plain.save(tmp_path / "plain.npz")
    chunked = _estimate(chunk_rows=4, store=tmp_path / "store1")
    chunked.save(tmp_path / "chunked.npz")
    two = _estimate(simulator=partial(make_coin), workers=2, chunk_rows=4, store=tmp_path / "store2")
    two.save(tmp_path / "two.npz")
    ref = (tmp_path / "plain.npz").read_bytes()
    assert (tmp_path / "chunked.npz").read_bytes() == ref
    assert (tmp_path / "two.npz").read_bytes() == ref
    # the finished chunks are in the store, each tagged with the job's key
    files = sorted((tmp_path / "store2").glob("chunk-*.npz"))
    assert len(files) == 6
    assert AffordanceDataset.load(files[0]).metadata["store_key"] == AffordanceDataset.load(
        sorted((tmp_path / "store1").glob("chunk-*.npz"))[0]).metadata["store_key"]


def test_a_rerun_reuses_finished_chunks_and_recomputes_damaged_or_foreign_ones(tmp_path):
    store = tmp_path / "store"
    first = _estimate(chunk_rows=5, store=store)
    files = sorted(store.glob("chunk-*.npz"))
    files[1].write_bytes(files[1].read_bytes()[:-20])  # a damaged chunk
    stamp = files[2].stat().st_mtime_ns
    again = _estimate(chunk_rows=5, store=store)
    np.testing.assert_array_equal(again.Y, first.Y)
    assert files[2].stat().st_mtime_ns == stamp  # reused, not rewritten
    # another seed is another job: none of the chunks is reused
    other = _estimate(chunk_rows=5, store=store, seed=8)
    assert not np.array_equal(other.Y, first.Y)
    assert all(AffordanceDataset.load(f).metadata["seed"] == 8 for f in store.glob("chunk-*.npz"))


def test_a_store_needs_a_seed(tmp_path):
    with pytest.raises(InvalidInputError, match="seed"):
        _estimate(store=tmp_path / "s", seed=None)


def test_chunk_store_refuses_rows_of_another_chunk(tmp_path):
    ds = _estimate()
    store = ChunkStore(tmp_path, {"job": 1})
    store.save([0, 1, 2], ds.subset([0, 1, 2]))
    assert store.load([0, 1, 2]) is not None
    assert ChunkStore(tmp_path, {"job": 2}).load([0, 1, 2]) is None  # another key: removed
    assert not store.path([0, 1, 2]).exists()
    with pytest.raises(InvalidInputError, match="3 rows"):
        store.save([0, 1, 2], ds.subset([0, 1]))


_KILLED_JOB = textwrap.dedent("""
    import sys, warnings
    from functools import partial
    from affordance import estimate_consequences
    from affordance.policies import CallablePolicy
    from tests.affordance.labelling_fakes import COIN_MEASUREMENTS, featurize, make_coin, zero_policy
    warnings.simplefilter("ignore")
    if __name__ == "__main__":
        ds = estimate_consequences(partial(make_coin, float(sys.argv[2])), CallablePolicy(zero_policy, name="zero"),
                                   [0.05 * (i % 7) for i in range(23)], [0.1 * (i % 3) for i in range(23)],
                                   featurize, COIN_MEASUREMENTS, n_rollouts=4, seed=7, progress=False,
                                   groups=[i // 4 for i in range(23)], chunk_rows=2, workers=2, store=sys.argv[1])
        ds.save(sys.argv[1] + ".npz")
""")


@pytest.mark.slow
def test_resumes_after_sigkill_without_losing_or_duplicating_a_row(tmp_path):
    script = tmp_path / "job.py"
    script.write_text(_KILLED_JOB)
    store = tmp_path / "store"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(script), str(store), "0.004"], cwd=ROOT, env=env,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(store.glob("chunk-*.npz"))) < 3:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)  # the parent only; its workers must end with it
    proc.wait()
    kept = len(list(store.glob("chunk-*.npz")))
    assert 3 <= kept < 12, kept
    done = subprocess.run([sys.executable, str(script), str(store), "0"], cwd=ROOT, env=env, timeout=300,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    resumed = AffordanceDataset.load(str(store) + ".npz")
    whole = _estimate()
    assert len(resumed) == 23
    np.testing.assert_array_equal(resumed.X, whole.X)
    np.testing.assert_array_equal(resumed.Y, whole.Y)
    np.testing.assert_array_equal(resumed.extras["Y_std"], whole.extras["Y_std"])


@pytest.mark.slow
def test_ray_backend_equals_one_worker(tmp_path):
    pytest.importorskip("ray")
    from affordance.execution import ExecutorOptions

    ray_ds = _estimate(simulator=partial(make_coin), workers=ExecutorOptions(workers=2, backend="ray"), chunk_rows=6)
    np.testing.assert_array_equal(ray_ds.Y, _estimate().Y)
    np.testing.assert_array_equal(ray_ds.extras["Y_std"], _estimate().extras["Y_std"])


def test_label_noise_measures_reliability_and_warns_when_labels_are_mostly_noise():
    # 4 rollouts of coins whose biases differ little: the labels' spread is mostly noise
    close = [0.1 + 0.005 * (i % 5) for i in range(30)]
    few = _estimate(states=close, actions=[0.0] * 30, groups=None)
    noise = label_noise(few)
    assert set(noise) == {"success", "steps"}
    s = noise["success"]
    assert s.reliability is not None and 0.0 <= s.reliability < 0.5
    # coins further apart: a spread that more rollouts can resolve; the advice is right
    apart = [0.02 * (i % 6) for i in range(60)]
    some = label_noise(_estimate(states=apart, actions=[0.0] * 60, groups=None, n_rollouts=3))["success"]
    assert some.reliability is not None and some.reliability < 0.8 and some.rollouts_for_08 is not None
    advised = _estimate(states=apart, actions=[0.0] * 60, groups=None, n_rollouts=some.rollouts_for_08, seed=99)
    assert label_noise(advised)["success"].reliability > 0.7
    with pytest.warns(LabelNoiseWarning, match="mostly rollout noise"):
        estimate_consequences(CoinSimulator(), POLICY, close, [0.0] * 30, featurize, COIN_MEASUREMENTS,
                              n_rollouts=4, seed=7, progress=False)
    # many rollouts of well separated coins: reliable labels, no warning
    states = [0.0, 0.9] * 6
    many = estimate_consequences(CoinSimulator(), POLICY, states, [0.0] * 12, featurize, COIN_MEASUREMENTS,
                                 n_rollouts=40, seed=1, progress=False)
    rel = label_noise(many)["steps"].reliability
    assert rel is not None and rel > 0.8


def test_one_rollout_per_row_warns_unless_the_policy_is_deterministic():
    with pytest.warns(LabelNoiseWarning, match="one rollout per row"):
        estimate_consequences(CoinSimulator(), POLICY, STATES, ACTIONS, featurize, COIN_MEASUREMENTS,
                              n_rollouts=1, seed=7, progress=False)


def test_added_rollouts_go_to_uncertain_rows_and_continue_their_streams():
    from affordance.labelling import add_rollouts, allocate_rollouts

    states = [0.0, 0.12, 0.5, 1.0] * 5  # success about 0, 0.5, 1, 1 over up to 5 flips
    ds = _estimate(states=states, actions=[0.0] * 20, groups=None, n_rollouts=4)
    extra = allocate_rollouts(ds, 40)
    assert extra.sum() == 40
    assert extra[1::4].sum() > extra[3::4].sum()  # rows whose labels disagree get the rollouts
    more = add_rollouts(ds, CoinSimulator(), POLICY, states, [0.0] * 20, budget=40)
    np.testing.assert_array_equal(more.extras["n_rollouts"], 4 + extra)
    for i in np.flatnonzero(extra)[:3]:
        fresh = _estimate(states=[states[i]], actions=[0.0], groups=None, row_ids=[int(i)],
                          n_rollouts=int(4 + extra[i]))
        np.testing.assert_allclose(more.Y[i], fresh.Y[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(more.extras["Y_std"][i], fresh.extras["Y_std"][0], rtol=0, atol=1e-9)
    with pytest.raises(InvalidInputError, match="policy"):
        add_rollouts(ds, CoinSimulator(), CallablePolicy(zero_policy, name="other"), states, [0.0] * 20, budget=1)
