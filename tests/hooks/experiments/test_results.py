"""Typed result records (domains.hooks.experiments.results): the evaluation's cases travel as
records, and the files they are written to keep their JSON form (version 1) to the byte."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from affordance.errors import UnknownMeasurementError
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX, hook_column
from domains.hooks.experiments.results import CaseResult, EvaluationResults, Guarantee, Interval
from tests.hooks.tiny_run import tiny_run

DATA = Path(__file__).resolve().parents[1] / "data"
SEEDS2 = DATA / "evaluation_results_v1_seeds2.json"
"""evaluation/results.json of the tiny run with train.seeds = 2 (cases pooled over two agents,
agent_cases, pooled guarantee cases), written by the dict code before the records (commit 8e74aa5)."""
TINY_RESULTS_SHA256 = "813e23a6457363a62bbf183d89c304d66d58d4aa166a5e5c2747f8f7aa70a894"
"""sha256 of the tiny run's evaluation/results.json written by the dict code (commit 8e74aa5)."""


def _as_written(data: object) -> bytes:
    """The bytes affordance.atomic.write_json_atomic writes for ``data``."""
    return (json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def test_the_tiny_runs_results_are_the_bytes_the_dict_code_wrote() -> None:
    folder = tiny_run()[1].folder
    raw = (folder.evaluation / "results.json").read_bytes()
    assert hashlib.sha256(raw).hexdigest() == TINY_RESULTS_SHA256
    results = EvaluationResults.load(folder.evaluation / "results.json")
    assert _as_written(results.to_json()) == raw
    report = json.loads((folder.report / "results.json").read_text())
    assert report["evaluation"] == results.to_json()


def test_a_file_of_the_pooled_form_reads_back_to_the_byte() -> None:
    raw = SEEDS2.read_bytes()
    results = EvaluationResults.from_json(json.loads(raw))
    assert _as_written(results.to_json()) == raw
    assert results.agent_seeds is not None and len(results.agent_seeds) == 2
    assert results.agent_cases is not None
    assert {c.agent for c in results.agent_cases} == {"CM", "CM.1", "HM", "HM.1"}
    cm = results.case("CM")
    assert cm.pooled_over == "agent seeds" and cm.agents == ("CM", "CM.1")
    assert cm.per_agent is not None and len(cm.per_agent) == 2 and cm.figures.per_seed is None
    assert sum(a.executed for a in cm.per_agent) == cm.figures.executed
    pooled = [c.guarantee for c in results.cases if c.agents and c.guarantee is not None]
    assert pooled and all(g.pooled and isinstance(g.threshold, tuple) and len(g.threshold) == 2 for g in pooled)
    single = [c.guarantee for c in results.cases if not c.agents and c.guarantee is not None]
    assert single and not any(g.pooled for g in single)


def test_records_hold_what_the_figures_say() -> None:
    results = EvaluationResults.load(tiny_run()[1].folder.evaluation / "results.json")
    for c in results.cases:
        f = c.figures
        assert f.executed + f.discarded == f.drawn
        if f.success_pct is None:
            assert f.executed == 0 and c.success_ci_scenes == Interval(None, None)
        else:
            assert f.success_pct == pytest.approx(100.0 * f.successes / f.executed)
            assert f.success_ci.contains(f.success_pct, 1e-9) and c.success_ci_scenes.contains(f.success_pct, 1e-9)
        assert (c.guarantee is None) == ("-G:" not in c.name)
    assert results.policies == ("SLM", "RandomCM", "CM", "HM")
    with pytest.raises(InvalidConfigError, match=r"no case 'CM-I:0\.99'"):
        results.case("CM-I:0.99")


def test_a_case_with_a_renamed_or_missing_key_is_refused_naming_it() -> None:
    case = json.loads(SEEDS2.read_text())["cases"][0]
    renamed = {**{k: v for k, v in case.items() if k != "success_pct"}, "success_percent": case["success_pct"]}
    with pytest.raises(InvalidConfigError, match=r"missing keys \['success_pct'\], unknown keys \['success_percent'\]"):
        CaseResult.from_json(renamed)
    with pytest.raises(InvalidConfigError, match="an interval is"):
        Interval.from_json([1.0, 2.0, 3.0])
    g = {"target": 0.8, "confidence": 0.9, "threshold": 0.5, "validation_episodes": 3, "validation_accepted": 2,
         "validation_rate": 1.0, "validation_lower_bound": 0.4}
    with pytest.raises(InvalidConfigError, match=r"missing keys \['met_on_test'\]"):
        Guarantee.from_json(g)


def test_measurements_are_read_by_name() -> None:
    Y = np.array([[1.0, 0.0, 0.25], [0.0, 1.0, 0.5]])
    assert dict(MEASUREMENT_INDEX) == {"success": 0, "drop": 1, "ngom": 2}
    np.testing.assert_array_equal(hook_column(Y, "ngom"), [0.25, 0.5])
    with pytest.raises(UnknownMeasurementError, match="'sucess'"):
        hook_column(Y, "sucess")


def test_the_map_metrics_read_back_and_name_every_map_file() -> None:
    from domains.hooks.experiments.results import load_map_metrics

    folder = tiny_run()[1].folder
    path = folder.maps / "metrics.json"
    metrics = load_map_metrics(path)
    # JSON-equal; not byte-equal: the map stage writes each selection's losses keyed by int steps
    # (sorted as numbers), JSON reads them back as strings (sorted as text)
    assert {p: m.to_json() for p, m in metrics.items()} == json.loads(path.read_text())
    report = json.loads((folder.report / "results.json").read_text())["map"]
    assert {p: m.to_json() for p, m in metrics.items()} == report
    cm = metrics["CM"]
    assert cm.deployed.variant in cm.variants and cm.deployed.variant.endswith("pose+latent")
    assert cm.deployed.validation_loss == pytest.approx(min(cm.deployed.candidates.values()), abs=1e-6)
    for file in cm.files:
        assert (folder.maps / file).is_file()
    assert cm.n_train + cm.n_validation + cm.n_test == len(AffordanceDataset.load(folder.label_file("CM")))


def test_the_report_reads_back_to_the_byte_and_holds_the_records() -> None:
    from domains.hooks.experiments.report import PAPER_RESULTS
    from domains.hooks.experiments.results import ReportResults

    folder = tiny_run()[1].folder
    path = folder.report / "results.json"
    report = ReportResults.load(path)
    assert _as_written(report.to_json()) == path.read_bytes()
    assert report.evaluation == EvaluationResults.load(folder.evaluation / "results.json")
    assert report.run_config().task == "2C" and report.paper == PAPER_RESULTS["2C"]
    assert report.paper_figure("CM", "success_pct") == 65.5 and report.paper_figure("CM", "ngom_rotation") is None
    cm = report.risk_coverage["CM"]
    assert cm.episodes == report.test_calibration["CM"].episodes and cm.coverage[-1] == 1.0
    # the last point accepts every test episode: its success is the case's unfiltered success
    assert cm.success_pct[-1] == pytest.approx(report.evaluation.case("CM").figures.success_pct, abs=1e-3)


def test_a_report_older_than_the_curves_reads_and_a_renamed_key_is_refused() -> None:
    """``report/results.json`` written before the risk-coverage curves and the test calibration
    (commit 6d3fec8) reads with neither; a key of no version is named."""
    from domains.hooks.experiments.report import PAPER_RESULTS
    from domains.hooks.experiments.results import ReportResults

    old = {"config": {"name": "old", "task": "3C"}, "evaluation": json.loads(SEEDS2.read_text()), "map": {},
           "paper": {c: f.to_json() for c, f in PAPER_RESULTS["3C"].items()}, "figures": ["success_vs_discarded.png"],
           "stage_seconds": {"collect": 1.5}}
    report = ReportResults.from_json(old)
    assert report.risk_coverage == {} and report.test_calibration == {} and report.paper_figure("HM", "ngom") == 0.392
    assert report.evaluation.agent_cases is not None  # the pooled form of the seeds2 file
    with pytest.raises(InvalidConfigError, match=r"unknown keys \['calibration'\]"):
        ReportResults.from_json({**old, "calibration": {}})
    with pytest.raises(InvalidConfigError, match=r"paper figures.*missing keys \['ngom'\]"):
        ReportResults.from_json({**old, "paper": {"CM": {"success_pct": 1.0, "dropped_pct": 0.0,
                                                         "discarded_pct": 0.0}}})
