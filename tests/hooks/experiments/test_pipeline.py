"""``gam run`` end to end on a tiny configuration: valid outputs, held-out test scenes, skipped
reruns, refused configuration changes, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordance import (
    AffordanceDataset,
    GradientBoostingAffordancePredictor,
    MLPAffordancePredictor,
    load_predictor,
)
from domains.hooks.cli import main
from domains.hooks.experiments.config import STAGES, RunConfig, RunConfigMismatchError, RunError
from domains.hooks.experiments.pipeline import RunFolder, run_pipeline
from domains.hooks.grasping.dataset import TAGDataset
from domains.hooks.grasping.split import SPLITS
from tests.hooks.tiny_run import tiny_config, tiny_run


def _folder() -> RunFolder:
    _root, summary = tiny_run()
    return summary.folder


def test_tiny_run_produces_every_output():
    _root, summary = tiny_run()
    folder = summary.folder
    assert summary.stages == dict.fromkeys(STAGES, "ran")
    assert RunConfig.load(folder.config) == tiny_config()
    status = json.loads(folder.status.read_text())
    assert set(status) == set(STAGES)
    for p in ("SLM", "RandomCM"):
        ds = AffordanceDataset.load(folder.label_file(p))
        assert ds.measurement_names == ["success", "drop", "ngom"]
        assert ds.metadata["policy"] == p and ds.metadata["seed"] == 11
        assert ds.n_features == 12 + 512
        assert MLPAffordancePredictor.load(folder.maps / f"{p}.mlp.pose.npz").n_features_in_ == 12
        assert GradientBoostingAffordancePredictor.load(folder.maps / f"{p}.gb.pose.npz").n_features_in_ == 12
    metrics = json.loads((folder.maps / "metrics.json").read_text())
    for p, m in metrics.items():  # the deployed MAP is the candidate best on validation scenes
        dep = m["deployed"]
        assert set(dep["candidates"]) == {"pose+latent", "gb:pose+latent"}
        assert dep["variant"] == min(dep["candidates"], key=dep["candidates"].get)
        X = AffordanceDataset.load(folder.label_file(p)).X[:5]
        np.testing.assert_array_equal(load_predictor(folder.maps / f"{p}.npz").predict(X),
                                      load_predictor(folder.maps / m[dep["variant"]]["file"]).predict(X))
    report = (folder.report / "report.md").read_text()
    assert "| SLM |" in report and "RandomCM-III:0.1" in report and "paper" in report
    results = json.loads((folder.report / "results.json").read_text())
    assert {"success_vs_discarded.png", "reliability.png", "risk_coverage.png", "filtered_scene.png"} <= set(
        results["figures"])
    for fig in results["figures"]:
        data = (folder.report / fig).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    cases = {c["name"]: c for c in results["evaluation"]["cases"]}
    for p, curve in results["risk_coverage"].items():  # accepting everything is the unfiltered case
        assert curve["coverage"][-1] == 1.0 and curve["episodes"] == cases[p]["executed"]
        assert curve["success_pct"][-1] == pytest.approx(cases[p]["success_pct"], abs=1e-3)
        assert curve["dropped_pct"][-1] == pytest.approx(cases[p]["dropped_pct"], abs=1e-3)
    for p, cal in results["test_calibration"].items():
        assert cal["episodes"] == cases[p]["executed"]
        assert cal["success"]["realised"] == pytest.approx(cases[p]["success_pct"] / 100)
    assert results["config"]["seeds"]["evaluate"] == [13]
    assert summary.table.startswith("| case |")


def test_no_test_scene_in_map_training_data():
    folder = _folder()
    tags = TAGDataset.open(folder.tags)
    sid = tags.column("scene_id")
    test_scenes = set(sid[tags.split_of_scenes(sid) == "test"].tolist())
    assert test_scenes  # the tiny split has test scenes
    for p in ("SLM", "RandomCM"):
        train = AffordanceDataset.load(folder.maps / f"{p}.train.npz")
        assert not set(np.unique(train.groups).tolist()) & test_scenes
        assert (train.extras["split"] == SPLITS.index("train")).all()
        metrics = json.loads((folder.maps / "metrics.json").read_text())[p]
        assert metrics["n_train"] == len(train)


def test_labels_cover_every_tag_with_its_split():
    folder = _folder()
    tags = TAGDataset.open(folder.tags)
    labels = AffordanceDataset.load(folder.label_file("RandomCM"))
    np.testing.assert_array_equal(labels.extras["row"], np.arange(len(tags)))
    np.testing.assert_array_equal(labels.groups, tags.column("scene_id"))
    codes = np.array([SPLITS.index(s) for s in tags.split_of_scenes(tags.column("scene_id"))])
    np.testing.assert_array_equal(labels.extras["split"], codes)
    train_rows = labels.extras["split"] == 0
    np.testing.assert_allclose(labels.X[train_rows], tags.split("train").inputs())


def test_rerun_skips_every_finished_stage():
    root, _ = tiny_run()
    again = run_pipeline(tiny_config(), runs_dir=root, progress=False, log=lambda _: None)
    assert again.stages == dict.fromkeys(STAGES, "skipped")


def test_changed_config_without_force_is_an_error():
    root, _ = tiny_run()
    with pytest.raises(RunConfigMismatchError, match=r"fields differ: grasps.*--force"):
        run_pipeline(tiny_config(grasps=11), runs_dir=root, progress=False, log=lambda _: None)


@pytest.mark.slow
def test_force_recomputes_only_what_changed(tmp_path):
    import shutil

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    changed = tiny_config(evaluate={"n_seeds": 1, "intents": {"RandomCM": ["I:0.3"]}, "guarantees": [0.7]})
    with pytest.raises(RunConfigMismatchError):
        run_pipeline(changed, runs_dir=tmp_path, progress=False, log=lambda _: None)
    out = run_pipeline(changed, runs_dir=tmp_path, force=True, progress=False, log=lambda _: None)
    assert out.stages == {"collect": "skipped", "train": "skipped", "label": "skipped", "map": "skipped",
                          "evaluate": "ran", "report": "ran"}
    names = [c["name"] for c in json.loads((tmp_path / "tiny" / "evaluation" / "results.json").read_text())["cases"]]
    assert names == ["SLM", "RandomCM", "RandomCM-I:0.3", "RandomCM-G:0.7", "CM", "HM"]


@pytest.mark.slow
def test_a_damaged_output_reruns_its_stage(tmp_path):
    import shutil

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    (tmp_path / "tiny" / "maps" / "SLM.npz").write_bytes(b"not an archive")
    out = run_pipeline(tiny_config(), runs_dir=tmp_path, progress=False, log=lambda _: None)
    assert out.stages["label"] == "skipped" and out.stages["map"] == "ran"
    load_predictor(tmp_path / "tiny" / "maps" / "SLM.npz")


@pytest.mark.slow
def test_agents_trained_side_by_side_equal_those_trained_in_turn(tmp_path):
    """The train stage on 2 executor workers (one agent each) writes the same agents, bit for
    bit, as the tiny run's one-process stage."""
    import shutil

    import numpy as np

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    shutil.rmtree(tmp_path / "tiny" / "agents")
    out = run_pipeline(tiny_config(), runs_dir=tmp_path, stages=["train"], workers=2, progress=False,
                       log=lambda _: None, redo=["train"])
    assert out.stages["train"] == "ran"
    for agent in ("CM-s7", "HM-s7"):
        mine = np.load(tmp_path / "tiny" / "agents" / agent / "policy.npz")
        ref = np.load(summary.folder.root / "agents" / agent / "policy.npz")
        assert sorted(mine.files) == sorted(ref.files)
        weights = [k for k in ref.files if k != "manifest.json"]  # the manifest names the run folder
        assert weights
        for k in weights:
            np.testing.assert_array_equal(mine[k], ref[k], err_msg=f"{agent} {k}")


