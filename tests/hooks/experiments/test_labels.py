"""Labels: reproducible from the seed whatever the chunking, resumable per chunk, and the
rollout adapter's episode protocol (scene, then the TAG, then the policy)."""

from __future__ import annotations

import numpy as np
import pytest

from affordance import AffordanceDataset, RolloutSimulator
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.labels import (
    RolloutJob,
    RolloutTask,
    label_policy,
    load_tags,
    rollout_chunk,
)
from domains.hooks.experiments.rollouts import HookRolloutSimulator, SceneState, TAGAction
from domains.hooks.rl.baselines import FinalLift
from domains.hooks.rl.env import GraspStart, HookDisentangleEnv
from tests.hooks.tiny_run import tiny_run


def _table():
    _root, summary = tiny_run()
    return load_tags(summary.folder.tags)


def _job(seed: int = 7, policy: str = "RandomCM", n_rollouts: int = 2) -> RolloutJob:
    table = _table()
    return RolloutJob(tags_path=str(table.path), task=table.task, policy=policy, slm_lift_height=0.15,
                      max_actions=3, n_rollouts=n_rollouts, seed=seed)


def test_labels_are_reproducible_from_the_seed_whatever_the_chunking():
    _rows_a, Y_a, std_a, _ = rollout_chunk(_job(), [0, 1, 2, 3])
    _rows_b, Y_b, std_b, _ = rollout_chunk(_job(), [3, 1])  # other chunk, other order
    np.testing.assert_array_equal(Y_a[[3, 1]], Y_b)
    np.testing.assert_array_equal(std_a[[3, 1]], std_b)
    _, Y_c, _, _ = rollout_chunk(_job(seed=8), [0, 1, 2, 3])
    assert not np.array_equal(Y_a[:, 2], Y_c[:, 2])  # another seed, other random actions


def test_saved_labels_equal_a_fresh_labelling(tmp_path):
    _root, summary = tiny_run()
    saved = AffordanceDataset.load(summary.folder.label_file("RandomCM"))
    rows = [0, 2, 5]
    _, Y, _, _ = rollout_chunk(_job(seed=11), rows)  # the tiny run's label seed
    np.testing.assert_array_equal(saved.Y[rows], Y)


def _chunk_store(parts, job, table):
    """The chunk store label_policy keeps for ``job`` in ``parts`` (the core's ChunkStore, keyed by its
    settings and the TAG dataset's identity)."""
    from domains.hooks.experiments import labels

    assert parts.name.endswith(".parts")
    return labels.label_store(table, job, parts.with_name(parts.name[:-len(".parts")] + ".npz"),
                              labels._agent_digest(job))


def test_label_policy_resumes_from_finished_chunks(tmp_path, monkeypatch):
    table = _table()
    job = _job()
    first = label_policy(table, job, tmp_path / "a.npz", chunk_rows=4)
    parts = tmp_path / "b.parts"
    _chunk_store(parts, job, table).save(np.arange(4), first.subset(np.arange(4)))  # chunk 0 already done
    calls = []
    import domains.hooks.experiments.labels as labels

    real = labels.rollout_chunk
    monkeypatch.setattr(labels, "rollout_chunk", lambda j, rows, *state: calls.append(list(rows)) or real(j, rows, *state))
    second = label_policy(table, job, tmp_path / "b.npz", chunk_rows=4)
    assert [0, 1, 2, 3] not in calls and len(calls) == len(range(4, len(table), 4))
    np.testing.assert_array_equal(first.Y, second.Y)
    assert not parts.exists()


