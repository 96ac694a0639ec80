"""IntentFilter, selection over candidate streams, Pareto fronts and the paper's strategies."""

from __future__ import annotations

import numpy as np
import pytest
from intent_fakes import PAPER_MS, IdentityPredictor, ShiftedSamplesPredictor

from affordance import Measurement
from affordance.errors import (
    InvalidInputError,
    InvalidIntentError,
    MeasurementMismatchError,
    NonFiniteError,
    ShapeError,
    UnknownMeasurementError,
)
from affordance.filters import (
    PAPER_INTENTS,
    PAPER_THRESHOLDS,
    Filter,
    IntentFilter,
    best_ranked,
    first_accepted,
    pareto_front,
    strategy_I,
    strategy_II,
    strategy_III,
    strategy_IV,
)
from affordance.intents import (
    AllOf,
    AtLeast,
    AtMost,
    MatchesDistribution,
    SetDistance,
    TotalVariation,
    ViolationProbability,
    Wasserstein1,
)


def grid_features(n: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 0.4, n), rng.uniform(0, 0.5, n), rng.normal(size=n)])
    X[:10, 0] = 0.8  # on the thresholds
    X[10:20, 2] = 0.2
    return X


class CountingFilter:
    """Accepts rows whose first feature exceeds ``t``; records every batch it sees."""

    def __init__(self, t: float) -> None:
        self.t = t
        self.seen: list[int] = []

    def accept(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X)
        self.seen.append(X.shape[0])
        return X[:, 0] > self.t


def test_intent_filter_accept_scores_predict() -> None:
    X = grid_features()
    flt = IntentFilter(IdentityPredictor(), AllOf([AtLeast("success", 0.8), AtMost("ngom", 0.2)]))
    mask = flt.accept(X)
    assert mask.dtype == bool and mask.shape == (X.shape[0],)
    assert np.array_equal(mask, (X[:, 0] >= 0.8) & (X[:, 2] <= 0.2))
    assert np.array_equal(flt.predict(X), X[:, :3])
    scores = flt.scores(X)
    assert np.all(scores[mask] == 0) and np.all(scores[~mask] > 0)
    loose = IntentFilter(IdentityPredictor(), flt.intent, epsilon=0.05)
    assert np.array_equal(loose.accept(X), scores <= 0.05)
    assert isinstance(flt, Filter)
    assert "IntentFilter(IdentityPredictor, AllOf(" in repr(flt)


def test_empty_batch_gives_empty_mask() -> None:
    flt = IntentFilter(IdentityPredictor(), AtLeast("success", 0.5))
    assert flt.accept(np.zeros((0, 3))).shape == (0,)


def test_construction_checks_measurements() -> None:
    with pytest.raises(UnknownMeasurementError, match=r"unknown measurement 'cost'; known measurements: \['success', 'drop', 'ngom'\]"):
        IntentFilter(IdentityPredictor(), AtMost("cost", 1.0))
    with pytest.raises(InvalidIntentError, match=r"threshold 1.5 is outside \[0, 1\] but 'success' is a probability measurement"):
        IntentFilter(IdentityPredictor(), AtLeast("success", 1.5))
    dup = IdentityPredictor([PAPER_MS[0], PAPER_MS[0]])
    with pytest.raises(MeasurementMismatchError, match=r"measurement names must be unique, repeated: \['success'\]"):
        IntentFilter(dup, AtLeast("success", 0.5))


def test_construction_checks_types_and_epsilon() -> None:
    with pytest.raises(InvalidInputError, match=r"predictor must have .measurements and .predict\(X\), got str"):
        IntentFilter("model", AtLeast("success", 0.5))  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match=r"intent must be an Intent, got dict"):
        IntentFilter(IdentityPredictor(), {"type": "at_least"})  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match=r"metric must be a Metric, got str"):
        IntentFilter(IdentityPredictor(), AtLeast("success", 0.5), metric="tv")  # type: ignore[arg-type]
    with pytest.raises(InvalidIntentError, match=r"epsilon must be >= 0, got -1.0"):
        IntentFilter(IdentityPredictor(), AtLeast("success", 0.5), epsilon=-1.0)
    with pytest.raises(InvalidInputError, match=r"needs predict_samples\(X\) \(a DistributionalPredictor\); IdentityPredictor has none"):
        IntentFilter(IdentityPredictor(), AtLeast("success", 0.5), metric=ViolationProbability())


