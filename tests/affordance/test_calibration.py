"""Calibration scores, the row-level threshold chooser and the deployed rule's guarantee."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from affordance.calibration import (
    CalibratedRule,
    brier_score,
    calibrate,
    calibration_report,
    calibration_set,
    choose_threshold,
    clopper_pearson_lower,
    clopper_pearson_upper,
    expected_calibration_error,
    format_calibration_report,
    quantile_thresholds,
    reliability_curve,
    risk_coverage_curve,
)
from affordance.data import AffordanceDataset
from affordance.errors import InvalidInputError, MeasurementMismatchError, ShapeError
from affordance.intents import AtLeast, AtMost, NearBest
from affordance.measurements import Measurement
from affordance.selection import BestOfK, FirstAccepted, IntentThenBest, ParetoChoice


def test_perfectly_calibrated_has_small_ece() -> None:
    rng = np.random.default_rng(0)
    p = rng.random(40_000)
    y = (rng.random(40_000) < p).astype(float)
    assert expected_calibration_error(y, p, n_bins=10) < 0.015
    y_bad = (rng.random(40_000) < p**2).astype(float)  # overconfident predictor
    assert expected_calibration_error(y_bad, p, n_bins=10) > 0.1


def test_reliability_curve_bins() -> None:
    p = np.array([0.05, 0.15, 0.15, 1.0, 0.95])
    y = np.array([0.0, 1.0, 0.0, 1.0, 1.0])
    c = reliability_curve(y, p, n_bins=10)
    np.testing.assert_allclose(c.bin_edges, np.linspace(0, 1, 11))
    assert c.counts.tolist() == [1, 2, 0, 0, 0, 0, 0, 0, 0, 2]
    assert c.observed_rate[1] == 0.5 and np.isnan(c.observed_rate[2])
    np.testing.assert_allclose(c.mean_predicted[9], 0.975)


def test_brier_and_validation() -> None:
    assert brier_score([1, 0], [0.5, 0.5]) == 0.25
    assert brier_score([0.3], [0.3]) == 0.0  # rates are accepted as targets
    with pytest.raises(InvalidInputError, match=r"p_hat must lie in \[0, 1\]"):
        brier_score([1], [1.2])
    with pytest.raises(ShapeError, match="equal length"):
        brier_score([1, 0], [0.5])
    with pytest.raises(InvalidInputError, match="n_bins"):
        reliability_curve([1], [0.5], n_bins=0)


class Table:
    """A minimal AffordancePredictor: column 0 = x0 clipped to [0, 1], column 1 = 2 * x1."""

    measurements = (Measurement("success", kind="probability"), Measurement("cost", kind="value"))

    def predict(self, X: np.ndarray) -> np.ndarray:
        return np.stack([np.clip(X[:, 0], 0, 1), 2 * X[:, 1]], axis=1)


def test_calibration_report() -> None:
    rng = np.random.default_rng(1)
    X = np.stack([rng.random(5000), rng.random(5000)], axis=1)
    Y = np.stack([(rng.random(5000) < X[:, 0]).astype(float), 2 * X[:, 1] + 0.1], axis=1)
    ds = AffordanceDataset(X, Y, Table.measurements)
    rows = calibration_report(Table(), ds)
    assert rows["success"].ece is not None and rows["success"].ece < 0.04
    assert rows["success"].brier is not None and 0.1 < rows["success"].brier < 0.25
    assert rows["cost"].ece is None and rows["cost"].mae == pytest.approx(0.1)
    text = format_calibration_report(rows)
    assert "success" in text and "cost" in text
    other = AffordanceDataset(X, Y[:, :1], Table.measurements[:1])
    with pytest.raises(MeasurementMismatchError):
        calibration_report(Table(), other)


def test_clopper_pearson_closed_forms() -> None:
    n, conf = 20, 0.9
    assert clopper_pearson_lower(n, n, conf) == pytest.approx(0.1 ** (1 / n))
    assert clopper_pearson_lower(0, n, conf) == 0.0
    assert clopper_pearson_upper(0, n, conf) == pytest.approx(1 - 0.1 ** (1 / n))
    assert clopper_pearson_upper(n, n, conf) == 1.0
    lo, hi = clopper_pearson_lower(30, 100, conf), clopper_pearson_upper(30, 100, conf)
    assert lo < 0.3 < hi


def test_at_least_guarantee_holds_in_simulation() -> None:
    """Overconfident predictor: true P(success | p) = p^2, scores p ~ U(0, 1).

    Then r(t) = E[p^2 | p >= t] = (1 + t + t^2) / 3; the oracle threshold for r >= 0.8 is
    t* = (sqrt(6.6) - 1) / 2 ~ 0.785. The returned t must satisfy r(t) >= 0.8 in at least
    ~confidence of the repetitions (binomial slack allowed).
    """
    rng = np.random.default_rng(2)
    target, conf, reps = 0.8, 0.9, 200
    ok = found = 0
    chosen: list[float] = []
    for _ in range(reps):
        p = rng.random(1500)
        y = (rng.random(1500) < p**2).astype(float)
        res = choose_threshold(p, y, target_rate=target, confidence=conf)
        if res.threshold is None:
            continue  # no threshold is not a success: counted against ``found`` below
        found += 1
        t = res.threshold
        ok += (1 + t + t * t) / 3 >= target
        chosen.append(t)
        assert res.bound >= target and res.n_accepted >= 50
    assert found / reps >= 0.95  # not vacuous: a threshold is found almost always
    assert ok / reps >= conf - 0.04  # the guarantee, over all repetitions, with binomial slack
    t_star = (np.sqrt(12 * target - 3) - 1) / 2  # root of (1 + t + t^2) / 3 = target
    assert t_star < np.median(chosen) < t_star + 0.1  # and not needlessly conservative


def test_at_least_meets_target_on_fresh_data() -> None:
    rng = np.random.default_rng(3)
    p = rng.random(2000)
    y = (rng.random(2000) < p**2).astype(float)
    res = choose_threshold(p, y, target_rate=0.8, confidence=0.95)
    assert res.threshold is not None and 0.78 < res.threshold < 0.95
    fresh_p = rng.random(200_000)
    fresh_y = rng.random(200_000) < fresh_p**2
    acc = res.accept(fresh_p)
    assert fresh_y[acc].mean() >= 0.8


def test_at_most_guarantee_holds_in_simulation() -> None:
    """Violation probability s^2 for score s ~ U(0, 1); accept s <= t: rate E[s^2 | s <= t] = t^2 / 3.

    The oracle threshold for a rate <= 0.1 is t* = sqrt(0.3) ~ 0.548. "No threshold" is not
    counted as a success: a threshold must be found almost always, violate the target in at
    most ~(1 - confidence) of the repetitions, and not be needlessly conservative (median
    close below t*).
    """
    rng = np.random.default_rng(4)
    target, conf, reps = 0.1, 0.9, 200
    t_star = np.sqrt(3 * target)
    chosen = []
    for _ in range(reps):
        s = rng.random(1500)
        v = (rng.random(1500) < s**2).astype(float)
        res = choose_threshold(s, v, target_rate=target, confidence=conf, direction="at_most")
        if res.threshold is not None:
            assert res.bound <= target
            np.testing.assert_array_equal(res.accept(s), s <= res.threshold)
            chosen.append(res.threshold)
    t = np.array(chosen)
    assert t.size / reps >= 0.95
    violations = int(np.sum(t**2 / 3 > target))
    assert violations / reps <= 1 - conf + 0.04  # binomial slack over 200 repetitions
    assert 0.85 * t_star < np.median(t) < t_star


def test_no_threshold_when_target_unreachable() -> None:
    rng = np.random.default_rng(5)
    p = rng.random(500)
    y = (rng.random(500) < 0.3).astype(float)  # uninformative scores, 30 % success
    res = choose_threshold(p, y, target_rate=0.9)
    assert res.threshold is None and not res.accept(p).any()


def test_threshold_validation() -> None:
    with pytest.raises(InvalidInputError, match="0/1"):
        choose_threshold([0.5, 0.6], [0.5, 1.0], 0.8)
    with pytest.raises(InvalidInputError, match="direction"):
        choose_threshold([0.5], [1], 0.8, direction="above")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="target_rate"):
        choose_threshold([0.5], [1], 1.5)
    with pytest.raises(ShapeError):
        choose_threshold([0.5, 0.2], [1], 0.5)


def test_at_most_on_value_scores_uses_their_range() -> None:
    """NGOM-style: score = predicted displacement in metres, outcome = 1 if it exceeded 0.2 m."""
    rng = np.random.default_rng(6)
    ngom_hat = rng.uniform(0.0, 3.0, size=3000)
    exceeded = (rng.random(3000) < ngom_hat / 3.0).astype(float)  # P(violation) = s / 3
    res = choose_threshold(ngom_hat, exceeded, target_rate=0.2, confidence=0.95, direction="at_most")
    # accepted rate for s <= t is t / 6, so t must stay below 1.2
    assert res.threshold is not None and 0.6 < res.threshold < 1.2
    assert res.empirical_rate <= 0.2 and res.n_accepted == int((ngom_hat <= res.threshold).sum())


def test_numpy_scalars_are_accepted_like_python_numbers() -> None:
    rng = np.random.default_rng(7)
    p = rng.random(800)
    y = (rng.random(800) < p).astype(float)
    ref = choose_threshold(p, y, 0.7, 0.9, min_accepted=50)
    alt = choose_threshold(p, y, np.float32(0.7), np.float64(0.9), min_accepted=np.int64(50))
    assert alt.threshold == ref.threshold and alt.n_accepted == ref.n_accepted
    assert alt.target_rate == pytest.approx(0.7) and isinstance(alt.target_rate, float)
    assert expected_calibration_error(y, p, n_bins=np.int32(5)) == expected_calibration_error(y, p, n_bins=5)
    assert clopper_pearson_lower(3, 10, np.float32(0.9)) == pytest.approx(clopper_pearson_lower(3, 10, 0.9))


@pytest.mark.parametrize(
    ("call", "argument"),
    [
        (lambda: choose_threshold(["0.5", "0.7"], [1, 0], 0.5), "p_hat_heldout"),
        (lambda: choose_threshold([0.5, 0.7], ["1", "0"], 0.5), "outcomes_heldout"),
        (lambda: choose_threshold([0.5, 0.7], [1, 0], "0.5"), "target_rate"),
        (lambda: choose_threshold([0.5, 0.7], [1, 0], 0.5, confidence="high"), "confidence"),
        (lambda: choose_threshold([0.5, 0.7], [1, 0], 0.5, min_accepted=2.0), "min_accepted"),
        (lambda: choose_threshold([0.5, 0.7], [1, 0], 0.5, thresholds=["a"]), "thresholds"),
        (lambda: choose_threshold([0.5, 0.7], [1, 0], True), "target_rate"),
        (lambda: brier_score("1", "0.5"), "y_true"),
        (lambda: reliability_curve([1], ["0.5"]), "p_hat"),
        (lambda: reliability_curve([1], [0.5], n_bins="10"), "n_bins"),
        (lambda: clopper_pearson_lower(3, 10, "0.9"), "confidence"),
        (lambda: clopper_pearson_upper("3", 10, 0.9), "k"),
        (lambda: clopper_pearson_upper(11, 10, 0.9), "k and n"),
    ],
)
def test_bad_types_are_typed_errors_naming_the_argument(call: Any, argument: str) -> None:
    with pytest.raises(InvalidInputError, match=argument):
        call()


@pytest.mark.parametrize("direction", ["at_least", "at_most"])
def test_risk_coverage_matches_every_threshold_by_brute_force(direction: Any) -> None:
    rng = np.random.default_rng(3)
    s = np.round(rng.random(300), 1)  # many ties: 11 distinct scores
    y = np.column_stack([rng.random(300) < s, rng.random(300)])  # (n, 2)
    c = risk_coverage_curve(s, y, direction=direction)
    assert c.thresholds.size == np.unique(s).size
    for t, cov, n, m in zip(c.thresholds, c.coverage, c.accepted, c.mean_outcome, strict=True):
        acc = s >= t if direction == "at_least" else s <= t
        assert n == acc.sum() and cov == pytest.approx(acc.mean())
        np.testing.assert_allclose(m, y[acc].mean(axis=0))
    assert c.coverage[-1] == 1.0 and np.all(np.diff(c.coverage) > 0)


def test_risk_coverage_of_an_informative_score_beats_its_reverse() -> None:
    rng = np.random.default_rng(4)
    p = rng.random(2000)
    y = (rng.random(2000) < p).astype(float)
    good = risk_coverage_curve(p, y)
    bad = risk_coverage_curve(-p, y)
    at = np.searchsorted(good.coverage, 0.2)
    assert good.mean_outcome[at, 0] > 0.8 > 0.3 > bad.mean_outcome[np.searchsorted(bad.coverage, 0.2), 0]


def test_risk_coverage_rejects_bad_input() -> None:
    with pytest.raises(ShapeError, match="outcomes"):
        risk_coverage_curve([0.1, 0.2], [1, 0, 1])
    with pytest.raises(ShapeError, match="scores"):
        risk_coverage_curve([], [])
    with pytest.raises(InvalidInputError, match="direction"):
        risk_coverage_curve([0.1], [1], direction="up")  # type: ignore[arg-type]


# ---------------------------------------------------------------------- the default grid
def test_quantile_thresholds_accept_even_fractions_of_the_rows() -> None:
    s = np.random.default_rng(0).random(1000)
    grid = quantile_thresholds(s, 100)
    assert grid.size == 100 and np.all(np.diff(grid) < 0)  # strictest first
    accepted = (s[None, :] >= grid[:, None]).sum(axis=1)
    assert accepted.tolist() == list(range(10, 1001, 10))
    low = quantile_thresholds(s, 4, "at_most")
    assert (s[None, :] <= low[:, None]).sum(axis=1).tolist() == [250, 500, 750, 1000]
    # tied scores enter together, and a repeated threshold is tested once
    assert quantile_thresholds([0.5, 0.5, 0.5, 0.9], 4).tolist() == [0.9, 0.5]


def test_the_default_grid_steps_by_quantiles_and_an_explicit_grid_is_kept() -> None:
    rng = np.random.default_rng(1)
    p = rng.random(2000)
    y = (rng.random(2000) < p).astype(float)
    res = choose_threshold(p, y, 0.8, 0.9)
    assert res.threshold in set(quantile_thresholds(p, 100).tolist()) and res.n_tested <= 100
    dense = choose_threshold(p, y, 0.8, 0.9, thresholds=np.linspace(0, 1, 1001))
    assert dense.threshold is not None and round(dense.threshold * 1000) == dense.threshold * 1000
    assert res.n_tested < dense.n_tested  # each quantile step adds n / 100 = 20 rows
    assert res.bound >= 0.8 and dense.bound >= 0.8


# ---------------------------------------------------------------------- the deployed rule
SUCCESS = (Measurement("success", kind="probability"),)


class _P:
    """P(success) is the candidate's only feature."""

    measurements = SUCCESS

    def predict(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X)[:, :1]


