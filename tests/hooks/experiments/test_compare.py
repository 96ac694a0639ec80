"""``gam study compare``: the rows are the evaluation's own figures, the paired differences are
per-TAG differences over the TAGs both executed, a big difference clears and none does not, and
names or folders the study cannot read are refused in one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.cli import main
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.compare import (
    compare_outcomes,
    group_instances,
    resolve_policies,
    study_compare,
)
from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
from domains.hooks.experiments.results import EvaluationResults
from tests.hooks.tiny_run import tiny_run


def _copy_of_tiny(tmp_path: Path) -> Path:
    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run, symlinks=True)
    return run


def _outcomes(rows: np.ndarray, scenes: np.ndarray, success: np.ndarray, drop: np.ndarray | None = None,
              seed_index: np.ndarray | None = None) -> AffordanceDataset:
    """A hand-built outcomes file's dataset: one episode per entry."""
    n = len(rows)
    drop = np.zeros(n) if drop is None else drop
    Y = np.column_stack([success, drop, np.zeros(n)]).astype(float)
    return AffordanceDataset(np.zeros((n, 1)), Y, HOOK_MEASUREMENTS, groups=np.asarray(scenes),
                             extras={"row": np.asarray(rows), "seed_index": np.zeros(n, dtype=np.int64)
                                     if seed_index is None else seed_index})


def test_the_rows_are_the_evaluations_figures_and_the_pair_the_difference_of_rates(tmp_path: Path) -> None:
    run = _copy_of_tiny(tmp_path)
    result = study_compare(run)
    assert result.policies == ("CM", "HM") and result.references == ("RandomCM",)  # defaults of the tiny run
    evaluation = EvaluationResults.load(run / "evaluation" / "results.json")
    for name in ("CM", "HM", "RandomCM"):
        case, row = evaluation.case(name).figures, result.row(name)
        assert row.success_pct == pytest.approx(case.success_pct) and row.episodes == case.executed
        assert (row.success_ci.lo, row.success_ci.hi) == pytest.approx((case.success_ci.lo, case.success_ci.hi))
        assert row.dropped_pct == pytest.approx(case.dropped_pct)
    # every test TAG executed by both (one evaluation seed): the paired difference is that of the rates
    for a, b in (("CM", "RandomCM"), ("HM", "RandomCM"), ("CM", "HM")):
        pair = result.pair(a, b)
        assert pair.tags == evaluation.n_test_tags
        assert pair.difference == pytest.approx(result.row(a).success_pct - result.row(b).success_pct)
        lo, hi = pair.difference_ci.lo, pair.difference_ci.hi
        assert lo is not None and hi is not None and lo <= pair.difference <= hi
        assert pair.clears_paired == (lo > 0 or hi < 0)
    written = json.loads((run / "compare" / "compare.json").read_text())
    assert written["bootstrap_seed"] == 0 and [p["a"] for p in written["pairs"]] == ["CM", "HM", "CM"]
    assert "- CM vs RandomCM: " in (run / "compare" / "compare.md").read_text()


def test_a_big_difference_clears_and_identical_outcomes_do_not() -> None:
    scenes = np.repeat(np.arange(30), 5)  # 30 scenes of 5 TAGs
    rows = np.arange(scenes.size)
    rng = np.random.default_rng(0)
    good, bad = (rng.random(rows.size) < 0.9).astype(float), (rng.random(rows.size) < 0.2).astype(float)
    out = {"CM": _outcomes(rows, scenes, good), "RandomCM": _outcomes(rows, scenes, bad)}
    _, pairs = compare_outcomes(out, ["CM"], ["RandomCM"])
    (pair,) = pairs
    assert pair.difference == pytest.approx(100 * (good.mean() - bad.mean()))
    assert pair.clears_paired and pair.paired_sign == "higher" and pair.intervals_disjoint
    assert pair.verdict().startswith(f"CM vs RandomCM: +{pair.difference:.1f} [") and "paired clears (CM higher)" \
        in pair.verdict()
    _, pairs = compare_outcomes(out, ["RandomCM"], ["CM"])  # the other way round: the sign turns
    assert pairs[0].difference == pytest.approx(-pair.difference) and pairs[0].paired_sign == "lower"

    same = {"CM": _outcomes(rows, scenes, good), "RandomCM": _outcomes(rows, scenes, good.copy())}
    (tie,) = compare_outcomes(same, ["CM"], ["RandomCM"])[1]
    assert tie.difference == 0.0 and (tie.difference_ci.lo, tie.difference_ci.hi) == (0.0, 0.0)
    assert not tie.clears_paired and tie.paired_sign is None and not tie.intervals_disjoint
    assert "paired does not clear; CP intervals overlap" in tie.verdict()


