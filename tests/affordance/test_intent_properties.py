"""Hypothesis properties of intents and metrics over random intent trees and predictions.

d >= 0; d = 0 inside Y+ (and only there, for SetDistance); satisfied is monotone in epsilon;
the vectorised distance equals the row-by-row one; JSON round trips; distribution metrics
agree with their definitions.
"""

from __future__ import annotations

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from affordance import Measurement
from affordance.errors import InvalidIntentError
from affordance.intents import (
    AllOf,
    AnyOf,
    AtLeast,
    AtMost,
    Intent,
    MatchesDistribution,
    SetDistance,
    TotalVariation,
    ViolationProbability,
    Wasserstein1,
    Within,
    intent_from_json,
)

MS = (
    Measurement("p", kind="probability"),
    Measurement("q", kind="probability"),
    Measurement("v", kind="value"),
)
NAMES = [m.name for m in MS]
PROFILE = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

probs = st.floats(0.0, 1.0, allow_nan=False)


@st.composite
def leaves(draw: st.DrawFn) -> Intent:
    name = draw(st.sampled_from(NAMES))
    kind = draw(st.sampled_from(["at_least", "at_most", "within"]))
    a, b = sorted([draw(probs), draw(probs)])
    if kind == "at_least":
        return AtLeast(name, a)
    if kind == "at_most":
        return AtMost(name, b)
    return Within(name, a, b)


def _composite(children: st.SearchStrategy[Intent]) -> st.SearchStrategy[Intent]:
    def build(kind: str, kids: list[Intent]) -> Intent | None:
        try:
            return AllOf(kids) if kind == "all" else AnyOf(kids)
        except InvalidIntentError:  # an empty intersection
            return None

    return st.builds(build, st.sampled_from(["all", "any"]), st.lists(children, min_size=1, max_size=3)).filter(
        lambda x: x is not None
    )


intents = st.recursive(leaves(), _composite, max_leaves=6)
points = arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=st.floats(-0.5, 1.5))
metrics = st.sampled_from([SetDistance(), SetDistance(norm="euclidean"), SetDistance(scale={"v": 0.5})])
eps_pairs = st.tuples(st.floats(0, 2), st.floats(0, 2)).map(sorted)


@PROFILE
@given(intents, points, metrics)
def test_distance_nonnegative_and_zero_exactly_inside(intent: Intent, Y: np.ndarray, metric: SetDistance) -> None:
    d = intent.distance(Y, MS, metric)
    assert d.shape == (Y.shape[0],) and np.all(d >= 0) and np.all(np.isfinite(d))
    assert np.array_equal(d == 0, intent.contains(Y, MS))


@PROFILE
@given(intents, points)
def test_clipping_into_a_box_gives_zero(intent: Intent, Y: np.ndarray) -> None:
    for box in intent.boxes():
        P = Y.copy()
        for name, (lo, hi) in box.items():
            j = NAMES.index(name)
            P[:, j] = np.clip(P[:, j], lo, hi)
        assert np.all(intent.distance(P, MS) == 0)
        assert np.all(intent.satisfied(P, MS))


@PROFILE
@given(intents, points, metrics, eps_pairs)
def test_satisfied_monotone_in_epsilon(intent: Intent, Y: np.ndarray, metric: SetDistance, eps: list[float]) -> None:
    small = intent.satisfied(Y, MS, eps[0], metric)
    large = intent.satisfied(Y, MS, eps[1], metric)
    assert not np.any(small & ~large)


@PROFILE
@given(intents, points, metrics)
def test_vectorised_equals_looped(intent: Intent, Y: np.ndarray, metric: SetDistance) -> None:
    d = intent.distance(Y, MS, metric)
    looped = np.array([intent.distance(Y[i : i + 1], MS, metric)[0] for i in range(Y.shape[0])])
    assert np.array_equal(d, looped)


@PROFILE
@given(intents, points)
def test_euclidean_never_below_max_norm(intent: Intent, Y: np.ndarray) -> None:
    d_max = intent.distance(Y, MS, SetDistance())
    d_eu = intent.distance(Y, MS, SetDistance(norm="euclidean"))
    assert np.all(d_eu >= d_max - 1e-12)
    assert np.all(d_eu <= np.sqrt(3) * d_max + 1e-12)


@PROFILE
@given(intents)
def test_json_round_trip(intent: Intent) -> None:
    back = intent_from_json(intent.model_dump_json())
    assert back == intent and type(back) is type(intent) and hash(back) == hash(intent)


def member(intent: Intent, y: np.ndarray) -> bool:
    """Whether the point y (m,) is in Y+, read off the intent tree by hand: an oracle
    independent of ``boxes()``/``contains`` (which the metrics use)."""
    if isinstance(intent, AllOf):
        return all(member(c, y) for c in intent.intents)
    if isinstance(intent, AnyOf):
        return any(member(c, y) for c in intent.intents)
    v = float(y[NAMES.index(intent.measurement)])
    if isinstance(intent, AtLeast):
        return v >= intent.threshold
    if isinstance(intent, AtMost):
        return v <= intent.threshold
    assert isinstance(intent, Within)
    return intent.low <= v <= intent.high


