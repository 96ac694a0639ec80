"""The drop-guarantee mode (``evaluate.drop_guarantees``, cases ``<policy>-GD:<t>``): strategy II
with a threshold on P(drop) chosen on validation scenes so that drops among the kept TAGs are at
most a target with a stated confidence."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordance import AffordanceDataset, Measurement
from affordance.calibration import choose_threshold, clopper_pearson_upper
from affordance.filters import IntentFilter
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig, parse_intent
from domains.hooks.experiments.evaluation import (
    auto_min_kept,
    drop_guaranteed_threshold,
    paired_scene_rate_difference,
    pooled_drop_guarantee_bound,
)
from domains.hooks.experiments.results import EvaluationResults, Guarantee, Interval
from domains.hooks.grasping.split import SPLITS
from tests.hooks.tiny_run import tiny_config, tiny_run

MS = [Measurement("success", kind="probability"), Measurement("drop", kind="probability"),
      Measurement("ngom", kind="value", unit="m")]


def _true_drop(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-(2.0 * x - 4.0)))  # rare drops, concentrated at large x (about 5 % overall)


class _Underconfident:
    """Ranks TAGs by their true drop probability but predicts a third of it (a badly calibrated
    drop head, as the runs' MAPs are): the paper's II:0.1 then discards almost nothing."""

    measurements = MS

    def predict(self, Z):
        Z = np.asarray(Z)
        return np.column_stack([np.full(len(Z), 0.6), _true_drop(Z[:, 0]) / 3.0, np.zeros(len(Z))])


def _labels(n: int, rollouts: int, seed: int) -> tuple[AffordanceDataset, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 2))
    drops = rng.binomial(rollouts, _true_drop(X[:, 0]))  # drops among r rollouts per TAG
    split = np.where(np.arange(n) % 2 == 0, SPLITS.index("test"), SPLITS.index("validation"))
    Y = np.column_stack([np.full(n, 0.6), drops / rollouts, np.zeros(n)])
    return AffordanceDataset(X, Y, MS, extras={"split": split, "row": np.arange(n)}), split


def test_drop_guarantees_are_parsed_and_bad_targets_refused_by_name():
    assert RunConfig().evaluate.drop_guarantees == ()
    assert RunConfig(evaluate={"drop_guarantees": [0.02, 0.05]}).evaluate.drop_guarantees == (0.02, 0.05)
    for bad in ([1.5], [0.0], [0.02, 0.02]):
        with pytest.raises(InvalidConfigError, match=r"drop_guarantees must be distinct rates in \(0, 1\)"):
            RunConfig(evaluate={"drop_guarantees": bad})
    with pytest.raises(InvalidConfigError, match=r"drop_guarantees"):
        RunConfig(evaluate={"drop_guarantees": "low"})


def test_no_drop_guarantee_keeps_the_fingerprints_a_target_changes_them():
    plain = RunConfig()
    assert RunConfig(evaluate={"drop_guarantees": []}).fingerprint("evaluate") == plain.fingerprint("evaluate")
    assert plain.fingerprint_version("evaluate") < RunConfig(evaluate={"drop_guarantees": [0.02]}) \
        .fingerprint_version("evaluate")
    assert RunConfig(evaluate={"drop_guarantees": [0.02]}).fingerprint("evaluate") != plain.fingerprint("evaluate")


def test_the_sequence_starts_where_half_the_target_could_pass():
    for target, confidence in ((0.02, 0.9), (0.05, 0.95), (0.1, 0.9)):
        n = auto_min_kept(target, confidence)
        assert clopper_pearson_upper(np.floor(n * target / 2), n, confidence) <= target
        assert clopper_pearson_upper(np.floor((n - 1) * target / 2), n - 1, confidence) > target
    # below it even a clean start fails: no drop among n - 1 kept TAGs cannot pass 0.02
    assert clopper_pearson_upper(0, 112, 0.9) > 0.02
    with pytest.raises(InvalidConfigError, match="target and a confidence in"):
        auto_min_kept(0.0, 0.9)


def test_the_drop_guarantee_keeps_a_set_under_the_target_where_the_papers_threshold_does_nothing():
    target = 0.02
    labels, split = _labels(8000, rollouts=1, seed=0)
    pred = _Underconfident()
    g = drop_guaranteed_threshold(labels, pred, target, 0.9, rollouts=1, min_accepted=30)
    val, test = split == SPLITS.index("validation"), split == SPLITS.index("test")
    assert g.direction == "at_most" and g.n_heldout == val.sum()
    assert g.threshold is not None and g.bound <= target and g.n_accepted >= auto_min_kept(target, 0.9)
    X_test = np.asarray(labels.X)[test]
    true = _true_drop(X_test[:, 0])
    assert true.mean() > 2 * target  # unfiltered, the policy drops well above the target
    keep = g.accept(pred.predict(X_test)[:, 1])
    assert 0.2 < keep.mean() < 1.0 and true[keep].mean() <= target
    # the paper's strategy II at its lowest threshold keeps nearly everything: its drops stay above the target
    paper = IntentFilter(pred, parse_intent("II:0.1")).accept(X_test)
    assert paper.mean() > 0.9 and true[paper].mean() > target
    # it is the core's chooser on the validation episodes, started at auto_min_kept
    s = pred.predict(np.asarray(labels.X)[val])[:, 1]
    ref = choose_threshold(s, np.asarray(labels.Y)[val, 1], target, confidence=0.9, direction="at_most",
                           min_accepted=auto_min_kept(target, 0.9))
    assert (ref.threshold, ref.n_accepted, ref.n_events) == (g.threshold, g.n_accepted, g.n_events)


def test_each_label_rollout_of_a_tag_counts_as_an_episode():
    labels, split = _labels(2000, rollouts=3, seed=1)
    g = drop_guaranteed_threshold(labels, _Underconfident(), 0.03, 0.9, rollouts=3, min_accepted=30)
    val = split == SPLITS.index("validation")
    assert g.n_heldout == 3 * val.sum()
    kept = _Underconfident().predict(np.asarray(labels.X)[val])[:, 1] <= g.threshold
    assert g.n_accepted == 3 * kept.sum()
    assert g.n_events == round(3 * float(np.asarray(labels.Y)[val, 1][kept].sum()))


def test_where_nothing_passes_the_case_keeps_nothing():
    rng = np.random.default_rng(2)
    n = 600
    X = rng.normal(size=(n, 2))
    split = np.full(n, SPLITS.index("validation"))
    Y = np.column_stack([np.full(n, 0.5), rng.binomial(1, 0.2, n), np.zeros(n)])  # drops at 20 %, everywhere
    labels = AffordanceDataset(X, Y, MS, extras={"split": split, "row": np.arange(n)})
    g = drop_guaranteed_threshold(labels, _Underconfident(), 0.02, 0.9, rollouts=1, min_accepted=30)
    assert g.threshold is None and g.n_accepted == 0
    assert not g.accept(_Underconfident().predict(X)[:, 1]).any()


def test_the_paired_difference_shares_the_resampled_scenes():
    rng = np.random.default_rng(3)
    scenes = np.repeat(np.arange(80), 6)
    drop = (rng.random(scenes.size) < 0.05).astype(float)
    keep = drop == 0  # a perfect filter
    point, (lo, hi) = paired_scene_rate_difference(scenes, keep, drop, 0.95)
    assert point == pytest.approx(-100.0 * drop.mean())
    assert lo is not None and hi is not None and lo <= point <= hi < 0.0
    same, (slo, shi) = paired_scene_rate_difference(scenes, np.ones(scenes.size, dtype=bool), drop, 0.95)
    assert same == 0.0 and slo == shi == 0.0  # keeping everything: no difference on any resample
    assert paired_scene_rate_difference(scenes, np.zeros(scenes.size, dtype=bool), drop, 0.95) == (None, [None, None])
    with pytest.raises(InvalidConfigError, match="equal, non-empty"):
        paired_scene_rate_difference(scenes, keep[:-1], drop, 0.95)


def test_a_pooled_drop_guarantee_is_bounded_by_its_weakest_keeping_agent():
    def agent(thr, kept, rate, upper):
        return Guarantee(target=0.05, confidence=0.9, threshold=thr, validation_episodes=200, validation_accepted=kept,
                         validation_rate=rate, validation_lower_bound=None, met_on_test=None, measurement="drop",
                         validation_upper_bound=upper)

    got = pooled_drop_guarantee_bound([agent(0.01, 100, 0.01, 0.04), agent(None, 0, None, None),
                                       agent(0.02, 50, 0.04, 0.049)], 0.9)
    assert got["validation_upper_bound"] == 0.049
    assert got["validation_rate"] == pytest.approx((1 + 2) / 150)
    assert got["joint_confidence"] == pytest.approx(0.8)
    assert pooled_drop_guarantee_bound([agent(None, 0, None, None)], 0.9)["validation_upper_bound"] is None


def test_a_drop_guarantee_round_trips_and_a_success_one_keeps_its_version_1_keys():
    drop = Guarantee(target=0.02, confidence=0.9, threshold=0.004, validation_episodes=629, validation_accepted=202,
                     validation_rate=0.005, validation_lower_bound=None, met_on_test=True, measurement="drop",
                     validation_upper_bound=0.019, test_difference_pct=-2.1,
                     test_difference_ci_scenes=Interval(-3.5, -0.7))
    assert Guarantee.from_json(json.loads(json.dumps(drop.to_json()))) == drop
    success = Guarantee(target=0.8, confidence=0.9, threshold=0.7, validation_episodes=100, validation_accepted=40,
                        validation_rate=0.9, validation_lower_bound=0.81, met_on_test=True)
    assert set(success.to_json()) == {"target", "confidence", "threshold", "validation_episodes",
                                      "validation_accepted", "validation_rate", "validation_lower_bound", "met_on_test"}


@pytest.mark.slow
def test_a_run_with_a_drop_guarantee_reports_its_cases(tmp_path):
    """The tiny run's validation split is a handful of TAGs: no threshold can pass, so each GD case
    discards every TAG, and the report says so."""
    import shutil

    from domains.hooks.experiments.pipeline import run_pipeline

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    evaluate = {**tiny_config().evaluate.model_dump(mode="json"), "drop_guarantees": [0.05]}
    out = run_pipeline(tiny_config(evaluate=evaluate), runs_dir=tmp_path, force=True, progress=False,
                       log=lambda _: None)
    assert out.stages["label"] == "skipped" and out.stages["evaluate"] == "ran"
    data = json.loads((tmp_path / "tiny" / "evaluation" / "results.json").read_text())
    results = EvaluationResults.from_json(data)
    gd = [c for c in results.cases if c.name.endswith("-GD:0.05")]
    assert [c.policy for c in gd] == ["SLM", "RandomCM", "CM"]  # the policies with filtered cases
    for c in gd:
        g = c.guarantee
        assert g is not None and g.measurement == "drop" and g.threshold is None
        assert c.figures.executed == 0 and c.figures.discarded == c.figures.drawn and g.met_on_test is None
    report = (tmp_path / "tiny" / "report" / "report.md").read_text()
    assert "## Drop-guarantee mode" in report and "| SLM-GD:0.05 | 0.05 |" in report and "none passed" in report
