"""IntentFilter's fast path (a precompiled set distance, one-pass checks) gives the answers of
the general path bit for bit: scores, accept masks and score_predictions over random intent
trees, metrics, epsilons and predictions; the MLP's in-place output transform equals the
formula it replaced; and whatever the fast path does not cover goes the general way."""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from intent_fakes import IdentityPredictor

from affordance import Measurement
from affordance.errors import InvalidIntentError, NonFiniteError, ShapeError
from affordance.filters import IntentFilter, strategy_IV
from affordance.intents import (
    AllOf,
    AnyOf,
    AtLeast,
    AtMost,
    Intent,
    MatchesDistribution,
    NearBest,
    SetDistance,
    TopK,
    TotalVariation,
    ViolationProbability,
    Wasserstein1,
    Within,
)
from affordance.intents.base import DistanceMetric

MS = (
    Measurement("p", kind="probability"),
    Measurement("v", kind="value", bounds=(-1.0, 2.0)),
    Measurement("q", kind="probability"),
    Measurement("w", kind="value"),
)
NAMES = [m.name for m in MS]
PROFILE = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# values that sit on or next to the thresholds below, signed zeros and the ends of [0, 1]
EDGES = [0.0, -0.0, 1.0, 0.5, 0.25, 0.8, 0.2, 0.5 + 1e-16, 1e-300, 5e-324, -1e-300]
values = st.one_of(st.sampled_from(EDGES), st.floats(-1.0, 2.0, allow_nan=False))
thresholds = st.one_of(st.sampled_from(EDGES), st.floats(0.0, 1.0, allow_nan=False))


@st.composite
def leaves(draw: st.DrawFn) -> Intent:
    name = draw(st.sampled_from(NAMES))
    kind = draw(st.sampled_from(["at_least", "at_most", "within"]))
    a, b = sorted([draw(thresholds), draw(thresholds)])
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


intents = st.recursive(leaves(), _composite, max_leaves=7)
features = arrays(np.float64, st.tuples(st.integers(0, 12), st.integers(4, 6)), elements=values)
METRICS = [
    SetDistance(),
    SetDistance(scale={"v": 0.5, "q": 3.0}),
    SetDistance(scale={"p": 1.0}),
    SetDistance(norm="euclidean"),
    SetDistance(norm="euclidean", scale={"w": 0.1}),
    ViolationProbability(samples=False),
    ViolationProbability(bernoulli=True, samples=False),
    TotalVariation(samples=False),
    Wasserstein1(samples=False),
    Wasserstein1(samples=False, norm="euclidean"),
]
epsilons = st.sampled_from([0.0, 1e-12, 0.05, 0.3, math.inf])


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def has_zero_bound(intent: Intent) -> bool:
    return any(v == 0.0 for box in intent.boxes() for lo_hi in box.values() for v in lo_hi)


@pytest.mark.slow
@PROFILE
@given(intents, features, st.sampled_from(METRICS), epsilons)
def test_fast_path_equals_general_path_bit_for_bit(
    intent: Intent, X: np.ndarray, metric: Any, epsilon: float
) -> None:
    try:
        flt = IntentFilter(IdentityPredictor(MS), intent, metric, epsilon)
    except InvalidIntentError:  # a desired set outside a measurement's bounds
        assume(False)
        raise
    general = flt._scores_general(X)
    assert same_bits(flt.scores(X), general)
    assert same_bits(flt.accept(X), general <= epsilon)
    Y = X[:, : len(MS)]
    assert same_bits(flt.score_predictions(Y), flt._score_predictions_general(Y))
    assert same_bits(general, np.asarray(metric.distance(intent, Y, MS), dtype=float))  # the library's answer
    compiled = type(metric) is SetDistance and metric.norm == "max" and not has_zero_bound(intent)
    assert (flt._fast_distance() is not None) == compiled


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 8), st.just(4)), elements=values))
def test_paper_strategy_iv_fast_path_on_the_threshold_values(Y: np.ndarray) -> None:
    ms = (Measurement("success", kind="probability"), Measurement("drop", kind="probability"),
          Measurement("ngom", kind="value"), Measurement("other", kind="value"))
    for eps in (0.0, 0.1):
        flt = IntentFilter(IdentityPredictor(ms), strategy_IV(0.8, 0.2), epsilon=eps)
        assert flt._fast_distance() is not None
        assert same_bits(flt.accept(Y), flt._scores_general(Y) <= eps)
        assert same_bits(flt.scores(Y), flt._scores_general(Y))