def _toy_set(rng: np.random.Generator, n: int = 300, k: int = 5) -> tuple[AffordanceDataset, np.ndarray]:
    """n states x k candidates; the prediction is the true success probability plus noise."""
    z = rng.normal(0.5, 1.5, (n, 1)) + rng.normal(0, 1, (n, k))
    p = 1 / (1 + np.exp(-z))
    ph = 1 / (1 + np.exp(-(z + rng.normal(0, 0.8, (n, k)))))
    y = (rng.random((n, k)) < p).astype(float)
    data = AffordanceDataset(ph.reshape(-1, 1), y.reshape(-1, 1), SUCCESS, groups=np.repeat(np.arange(n), k))
    return data, p


def _brute_force(rule: Any, data: AffordanceDataset, target: float, conf: float, scope: str, min_states: int):
    """The fixed sequence spelled out with choose_batch at each quantile threshold."""
    T, valid, _rows, _ = rule.padded_table(data.X, data.groups)
    considered = valid[:, : rule.k or valid.shape[1]]  # every state has all its candidates here
    best = np.where(considered, T[:, : considered.shape[1], 0], -np.inf).max(axis=1)  # over the k considered
    out = None
    started = False
    for key in quantile_thresholds(best, 100):
        c = rule.with_threshold(key * rule.score.sign).choose_batch(data.X, data.groups)
        scope_mask = c.accepted if scope == "accepted" else c.acted
        if not started and scope_mask.sum() < min_states:
            continue
        started = True
        k = data.Y[c.row[scope_mask], 0].sum()
        if clopper_pearson_lower(k, scope_mask.sum(), conf) < target:
            break
        out = (key * rule.score.sign, int(scope_mask.sum()), int(k))
    return out