@pytest.mark.parametrize(
    ("X", "error", "match"),
    [
        (np.zeros(3), ShapeError, r"expected features of shape \(n, d\), got shape \(3,\)"),
        (np.zeros((1, 2, 3)), ShapeError, r"got shape \(1, 2, 3\)"),
        (np.array([[0.5, np.nan, 0.0]]), NonFiniteError, r"features hold 1 NaN/inf values \(first at row 0, column 1\)"),
    ],
)
def test_accept_validates_features(X: np.ndarray, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        IntentFilter(IdentityPredictor(), AtLeast("success", 0.5)).accept(X)


class NaNPredictor(IdentityPredictor):
    def predict(self, X: np.ndarray) -> np.ndarray:
        Y = super().predict(X)
        Y[0, 1] = np.nan
        return Y


class NarrowPredictor(IdentityPredictor):
    def predict(self, X: np.ndarray) -> np.ndarray:
        return super().predict(X)[:, :2]


def test_bad_predictor_outputs_are_named() -> None:
    X = np.full((2, 3), 0.5)
    with pytest.raises(NonFiniteError, match=r"NaNPredictor.predict returned 1 NaN/inf values"):
        IntentFilter(NaNPredictor(), AtLeast("success", 0.5)).accept(X)
    with pytest.raises(ShapeError, match=r"NarrowPredictor.predict returned shape \(2, 2\), expected \(2, 3\)"):
        IntentFilter(NarrowPredictor(), AtLeast("success", 0.5)).accept(X)


def test_sample_metrics_use_predict_samples() -> None:
    offsets = np.array([[-0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]])
    pred = ShiftedSamplesPredictor(offsets)
    X = np.array([[0.75, 0.0, 0.1], [0.95, 0.0, 0.1], [0.5, 0.0, 0.1]])
    flt = IntentFilter(pred, AtLeast("success", 0.8), metric=ViolationProbability(), epsilon=0.3)
    # success samples: row 0 -> 0.65 0.75 0.85 0.95 (half violate); row 1 -> 0.85 .. 1.0; row 2 all below
    assert np.allclose(flt.scores(X), [0.5, 0.0, 1.0])
    assert flt.accept(X).tolist() == [False, True, False]
    assert flt.predict_samples(X).shape == (4, 3, 3)
    w1 = IntentFilter(pred, MatchesDistribution("ngom", samples=[0.1]), metric=Wasserstein1())
    assert np.allclose(w1.scores(X), 0.0)
    tv = IntentFilter(pred, MatchesDistribution("success", bernoulli=0.8), metric=TotalVariation(samples=False))
    assert np.allclose(tv.scores(X), np.abs(pred.predict(X)[:, 0] - 0.8))


class FlatSamplesPredictor(ShiftedSamplesPredictor):
    def predict_samples(self, X: np.ndarray) -> np.ndarray:
        return super().predict_samples(X)[0]


def test_bad_sample_shape_is_named() -> None:
    pred = FlatSamplesPredictor(np.zeros((2, 3)))
    flt = IntentFilter(pred, AtLeast("success", 0.5), metric=ViolationProbability())
    with pytest.raises(ShapeError, match=r"FlatSamplesPredictor.predict_samples returned shape \(1, 3\), expected \('k', 1, 3\)"):
        flt.accept(np.zeros((1, 3)))


# ----------------------------------------------------------------------------- selection


def test_first_accepted_on_an_array() -> None:
    X = np.array([[0.1], [0.3], [0.9], [0.95]])
    for batch in (None, 1, 2, 3):
        sel = first_accepted(CountingFilter(0.5), X, batch_size=batch)
        assert sel.accepted and sel.index == 2 and sel.n_drawn == 3 and sel.n_discarded == 2
        assert sel.candidate is not None and sel.candidate.tolist() == [0.9]
    none = first_accepted(CountingFilter(0.99), X)
    assert not none.accepted and none.index is None and none.candidate is None
    assert none.n_drawn == 4 and none.n_discarded == 4
    capped = first_accepted(CountingFilter(0.5), X, max_draws=2)
    assert not capped.accepted and capped.n_drawn == 2


def test_first_accepted_draws_lazily_from_a_stream() -> None:
    drawn: list[int] = []

    def tags():
        rng = np.random.default_rng(7)
        for i in range(1000):
            drawn.append(i)
            yield np.array([rng.uniform(), float(i)])

    flt = CountingFilter(0.9)
    sel = first_accepted(flt, tags())
    assert sel.accepted and sel.candidate is not None and sel.candidate[0] > 0.9
    assert sel.index == int(sel.candidate[1]) and sel.n_drawn == sel.index + 1
    assert len(drawn) == sel.n_drawn  # nothing drawn past the accepted TAG
    assert set(flt.seen) == {1}


def test_first_accepted_stream_batches_and_limits() -> None:
    rows = [np.array([v]) for v in (0.1, 0.2, 0.3, 0.8, 0.1)]
    sel = first_accepted(CountingFilter(0.5), iter(rows), batch_size=2)
    assert sel.index == 3 and sel.n_drawn == 4
    short = first_accepted(CountingFilter(0.5), iter(rows), max_draws=3, batch_size=2)
    assert not short.accepted and short.n_drawn == 3
    empty = first_accepted(CountingFilter(0.5), iter([]))
    assert not empty.accepted and empty.n_drawn == 0


def test_first_accepted_validates() -> None:
    with pytest.raises(InvalidInputError, match=r"max_draws must be a positive integer or None, got 0"):
        first_accepted(CountingFilter(0.5), np.zeros((2, 1)), max_draws=0)
    with pytest.raises(InvalidInputError, match=r"batch_size must be a positive integer or None, got 1.5"):
        first_accepted(CountingFilter(0.5), np.zeros((2, 1)), batch_size=1.5)  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match=r"expected a Filter with accept\(X\), got int"):
        first_accepted(3, np.zeros((2, 1)))  # type: ignore[arg-type]
    with pytest.raises(ShapeError, match=r"candidates must be 1-D feature rows of equal length"):
        first_accepted(CountingFilter(0.5), iter([np.zeros(2), np.zeros(3)]), batch_size=2)

    class IntFilter:
        def accept(self, X: np.ndarray) -> np.ndarray:
            return np.ones(len(X), dtype=int)

    with pytest.raises(ShapeError, match=r"IntFilter.accept returned int64 of shape \(1,\), expected bool of shape \(1,\)"):
        first_accepted(IntFilter(), np.array([[1.0, 2.0]]))