class MeanAtMost(Intent):
    """A user's intent measured by its own distance (not a union of boxes)."""

    type: Literal["fast_path_mean_at_most"] = "fast_path_mean_at_most"
    limit: float

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return ("p", "q")

    def distance(self, Y: np.ndarray, measurements: Sequence[Measurement], metric: DistanceMetric | None = None,
                 *, groups: Any = None) -> np.ndarray:
        cols = self.columns(Y, measurements)
        return np.maximum(0.5 * (cols["p"] + cols["q"]) - self.limit, 0.0)


class ShiftedAtLeast(AtLeast):
    """A user's subclass of a built-in set intent, with boxes of its own."""

    type: Literal["fast_path_shifted_at_least"] = "fast_path_shifted_at_least"

    def boxes(self) -> tuple[dict[str, tuple[float, float]], ...]:
        return ({self.measurement: (self.threshold + 0.1, math.inf)},)


@pytest.mark.parametrize("intent", [
    NearBest("p", 0.1), TopK("q", 2, sense="min"), AllOf([NearBest("p", 0.05), AtMost("w", 0.5)]),
    AnyOf([TopK("p", 1), AtLeast("q", 0.9)]), MeanAtMost(limit=0.4), AllOf([MeanAtMost(limit=0.6), AtLeast("p", 0.2)]),
    ShiftedAtLeast("p", 0.3), AnyOf([ShiftedAtLeast("p", 0.3), AtMost("v", 0.0)]),
])
def test_intents_the_fast_path_does_not_cover_take_the_general_path(intent: Intent) -> None:
    rng = np.random.default_rng(3)
    X = rng.uniform(0.0, 1.0, size=(9, 4))
    groups = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])
    flt = IntentFilter(IdentityPredictor(MS), intent, epsilon=0.02)
    assert flt._fast_distance() is None
    expected = intent.distance(X, MS, SetDistance(), **({"groups": None} if intent.relative else {}))
    assert same_bits(flt.scores(X), np.asarray(expected, dtype=float))
    assert same_bits(flt.accept(X), flt._scores_general(X) <= 0.02)
    assert same_bits(flt.accept(X, groups), flt._scores_general(X, groups) <= 0.02)
    if intent.relative:  # the groups reach the relative intent: one state's best is not all rows' best
        assert not same_bits(flt.scores(X, groups), flt.scores(X))


def test_distribution_intents_and_sample_metrics_keep_the_general_path() -> None:
    from intent_fakes import ShiftedSamplesPredictor

    offsets = np.array([[0.0, 0.0, 0.0, 0.0], [0.1, -0.2, 0.05, 0.3], [-0.1, 0.2, 0.0, -0.3]])
    X = np.random.default_rng(4).uniform(0.0, 1.0, size=(7, 4))
    for intent, metric in [(MatchesDistribution("p", bernoulli=0.7), TotalVariation()),
                           (AllOf([AtLeast("p", 0.5), AtMost("w", 0.4)]), ViolationProbability()),
                           (AtLeast("q", 0.3), Wasserstein1())]:
        flt = IntentFilter(ShiftedSamplesPredictor(offsets, MS), intent, metric, epsilon=0.1)
        assert flt._fast_distance() is None
        expected = metric.distance(intent, flt.predict_samples(X), MS)
        assert same_bits(flt.scores(X), expected)
        assert same_bits(flt.accept(X), expected <= 0.1)


class NoisyFilter(IntentFilter):
    """A subclass that changes a step of the decision (its predictions)."""

    def predict(self, X: np.ndarray) -> np.ndarray:
        return super().predict(X) + 0.5


def test_a_subclass_overriding_a_step_is_honoured() -> None:
    X = np.array([[0.6, 0.0, 0.0, 0.0], [0.2, 0.0, 0.0, 0.0]])
    flt = NoisyFilter(IdentityPredictor(MS), AtLeast("p", 0.9))
    assert flt._fast_distance() is None
    assert flt.accept(X).tolist() == [True, False]  # 1.1 and 0.7 against 0.9
    assert IntentFilter(IdentityPredictor(MS), AtLeast("p", 0.9)).accept(X).tolist() == [False, False]


def test_replacing_the_intent_metric_or_scale_recompiles() -> None:
    X = np.array([[0.6, 0.0, 0.0, 0.0], [0.95, 0.0, 0.0, 0.0]])
    flt = IntentFilter(IdentityPredictor(MS), AtLeast("p", 0.9))
    assert flt.accept(X).tolist() == [False, True]
    flt.intent = AtLeast("p", 0.5)
    assert flt.accept(X).tolist() == [True, True]
    flt.metric = SetDistance(scale={"p": 10.0})
    flt.intent = AtLeast("p", 0.7)
    flt.epsilon = 0.01
    assert same_bits(flt.scores(X), np.array([(0.7 - 0.6) / 10.0, 0.0]))
    assert flt.accept(X).tolist() == [True, True]
    assert flt.metric.scale is not None
    flt.metric.scale["p"] = 0.5  # a frozen model's dict, edited in place
    assert same_bits(flt.scores(X), (0.7 - X[:, 0]).clip(0.0) / 0.5)
    assert flt.accept(X).tolist() == [False, True]