@pytest.mark.filterwarnings("ignore:calibrate. no threshold met")  # fa-best-k3 acting everywhere misses 0.75
@pytest.mark.parametrize("scope", ["accepted", "acted"])
@pytest.mark.parametrize("make", [lambda: FirstAccepted(_P(), by="success"),
                                  lambda: FirstAccepted(_P(), by="success", fallback="best", k=3),
                                  lambda: BestOfK(_P(), by="success", fallback="abstain"),
                                  lambda: IntentThenBest(_P(), AtLeast("success", 0.5), by="success"),
                                  lambda: ParetoChoice(_P(), {"success": "max"}, AtLeast("success", 0.5))],
                         ids=["fa", "fa-best-k3", "bok", "intent-then-best", "pareto"])
def test_calibrate_is_the_fixed_sequence_over_the_chosen_actions(make, scope) -> None:
    data, _ = _toy_set(np.random.default_rng(2))
    rule = make()
    cal = calibrate(rule, data, 0.75, 0.9, scope=scope, min_states=30)
    want = _brute_force(rule, data, 0.75, 0.9, scope, 30)
    g = cal.guarantee
    assert (None if g.threshold is None else (g.threshold, g.n_in_scope, g.n_successes)) == want
    if scope == "accepted":  # (acting in every state with the best of 3, the rate is below 0.75)
        assert want is not None
    if want is None:
        return
    assert g.bound >= 0.75 and g.n_states == 300 and g.confidence == 0.9 and g.scope == scope
    assert isinstance(cal, CalibratedRule) and cal.threshold == g.threshold
    # the calibrated rule chooses exactly as the rule at that threshold
    X = np.random.default_rng(3).random((40, 5, 1))
    a, b = cal.choose_batch(X), rule.with_threshold(g.threshold).choose_batch(X)
    assert np.array_equal(a.index, b.index) and np.array_equal(a.accepted, b.accepted)
    assert cal.choose(X[0]) == rule.with_threshold(g.threshold).choose(X[0])