def test_best_ranked() -> None:
    X = np.array([[0.9, 0.0, 0.3], [0.7, 0.0, 0.1], [0.95, 0.0, 0.05], [0.85, 0.0, 0.2], [0.95, 0.0, 0.0]])
    flt = IntentFilter(IdentityPredictor(), AtLeast("success", 0.8))
    assert best_ranked(flt, X, by="success", sense="max", k=3).tolist() == [2, 4, 0]  # tie: lower index first
    assert best_ranked(flt, X, by="ngom", sense="min", k=2).tolist() == [4, 2]
    assert best_ranked(flt, X, by="ngom", sense="min", k=10).tolist() == [4, 2, 3, 0]  # only accepted rows
    assert best_ranked(flt, X, by="ngom", sense="min", accepted_only=False).tolist() == [4]
    assert best_ranked(flt, X, accepted_only=False, k=5).tolist()[-1] == 1  # the only violator ranks last
    none = IntentFilter(IdentityPredictor(), AtLeast("success", 0.99))
    assert best_ranked(none, X, by="success", sense="max").tolist() == []


def test_best_ranked_validates() -> None:
    flt = IntentFilter(IdentityPredictor(), AtLeast("success", 0.8))
    X = np.zeros((2, 3))
    with pytest.raises(InvalidInputError, match=r"ranking by 'success' needs sense='max' or 'min', got None"):
        best_ranked(flt, X, by="success")
    with pytest.raises(InvalidInputError, match=r"sense only applies with by=<measurement name>"):
        best_ranked(flt, X, sense="max")
    with pytest.raises(UnknownMeasurementError, match=r"unknown measurement 'cost'"):
        best_ranked(flt, X, by="cost", sense="min")
    with pytest.raises(InvalidInputError, match=r"k must be a positive integer or None, got 0"):
        best_ranked(flt, X, k=0)
    with pytest.raises(InvalidInputError, match=r"best_ranked needs an IntentFilter, got CountingFilter"):
        best_ranked(CountingFilter(0.5), X)  # type: ignore[arg-type]