@pytest.mark.slow
def test_a_finished_chunk_of_another_collection_is_recomputed(tmp_path, monkeypatch):
    """Chunks are keyed by the TAG dataset's identity too: a chunk left by the labelling of
    another collection (the run's TAGs collected again with another seed, same rows and
    settings) is not taken."""
    import dataclasses
    import json
    import shutil

    from affordance.atomic import write_json_atomic

    table = _table()
    job = _job()
    first = label_policy(table, job, tmp_path / "a.npz", chunk_rows=4)
    other_tags = tmp_path / "tags"
    shutil.copytree(table.path, other_tags)
    manifest = json.loads((other_tags / "manifest.json").read_text())
    manifest["seed"] += 1  # another collection's identity
    write_json_atomic(other_tags / "manifest.json", manifest)
    other, other_job = load_tags(other_tags), dataclasses.replace(job, tags_path=str(other_tags))
    parts = tmp_path / "b.parts"
    _chunk_store(parts, job, table).save(np.arange(4), first.subset(np.arange(4)))  # of the first collection
    calls = []
    import domains.hooks.experiments.labels as labels

    real = labels.rollout_chunk
    monkeypatch.setattr(labels, "rollout_chunk", lambda j, rows, *state: calls.append(list(rows)) or real(j, rows, *state))
    label_policy(other, other_job, tmp_path / "b.npz", chunk_rows=4)
    assert [0, 1, 2, 3] in calls
    calls.clear()
    _chunk_store(parts, other_job, other).save(np.arange(4), first.subset(np.arange(4)))  # of this collection
    (tmp_path / "b.npz").unlink()
    label_policy(other, other_job, tmp_path / "b.npz", chunk_rows=4)
    assert [0, 1, 2, 3] not in calls and calls


@pytest.mark.slow
def test_a_finished_chunk_of_other_settings_is_recomputed(tmp_path, monkeypatch):
    """A chunk left by a labelling with another action budget (same seed, rows and policy)
    is not taken: chunks are checked on the same settings as whole files."""
    import dataclasses

    table = _table()
    job = _job()
    other = dataclasses.replace(job, max_actions=2)
    first = label_policy(table, other, tmp_path / "a.npz", chunk_rows=4)
    parts = tmp_path / "b.parts"
    _chunk_store(parts, other, table).save(np.arange(4), first.subset(np.arange(4)))  # made with max_actions=2
    calls = []
    import domains.hooks.experiments.labels as labels

    real = labels.rollout_chunk
    monkeypatch.setattr(labels, "rollout_chunk", lambda j, rows, *state: calls.append(list(rows)) or real(j, rows, *state))
    second = label_policy(table, job, tmp_path / "b.npz", chunk_rows=4)
    assert [0, 1, 2, 3] in calls
    assert second.metadata["max_actions"] == 3
    _, Y, _, _ = rollout_chunk(job, [0, 1, 2, 3])
    np.testing.assert_array_equal(second.Y[:4], Y)


@pytest.mark.slow
def test_labels_of_a_shorter_collection_are_reused_for_its_rows(tmp_path, monkeypatch):
    """A collection grown by new shards keeps its first rows: their labels are taken from the
    earlier file, chunk by whole chunk, and the result equals a fresh labelling."""
    table = _table()
    job = _job()
    full = label_policy(table, job, tmp_path / "full.npz", chunk_rows=4)
    full.subset(np.arange(6)).save(tmp_path / "grown.npz")  # labelled when the table had 6 rows
    full.subset(np.arange(6)).save(tmp_path / "other.npz")
    calls = []
    import domains.hooks.experiments.labels as labels

    real = labels.rollout_chunk
    monkeypatch.setattr(labels, "rollout_chunk", lambda j, rows, *state: calls.append(list(rows)) or real(j, rows, *state))
    grown = label_policy(table, job, tmp_path / "grown.npz", chunk_rows=4)
    assert [0, 1, 2, 3] not in calls and [4, 5, 6, 7] in calls  # a chunk the old rows only half fill is redone
    np.testing.assert_array_equal(grown.Y, full.Y)
    np.testing.assert_array_equal(grown.extras["row"], np.arange(len(table)))
    calls.clear()
    label_policy(table, _job(seed=8), tmp_path / "other.npz", chunk_rows=4)  # another seed: nothing reused
    assert [0, 1, 2, 3] in calls