def test_the_default_grid_depends_on_the_ranks_of_the_scores_only() -> None:
    """A predictor whose scores crowd into a narrow band gets the same thresholds, in rank terms,
    as one whose scores spread over [0, 1]; a fixed grid over [0, 1] would get a handful."""
    rng = np.random.default_rng(9)
    p = rng.random(1500)
    y = (rng.random(1500) < p).astype(float)
    squeezed = 0.9 + p / 100  # the same ranking in [0.9, 0.91]
    a, b = choose_threshold(p, y, 0.8, 0.9), choose_threshold(squeezed, y, 0.8, 0.9)
    assert (a.n_accepted, a.n_events, a.n_tested) == (b.n_accepted, b.n_events, b.n_tested)
    dense = choose_threshold(squeezed, y, 0.8, 0.9, thresholds=np.linspace(0, 1, 1001))
    assert dense.n_tested <= 11 < a.n_tested  # ten grid points fall in the band


def test_explicit_thresholds_of_an_upper_limit_score_and_recalibration() -> None:
    ms = (Measurement("drop", kind="probability"),)

    class Drop:
        measurements = ms

        def predict(self, X: np.ndarray) -> np.ndarray:
            return np.asarray(X)[:, :1]

    rng = np.random.default_rng(10)
    X = rng.random((1200, 1)) * 0.6
    drop = (rng.random(1200) < X[:, 0]).astype(float)
    data = AffordanceDataset(X, drop[:, None], ms, groups=np.repeat(np.arange(300), 4))
    rule = FirstAccepted(Drop(), by="drop", sense="min")  # accept predicted drop <= t
    cal = calibrate(rule, data, 0.8, 0.9, thresholds=[0.05, 0.1, 0.2, 0.3, 0.4])
    g = cal.guarantee
    assert g.success == "drop = 0" and g.threshold in (0.05, 0.1, 0.2, 0.3, 0.4)
    c = cal.choose_batch(X, data.groups)
    assert np.all(X[c.row[c.accepted], 0] <= g.threshold) and g.n_in_scope == int(c.acted.sum())
    assert g.n_successes == int((drop[c.row[c.acted]] == 0).sum())
    # a calibrated rule recalibrates as its rule; at another threshold it is the plain rule again
    again = calibrate(cal, data, 0.8, 0.9, thresholds=[0.05, 0.1, 0.2, 0.3, 0.4])
    assert again.guarantee == g and type(cal.with_threshold(0.3)) is FirstAccepted