def test_a_stage_alone_needs_its_inputs(tmp_path):
    with pytest.raises(RunError, match="needs stage 'collect'"):
        run_pipeline(tiny_config(), runs_dir=tmp_path, stages=["label"], progress=False, log=lambda _: None)
    with pytest.raises(RunError, match="unknown stages"):
        run_pipeline(tiny_config(), runs_dir=tmp_path, stages=["bogus"], progress=False, log=lambda _: None)


def test_cli_refuses_a_changed_config_and_reads_a_config_file(capsys):
    root, summary = tiny_run()
    args = ["run", "--runs-dir", str(root), "--name", "tiny", "--no-progress"]
    assert main(args) == 2  # the defaults differ from the tiny configuration
    assert "--force" in capsys.readouterr().err
    assert main([*args, "--config", str(summary.folder.config)]) == 0
    out = capsys.readouterr().out
    assert "| RandomCM |" in out and "report: " in out and "collect skipped" in out


@pytest.mark.slow
def test_force_with_more_grasps_continues_the_collection(tmp_path):
    import shutil

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    before = TAGDataset.open(tmp_path / "tiny" / "tags").manifest.shards
    out = run_pipeline(tiny_config(grasps=len(TAGDataset.open(summary.folder.tags)) + 3), runs_dir=tmp_path,
                       force=True, progress=False, log=lambda _: None)
    assert out.stages["collect"] == "ran" and out.stages["train"] == "ran" and out.stages["label"] == "ran"
    after = TAGDataset.open(tmp_path / "tiny" / "tags").manifest.shards
    assert after[:len(before)] == before and len(after) > len(before)  # kept, then continued


