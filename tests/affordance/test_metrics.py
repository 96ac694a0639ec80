"""Satisfaction metrics: exact values, the paper's strategies at epsilon = 0, input validation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from intent_fakes import PAPER_MS

from affordance import Measurement
from affordance.errors import (
    InvalidIntentError,
    NonFiniteError,
    ShapeError,
    UnknownMeasurementError,
)
from affordance.intents import (
    AllOf,
    AnyOf,
    AtLeast,
    AtMost,
    MatchesDistribution,
    SetDistance,
    TotalVariation,
    ViolationProbability,
    Wasserstein1,
    Within,
    metric_from_dict,
)
from affordance.intents.metrics import empirical_w1

X_MS = (Measurement("x", kind="value"), Measurement("y", kind="value"))


def paper_predictions(n: int = 500, seed: int = 0) -> np.ndarray:
    """Random predictions (n, 3) with many values exactly on the paper's thresholds."""
    rng = np.random.default_rng(seed)
    Y = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.uniform(0, 0.6, n)])
    grid = np.array([0.1, 0.2, 0.3, 0.8, 0.9, 0.95, 0.98])
    for j in range(3):
        rows = rng.integers(0, n, n // 4)
        Y[rows, j] = rng.choice(grid, rows.size)
    return Y


@pytest.mark.parametrize("t", [0.8, 0.9, 0.95, 0.98])
def test_strategy_I_is_success_at_least_t(t: float) -> None:
    Y = paper_predictions()
    got = AtLeast("success", t).satisfied(Y, PAPER_MS)
    assert np.array_equal(got, Y[:, 0] >= t)
    assert np.any(Y[:, 0] == t) and got[Y[:, 0] == t].all()


@pytest.mark.parametrize("t", [0.1, 0.2, 0.3])
def test_strategies_II_and_III_are_at_most_t(t: float) -> None:
    Y = paper_predictions()
    assert np.array_equal(AtMost("drop", t).satisfied(Y, PAPER_MS), Y[:, 1] <= t)
    assert np.array_equal(AtMost("ngom", t).satisfied(Y, PAPER_MS), Y[:, 2] <= t)


@pytest.mark.parametrize(("t1", "t3"), [(0.8, 0.2), (0.8, 0.1), (0.9, 0.2), (0.9, 0.1)])
@pytest.mark.parametrize("norm", ["max", "euclidean"])
def test_strategy_IV_is_I_and_III(t1: float, t3: float, norm: str) -> None:
    Y = paper_predictions()
    intent = AllOf([AtLeast("success", t1), AtMost("ngom", t3)])
    got = intent.satisfied(Y, PAPER_MS, metric=SetDistance(norm=norm))
    assert np.array_equal(got, (Y[:, 0] >= t1) & (Y[:, 2] <= t3))


def test_set_distance_values() -> None:
    Y = np.array([[0.5, 0.4], [0.0, 0.0], [2.0, -1.0], [1.5, 0.5]])
    assert AtLeast("x", 1.0).distance(Y, X_MS).tolist() == [0.5, 1.0, 0.0, 0.0]
    assert AtMost("y", 0.0).distance(Y, X_MS).tolist() == [0.4, 0.0, 0.0, 0.5]
    assert Within("x", 0.0, 1.0).distance(Y, X_MS).tolist() == [0.0, 0.0, 1.0, 0.5]
    both = AllOf([AtLeast("x", 1.0), AtMost("y", 0.0)])
    assert both.distance(Y, X_MS).tolist() == [0.5, 1.0, 0.0, 0.5]  # max over components
    eu = both.distance(Y, X_MS, SetDistance(norm="euclidean"))
    assert np.allclose(eu, [math.hypot(0.5, 0.4), 1.0, 0.0, 0.5])
    either = AnyOf([AtLeast("x", 1.0), AtMost("y", 0.0)])
    assert either.distance(Y, X_MS).tolist() == [0.4, 0.0, 0.0, 0.0]  # min over components
    scaled = both.distance(Y, X_MS, SetDistance(scale={"y": 0.1}))
    assert np.allclose(scaled, [4.0, 1.0, 0.0, 5.0])


def test_set_distance_to_a_union_of_disjoint_intervals() -> None:
    intent = AnyOf([AtMost("x", 0.0), AtLeast("x", 1.0)])
    Y = np.array([[0.25, 0.0], [0.75, 0.0], [0.5, 0.0], [-2.0, 0.0]])
    assert intent.distance(Y, X_MS).tolist() == [0.25, 0.25, 0.5, 0.0]


def test_epsilon_loosens_satisfaction() -> None:
    Y = np.array([[0.75, 0.0, 0.0]])
    intent = AtLeast("success", 0.8)
    assert not intent.satisfied(Y, PAPER_MS)[0]
    assert intent.satisfied(Y, PAPER_MS, epsilon=0.0501)[0]
    assert not intent.satisfied(Y, PAPER_MS, epsilon=0.0499)[0]
    assert intent.satisfied(Y, PAPER_MS, epsilon=math.inf)[0]


@pytest.mark.parametrize(("eps", "match"), [(-0.1, r"epsilon must be >= 0, got -0.1"),
                                             (math.nan, r"epsilon must be >= 0, got nan"),
                                             ("0.1", r"epsilon must be a real number >= 0, got '0.1'")])
def test_bad_epsilon(eps: float, match: str) -> None:
    with pytest.raises(InvalidIntentError, match=match):
        AtLeast("success", 0.5).satisfied(np.zeros((1, 3)), PAPER_MS, epsilon=eps)


@pytest.mark.parametrize(
    ("Y", "error", "match"),
    [
        (np.zeros(3), ShapeError, r"expected predictions of shape \(n, 3\) for measurements \['success', 'drop', 'ngom'\], got shape \(3,\)"),
        (np.zeros((2, 2)), ShapeError, r"got shape \(2, 2\)"),
        (np.zeros((4, 2, 3)), ShapeError, r"got shape \(4, 2, 3\)"),
        (np.array([[0.5, np.nan, 0.1]]), NonFiniteError, r"predictions hold 1 NaN/inf values"),
        (np.array([[0.5, 0.1, np.inf]]), NonFiniteError, r"predictions hold 1 NaN/inf values"),
    ],
)
def test_set_distance_validates_predictions(Y: np.ndarray, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        AtLeast("success", 0.5).distance(Y, PAPER_MS)


def test_sample_metrics_validate_samples() -> None:
    with pytest.raises(ShapeError, match=r"expected samples of shape \(k, n, 3\)"):
        AtLeast("success", 0.5).distance(np.zeros((2, 3, 4)), PAPER_MS, ViolationProbability())
    with pytest.raises(NonFiniteError, match=r"samples hold 1 NaN/inf values"):
        S = np.full((2, 1, 3), 0.5)
        S[1, 0, 2] = np.nan
        AtLeast("success", 0.5).distance(S, PAPER_MS, ViolationProbability())


def test_violation_probability_is_the_fraction_outside() -> None:
    # k = 4 samples of n = 2 rows; success samples 0.9, 0.7, 0.85, 0.95 and all 0.1
    S = np.zeros((4, 2, 3))
    S[:, 0, 0] = [0.9, 0.7, 0.85, 0.95]
    S[:, 1, 0] = 0.1
    d = AtLeast("success", 0.8).distance(S, PAPER_MS, ViolationProbability())
    assert d.tolist() == [0.25, 1.0]
    assert AtLeast("success", 0.8).satisfied(S, PAPER_MS, 0.25, ViolationProbability()).tolist() == [True, False]


def test_bernoulli_violation_probability_exact() -> None:
    Y = np.array([[0.9, 0.2, 0.0], [0.5, 0.5, 0.0]])
    metric = ViolationProbability(bernoulli=True, samples=False)
    # one Bernoulli outcome: violation = P(Z_success = 0) = 1 - p
    assert np.allclose(AtLeast("success", 0.8).distance(Y, PAPER_MS, metric), [0.1, 0.5])
    # two independent outcomes: satisfied iff success = 1 and drop = 0
    both = AllOf([AtLeast("success", 0.5), AtMost("drop", 0.5)])
    assert np.allclose(both.distance(Y, PAPER_MS, metric), [1 - 0.9 * 0.8, 1 - 0.5 * 0.5])
    # value measurements keep their predicted value
    mixed = AllOf([AtLeast("success", 0.5), AtMost("ngom", -1.0)])
    assert np.allclose(mixed.distance(Y, PAPER_MS, metric), [1.0, 1.0])


def test_strategy_I_as_bernoulli_violation_probability() -> None:
    rng = np.random.default_rng(3)
    Y = np.column_stack([rng.uniform(0, 1, 300), rng.uniform(0, 1, 300), rng.uniform(0, 1, 300)])
    metric = ViolationProbability(bernoulli=True, samples=False)
    for t in (0.8, 0.9):
        got = AtLeast("success", 0.5).satisfied(Y, PAPER_MS, epsilon=1 - t, metric=metric)
        close = np.isclose(Y[:, 0], t, atol=1e-9)
        assert np.array_equal(got[~close], (Y[:, 0] >= t)[~close])


def test_total_variation_and_w1_for_bernoulli_targets() -> None:
    S = np.zeros((2, 2, 3))
    S[:, 0, 0] = [0.6, 0.8]  # mean 0.7
    S[:, 1, 0] = [0.9, 0.9]
    intent = MatchesDistribution("success", bernoulli=0.9)
    assert np.allclose(intent.distance(S, PAPER_MS, TotalVariation()), [0.2, 0.0])
    assert np.allclose(intent.distance(S, PAPER_MS, Wasserstein1()), [0.2, 0.0])
    assert np.allclose(intent.distance(S[0], PAPER_MS, TotalVariation(samples=False)), [0.3, 0.0])


def test_binned_total_variation() -> None:
    ms = (Measurement("x", kind="value", bounds=(0.0, 1.0)),)
    same = np.array([0.05, 0.15, 0.55, 0.95])[:, None, None]  # (4, 1, 1)
    target = MatchesDistribution("x", samples=[0.05, 0.15, 0.55, 0.95])
    assert target.distance(same, ms, TotalVariation(bins=10)).tolist() == [0.0]
    far = np.full((4, 1, 1), 0.99)
    assert np.allclose(target.distance(far, ms, TotalVariation(bins=10)), [0.75])
    low = MatchesDistribution("x", samples=[0.0, 0.1], weights=[3, 1])
    half = np.array([0.01, 0.02, 0.5, 0.6])[:, None, None]
    # bins of width 0.5: P = (0.5, 0.5), Q = (1, 0)
    assert np.allclose(low.distance(half, ms, TotalVariation(bins=2)), [0.5])


def test_binned_total_variation_unbounded_uses_the_row_range() -> None:
    ms = (Measurement("x", kind="value"),)
    S = np.array([10.0, 10.0])[:, None, None]
    target = MatchesDistribution("x", samples=[10.0])
    assert target.distance(S, ms, TotalVariation()).tolist() == [0.0]  # a zero-width range
    assert np.allclose(MatchesDistribution("x", samples=[0.0]).distance(S, ms, TotalVariation()), [1.0])


def test_wasserstein1_matches_scipy() -> None:
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(1)
    ms = (Measurement("ngom", kind="value"),)
    target_values = rng.normal(0.2, 0.1, 7)
    weights = rng.uniform(0.1, 1.0, 7)
    intent = MatchesDistribution("ngom", samples=target_values, weights=weights)
    S = rng.normal(0.25, 0.05, (20, 6, 1))
    got = intent.distance(S, ms, Wasserstein1())
    want = [stats.wasserstein_distance(S[:, i, 0], target_values, v_weights=weights) for i in range(6)]
    assert np.allclose(got, want, rtol=1e-12, atol=1e-14)


def test_empirical_w1_simple_cases() -> None:
    col = np.array([[0.0], [1.0]])  # k = 2, n = 1
    assert np.allclose(empirical_w1(col, np.array([0.0, 1.0]), np.array([0.5, 0.5])), [0.0])
    assert np.allclose(empirical_w1(col, np.array([2.0]), np.array([1.0])), [1.5])


def test_set_leaves_under_distribution_metrics() -> None:
    S = np.zeros((4, 1, 3))
    S[:, 0, 2] = [0.1, 0.2, 0.3, 0.5]  # ngom samples
    intent = AtMost("ngom", 0.2)
    assert np.allclose(intent.distance(S, PAPER_MS, TotalVariation()), [0.5])  # mass outside
    assert np.allclose(intent.distance(S, PAPER_MS, Wasserstein1()), [(0.1 + 0.3) / 4])  # mean gap
    combo = AllOf([intent, MatchesDistribution("ngom", samples=[0.1, 0.2, 0.3, 0.5])])
    assert np.allclose(combo.distance(S, PAPER_MS, Wasserstein1()), [0.1])
    assert np.allclose(AnyOf(list(combo.intents)).distance(S, PAPER_MS, Wasserstein1()), [0.0])


def test_set_metrics_reject_distribution_intents() -> None:
    intent = MatchesDistribution("ngom", samples=[0.1])
    with pytest.raises(InvalidIntentError, match=r"names a target distribution, not a desired set; measure it with TotalVariation or Wasserstein1"):
        intent.distance(np.zeros((1, 3)), PAPER_MS)
    with pytest.raises(InvalidIntentError, match=r"not a desired set"):
        intent.distance(np.zeros((2, 1, 3)), PAPER_MS, ViolationProbability())


def test_metric_configuration_is_validated() -> None:
    with pytest.raises(InvalidIntentError, match=r"scale\['x'\] must be finite and > 0, got 0.0"):
        SetDistance(scale={"x": 0.0})
    with pytest.raises(InvalidIntentError, match=r"norm: Input should be 'max' or 'euclidean'"):
        SetDistance(norm="l1")
    with pytest.raises(InvalidIntentError, match=r"bins: Input should be greater than or equal to 1"):
        TotalVariation(bins=0)
    with pytest.raises(UnknownMeasurementError, match=r"unknown measurement 'nope'"):
        AtLeast("success", 0.5).distance(np.zeros((1, 3)), PAPER_MS, SetDistance(scale={"nope": 1.0}))


@pytest.mark.parametrize("metric", [SetDistance(norm="euclidean", scale={"x": 2.0}), ViolationProbability(bernoulli=True),
                                    TotalVariation(bins=4, samples=False), Wasserstein1()])
def test_metric_round_trip_through_dict_and_json(metric) -> None:
    assert metric_from_dict(metric.model_dump()) == metric
    assert type(metric).model_validate_json(metric.model_dump_json()) == metric
    with pytest.raises(InvalidIntentError, match=r"unknown metric kind 'cosine'; known kinds: \["):
        metric_from_dict({"kind": "cosine"})


def test_uses_samples_flags() -> None:
    assert not SetDistance().uses_samples
    assert ViolationProbability().uses_samples and not ViolationProbability(samples=False).uses_samples
    assert TotalVariation().uses_samples and Wasserstein1().uses_samples


def test_metrics_hash_and_compare() -> None:
    assert hash(SetDistance(scale={"x": 2.0, "y": 1.0})) == hash(SetDistance(scale={"y": 1.0, "x": 2.0}))
    assert SetDistance(scale={"x": 2.0}) == SetDistance(scale={"x": 2.0}) != SetDistance()
    assert len({ViolationProbability(), ViolationProbability(), ViolationProbability(bernoulli=True)}) == 2


def test_tv_and_w1_of_a_conjunction_measure_the_joint_set() -> None:
    """Two samples, each outside Y+ on a different measurement: the violation probability is
    1, so the closest distribution on Y+ shares no mass with P (TV 1, not the per-measurement
    0.5), and each sample must move 0.4 to reach Y+ (W1 0.4, not the per-measurement 0.2)."""
    both = AllOf([AtLeast("x", 0.5), AtMost("y", 0.5)])
    S = np.array([[[0.9, 0.9]], [[0.1, 0.1]]])  # (k=2, n=1, m=2)
    assert both.distance(S, X_MS, ViolationProbability()).tolist() == [1.0]
    assert both.distance(S, X_MS, TotalVariation()).tolist() == [1.0]
    assert np.allclose(both.distance(S, X_MS, Wasserstein1()), [0.4])
    assert np.allclose(both.distance(S, X_MS, Wasserstein1(norm="euclidean")), [0.4])
    # one sample violating both bounds: max norm 0.4, euclidean 0.5 (a 0.3-0.4-0.5 triangle),
    # one sample inside
    S2 = np.array([[[0.2, 0.9]], [[0.6, 0.4]]])
    assert both.distance(S2, X_MS, TotalVariation()).tolist() == [0.5]
    assert np.allclose(both.distance(S2, X_MS, Wasserstein1()), [0.4 / 2])
    assert np.allclose(both.distance(S2, X_MS, Wasserstein1(norm="euclidean")), [0.5 / 2])


def test_tv_and_w1_of_a_disjunction_measure_the_union() -> None:
    """Y+ = {x >= 0.5} or {y <= 0.5}: (0.2, 0.9) is 0.3 from the first, 0.4 from the second."""
    either = AnyOf([AtLeast("x", 0.5), AtMost("y", 0.5)])
    S = np.array([[[0.2, 0.9]], [[0.9, 0.9]], [[0.1, 0.1]]])  # outside, inside, inside
    assert np.allclose(either.distance(S, X_MS, TotalVariation()), [1 / 3])
    assert np.allclose(either.distance(S, X_MS, Wasserstein1()), [0.3 / 3])


def _grid_oracle(samples: np.ndarray, inside: Any, norm: str) -> tuple[float, float]:
    """(TV, W1) by brute force: membership by the predicate, nearest point of Y+ by a search
    over a 0.005 grid of [-1, 2]^2 (each sample's distance is exact to one grid step)."""
    g = np.linspace(-1.0, 2.0, 601)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    pts = pts[np.array([inside(p) for p in pts])]
    tv = float(np.mean([not inside(s) for s in samples]))
    gaps = np.abs(samples[:, None, :] - pts[None])  # (k, G, 2)
    d = gaps.max(axis=2) if norm == "max" else np.sqrt((gaps**2).sum(axis=2))
    dist = [0.0 if inside(s) else float(row.min()) for s, row in zip(samples, d, strict=True)]
    return tv, float(np.mean(dist))


@pytest.mark.parametrize("norm", ["max", "euclidean"])
@pytest.mark.parametrize("seed", range(4))
def test_tv_and_w1_of_set_intents_match_a_brute_force_oracle(norm: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b, c = np.round(rng.uniform(0.1, 0.9, 3), 2)
    intent = AnyOf([AllOf([AtLeast("x", a), AtMost("y", b)]), Within("x", 0.0, c - 0.1 if c > 0.2 else 0.1)])
    hi_w = c - 0.1 if c > 0.2 else 0.1

    def inside(p: np.ndarray) -> bool:
        return bool((p[0] >= a and p[1] <= b) or (0.0 <= p[0] <= hi_w))

    samples = rng.uniform(-0.5, 1.5, size=(12, 2))
    tv, w1 = _grid_oracle(samples, inside, norm)
    S = samples[:, None, :]
    assert intent.distance(S, X_MS, TotalVariation()).tolist() == [tv]
    assert intent.distance(S, X_MS, Wasserstein1(norm=norm))[0] == pytest.approx(w1, abs=0.006)