def test_with_a_fallback_every_state_is_in_the_acted_scope() -> None:
    data, _ = _toy_set(np.random.default_rng(4))
    cal = calibrate(BestOfK(_P(), by="success", fallback="best"), data, 0.5, 0.9, scope="acted")
    assert cal.guarantee.n_in_scope == 300 and cal.guarantee.coverage == 1.0


def test_no_threshold_means_the_rule_accepts_nothing_and_says_so() -> None:
    data, _ = _toy_set(np.random.default_rng(5), n=60)
    with pytest.warns(UserWarning, match=r"no threshold met the target 0\.999 at confidence 0\.9 on 60 validation"):
        cal = calibrate(FirstAccepted(_P(), by="success"), data, 0.999, 0.9)
    assert cal.guarantee.threshold is None and not cal.guarantee.passed
    assert cal.threshold == math.inf and cal.choose(np.array([[1.0]])).index is None
    # a rule that would fall back acts nowhere once its fallback failed the target too ...
    with pytest.warns(UserWarning, match=r"abstains everywhere"):
        cal = calibrate(BestOfK(_P(), by="success", fallback="best"), data, 0.999, 0.9)
    assert cal.choose(np.array([[0.3], [1.0]])).index is None
    # ... but keeps its fallback when only accepted candidates were in the guarantee's scope
    with pytest.warns(UserWarning, match=r"its fallback still acts, outside the guarantee"):
        cal = calibrate(BestOfK(_P(), by="success", fallback="best"), data, 0.999, 0.9, scope="accepted")
    assert cal.choose(np.array([[0.3], [1.0]])).index == 1


