"""Decision rules (affordance.selection): one state's choice, many states at once, scores."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import pytest
from intent_fakes import PAPER_MS, IdentityPredictor, ShiftedSamplesPredictor

from affordance.errors import InvalidInputError, NonFiniteError, ShapeError, UnknownMeasurementError
from affordance.filters import IntentFilter, first_accepted, pareto_front
from affordance.intents import (
    AllOf,
    AnyOf,
    AtLeast,
    AtMost,
    Intent,
    NearBest,
    SetDistance,
    ViolationProbability,
    Within,
)
from affordance.selection import (
    BestOfK,
    CallableScore,
    Choice,
    FirstAccepted,
    IntentMargin,
    IntentThenBest,
    ParetoChoice,
    PredictedMeasurement,
    as_score,
)

PRED = IdentityPredictor()  # features are the predicted (success, drop, ngom)


def rows(*success: float, drop: float = 0.0, ngom: float = 0.1) -> np.ndarray:
    return np.array([[s, drop, ngom] for s in success])


class _Safe(Intent):
    """A user's set intent: drop at most max_drop and ngom at most max_ngom."""

    type: Literal["selection_test_safe"] = "selection_test_safe"
    max_drop: float
    max_ngom: float

    def boxes(self):
        return ({"drop": (0.0, self.max_drop), "ngom": (0.0, self.max_ngom)},)


class _Budget(Intent):
    """A user's intent with a distance of its own: 10 * drop + ngom <= budget."""

    type: Literal["selection_test_budget"] = "selection_test_budget"
    budget: float

    @property
    def measurement_names(self):
        return ("drop", "ngom")

    def distance(self, Y, measurements, metric=None):
        y = self.columns(Y, measurements)
        return np.maximum(10 * y["drop"] + y["ngom"] - self.budget, 0.0)


# ---------------------------------------------------------------------- one state
def test_first_accepted_takes_the_first_passing_candidate_and_counts_the_draws() -> None:
    rule = FirstAccepted(PRED, by="success", threshold=0.6)
    assert rule.choose(rows(0.2, 0.7, 0.9)) == Choice(index=1, accepted=True, n_drawn=2, score=0.7)
    none = rule.choose(rows(0.2, 0.3))
    assert none.index is None and none.abstained and not none.accepted and none.n_drawn == 2
    assert math.isnan(none.score)


@pytest.mark.parametrize(("fallback", "index"), [("abstain", None), ("first", 0), ("best", 2)])
def test_each_fallback_when_nothing_is_accepted(fallback, index) -> None:
    X = rows(0.2, 0.1, 0.4, 0.3)
    for cls in (FirstAccepted, BestOfK):
        c = cls(PRED, by="success", threshold=0.9, fallback=fallback).choose(X)
        assert c.index == index and not c.accepted and c.n_drawn == 4
        assert c.fallback == (index is not None)


def test_best_of_k_takes_the_best_and_breaks_ties_by_draw_order() -> None:
    rule = BestOfK(PRED, by="success", threshold=0.5, fallback="abstain")
    c = rule.choose(rows(0.6, 0.8, 0.8, 0.1))
    assert (c.index, c.accepted, c.n_drawn, c.score) == (1, True, 4, 0.8)
    assert rule.with_threshold(0.85).choose(rows(0.6, 0.8)).index is None
    # the default fallback of BestOfK is "best": always act on the best-scored candidate
    assert BestOfK(PRED, by="success", threshold=0.85).choose(rows(0.6, 0.8)) == Choice(1, False, 2, 0.8)


def test_k_limits_the_candidates_considered() -> None:
    X = rows(0.1, 0.2, 0.95)
    assert BestOfK(PRED, by="success", k=2).choose(X).index == 1
    fa = FirstAccepted(PRED, by="success", threshold=0.9, k=2, fallback="best").choose(X)
    assert (fa.index, fa.accepted, fa.n_drawn) == (1, False, 2)