def test_errors_are_those_of_the_general_path() -> None:
    flt = IntentFilter(IdentityPredictor(MS), strategy_IV(0.8, 0.2, success="p", ngom="w"))
    bad = np.zeros((3, 4))
    bad[1, 2] = np.nan
    with pytest.raises(NonFiniteError, match="first at row 1, column 2"):
        flt.accept(bad)
    with pytest.raises(NonFiniteError, match="first at row 1, column 2"):
        flt.accept(bad.astype(np.float32))
    with pytest.raises(ShapeError, match=r"expected features of shape \(n, d\)"):
        flt.accept(np.zeros(4))
    with pytest.raises(ShapeError, match=r"expected predictions of shape \(n, 4\)"):
        flt.score_predictions(np.zeros((2, 3)))
    with pytest.raises(NonFiniteError, match="predictions hold 1 NaN/inf"):
        flt.score_predictions(bad)

    class NaNPredictor(IdentityPredictor):
        def predict(self, X: np.ndarray) -> np.ndarray:
            out = super().predict(X)
            out[0, 0] = np.inf
            return out

    with pytest.raises(NonFiniteError, match=r"NaNPredictor.predict returned 1 NaN/inf values"):
        IntentFilter(NaNPredictor(MS), AtLeast("p", 0.5)).accept(np.zeros((2, 4)))

    class Narrow(IdentityPredictor):
        def predict(self, X: np.ndarray) -> np.ndarray:
            return super().predict(X)[:, :3]

    with pytest.raises(ShapeError, match=r"Narrow.predict returned shape \(2, 3\), expected \(2, 4\)"):
        IntentFilter(Narrow(MS), AtLeast("p", 0.5)).accept(np.zeros((2, 4)))


# -- the library's network ---------------------------------------------------------------------

torch = pytest.importorskip("torch")


@pytest.fixture(scope="module")
def mlp() -> Any:
    from affordance.mlp import MLPAffordancePredictor

    ms = [Measurement("success", kind="probability"), Measurement("ngom", kind="value", bounds=(0.0, 0.4)),
          Measurement("drop", kind="probability"), Measurement("cost", kind="value")]
    rng = np.random.default_rng(0)
    X = rng.normal(size=(256, 12)).astype(np.float32)
    Y = np.stack([rng.random(256) < 0.6, rng.random(256) * 0.4, rng.random(256) < 0.2,
                  rng.normal(size=256)], axis=1).astype(float)
    return MLPAffordancePredictor(ms, hidden_sizes=(16, 16), batch_size=64, max_steps=20, early_stopping=False,
                                  validation_fraction=0.0, eval_every=20, random_state=0).fit(X, Y)


def reference_consequences(pred: Any, z: np.ndarray) -> np.ndarray:
    """MLPAffordancePredictor.predict's output transform as written before the in-place one."""
    ms = pred.measurements_
    is_prob = np.array([mm.is_probability for mm in ms])
    out = z * pred.value_scale_ + pred.value_mean_
    out[:, is_prob] = 1.0 / (1.0 + np.exp(-z[:, is_prob]))
    for j, mm in enumerate(ms):
        if not mm.is_probability:
            lo, hi = mm.resolved_bounds
            out[:, j] = np.clip(out[:, j], lo, hi)
    return out


