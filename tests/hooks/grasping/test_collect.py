"""The collection job: resumable after a kill, deterministic, independent of the worker count,
and its recorded states replay the stability test bitwise."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from affordance.store import DamagedChunkWarning
from domains.hooks.grasping.collect import CollectConfig, collect, dataset_path
from domains.hooks.grasping.dataset import TAGDataset, TAGDatasetError

TASK = "2C"
TARGET = 6
ARGS = ["--task", TASK, "--grasps", str(TARGET), "--seed", "11", "--scenes-per-shard", "1",
        "--grasps-per-scene", "3", "--camera-backend", "raycast", "--no-progress"]


def _config() -> CollectConfig:
    return CollectConfig(task=TASK, seed=11, scenes_per_shard=1, grasps_per_scene=3, camera_backend="raycast")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    summary = collect(_config(), out, TARGET, workers=1, progress=False)
    return TAGDataset.open(dataset_path(out)), summary


def _same(a: TAGDataset, b: TAGDataset) -> None:
    assert a.shard_indices == b.shard_indices
    for name in ("scene_id", "rank", "hook", "position_world", "rotation_camera", "features", "physics_steps"):
        np.testing.assert_array_equal(a.column(name), b.column(name))
    np.testing.assert_array_equal(a.states(), b.states())
    np.testing.assert_array_equal(a.scene_table()["state"], b.scene_table()["state"])


def test_reference_run(reference):
    ds, summary = reference
    assert len(ds) >= TARGET and summary.complete
    rows = [s.rows for s in ds.manifest.shards]
    assert sum(rows[:-1]) < TARGET <= sum(rows)  # the shortest prefix of whole shards
    assert ds.manifest.shards[0].scene_start == 0 and ds.manifest.complete
    assert summary.physics_steps / summary.candidates <= 1000
    scenes = ds.scene_table()
    assert scenes["n_stable"].sum() == len(ds) and (scenes["n_candidates"] <= 3).all()


@pytest.mark.slow
def test_resume_after_kill_matches_an_uninterrupted_run(reference, tmp_path):
    out = tmp_path / "killed"
    manifest = dataset_path(out) / "manifest.json"
    code = f"import sys; from domains.hooks.cli import main; sys.exit(main({['collect', '--out', str(out), *ARGS]!r}))"
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if manifest.exists() and json.loads(manifest.read_text())["shards"]:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    partial = TAGDataset.open(dataset_path(out))
    assert len(partial.shard_indices) >= 1
    if len(partial) >= TARGET:
        pytest.skip("the child finished before it could be killed")
    assert not partial.manifest.complete
    summary = collect(_config(), out, TARGET, workers=1, progress=False)
    assert summary.new_shards == len(reference[0].shard_indices) - len(partial.shard_indices)
    _same(TAGDataset.open(dataset_path(out)), reference[0])
    assert not list(dataset_path(out).glob(".*.tmp"))
    # running it again does nothing
    assert collect(_config(), out, TARGET, workers=1, progress=False).new_shards == 0


def test_a_dataset_killed_while_growing_is_not_complete(reference, tmp_path, monkeypatch):
    import shutil

    import domains.hooks.grasping.collect as collect_module

    out = tmp_path / "grown"
    shutil.copytree(dataset_path(Path(reference[0].path).parent), dataset_path(out))
    real = collect_module._run_blocks

    def killed(ds, *args, **kwargs):  # the growth stops before its first new shard lands
        assert not TAGDataset.open(ds.path).manifest.complete
        raise KeyboardInterrupt

    monkeypatch.setattr(collect_module, "_run_blocks", killed)
    with pytest.raises(KeyboardInterrupt):
        collect(_config(), out, TARGET + 4, progress=False)
    m = TAGDataset.open(dataset_path(out)).manifest
    assert not m.complete and m.target_grasps == TARGET + 4
    monkeypatch.setattr(collect_module, "_run_blocks", real)
    summary = collect(_config(), out, TARGET + 4, progress=False)
    assert summary.new_shards >= 1 and summary.rows >= TARGET + 4
    m = TAGDataset.open(dataset_path(out)).manifest
    assert m.complete and m.target_grasps == TARGET + 4


def test_a_damaged_shard_is_collected_again_on_resume(reference, tmp_path):
    """The TAG folder is the collection's chunk store: a resumed collection checks its shards'
    checksums, drops a damaged one with a warning and collects it again, the same bits."""
    ds = reference[0]
    out = tmp_path / "damaged"
    shutil.copytree(ds.path, dataset_path(out))
    copy = TAGDataset.open(dataset_path(out))
    copy.set_status(complete=False, target_grasps=TARGET)  # as if killed before it was marked complete
    damaged = copy.shard_indices[1]
    states = copy.shard_paths(damaged)[1]
    data = bytearray(states.read_bytes())
    data[-3] ^= 0xFF
    states.write_bytes(bytes(data))
    with pytest.warns(DamagedChunkWarning, match=rf"shard {damaged}: .*SHA-256.*collected again"):
        summary = collect(_config(), out, TARGET, progress=False)
    assert summary.new_shards == 1 and summary.complete
    again = TAGDataset.open(dataset_path(out))
    again.verify()
    _same(again, ds)
    assert again.manifest.complete and again.manifest.target_grasps == TARGET
    with warnings.catch_warnings():
        warnings.simplefilter("error", DamagedChunkWarning)  # a sound dataset: nothing to warn about
        assert collect(_config(), out, TARGET, progress=False).new_shards == 0


@pytest.mark.slow
def test_two_workers_give_the_same_dataset(reference, tmp_path):
    summary = collect(_config(), tmp_path, TARGET, workers=2, progress=False)
    assert summary.complete
    _same(TAGDataset.open(dataset_path(tmp_path)), reference[0])


def test_recorded_state_replays_the_stability_test(reference):
    from domains.hooks.grasping.stability import StabilityTest
    from domains.hooks.sim.gripper import Gripper
    from domains.hooks.sim.scene import HookScene

    ds, _ = reference
    scene = HookScene.build(TASK)
    test = StabilityTest(scene, Gripper(scene.model, scene.data))
    shard = ds.load_shard(ds.shard_indices[0])
    scene_state = dict(zip(shard.scenes["scene_id"].tolist(), shard.scenes["state"], strict=True))
    for row in range(shard.n_rows):
        sid = int(shard.rows["scene_id"][row])
        r = test.grasp(scene_state[sid], shard.rows["position_world"][row], shard.rows["rotation_world"][row],
                       float(shard.rows["width"][row]))
        np.testing.assert_array_equal(r.post_grasp_state, shard.states[row])
        assert r.hook == shard.rows["hook"][row]
        failed, steps = test.motions(np.asarray(shard.states[row]), r.hook)
        assert failed is None
        assert r.physics_steps + steps == shard.rows["physics_steps"][row]


def test_resume_with_other_settings_is_refused(reference):
    ds, _ = reference
    out = Path(ds.path).parent
    with pytest.raises(TAGDatasetError, match=r"different configuration \(fields differ: \['collect_config', 'seed'\]\)"):
        collect(_config().model_copy(update={"seed": 12}), out, TARGET, progress=False)
    before = ds.shard_indices
    assert collect(_config(), out, 1, progress=False).new_shards == 0  # fewer: kept whole
    assert TAGDataset.open(ds.path).shard_indices == before


def test_a_user_generator_plugs_in(tmp_path):
    cfg = _config().model_copy(update={"generator_factory": "grasping_scenes:small_feature_generator"})
    summary = collect(cfg, tmp_path, 2, progress=False)
    ds = TAGDataset.open(summary.path)
    assert ds.manifest.generator == "antipodal-8x8" and ds.manifest.feature_dim == 64
    assert ds.column("features").shape == (len(ds), 64)
    with pytest.raises(TAGDatasetError, match="not a TAGGenerator"):
        collect(_config().model_copy(update={"generator_factory": "collections:OrderedDict"}),
                tmp_path / "bad", 2, progress=False)


def test_config_keeps_generator_and_stability_test_consistent():
    from domains.hooks.errors import InvalidConfigError, UnknownTaskError
    from domains.hooks.grasping.stability import StabilityConfig

    with pytest.raises(InvalidConfigError, match=r"pre_grasp_distance 0\.08 m exceeds"):
        CollectConfig(task="3C", stability=StabilityConfig(pre_grasp_distance=0.08))
    with pytest.raises(InvalidConfigError, match=r"open_clearance 0\.006 m differs"):
        CollectConfig(task="3C", stability=StabilityConfig(open_clearance=0.006))
    with pytest.raises(UnknownTaskError, match="unknown task '5Q'"):
        CollectConfig(task="5Q")


def test_recorded_tags_start_rl_episodes(reference):
    from domains.hooks.rl.env import GraspStart, HookDisentangleEnv

    ds, _ = reference
    states, hooks = ds.states(), ds.column("hook")
    env = HookDisentangleEnv(task=TASK)
    try:
        obs, info = env.reset(seed=0, options={"start": GraspStart(states[0], int(hooks[0]), "tag")})
        assert info["grasped_hook"] == hooks[0]
        one_hot = obs[-env.task.n_hooks:]
        assert one_hot.tolist() == [float(h == hooks[0]) for h in range(env.task.n_hooks)]
        assert env.measure.holds() and env.measure.grasped_hook() == hooks[0]
        obs, reward, terminated, _, _ = env.step(4)  # +z: lift the grasped hook
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert not terminated and env.measure.holds()  # one action of three: still held
    finally:
        env.close()