def test_the_guarantee_reads_as_a_sentence_with_its_evidence() -> None:
    data, _ = _toy_set(np.random.default_rng(6))
    g = calibrate(FirstAccepted(_P(), by="success"), data, 0.7, 0.9).guarantee
    text = g.statement()
    assert f"{g.n_successes}/{g.n_in_scope}" in text and "probability >= 0.9" in text and "success = 1" in text
    record = json.loads(json.dumps(g.to_dict(), allow_nan=False))
    assert record["threshold"] == g.threshold and record["passed"] and record["statement"] == text


def test_success_follows_the_intent_and_must_be_one_rollout() -> None:
    ms = (Measurement("success", kind="probability"), Measurement("drop", kind="probability"))

    class P2:
        measurements = ms

        def predict(self, X: np.ndarray) -> np.ndarray:
            return np.asarray(X)[:, :2]

    rng = np.random.default_rng(7)
    n, k = 200, 4
    X = rng.random((n * k, 2))
    drop = (rng.random(n * k) < X[:, 1]).astype(float)
    data = AffordanceDataset(X, np.column_stack([np.ones(n * k), drop]), ms, groups=np.repeat(np.arange(n), k))
    g = calibrate(FirstAccepted(P2(), AtMost("drop", 0.2)), data, 0.7, 0.9).guarantee
    assert g.success.startswith("outcome in AtMost") and g.passed
    c = FirstAccepted(P2(), AtMost("drop", 0.2)).with_threshold(g.threshold).choose_batch(X, data.groups)
    assert g.n_successes == int((drop[c.row[c.accepted]] == 0).sum())  # success = no drop
    # a relative intent's success is its measurement's event, not "the outcome is near the best"
    near = calibrate(FirstAccepted(P2(), NearBest("success", 0.1)), data, 0.7, 0.9).guarantee
    assert near.success == "success = 1" and near.n_successes == near.n_in_scope  # success is always 1 here
    with pytest.raises(InvalidInputError, match=r"which outcome is a success\? pass success=<one of \['success', 'drop'\]>"):
        calibrate(FirstAccepted(lambda Z: Z[:, 0]), data, 0.7)
    rates = AffordanceDataset(X, np.column_stack([np.full(n * k, 0.5), drop]), ms, groups=data.groups)
    with pytest.raises(InvalidInputError, match=r"measurement 'success' must be a 0/1 outcome of ONE rollout"):
        calibrate(FirstAccepted(P2(), by="success"), rates, 0.7)
    with pytest.raises(InvalidInputError, match=r"needs groups naming each row's state"):
        calibrate(FirstAccepted(P2(), by="success"), AffordanceDataset(X, data.Y, ms), 0.7)