def test_sense_min_thresholds_an_upper_limit_in_the_measurements_units() -> None:
    X = np.array([[0.9, 0.5, 0.1], [0.9, 0.15, 0.1], [0.9, 0.05, 0.1]])
    rule = FirstAccepted(PRED, by="drop", sense="min", threshold=0.2)
    assert rule.choose(X) == Choice(1, True, 2, 0.15)
    assert BestOfK(PRED, by="drop", sense="min").choose(X).index == 2
    assert PredictedMeasurement(PRED, "drop", "min").default_threshold == math.inf


def test_with_threshold_returns_a_new_rule() -> None:
    rule = FirstAccepted(PRED, by="success", threshold=0.5)
    strict = rule.with_threshold(0.95)
    assert type(strict) is FirstAccepted and strict.threshold == 0.95 and rule.threshold == 0.5
    assert strict.choose(rows(0.9)).index is None and rule.choose(rows(0.9)).index == 0


def test_the_rule_and_the_hook_domains_first_accepted_agree() -> None:
    rng = np.random.default_rng(0)
    flt = IntentFilter(PRED, AllOf([AtLeast("success", 0.7), AtMost("ngom", 0.2)]))
    rule = FirstAccepted(flt)
    for _ in range(50):
        X = np.column_stack([rng.random(6), rng.random(6), rng.random(6) * 0.4])
        sel, c = first_accepted(flt, X), rule.choose(X)
        assert sel.index == c.index and sel.n_drawn == c.n_drawn


def test_intent_then_best_ranks_the_accepted_by_the_tie_break() -> None:
    flt = IntentFilter(PRED, AtLeast("success", 0.5))
    X = np.array([[0.9, 0, 0.30], [0.6, 0, 0.05], [0.4, 0, 0.01], [0.7, 0, 0.05]])
    rule = IntentThenBest(flt, by="ngom", sense="min")
    assert rule.choose(X) == Choice(1, True, 4, pytest.approx(0.1))  # ngom tie: drawn first wins
    # nothing satisfies a stricter intent: "best" falls back to the candidate closest to it
    c = rule.with_threshold(0.45).choose(X)
    assert (c.index, c.accepted) == (None, False)
    c = IntentThenBest(PRED, AtLeast("success", 0.95), by="ngom", sense="min", fallback="best").choose(X)
    assert (c.index, c.accepted) == (0, False)


def test_pareto_choice_picks_from_the_front_of_the_accepted() -> None:
    X = np.array([[0.9, 0, 0.30], [0.6, 0, 0.05], [0.5, 0, 0.30], [0.8, 0, 0.10], [0.3, 0, 0.01]])
    senses = {"success": "max", "ngom": "min"}
    front = pareto_front(X, senses, measurements=PAPER_MS)
    assert front.tolist() == [True, True, False, True, True]
    assert ParetoChoice(PRED, senses).choose(X).index == 0
    # accepting success >= 0.55 drops rows 2 and 4; the compromise is row 3: 0.1 short of the best
    # success (0.9) and 0.05 above the best ngom (0.05), each a third of the front's range
    rule = ParetoChoice(PRED, senses, AtLeast("success", 0.55), pick="compromise")
    assert rule.choose(X).index == 3
    assert ParetoChoice(PRED, senses, AtLeast("success", 0.95)).choose(X).index is None


# ---------------------------------------------------------------------- scores
def test_the_intents_margin_accepts_what_the_filter_accepts() -> None:
    rng = np.random.default_rng(1)
    # a value head may predict a little below the measurement's bound 0 (ngom < 0)
    Y = np.column_stack([rng.random(400), rng.random(400), rng.uniform(-0.05, 0.5, 400)])
    intents = [AtLeast("success", 0.6), AtMost("ngom", 0.2), Within("drop", 0.2, 0.6), Within("ngom", 0.0, 0.3),
               _Safe(max_drop=0.3, max_ngom=0.2),
               AllOf([AtLeast("success", 0.7), AtMost("ngom", 0.25)]),
               AnyOf([AtLeast("success", 0.9), AllOf([AtLeast("success", 0.5), AtMost("drop", 0.1)])])]
    for intent in intents:
        for metric in (SetDistance(), SetDistance(scale={"ngom": 0.5})):
            for eps in (0.0, 0.05):
                flt = IntentFilter(PRED, intent, metric=metric, epsilon=eps)
                margin = IntentMargin(flt)
                assert margin.default_threshold == -eps
                assert np.array_equal(margin.raw(Y) >= -eps, flt.accept(Y))
                # outside Y+ the margin is minus the set distance, exactly
                d = flt.scores(Y)
                assert np.array_equal(-margin.raw(Y)[d > 0], d[d > 0])