def test_pareto_front_by_hand() -> None:
    # maximise success, minimise ngom
    Y = np.array([[0.9, 0.0, 0.3], [0.8, 0.0, 0.1], [0.7, 0.0, 0.2], [0.9, 0.0, 0.3], [0.95, 0.0, 0.4], [0.8, 0.0, 0.3]])
    front = pareto_front(Y, ["max", None, "min"])
    assert front.tolist() == [True, True, False, True, True, False]
    named = pareto_front(Y, {"success": "max", "ngom": "min"}, measurements=PAPER_MS)
    assert np.array_equal(front, named)


def test_pareto_front_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    Y = np.round(rng.uniform(size=(120, 3)), 1)  # rounded: many ties
    senses = ["max", "min", "max"]
    Z = Y * np.array([-1.0, 1.0, -1.0])
    want = [not any(np.all(Z[j] <= Z[i]) and np.any(Z[j] < Z[i]) for j in range(len(Z))) for i in range(len(Z))]
    assert pareto_front(Y, senses).tolist() == want


def test_pareto_front_validates() -> None:
    with pytest.raises(ShapeError, match=r"senses has 2 entries but Y has 3 columns"):
        pareto_front(np.zeros((2, 3)), ["max", "min"])
    with pytest.raises(InvalidInputError, match=r"sense must be 'max', 'min' or None, got 'up'"):
        pareto_front(np.zeros((2, 1)), ["up"])  # type: ignore[list-item]
    with pytest.raises(InvalidInputError, match=r"needs at least one column with a sense"):
        pareto_front(np.zeros((2, 1)), [None])
    with pytest.raises(InvalidInputError, match=r"senses given by name need measurements="):
        pareto_front(np.zeros((2, 3)), {"success": "max"})
    with pytest.raises(NonFiniteError, match=r"NaN/inf"):
        pareto_front(np.array([[np.nan]]), ["max"])


# ----------------------------------------------------------------------------- strategies


def test_strategy_presets() -> None:
    assert strategy_I(0.9) == AtLeast("success", 0.9)
    assert strategy_II(0.1) == AtMost("drop", 0.1)
    assert strategy_III(0.2) == AtMost("ngom", 0.2)
    assert strategy_IV(0.8, 0.2) == AllOf([AtLeast("success", 0.8), AtMost("ngom", 0.2)])
    assert strategy_I(0.9, success="p_win") == AtLeast("p_win", 0.9)


def test_paper_intents_list_the_evaluated_cases() -> None:
    assert list(PAPER_INTENTS) == [
        "I:0.8", "I:0.9", "I:0.95", "I:0.98", "II:0.1", "II:0.2", "II:0.3", "III:0.1", "III:0.2", "III:0.3",
        "IV:0.8-0.2", "IV:0.8-0.1", "IV:0.9-0.2", "IV:0.9-0.1",
    ]
    assert PAPER_INTENTS["IV:0.9-0.1"] == strategy_IV(0.9, 0.1)
    assert PAPER_THRESHOLDS["IV"] == ((0.8, 0.2), (0.8, 0.1), (0.9, 0.2), (0.9, 0.1))
    with pytest.raises(TypeError):
        PAPER_INTENTS["I:0.5"] = strategy_I(0.5)  # type: ignore[index]


@pytest.mark.parametrize("case", list(PAPER_INTENTS))
def test_paper_strategies_accept_exactly_the_paper_rule(case: str) -> None:
    X = grid_features(400, seed=1)
    X[20:30, 1] = 0.1  # exactly on strategy II thresholds
    mask = IntentFilter(IdentityPredictor(), PAPER_INTENTS[case], metric=SetDistance(), epsilon=0.0).accept(X)
    strategy, thresholds = case.split(":")
    if strategy == "I":
        want = X[:, 0] >= float(thresholds)
    elif strategy == "II":
        want = X[:, 1] <= float(thresholds)
    elif strategy == "III":
        want = X[:, 2] <= float(thresholds)
    else:
        t1, t3 = (float(v) for v in thresholds.split("-"))
        want = (X[:, 0] >= t1) & (X[:, 2] <= t3)
    assert np.array_equal(mask, want)