def test_rollout_adapter_protocol():
    table = _table()
    env = HookDisentangleEnv(task=table.task)
    sim = HookRolloutSimulator(env)
    assert isinstance(sim, RolloutSimulator)
    sid = int(table.scene_ids[0])
    scene = SceneState(sid, table.scene_states[sid])
    tag = TAGAction(0, sid, GraspStart(table.states[0], int(table.hooks[0])))
    with pytest.raises(InvalidConfigError, match="call reset_to"):
        sim.step(0)
    sim.reset_to(scene, np.random.default_rng(0))
    with pytest.raises(InvalidConfigError, match="must be a TAGAction"):
        sim.step(4)
    other = next(i for i in range(len(table)) if table.scene_ids[i] != sid)
    with pytest.raises(InvalidConfigError, match=f"belongs to scene {int(table.scene_ids[other])}"):
        sim.step(TAGAction(other, int(table.scene_ids[other]), GraspStart(table.states[other], 0)))
    obs, done = sim.step(tag)
    assert not done and obs.shape == env.observation_space.shape
    with pytest.raises(InvalidConfigError, match="before the episode ended"):
        sim.measure()
    # the restored post-grasp state is the recorded one
    np.testing.assert_allclose(env.scene.get_state(), table.states[0])
    _, done = sim.step(FinalLift(0.15))
    out = sim.measure()
    assert done and set(out) >= {"success", "drop", "ngom", "unstable"}
    assert out["success"] in (0.0, 1.0)
    assert out["unstable"] in (0.0, 1.0) and out["out_of_workspace"] in (0.0, 1.0)
    assert not hasattr(sim, "episode_log")  # per-episode flags travel through measure() only


@pytest.mark.slow
def test_two_worker_processes_give_the_same_labels(tmp_path):
    table = _table()
    one = label_policy(table, _job(), tmp_path / "one.npz", chunk_rows=3, workers=1, progress=False)
    two = label_policy(table, _job(), tmp_path / "two.npz", chunk_rows=5, workers=2, progress=False)
    np.testing.assert_array_equal(one.Y, two.Y)
    np.testing.assert_array_equal(one.extras["row"], two.extras["row"])


def test_finished_labels_are_kept_unless_the_agent_changed(tmp_path, monkeypatch):
    import shutil

    from domains.hooks.experiments import labels as labels_module
    from domains.hooks.experiments.labels import RolloutJob, label_policy, load_tags
    from domains.hooks.experiments.pipeline import agent_policy_path
    from tests.hooks.tiny_run import tiny_config, tiny_run

    _root, summary = tiny_run()
    folder, config = summary.folder, tiny_config()
    table = load_tags(folder.tags)
    agent = tmp_path / "policy.npz"
    shutil.copyfile(agent_policy_path(folder, config, "CM"), agent)
    out = tmp_path / "CM.npz"
    shutil.copyfile(folder.label_file("CM"), out)
    job = RolloutJob(tags_path=str(folder.tags), task=config.task, policy="CM",
                     slm_lift_height=config.label.slm_lift_height, max_actions=config.label.max_actions,
                     n_rollouts=config.label.rollouts["CM"], seed=config.resolved_seeds.labels, agent_path=str(agent))

    def no_rollouts(*args, **kwargs):
        raise AssertionError("rollouts were run")

    monkeypatch.setattr(labels_module, "run_rollouts", no_rollouts)
    kept = label_policy(table, job, out, config.label.chunk_rows, progress=False)
    assert np.array_equal(kept.Y, AffordanceDataset.load(folder.label_file("CM")).Y)
    agent.write_bytes(agent.read_bytes() + b"\0")  # other weights: the labels are stale
    with pytest.raises(AssertionError, match="rollouts were run"):
        label_policy(table, job, out, config.label.chunk_rows, progress=False)


