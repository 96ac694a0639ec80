"""``gam study agents`` on the tiny run: every policy on every held-out test TAG."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.experiments.agents_study import study_agents
from tests.hooks.tiny_run import tiny_run


def test_study_runs_every_policy_on_every_test_tag_and_agrees_with_the_labels(tmp_path: Path) -> None:
    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    results = study_agents(run, agents=["CM"], seeds=[7], random_rollouts=2, workers=1, progress=False)
    labels = AffordanceDataset.load(run / "labels" / "CM.npz")
    test = np.flatnonzero(labels.extras["split"] == 2)  # SPLITS.index("test")
    n = results["n_test_tags"]
    assert n == test.size > 0 and results["test_rows"] == labels.extras["row"][test].tolist()
    pol = results["policies"]
    assert pol["SLM"]["episodes"] == n and pol["RandomCM"]["episodes"] == 2 * n and pol["CM"]["episodes"] == n
    # the greedy agent is deterministic and the physics too: the study's test outcomes are the
    # label stage's CM labels of the same TAGs
    assert pol["CM"]["successes"] == round(float(labels.Y[test, 0].sum()))
    lo, hi = pol["CM"]["success_ci"]
    assert lo <= pol["CM"]["success_pct"] <= hi
    # the paired comparison is the mean per-TAG difference, inside its scene-bootstrap interval
    per_tag = results["per_tag_success"]
    assert len(per_tag["CM"]) == len(results["test_scenes"]) == n
    for p in results["paired"]:
        diff = 100.0 * np.mean(np.subtract(per_tag[p["policy"]], per_tag[p["baseline"]]))
        assert p["difference_pts"] == pytest.approx(diff)
        lo, hi = p["scene_bootstrap_ci"]
        assert lo - 1e-9 <= diff <= hi + 1e-9
    assert {(p["policy"], p["baseline"]) for p in results["paired"]} == {("CM", "RandomCM"), ("CM", "SLM")}
    out = run / "study-agents"
    assert json.loads((out / "results.json").read_text())["policies"]["CM"]["successes"] == pol["CM"]["successes"]
    assert "| CM (seeds 7 pooled) |" in (out / "table.md").read_text()
    for fig in ("policies.png", "curves.png"):
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_rerun_reuses_the_outcomes_it_already_has_and_reruns_what_changed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import domains.hooks.experiments.agents_study as agents_study

    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    first = study_agents(run, agents=["CM"], seeds=[7], random_rollouts=2, workers=1, progress=False)
    cache = run / "study-agents" / "outcomes"
    assert sorted(p.name for p in cache.iterdir()) == ["CM-s7.npz", "RandomCM.npz", "SLM.npz"]
    rolled: list[str] = []
    real = agents_study.run_rollouts

    def counting(work, keep, **kw):  # type: ignore[no-untyped-def]
        rolled.append(work[0][0].policy)
        return real(work, keep, **kw)

    monkeypatch.setattr(agents_study, "run_rollouts", counting)
    again = study_agents(run, agents=["CM"], seeds=[7], random_rollouts=2, workers=1, progress=False)
    assert rolled == [] and again["per_tag_success"] == first["per_tag_success"]
    # another rollout count is other rollouts; a damaged file is rolled out again, not trusted
    (cache / "SLM.npz").write_bytes((cache / "SLM.npz").read_bytes()[:-40])
    third = study_agents(run, agents=["CM"], seeds=[7], random_rollouts=3, workers=1, progress=False)
    assert rolled == ["SLM", "RandomCM"] and third["policies"]["RandomCM"]["episodes"] == 3 * third["n_test_tags"]
    assert third["per_tag_success"]["SLM"] == first["per_tag_success"]["SLM"]