def test_the_margin_by_hand() -> None:
    m = IntentMargin(IntentFilter(PRED, AllOf([AtLeast("success", 0.7), AtMost("ngom", 0.2)])))
    Y = np.array([[0.9, 0, 0.15], [0.75, 0, 0.0], [0.6, 0, 0.1], [0.6, 0, 0.5]])
    assert np.allclose(m.raw(Y), [0.05, 0.05, -0.1, -0.3])


def test_user_intents_score_by_their_boxes_or_their_own_distance() -> None:
    X = np.array([[0.9, 0.01, 0.05], [0.9, 0.2, 0.05], [0.9, 0.03, 0.3]])
    safe = IntentMargin(IntentFilter(PRED, _Safe(max_drop=0.05, max_ngom=0.1)))
    assert np.allclose(safe.raw(X), [0.04, -0.15, -0.2])  # the signed margin of its box
    own = IntentFilter(PRED, _Budget(budget=0.7))
    assert np.allclose(IntentMargin(own).raw(X), [0.0, -1.35, 0.0])  # -d
    assert np.array_equal(IntentMargin(own).raw(X), -own.scores(X))
    assert FirstAccepted(own).choose(X[1:]).index == 1 and BestOfK(own).choose(X).index == 0


def test_other_metrics_score_by_minus_their_distance() -> None:
    samples = ShiftedSamplesPredictor(np.array([[0.0, 0, 0], [-0.3, 0, 0]]))
    flt = IntentFilter(samples, AtLeast("success", 0.6), metric=ViolationProbability(), epsilon=0.25)
    X = rows(0.95, 0.7, 0.4)
    m = IntentMargin(flt)
    assert np.allclose(m.raw(X), [0.0, -0.5, -1.0])
    assert [FirstAccepted(flt).choose(X[i:i + 1]).accepted for i in range(3)] == flt.accept(X).tolist()


def test_as_score_from_what_a_user_has() -> None:
    assert isinstance(as_score(PRED, AtLeast("success", 0.5)), IntentMargin)
    assert isinstance(as_score(PRED, by="success"), PredictedMeasurement)
    assert isinstance(as_score(lambda X: X[:, 0]), CallableScore)
    rule = BestOfK(CallableScore(lambda X: -X[:, 2], name="low_ngom"))
    assert rule.choose(rows(0.1, 0.2)).score == -0.1


# ---------------------------------------------------------------------- many states
def _rules():
    flt = IntentFilter(PRED, AllOf([AtLeast("success", 0.5), AtMost("ngom", 0.3)]))
    senses = {"success": "max", "ngom": "min"}
    return [FirstAccepted(flt), FirstAccepted(PRED, by="success", threshold=0.7, fallback="best", k=3),
            BestOfK(PRED, by="success", threshold=0.8, fallback="abstain"), BestOfK(flt, fallback="first", k=4),
            IntentThenBest(flt, by="ngom", sense="min", fallback="best"),
            ParetoChoice(flt, senses), ParetoChoice(PRED, senses, pick="compromise", fallback="best"),
            FirstAccepted(IntentFilter(PRED, NearBest("success", 0.05)), k=5)]


@pytest.mark.parametrize("rule", _rules(), ids=lambda r: type(r).__name__)
def test_choose_batch_equals_choose_state_by_state(rule) -> None:
    rng = np.random.default_rng(2)
    sizes = rng.integers(1, 9, size=40)
    labels = rng.permutation(1000)[:40]  # arbitrary state labels, rows interleaved
    groups = np.repeat(labels, sizes)
    order = rng.permutation(groups.size)
    groups = groups[order]
    X = np.column_stack([rng.random(groups.size), rng.random(groups.size), rng.random(groups.size) * 0.6])
    batch = rule.choose_batch(X, groups)
    assert len(batch) == 40
    for i, state in enumerate(batch.states):
        mine = np.flatnonzero(groups == state)
        c = rule.choose(X[mine])
        assert batch[i] == c or (c.index is None and batch[i].index is None and c.n_drawn == batch[i].n_drawn)
        assert batch.row[i] == (-1 if c.index is None else mine[c.index])
    assert list(batch.states) == list(dict.fromkeys(groups.tolist()))  # first-appearance order


