"""``gam study agents`` on the tiny run: every policy on every held-out test TAG."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.experiments.agents_study import AgentsStudyResults, study_agents
from tests.hooks.tiny_run import grip_run, tiny_run


@pytest.mark.slow
def test_study_runs_every_policy_on_every_test_tag_and_agrees_with_the_labels(tmp_path: Path) -> None:
    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    results = study_agents(run, agents=["CM"], seeds=[7], random_rollouts=2, workers=1, progress=False)
    labels = AffordanceDataset.load(run / "labels" / "CM.npz")
    test = np.flatnonzero(labels.extras["split"] == 2)  # SPLITS.index("test")
    n = results.n_test_tags
    assert n == test.size > 0 and list(results.test_rows) == labels.extras["row"][test].tolist()
    pol = {name: p.figures for name, p in results.policies.items()}
    assert pol["SLM"].episodes == n and pol["RandomCM"].episodes == 2 * n and pol["CM"].episodes == n
    # the greedy agent is deterministic and the physics too: the study's test outcomes are the
    # label stage's CM labels of the same TAGs
    assert pol["CM"].successes == round(float(labels.column("success")[test].sum()))
    assert pol["CM"].success_ci.contains(pol["CM"].success_pct)
    assert results.policies["CM"].per_seed == ((7, pol["CM"]),)  # one seed: the pooled figures are its own
    # the paired comparison is the mean per-TAG difference, inside its scene-bootstrap interval
    per_tag = results.per_tag_success
    assert len(per_tag["CM"]) == len(results.test_scenes) == n
    for p in results.paired:
        diff = 100.0 * np.mean(np.subtract(per_tag[p.policy], per_tag[p.baseline]))
        assert p.difference_pts == pytest.approx(diff)
        assert p.scene_bootstrap_ci.contains(diff, tolerance=1e-9)
    assert {(p.policy, p.baseline) for p in results.paired} == {("CM", "RandomCM"), ("CM", "SLM")}
    out = run / "study-agents"
    assert AgentsStudyResults.load(out / "results.json") == results  # the file holds the record
    assert "| CM (seeds 7 pooled) |" in (out / "table.md").read_text()
    for fig in ("policies.png", "curves.png"):
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_a_rerun_reuses_the_outcomes_it_already_has_and_reruns_what_changed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import domains.hooks.experiments.agents_study as agents_study

    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    first = study_agents(run, agents=["CM"], seeds=[7], random_rollouts=2, workers=1, progress=False)
    cache = run / "study-agents" / "outcomes"
    assert sorted(p.name for p in cache.iterdir()) == ["CM-s7", "RandomCM", "SLM"]  # a chunk store each
    assert all(list(d.glob("part-*.npz")) for d in cache.iterdir())
    rolled: list[str] = []
    real = agents_study.run_rollouts

    def counting(work, keep, **kw):  # type: ignore[no-untyped-def]
        rolled.append(work[0][0].policy)
        return real(work, keep, **kw)

    monkeypatch.setattr(agents_study, "run_rollouts", counting)
    again = study_agents(run, agents=["CM"], seeds=[7], random_rollouts=2, workers=1, progress=False)
    assert rolled == [] and again.per_tag_success == first.per_tag_success
    # another rollout count is other rollouts; a damaged chunk is rolled out again, not trusted
    from affordance.store import DamagedChunkWarning

    for chunk in (cache / "SLM").glob("part-*.npz"):
        chunk.write_bytes(chunk.read_bytes()[:-40])
    with pytest.warns(DamagedChunkWarning):
        third = study_agents(run, agents=["CM"], seeds=[7], random_rollouts=3, workers=1, progress=False)
    assert len(list((cache / "RandomCM").glob("part-*.npz"))) == len(list((cache / "SLM").glob("part-*.npz")))
    assert rolled == ["SLM", "RandomCM"] and third.policies["RandomCM"].figures.episodes == 3 * third.n_test_tags
    assert third.per_tag_success["SLM"] == first.per_tag_success["SLM"]


@pytest.mark.slow
def test_gam_study_agents_on_a_grip_force_run_uses_that_grip(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import domains.hooks.experiments.agents_study as agents_study
    from domains.hooks.cli import main
    from domains.hooks.experiments.labels import RolloutJob
    from domains.hooks.rl.agent import DQNPolicy

    grip = 0.5  # N per finger (the default 20): too weak to hold a hook through a motion
    run = grip_run(tmp_path, grip, keep_agents=False)
    jobs: list[RolloutJob] = []
    real = agents_study.run_rollouts

    def recording(work, keep, **kw):  # type: ignore[no-untyped-def]
        jobs.extend(job for job, _rows in work)
        return real(work, keep, **kw)

    monkeypatch.setattr(agents_study, "run_rollouts", recording)
    assert main(["study", "agents", "--run", str(run), "--agents", "CM", "--seeds", "7", "--steps", "40",
                 "--n-envs", "1", "--epsilon-decay-steps", "30", "--eval-interval", "20", "--workers", "1",
                 "--no-progress"]) == 0
    # every rollout of every policy has the run's grip, and the agent the study trained too
    assert {job.policy for job in jobs} == {"SLM", "RandomCM", "CM"}
    assert {job.gripper for job in jobs} == {(("grip_force", grip),)}
    assert {job.max_actions for job in jobs} == {3}
    meta = DQNPolicy.load(run / "agents" / "CM-s7" / "policy.npz").meta
    assert meta["gripper"] == {"grip_force": grip} and meta["observation"] == "egocentric"
    results = AgentsStudyResults.load(run / "study-agents" / "results.json")
    assert results.settings["gripper"] == {"grip_force": grip}
    assert results.settings["source"] == "config.json"
    record = json.loads((run / "study-agents" / "study.json").read_text())  # the CLI's record of the study
    assert record["study"] == "agents" and record["config"]["seeds"] == [7] and len(record["fingerprint"]) == 64
    # and the grip acts: the same baselines from the same TAGs drop hooks that the default grip holds
    default = tmp_path / "default"
    shutil.copytree(tiny_run()[1].folder.root, default, symlinks=True)
    held = study_agents(default, agents=[], random_rollouts=2, workers=1, progress=False)
    assert held.settings["gripper"] == {}
    weak = results.policies["SLM"].figures.dropped_pct + results.policies["RandomCM"].figures.dropped_pct
    assert weak > held.policies["SLM"].figures.dropped_pct + held.policies["RandomCM"].figures.dropped_pct


@pytest.mark.slow
def test_an_agent_trained_with_another_grip_is_refused_not_measured(tmp_path: Path) -> None:
    from domains.hooks.errors import InvalidConfigError

    run = grip_run(tmp_path, 5.0, keep_agents=True)  # the tiny run's agents hold the default grip
    with pytest.raises(InvalidConfigError, match=r"CM-s7.*gripper is None, the run's is \{'grip_force': 5.0\}"):
        study_agents(run, agents=["CM"], seeds=[7], random_rollouts=1, workers=1, progress=False)


@pytest.mark.slow
def test_fixedcm_is_studied_beside_the_agents_and_searched_when_missing(tmp_path: Path) -> None:
    """FixedCM (issue 24's reference row) among the studied policies: its test outcomes are the
    run's own FixedCM labels of those TAGs (a deterministic policy), each DQN agent is paired with
    it, and a run without its sequence gets the same one searched on the train TAGs."""
    from domains.hooks.experiments.pipeline import run_pipeline
    from domains.hooks.experiments.studies import AgentsStudyConfig
    from domains.hooks.rl.fixed_sequence import FixedSequence, fixed_sequence_dir
    from tests.hooks.tiny_run import tiny_config_with_fixed_cm

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")  # the tiny run, grown by FixedCM
    done = run_pipeline(tiny_config_with_fixed_cm(), runs_dir=tmp_path, stages=["collect", "train", "label"],
                        force=True, workers=1, progress=False, log=lambda _: None)
    run = Path(done.folder.root)
    assert AgentsStudyConfig(agents=("cm", "fixedcm")).agents == ("CM", "FixedCM")
    results = study_agents(run, agents=["CM", "FixedCM"], seeds=[7], random_rollouts=1, workers=1, progress=False)
    labels = AffordanceDataset.load(run / "labels" / "FixedCM.npz")
    at = {int(r): i for i, r in enumerate(labels.extras["row"])}
    expected = labels.column("success")[[at[r] for r in results.test_rows]]
    fixed = results.policies["FixedCM"]
    assert fixed.figures.episodes == results.n_test_tags and fixed.figures.successes == round(float(expected.sum()))
    np.testing.assert_array_equal(results.per_tag_success["FixedCM"], expected)
    sequence = FixedSequence.load(fixed_sequence_dir(run, 7) / "policy.npz").action_names
    assert results.agents["FixedCM-s7"]["sequence"] == list(sequence)
    pairs = {(p.policy, p.baseline): p for p in results.paired}
    assert set(pairs) == {("CM", "RandomCM"), ("CM", "SLM"), ("CM", "FixedCM"),
                          ("FixedCM", "RandomCM"), ("FixedCM", "SLM")}
    assert pairs[("CM", "FixedCM")].difference_pts == pytest.approx(
        100.0 * np.mean(np.subtract(results.per_tag_success["CM"], expected)))
    assert "| FixedCM (seeds 7 pooled) |" in (run / "study-agents" / "table.md").read_text()

    shutil.rmtree(fixed_sequence_dir(run, 7))  # missing: searched again on the train TAGs, the same sequence
    again = study_agents(run, agents=["FixedCM"], seeds=[7], random_rollouts=1, workers=1, progress=False)
    assert FixedSequence.load(fixed_sequence_dir(run, 7) / "policy.npz").action_names == sequence
    assert again.policies["FixedCM"].figures == fixed.figures

    # two training seeds: each seed is also paired on its own, with RandomCM and with FixedCM of that seed
    two = study_agents(run, agents=["CM", "FixedCM"], seeds=[7, 8], random_rollouts=1, workers=1, progress=False)
    per_tag = two.per_tag_success
    assert two.policies["CM"].figures.episodes == 2 * two.n_test_tags
    seeded = {(p.policy, p.baseline, p.seed): p for p in two.paired if p.seed is not None}
    assert set(seeded) == {(a, b, s) for s in (7, 8) for a, b in
                           (("CM", "RandomCM"), ("CM", "FixedCM"), ("FixedCM", "RandomCM"))}
    for s in (7, 8):
        p = seeded[("CM", "FixedCM", s)]
        assert p.difference_pts == pytest.approx(100.0 * np.mean(np.subtract(per_tag[f"CM-s{s}"],
                                                                              per_tag[f"FixedCM-s{s}"])))
        mine, theirs = dict(two.policies["CM"].per_seed)[s], dict(two.policies["FixedCM"].per_seed)[s]
        assert p.intervals_disjoint == (mine.success_ci.lo > theirs.success_ci.hi
                                        or theirs.success_ci.lo > mine.success_ci.hi)
    np.testing.assert_allclose(np.mean([per_tag["CM-s7"], per_tag["CM-s8"]], axis=0), per_tag["CM"])
    assert AgentsStudyResults.load(run / "study-agents" / "results.json") == two
    assert "| CM - FixedCM | 8 |" in (run / "study-agents" / "table.md").read_text()
