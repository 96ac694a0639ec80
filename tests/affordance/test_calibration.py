"""Calibration scores and the threshold chooser's statistical guarantee."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from affordance.calibration import (
    brier_score,
    calibration_report,
    choose_threshold,
    clopper_pearson_lower,
    clopper_pearson_upper,
    expected_calibration_error,
    format_calibration_report,
    reliability_curve,
    risk_coverage_curve,
)
from affordance.data import AffordanceDataset
from affordance.errors import InvalidInputError, MeasurementMismatchError, ShapeError
from affordance.measurements import Measurement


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