@PROFILE
@given(intents, arrays(np.float64, st.tuples(st.integers(1, 5), st.integers(1, 6), st.just(3)), elements=probs))
def test_sample_metrics_properties(intent: Intent, S: np.ndarray) -> None:
    for metric in (ViolationProbability(), ViolationProbability(bernoulli=True), TotalVariation(), Wasserstein1()):
        d = intent.distance(S, MS, metric)
        assert d.shape == (S.shape[1],) and np.all(d >= 0) and np.all(np.isfinite(d))
        looped = np.array([intent.distance(S[:, i : i + 1], MS, metric)[0] for i in range(S.shape[1])])
        assert np.allclose(d, looped, rtol=0, atol=1e-12)
    k, n, _ = S.shape
    outside = np.array([[not member(intent, S[i, j]) for j in range(n)] for i in range(k)])  # (k, n)
    want = outside.mean(axis=0)  # the fraction of samples outside Y+, counted by hand
    np.testing.assert_allclose(intent.distance(S, MS, ViolationProbability()), want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(intent.distance(S, MS, TotalVariation()), want, rtol=0, atol=1e-12)  # mass outside
    w1 = intent.distance(S, MS, Wasserstein1())
    assert np.all(w1[want == 0] == 0)  # every sample inside: no transport needed
    # a sample outside must be moved, unless its distance to the set underflows (a subnormal
    # threshold such as 5e-324: half of it is 0.0 in floating point)
    def numbers(node: object) -> list[float]:
        if isinstance(node, dict):
            return [x for v in node.values() for x in numbers(v)]
        if isinstance(node, list):
            return [x for v in node for x in numbers(v)]
        return [float(node)] if isinstance(node, float) else []

    subnormal = any(0.0 < abs(v) < 1e-300 for v in numbers(json.loads(intent.model_dump_json())))
    if not subnormal and not any(0.0 < abs(x) < 1e-300 for x in S.ravel()):
        assert np.all(w1[want > 0] > 0)


@PROFILE
@given(arrays(np.float64, st.tuples(st.integers(1, 8), st.integers(1, 4)), elements=st.floats(-3, 3)),
       arrays(np.float64, st.integers(1, 6), elements=st.floats(-3, 3)))
def test_w1_against_quantile_integral(col: np.ndarray, target: np.ndarray) -> None:
    """W1 = integral over u in (0, 1) of |F^-1(u) - G^-1(u)|; equal-size uniform samples: mean sorted gap."""
    ms = (Measurement("v", kind="value"),)
    intent = MatchesDistribution("v", samples=target)
    d = intent.distance(col[:, :, None], ms, Wasserstein1())
    k, t = col.shape[0], target.size
    L = k * t  # both quantile functions are constant on a grid of width 1 / (k t)
    u = (np.arange(L) + 0.5) / L
    for i in range(col.shape[1]):
        qa = np.sort(col[:, i])[np.floor(u * k).astype(int)]
        qb = np.sort(target)[np.floor(u * t).astype(int)]
        assert np.isclose(d[i], np.mean(np.abs(qa - qb)), atol=1e-9)


off_edges = probs.filter(lambda x: abs(x * 5 - round(x * 5)) > 1e-9)  # bin edges at multiples of 0.2


@PROFILE
@given(arrays(np.float64, st.tuples(st.integers(1, 8), st.integers(1, 4)), elements=off_edges), probs)
def test_tv_matches_histograms_and_is_zero_for_identical(col: np.ndarray, q: float) -> None:
    ms = (Measurement("p", kind="probability"),)
    d = MatchesDistribution("p", bernoulli=q).distance(col[:, :, None], ms, TotalVariation(bins=5))
    np.testing.assert_allclose(d, np.abs(col.mean(axis=0) - q), atol=1e-12)  # Bern(p_bar) vs Bern(q)
    target = col[:, 0]
    d = MatchesDistribution("p", samples=target).distance(col[:, :, None], ms, TotalVariation(bins=5))
    edges = np.linspace(0.0, 1.0, 6)
    q_hist = np.histogram(target, edges)[0] / target.size
    for i in range(col.shape[1]):  # an independent histogram of each row's samples
        p_hist = np.histogram(col[:, i], edges)[0] / col.shape[0]
        assert np.isclose(d[i], 0.5 * np.abs(p_hist - q_hist).sum(), atol=1e-12)
    same = MatchesDistribution("p", samples=col[:, 0]).distance(col[:, :1, None], ms, TotalVariation(bins=5))
    assert np.allclose(same, 0.0)