def test_a_stochastic_reference_is_paired_by_its_mean_per_tag_on_the_tags_both_executed() -> None:
    # A (deterministic) executed TAGs 0..5, B (3 episodes per TAG, one per evaluation seed) TAGs 2..7
    a_rows, a_scene = np.arange(6), np.array([0, 0, 1, 1, 2, 2])
    a = _outcomes(a_rows, a_scene, np.array([1, 0, 1, 1, 0, 1.0]))
    b_rows = np.tile(np.arange(2, 8), 3)
    b_scene = np.tile(np.array([1, 1, 2, 2, 3, 3]), 3)
    b_success = np.array([0, 1, 1, 0, 1, 1,  # seed 0, TAGs 2..7
                          0, 1, 0, 0, 1, 0,  # seed 1
                          1, 1, 0, 0, 1, 1.0])  # seed 2
    b = _outcomes(b_rows, b_scene, b_success, seed_index=np.repeat(np.arange(3), 6))
    rows, pairs = compare_outcomes({"CM": a, "RandomCM": b}, ["CM"], ["RandomCM"])
    by = {r.name: r for r in rows}
    assert by["RandomCM"].episodes == 18 and by["RandomCM"].test_tags == 6
    assert by["RandomCM"].success_pct == pytest.approx(100 * 10 / 18)
    (pair,) = pairs
    # TAGs 2..5 in common: A 1, 1, 0, 1; B's means over its seeds 1/3, 1, 1/3, 0
    assert pair.tags == 4 and pair.scenes == 2
    assert pair.difference == pytest.approx(100 * np.mean([1 - 1 / 3, 1 - 1, 0 - 1 / 3, 1 - 0]))


def test_seeds_are_compared_each_pooled_and_at_matching_index() -> None:
    scenes = np.repeat(np.arange(10), 4)
    rows = np.arange(scenes.size)
    rng = np.random.default_rng(1)
    names = ("CM", "CM.1", "CM.2", "AffSeq", "AffSeq.1", "RandomCM")
    success = {n: (rng.random(rows.size) < 0.5).astype(float) for n in names}
    out = {n: _outcomes(rows, scenes, success[n]) for n in names}
    assert group_instances(list(out)) == {"CM": ("CM", "CM.1", "CM.2"), "AffSeq": ("AffSeq", "AffSeq.1"),
                                          "RandomCM": ("RandomCM",)}
    rows_, pairs = compare_outcomes(out, ["AffSeq", "CM"], ["RandomCM"], seed=3)
    by = {r.name: r for r in rows_}
    pooled = by["CM (pooled)"]
    assert pooled.pooled and pooled.instances == ("CM", "CM.1", "CM.2") and pooled.episodes == 3 * rows.size
    assert pooled.success_pct == pytest.approx(100 * np.mean([success[n] for n in ("CM", "CM.1", "CM.2")]))
    got = [(p.a, p.b, p.kind) for p in pairs]
    assert ("CM.2", "RandomCM", "reference") in got and ("CM (pooled)", "RandomCM", "reference") in got
    assert [g for g in got if g[2] != "reference"] == [("AffSeq", "CM", "seed"), ("AffSeq.1", "CM.1", "seed"),
                                                       ("AffSeq (pooled)", "CM (pooled)", "pooled")]
    seed_pair = next(p for p in pairs if (p.a, p.b) == ("AffSeq.1", "CM.1"))
    assert seed_pair.difference == pytest.approx(100 * (success["AffSeq.1"] - success["CM.1"]).mean())


def test_outcomes_that_put_a_tag_in_two_scenes_are_refused() -> None:
    rows = np.arange(4)
    a = _outcomes(rows, np.array([0, 0, 1, 1]), np.ones(4))
    b = _outcomes(rows, np.array([0, 1, 1, 1]), np.zeros(4))
    with pytest.raises(InvalidConfigError, match="different scenes"):
        compare_outcomes({"CM": a, "RandomCM": b}, ["CM"], ["RandomCM"])
    with pytest.raises(InvalidConfigError, match="measurement must be one of success, drop"):
        compare_outcomes({"CM": a, "RandomCM": a}, ["CM"], ["RandomCM"], measurement="ngom")


def test_unknown_policies_are_refused_listing_the_runs_instances(tmp_path: Path) -> None:
    run = _copy_of_tiny(tmp_path)
    with pytest.raises(InvalidConfigError, match=r"--policies AffSeq: AffSeq is not a policy .* instances are CM, "
                                                 r"HM, RandomCM, SLM"):
        resolve_policies(run, ["AffSeq"], None)
    with pytest.raises(InvalidConfigError, match=r"CM\.1: a training seed's instance"):
        resolve_policies(run, ["CM.1"], None)
    with pytest.raises(InvalidConfigError, match="named by both"):
        resolve_policies(run, ["CM", "RandomCM"], ["RandomCM"])
    assert resolve_policies(run, ["HM"], ["SLM", "RandomCM"]) == (("HM",), ("SLM", "RandomCM"))


def test_the_command_line_refuses_a_folder_without_evaluation_outputs_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "r"
    run.mkdir()
    _root, summary = tiny_run()
    shutil.copy(summary.folder.config, run / "config.json")  # a run folder whose evaluate stage never ran
    assert main(["study", "compare", "--run", str(run), "--policies", "CM"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gam study") and "no evaluation outputs" in err[0] \
        and "results.json" in err[0], err
    assert sorted(p.name for p in run.iterdir()) == ["config.json"]  # nothing written

    full = _copy_of_tiny(tmp_path)
    assert main(["study", "compare", "--run", str(full), "--policies", "AffSeq"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "AffSeq" in err[0] and "CM, HM, RandomCM, SLM" in err[0], err
    assert not (full / "compare").exists()
    assert main(["study", "compare", "--run", str(full), "--references", "SLM", "--bootstrap-seed", "4",
                 "--measurement", "drop", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "| CM | SLM |" in out and "Paired differences of dropped %" in out
    written = json.loads((full / "compare" / "compare.json").read_text())
    assert written["bootstrap_seed"] == 4 and written["measurement"] == "drop" and written["references"] == ["SLM"]
    assert json.loads((full / "compare" / "study.json").read_text())["config"]["bootstrap_seed"] == 4