class _CoinSimulator:
    """A state is a difficulty; an action a in [0, 1] succeeds with probability a * (1 - state)."""

    def reset_to(self, state: Any, rng: np.random.Generator) -> Any:
        self.state, self.rng, self.outcome = float(state), rng, 0.0
        return self.state

    def step(self, action: Any) -> tuple[Any, bool]:
        self.outcome = float(self.rng.random() < float(action) * (1 - self.state))
        return self.state, True

    def measure(self) -> dict[str, float]:
        return {"success": self.outcome}


class _Idle:
    name = "idle"

    def act(self, observation: Any, rng: np.random.Generator) -> Any:  # never called: one step ends it
        raise AssertionError("the episode ends after the first action")


def test_calibration_set_rolls_each_candidate_out_once_and_calibrate_reads_it() -> None:
    states = np.random.default_rng(8).random(120) * 0.3

    def proposals(state: float, rng: np.random.Generator) -> list[float]:
        return list(rng.random(4))

    def featurize(state: float, action: float) -> list[float]:
        return [action * (1 - state)]  # a perfect predictor's input

    data = calibration_set(_CoinSimulator(), _Idle(), list(states), proposals, featurize, SUCCESS, seed=3)
    assert len(data) == 480 and data.groups is not None
    assert np.array_equal(data.groups, np.repeat(np.arange(120), 4))
    assert np.array_equal(data.extras["candidate"], np.tile(np.arange(4), 120))
    assert set(np.unique(data.Y).tolist()) <= {0.0, 1.0} and data.metadata["calibration_set"] is True
    again = calibration_set(_CoinSimulator(), _Idle(), list(states), proposals, featurize, SUCCESS, seed=3)
    assert np.array_equal(again.X, data.X) and np.array_equal(again.Y, data.Y)  # seeded
    other = calibration_set(_CoinSimulator(), _Idle(), list(states), proposals, featurize, SUCCESS, seed=4)
    assert not np.array_equal(other.X, data.X)
    fixed = calibration_set(_CoinSimulator(), _Idle(), list(states[:2]), [[0.1, 0.9], [0.5]], featurize, SUCCESS,
                            seed=0)
    assert fixed.groups.tolist() == [0, 0, 1] and np.allclose(fixed.X[:, 0], [0.1 * (1 - states[0]),
                                                                            0.9 * (1 - states[0]),
                                                                            0.5 * (1 - states[1])])
    cal = calibrate(BestOfK(_P(), by="success", fallback="abstain"), data, 0.6, 0.9)
    assert cal.guarantee.passed and cal.guarantee.n_states == 120
    with pytest.raises(InvalidInputError, match=r"seed must be a non-negative int"):
        calibration_set(_CoinSimulator(), _Idle(), list(states), proposals, featurize, SUCCESS, seed=None)  # type: ignore[arg-type]
    with pytest.raises(ShapeError, match=r"one sequence of candidates per state: 120 states, 2 proposal lists"):
        calibration_set(_CoinSimulator(), _Idle(), list(states), [[0.1], [0.2]], featurize, SUCCESS, seed=0)


# ---------------------------------------------------------------------- issue 22's simulation
def _benchmark() -> Any:
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "rule_guarantees.py"
    spec = importlib.util.spec_from_file_location("rule_guarantees", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_the_deployed_rules_meet_their_target_where_the_row_level_threshold_does_not() -> None:
    """200 draws at confidence 0.9: the library's state-level calibration meets the target in at
    least 90 % of draws for FirstAccepted and BestOfK; the row-level chooser applied to the same
    rules misses it in more than 10 % of draws (docs/concepts.md reports these figures)."""
    bench = _benchmark()
    rows = {(o.rule, o.chooser.split()[0]): o for o in bench.simulate(200, seed=0)}
    for rule in ("FirstAccepted", "BestOfK"):
        assert rows[rule, "calibrate"].met >= 0.9, rows[rule, "calibrate"]
        assert rows[rule, "choose_threshold"].met < 0.9, rows[rule, "choose_threshold"]
        assert rows[rule, "calibrate"].no_threshold == 0
    # the row-level threshold is looser: it accepts in more states, and succeeds less in them
    assert rows["FirstAccepted", "choose_threshold"].mean_success < 0.8 < rows["FirstAccepted", "calibrate"].mean_success