def test_a_run_gripper_reaches_the_rollouts_and_its_labels_are_never_mixed_with_the_default(tmp_path):
    """RolloutJob.gripper builds the worker's env with those GripperConfig overrides; labels
    record them, and labels (or finished chunks) of another gripper are not reused."""
    import dataclasses

    table = _table()
    default = label_policy(table, _job(policy="SLM", n_rollouts=1), tmp_path / "SLM.npz", chunk_rows=4)
    assert default.Y[:, 0].sum() >= 1  # SLM lifts some hooks out with the default 40 N hold
    slippery = (("pad_friction", (0.01, 0.005, 0.0001)),)  # 2 x 20 N x 0.01: about a C-hook's weight
    job = dataclasses.replace(_job(policy="SLM", n_rollouts=1), gripper=slippery)
    sim, _ = RolloutTask.of(job).setup()
    assert sim.env.gripper_config.pad_friction == (0.01, 0.005, 0.0001)
    weak = label_policy(table, job, tmp_path / "SLM.npz", chunk_rows=4)  # the default's file is not reused
    assert weak.metadata["gripper"] == {"pad_friction": [0.01, 0.005, 0.0001]}
    assert "gripper" not in default.metadata
    assert weak.Y[:, 0].sum() == 0 and weak.Y[:, 1].sum() >= 1  # no hook comes up; the drops are seen
    again = label_policy(table, _job(policy="SLM", n_rollouts=1), tmp_path / "SLM.npz", chunk_rows=4)
    np.testing.assert_array_equal(again.Y, default.Y)  # and back: the weak labels are not reused either


def test_run_config_gripper_changes_the_train_fingerprint_only_when_set():
    from domains.hooks.experiments.config import RunConfig

    base = RunConfig()
    weak = RunConfig(gripper={"grip_force": 10, "pad_friction": [0.3, 0.005, 0.0001]})
    assert weak.fingerprint("collect") == base.fingerprint("collect")  # the TAGs are the same
    assert weak.fingerprint("train") != base.fingerprint("train")
    assert weak.gripper_items() == (("grip_force", 10.0), ("pad_friction", (0.3, 0.005, 0.0001)))
    assert RunConfig(**weak.model_dump(mode="json")) == weak  # config.json round trip
    with pytest.raises(InvalidConfigError, match="unknown field 'grip'"):
        RunConfig(gripper={"grip": 1.0})


def test_an_agent_rolled_out_with_another_gripper_is_warned_about(tmp_path):
    """Rollouts of a trained agent with another gripper than its training one are allowed (a
    transfer experiment) but warned about; with its own gripper, and for a baseline, not."""
    import warnings

    from domains.hooks.errors import AgentMismatchWarning
    from domains.hooks.experiments.labels import agent_gripper, run_rollouts
    from domains.hooks.experiments.pipeline import agent_policy_path
    from tests.hooks.tiny_run import tiny_config, tiny_run

    _root, summary = tiny_run()
    folder, config = summary.folder, tiny_config()
    agent = str(agent_policy_path(folder, config, "CM"))
    assert agent_gripper(agent) == {}  # the tiny run trains with the default gripper

    def job(policy: str, gripper: tuple = (), agent_path: str | None = agent) -> RolloutJob:
        return RolloutJob(tags_path=str(folder.tags), task=config.task, policy=policy, slm_lift_height=0.15,
                          max_actions=config.label.max_actions, n_rollouts=1, seed=0, agent_path=agent_path,
                          gripper=gripper)

    results = []
    weak = (("grip_force", 6.0),)
    with pytest.warns(AgentMismatchWarning, match="default gripper.*'grip_force': 6.0"):
        run_rollouts([(job("CM", weak), [0]), (job("CM", weak), [1])], lambda k, r: results.append(k),
                     progress=False)
    assert sorted(results) == [0, 1]
    with warnings.catch_warnings():
        warnings.simplefilter("error", AgentMismatchWarning)
        run_rollouts([(job("CM"), [0])], lambda k, r: None, progress=False)
        run_rollouts([(job("SLM", weak, None), [0])], lambda k, r: None, progress=False)