def test_filter_on_a_non_robotic_measurement_set() -> None:
    ms = [Measurement("win", kind="probability"), Measurement("steps", kind="value", unit="s")]
    flt = IntentFilter(IdentityPredictor(ms), AllOf([AtLeast("win", 0.7), AtMost("steps", 20.0)]))
    X = np.array([[0.8, 10.0], [0.8, 30.0], [0.6, 5.0]])
    assert flt.accept(X).tolist() == [True, False, False]


class CountingPredictor(IdentityPredictor):
    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def predict(self, X: np.ndarray) -> np.ndarray:
        self.calls += 1
        return super().predict(X)


def test_best_ranked_predicts_once() -> None:
    pred = CountingPredictor()
    flt = IntentFilter(pred, AtLeast("success", 0.5))
    X = np.array([[0.9, 0.0, 0.3], [0.4, 0.0, 0.1], [0.6, 0.0, 0.05]])
    assert best_ranked(flt, X, by="ngom", sense="min", k=3).tolist() == [2, 0]
    assert pred.calls == 1
    assert best_ranked(flt, X, k=3).tolist() == [0, 2]
    assert pred.calls == 2


def test_strategy_label_grammar_round_trips_and_builds_the_paper_presets() -> None:
    from affordance.filters import parse_strategy_label, strategy_label

    for strategy, thresholds in PAPER_THRESHOLDS.items():
        for t in thresholds:
            label = strategy_label(strategy, t)
            assert parse_strategy_label(label) == PAPER_INTENTS[label]
    assert parse_strategy_label("I:0.5") == strategy_I(0.5)
    assert parse_strategy_label("IV:0.7-0.05") == strategy_IV(0.7, 0.05)
    assert strategy_label("II", 0.25) == "II:0.25"
    for bad in ("V:0.1", "I", "IV:0.8", "I:x", "IV:0.8-0.2-0.1", ""):
        with pytest.raises(InvalidIntentError, match="is not 'I:t'"):
            parse_strategy_label(bad)
    with pytest.raises(InvalidIntentError, match="threshold pair"):
        strategy_label("IV", 0.8)


def test_scores_go_through_the_intents_own_distance_and_take_state_groups() -> None:
    from typing import Any, Literal

    from affordance.intents import Intent, NearBest

    class SumAtLeast(Intent):
        """success + drop >= total: not a union of boxes."""

        type: Literal["g_filters_sum"] = "g_filters_sum"
        total: float

        @property
        def measurement_names(self) -> tuple[str, ...]:
            return ("success", "drop")

        def distance(self, Y: Any, measurements: Any, metric: Any = None) -> np.ndarray:
            y = self.columns(Y, measurements)
            return np.maximum(self.total - y["success"] - y["drop"], 0.0)

    X = np.array([[0.5, 0.5, 0.0], [0.2, 0.3, 0.0], [0.9, 0.0, 0.0]])
    flt = IntentFilter(IdentityPredictor(), SumAtLeast(total=0.9))
    assert not flt.relative
    assert flt.scores(X).tolist() == pytest.approx([0.0, 0.4, 0.0])
    assert np.array_equal(flt.score_predictions(X), flt.scores(X))
    assert flt.accept(X, groups=[0, 0, 1]).tolist() == [True, False, True]  # groups ignored: not relative
    near = IntentFilter(IdentityPredictor(), NearBest("success", 0.1))
    assert near.relative
    assert near.accept(X).tolist() == [False, False, True]  # one state of three candidates
    assert near.accept(X, groups=["s1", "s1", "s2"]).tolist() == [True, False, True]
    assert near.score_predictions(X, groups=["s1", "s1", "s2"]).tolist() == pytest.approx([0.0, 0.2, 0.0])
    with pytest.raises(ShapeError, match=r"groups must hold one state label per row, shape \(3,\)"):
        flt.score_predictions(X, groups=[0, 1])