def test_mlp_output_transform_equals_the_formula_it_replaced(mlp: Any) -> None:
    rng = np.random.default_rng(1)
    for n in (0, 1, 10, 100):
        z = rng.normal(scale=30.0, size=(n, 4))  # probabilities saturate, values leave the bounds
        z[: n // 3, 1] = -0.0
        assert same_bits(mlp._consequences(z.copy()), reference_consequences(mlp, z))
        X = rng.normal(size=(n, 12)).astype(np.float32)
        assert same_bits(mlp.predict(X), reference_consequences(mlp, mlp._cpu_forward(X)))
    adjacent = copy.copy(mlp)  # probability heads side by side: the in-place slice path
    adjacent.measurements_ = (mlp.measurements_[0], mlp.measurements_[2], mlp.measurements_[1], mlp.measurements_[3])
    only_values = copy.copy(mlp)
    only_values.measurements_ = (mlp.measurements_[1], mlp.measurements_[3], mlp.measurements_[1], mlp.measurements_[3])
    for est in (adjacent, only_values):
        z = rng.normal(scale=30.0, size=(50, 4))
        assert same_bits(est._consequences(z.copy()), reference_consequences(est, z))


def test_mlp_filter_float32_features_as_is_or_converted_give_the_same_answers(mlp: Any) -> None:
    rng = np.random.default_rng(2)
    X = rng.normal(size=(30, 12)).astype(np.float32)
    X64 = X.astype(np.float64)
    for intent, eps in [(AllOf([AtLeast("success", 0.5), AtMost("ngom", 0.2)]), 0.0),
                        (AnyOf([AtLeast("drop", 0.4), Within("cost", -0.1, 0.3)]), 0.05)]:
        flt = IntentFilter(mlp, intent, epsilon=eps)
        assert flt._fast_distance() is not None
        general = flt._scores_general(X64)
        for variant in (X, X64, np.asfortranarray(X), X[::-1][::-1], X[::-1].copy()[::-1], X.copy()):
            assert same_bits(flt.scores(variant), general)
            assert same_bits(flt.accept(variant), general <= eps)
        ro = X.copy()
        ro.flags.writeable = False
        assert same_bits(flt.accept(ro), general <= eps)
        assert same_bits(flt.predict(X), mlp.predict(X64))


def test_a_predictor_subclass_overriding_predict_gets_float64(mlp: Any) -> None:
    seen: list[np.dtype] = []

    class Recording(type(mlp)):  # type: ignore[misc]
        def predict(self, X: Any) -> np.ndarray:
            seen.append(np.asarray(X).dtype)
            return super().predict(X)

    rec = Recording.__new__(Recording)
    rec.__dict__.update(mlp.__dict__)
    IntentFilter(rec, AtLeast("success", 0.5)).accept(np.zeros((2, 12), dtype=np.float32))
    IntentFilter(mlp, AtLeast("success", 0.5)).accept(np.zeros((2, 12), dtype=np.float32))
    assert seen == [np.dtype(np.float64)]


def test_mlp_float32_shortcut_keeps_the_checks(mlp: Any) -> None:
    X = np.zeros((3, 12), dtype=np.float32)
    X[1, 4] = np.nan
    with pytest.raises(NonFiniteError, match=r"X holds NaN or infinite values \(first in row 1\)"):
        mlp.predict(X)
    with pytest.raises(ShapeError, match="X has 11 features, but the predictor was fitted with 12"):
        mlp.predict(np.zeros((3, 11), dtype=np.float32))
    with pytest.raises(NonFiniteError, match=r"first at row 1, column 4"):  # the filter's own check first
        IntentFilter(mlp, AtLeast("success", 0.5)).accept(X)
    X[1, 4] = 1.0
    assert same_bits(mlp.predict(X), mlp.predict(X.astype(np.float64)))


def test_a_filter_with_its_compiled_distance_pickles_and_copies() -> None:
    import pickle

    X = np.random.default_rng(5).uniform(0.0, 1.0, size=(20, 4))
    flt = IntentFilter(IdentityPredictor(MS), AnyOf([AtLeast("p", 0.7), AtMost("w", 0.2)]), epsilon=0.05)
    expected = flt.accept(X)
    assert flt._fast_distance() is not None
    for other in (pickle.loads(pickle.dumps(flt)), copy.deepcopy(flt), copy.copy(flt)):
        assert same_bits(other.accept(X), expected)
        other.intent = AtLeast("p", 0.7)  # a copy's own intent: the original is untouched
        assert same_bits(other.accept(X), other._scores_general(X) <= 0.05)
        assert same_bits(flt.accept(X), expected)


def test_features_the_network_checks_itself_get_the_filters_errors_first(mlp: Any) -> None:
    from affordance.errors import NotFittedError
    from affordance.mlp import MLPAffordancePredictor

    unfitted = IntentFilter(MLPAffordancePredictor(list(mlp.measurements_)), AtLeast("success", 0.5))
    bad = np.zeros((2, 12), dtype=np.float32)
    bad[1, 3] = np.inf
    for X in (bad, bad.astype(np.float64)):
        with pytest.raises(NonFiniteError, match=r"first at row 1, column 3") as info:
            unfitted.accept(X)  # as before the shortcut: X is checked before the predictor says it is unfitted
        assert info.value.__context__ is None or info.value.__suppress_context__
        with pytest.raises(NonFiniteError, match=r"first at row 1, column 3"):
            IntentFilter(mlp, AtLeast("success", 0.5)).accept(X)
    with pytest.raises(NotFittedError):
        unfitted.accept(np.zeros((2, 12), dtype=np.float32))
    with pytest.raises(NonFiniteError, match="beyond the float32 range"):  # finite float64, inf as float32
        IntentFilter(mlp, AtLeast("success", 0.5)).accept(np.full((2, 12), 1e300))