@pytest.mark.slow
def test_several_agent_seeds_are_trained_labelled_and_pooled(tmp_path):
    """train.seeds = 2: a second agent per action space (its own seed, labels and MAP); the
    first seed's agent, labels and cases are the one-seed run's; an agent case pools both
    agents' episodes, and each agent's own cases are kept."""
    import shutil

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    cfg = tiny_config(train={**tiny_config().train.model_dump(), "seeds": 2})
    assert cfg.agent_seeds[0] == 7 and len(set(cfg.agent_seeds)) == 2
    out = run_pipeline(cfg, runs_dir=tmp_path, workers=1, progress=False, log=lambda _: None, force=True)
    assert out.stages["collect"] == "skipped" and out.stages["train"] == "ran"
    folder = out.folder
    second = cfg.agent_seeds[1]
    for agent in ("CM", "HM"):  # the first seed's agent is the tiny run's, bit for bit
        mine = np.load(folder.root / "agents" / f"{agent}-s7" / "policy.npz")
        ref = np.load(summary.folder.root / "agents" / f"{agent}-s7" / "policy.npz")
        for k in (k for k in ref.files if k != "manifest.json"):
            np.testing.assert_array_equal(mine[k], ref[k], err_msg=f"{agent} {k}")
        assert (folder.root / "agents" / f"{agent}-s{second}" / "policy.npz").exists()
    first, other = AffordanceDataset.load(folder.label_file("CM")), AffordanceDataset.load(folder.label_file("CM.1"))
    assert first.metadata["policy"] == other.metadata["policy"] == "CM"
    assert first.metadata["agent_sha256"] != other.metadata["agent_sha256"]
    np.testing.assert_array_equal(first.Y, AffordanceDataset.load(summary.folder.label_file("CM")).Y)
    results = json.loads((folder.evaluation / "results.json").read_text())
    assert results["agent_seeds"] == list(cfg.agent_seeds)
    pooled = {c["name"]: c for c in results["cases"]}
    own = {(c["agent"], c["name"]): c for c in results["agent_cases"]}
    assert {a for a, _ in own} == {"CM", "CM.1", "HM", "HM.1"}
    ref_cases = {c["name"]: c for c in json.loads((summary.folder.evaluation / "results.json").read_text())["cases"]}
    for name in ("CM", "CM-I:0.5", "HM"):
        a, b = own[(name.split("-")[0], name)], own[(name.split("-")[0] + ".1", name)]
        p = pooled[name]
        assert p["pooled_over"] == "agent seeds" and p["agents"] == [a["agent"], b["agent"]]
        for k in ("drawn", "executed", "successes", "drops", "discarded"):
            assert p[k] == a[k] + b[k], (name, k)
        assert [x["executed"] for x in p["per_agent"]] == [a["executed"], b["executed"]]
        for k in ("executed", "successes", "drops", "success_pct", "discarded_pct"):  # seed 0 = the one-seed run
            assert a[k] == ref_cases[name][k], (name, k)
    for name, p in pooled.items():  # a pooled guarantee case carries the pooled validation bound
        if "guarantee" in p and p.get("pooled_over") == "agent seeds":
            bounds = [own[(agent, name)]["guarantee"]["validation_lower_bound"] for agent in p["agents"]
                      if own[(agent, name)]["guarantee"]["validation_accepted"]]
            assert p["guarantee"]["validation_lower_bound"] == (min(bounds) if bounds else None), name
    assert (folder.evaluation / "outcomes-CM.1.npz").exists()
    report = (folder.report / "report.md").read_text()
    assert "Each training seed's agent alone" in report and "CM.1 (seed" in report