def test_choose_batch_on_a_3d_array() -> None:
    rng = np.random.default_rng(3)
    X3 = rng.random((25, 5, 3))
    rule = FirstAccepted(PRED, by="success", threshold=0.8)
    a = rule.choose_batch(X3)
    b = rule.choose_batch(X3.reshape(-1, 3), np.repeat(np.arange(25), 5))
    assert np.array_equal(a.index, b.index) and np.array_equal(a.row, b.row) and np.array_equal(a.accepted, b.accepted)
    assert a.coverage == a.accepted.mean() and np.array_equal(a.acted, a.index >= 0)


def test_decide_many_equals_decide_at_each_threshold() -> None:
    rng = np.random.default_rng(4)
    X3 = rng.random((30, 6, 3))
    for rule in _rules():
        T, valid, _rows, _states = rule.padded_table(X3)
        ts = np.array([-0.2, 0.0, 0.1, 0.4, 0.75, math.inf]) * rule.score.sign
        many = rule.decide_many(T, valid, ts)
        for j, t in enumerate(ts):
            one = rule.decide(T, valid, t)
            for a, b in zip(many, one, strict=True):
                assert np.array_equal(a[j], b)


def test_a_relative_intent_compares_the_candidates_a_rule_considers() -> None:
    near = IntentFilter(PRED, NearBest("success", 0.05))
    X = rows(0.5, 0.62, 0.7, 0.99)
    assert FirstAccepted(near).choose(X).index == 3  # within 0.05 of the best, 0.99
    assert FirstAccepted(near, k=3).choose(X).index == 2  # of the first three, 0.7 is the best
    many = FirstAccepted(near, k=3).choose_batch(np.concatenate([X, X[:2]]), [0, 0, 0, 0, 1, 1])
    assert many.index.tolist() == [2, 1] and many.n_drawn.tolist() == [3, 2]


# ---------------------------------------------------------------------- mistakes
def test_mistakes_are_typed_errors_that_say_what_was_expected() -> None:
    with pytest.raises(InvalidInputError, match=r"fallback must be one of \['abstain', 'first', 'best'\], got 'none'"):
        FirstAccepted(PRED, by="success", fallback="none")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match=r"k must be a positive integer or None, got 0"):
        BestOfK(PRED, by="success", k=0)
    with pytest.raises(InvalidInputError, match=r"exactly one of intent=<Intent>"):
        BestOfK(PRED)
    with pytest.raises(UnknownMeasurementError, match=r"cost"):
        BestOfK(PRED, by="cost")
    with pytest.raises(InvalidInputError, match=r"threshold must be a number"):
        BestOfK(PRED, by="success").with_threshold(float("nan"))
    with pytest.raises(ShapeError, match=r"choose_batch takes X \(n, k, d\), or X \(N, d\) with groups"):
        BestOfK(PRED, by="success").choose_batch(rows(0.1, 0.2))
    with pytest.raises(ShapeError, match=r"returned shape \(2, 1\), expected \(2,\)"):
        BestOfK(CallableScore(lambda X: X[:, :1])).choose(rows(0.1, 0.2))
    with pytest.raises(NonFiniteError, match=r"score bad holds 1 NaN"):
        BestOfK(CallableScore(lambda X: np.array([np.nan, 1.0]), name="bad")).choose(rows(0.1, 0.2))
    with pytest.raises(InvalidInputError, match=r"a score is a Score, an IntentFilter"):
        BestOfK(3)
    with pytest.raises(InvalidInputError, match=r"choose needs at least one candidate row"):
        BestOfK(PRED, by="success").choose(np.zeros((0, 3)))
