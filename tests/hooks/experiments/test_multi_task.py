"""``gam run --task all``: one pipeline per task, one table across tasks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.multi_task import folder_name, parse_tasks, run_tasks
from tests.hooks.tiny_run import tiny_config, tiny_run


def test_parse_tasks() -> None:
    assert parse_tasks("all") == ["2C", "3C", "4C", "3C+", "3S"]
    assert parse_tasks(" 3S,2C ") == ["3S", "2C"]
    for bad in ("2C,2C", "5C", ",", "2C,3c"):
        with pytest.raises(InvalidConfigError, match="distinct names among"):
            parse_tasks(bad)
    assert folder_name("paper", "3C+") == "paper-3Cplus"


def test_run_tasks_resumes_each_task_folder_and_tabulates_their_reports(tmp_path: Path) -> None:
    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny-2C")  # the tiny run is the 2C task of run "tiny"
    logs: list[str] = []
    out = run_tasks(tiny_config(), ["2C"], runs_dir=tmp_path, progress=False, log=logs.append)
    assert set(out["2C"].stages.values()) == {"skipped"}
    table = json.loads((tmp_path / "tiny" / "summary.json").read_text())
    report = json.loads((tmp_path / "tiny-2C" / "report" / "results.json").read_text())
    cases = report["evaluation"]["cases"]
    assert table["cases"] == [c["name"] for c in cases] and table["folders"] == {"2C": "tiny-2C"}
    for c in cases:
        assert table["table"]["2C"][c["name"]]["success_pct"] == c["success_pct"]
    md = (tmp_path / "tiny" / "summary.md").read_text()
    first = cases[0]
    cell = f"{first['success_pct']:.1f} [{first['success_ci'][0]:.1f}, {first['success_ci'][1]:.1f}]"
    assert f"| {first['name']} | {cell} |" in md
    figures = table["figures"]
    assert {"bars.png", "risk_coverage.png", "reliability.png", "filtered_scene_2C.png"} <= set(figures)
    for f in figures:
        assert (tmp_path / "tiny" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"]({f})" in md
    assert table["cross_task"] is None  # one task: nothing to transfer to


def test_cross_task_map_on_its_own_source_is_the_task_map_and_recomputes_the_evaluation(tmp_path: Path) -> None:
    from affordance import load_predictor
    from domains.hooks.experiments.cross_task import (
        CrossTaskResults,
        cross_task_maps,
        format_cross_task,
    )

    _root, summary = tiny_run()
    folder = summary.folder.root
    res = cross_task_maps({"2C": folder}, ["2C"], tmp_path, policies=("SLM", "CM"), intents=("I:0.5",))
    evaluated = {c["name"]: c for c in json.loads((folder / "evaluation" / "results.json").read_text())["cases"]}
    labels = json.loads((folder / "maps" / "metrics.json").read_text())
    for policy in ("SLM", "CM"):
        t = res.by_policy[policy].tasks["2C"]
        own, cross = t.own, t.cross
        # the task's own MAP, applied offline to the saved episodes, gives the evaluation's figures
        for key in ("executed", "discarded", "successes", "drops", "success_ci"):
            assert own.cases["I:0.5"].to_json()[key] == evaluated[f"{policy}-I:0.5"][key]
        assert own.auc == labels[policy][t.own_variant]["success_auc"]
        # trained on the same train rows with the same seed and selection, it is the same model
        assert cross.cases == own.cases and cross.auc == own.auc
        X = np.asarray(AffordanceDataset.load(folder / "labels" / f"{policy}.npz").X[:7])
        np.testing.assert_array_equal(load_predictor(tmp_path / "cross_task" / f"{policy}.npz").predict(X),
                                      load_predictor(folder / "maps" / f"{policy}.npz").predict(X))
    assert "| 2C (source) |" in format_cross_task(res)
    on_disk = (tmp_path / "cross_task.json").read_text()
    assert CrossTaskResults.from_json(json.loads(on_disk)) == res  # the file holds the record
    with pytest.raises(InvalidConfigError, match="cross-task sources"):
        cross_task_maps({"2C": folder}, ["3C"], tmp_path)
