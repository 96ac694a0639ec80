"""Decision rules: which of one state's k candidate actions to take, or none.

A decision rule is what is deployed: in each state the agent draws k candidate actions
(proposals), featurizes them into ``X`` (k, d), and the rule returns a :class:`Choice`: the index
of the candidate to execute, or None when it abstains. What is evaluated
(:mod:`affordance.evaluation`) and calibrated (:func:`affordance.calibration.calibrate`) is the
rule itself, so the guarantee is about the action actually taken.

Every rule ranks candidates by an acceptance **score** s(x) (higher is better) and accepts a
candidate when s(x) >= t for its **threshold** t. Scores (:func:`as_score`):

- the intent's margin, from an :class:`~affordance.filters.IntentFilter` (:class:`IntentMargin`):
  for a set intent under ``SetDistance(norm="max")`` the signed distance to the desired set,

      margin(y) = max over boxes B of Y+ of  min over the finite sides of B of the slack
                  (y_j - lo_j or hi_j - y_j, divided by the metric's scale_j),

  where a side at the measurement's own bound (``drop >= 0``) counts only where a prediction
  crosses it,

  positive inside Y+ (how deep), negative outside (minus the set distance d); so
  ``margin >= -epsilon`` accepts exactly what ``IntentFilter.accept`` accepts (``d <= epsilon``),
  and a threshold t > 0 asks for a safety margin inside Y+. For other metrics and intents the
  score is ``-d`` (then only t <= 0, i.e. epsilon = -t, is meaningful). Default t = -epsilon.
- a predicted measurement (:class:`PredictedMeasurement`, ``by="success"``); with
  ``sense="min"`` the threshold is an upper limit in the measurement's units (accept
  y_hat <= t). Default t: none (every candidate is accepted until a threshold is set).
- your own function of the features (:class:`CallableScore`), ``score(X) -> (k,)``.

The rules (k candidates in the order drawn; ties go to the earlier candidate):

| rule | chooses | ``n_drawn`` |
|---|---|---|
| :class:`FirstAccepted` | the first candidate with s >= t (the paper's rejection sampling) | its position + 1 |
| :class:`BestOfK` | the candidate with the largest s, if s >= t | k |
| :class:`IntentThenBest` | among those with s >= t (the intent), the best by a tie-break measurement | k |
| :class:`ParetoChoice` | among those with s >= t, a non-dominated one (first drawn, or the compromise) | k |

When nothing is accepted the rule's ``fallback`` decides: ``"abstain"`` (index None),
``"first"`` (the first candidate) or ``"best"`` (the candidate with the largest s). A fallback
choice has ``accepted=False``.

Offline, :meth:`DecisionRule.choose_batch` applies the rule to many states at once from rows
grouped by state (labelled data: ``X`` (N, d) with ``groups`` (N,), or ``X`` (n, k, d)); the
scores come from one ``predict`` call for all rows.

>>> import numpy as np
>>> rule = BestOfK(CallableScore(lambda X: X[:, 0]), threshold=0.5, fallback="abstain")
>>> rule.choose(np.array([[0.2], [0.7], [0.6]]))
Choice(index=1, accepted=True, n_drawn=3, score=0.7)
>>> rule.with_threshold(0.9).choose(np.array([[0.2], [0.7]])).index is None
True
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import numpy as np

from affordance._validation import as_float_array, is_integer
from affordance.errors import InvalidInputError, InvalidIntentError, ShapeError
from affordance.filters.base import validate_features
from affordance.filters.intent_filter import IntentFilter
from affordance.filters.selection import Sense, first_true, measurement_key, nondominated
from affordance.intents.base import Intent
from affordance.intents.metrics import Metric, SetDistance
from affordance.measurements import measurement_index
from affordance.predictors import AffordancePredictor

__all__ = [
    "FALLBACKS",
    "BestOfK",
    "CallableScore",
    "Choice",
    "Choices",
    "DecisionRule",
    "Fallback",
    "FirstAccepted",
    "IntentMargin",
    "IntentThenBest",
    "ParetoChoice",
    "PredictedMeasurement",
    "Score",
    "as_score",
]

Fallback = Literal["abstain", "first", "best"]
FALLBACKS: tuple[str, ...] = ("abstain", "first", "best")
_R = TypeVar("_R", bound="DecisionRule")


# ---------------------------------------------------------------------- choices
@dataclass(frozen=True)
class Choice:
    """What a rule did in one state.

    Attributes:
        index: row of ``X`` to execute, or None when the rule abstained.
        accepted: True when that candidate passed the threshold; False for a fallback choice
            (and for an abstention).
        n_drawn: candidates drawn (``FirstAccepted``: up to the accepted one) or considered.
        score: the chosen candidate's score in the score's own units (``nan`` when abstaining).
    """

    index: int | None
    accepted: bool
    n_drawn: int
    score: float

    @property
    def abstained(self) -> bool:
        return self.index is None

    @property
    def fallback(self) -> bool:
        """True when the rule acted although no candidate was accepted."""
        return self.index is not None and not self.accepted


@dataclass(frozen=True)
class Choices:
    """A rule's choices in many states (:meth:`DecisionRule.choose_batch`), one entry per state.

    Attributes:
        states: ``(n,)`` the state labels (the ``groups`` values in order of first appearance,
            or ``0..n-1`` for an ``(n, k, d)`` input).
        index: ``(n,)`` int, the chosen candidate's position within its state, -1 = abstained.
        row: ``(n,)`` int, the chosen row of the input ``X`` (N, d) (``i * k + index`` for an
            (n, k, d) input), -1 = abstained.
        accepted, n_drawn, score: as in :class:`Choice`, ``(n,)`` each.
    """

    states: np.ndarray
    index: np.ndarray
    row: np.ndarray
    accepted: np.ndarray
    n_drawn: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def __getitem__(self, i: int) -> Choice:
        j = int(self.index[i])
        return Choice(None if j < 0 else j, bool(self.accepted[i]), int(self.n_drawn[i]), float(self.score[i]))

    @property
    def acted(self) -> np.ndarray:
        """``(n,)`` bool: the rule chose a candidate (accepted or fallback)."""
        return self.index >= 0

    @property
    def coverage(self) -> float:
        """Fraction of states where a candidate was accepted (fallbacks excluded)."""
        return float(self.accepted.mean()) if len(self) else math.nan


# ---------------------------------------------------------------------- scores
class Score(ABC):
    """An acceptance score over candidate features: ``score(X) -> (n,)``.

    ``sign`` is +1 when larger raw values are better and -1 when smaller are (an upper limit such
    as a predicted drop probability); rules rank and threshold ``sign * raw``.
    ``default_threshold`` is the raw threshold a rule uses when none is given.
    """

    sign: float = 1.0
    default_threshold: float = -math.inf
    name: str = "score"

    @abstractmethod
    def raw(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        """``(n,)`` finite scores of the rows of ``X`` (n, d), in the score's own units.
        ``groups`` (n,) labels the state of each row, for a score that compares a state's
        candidates (a relative intent); None: all rows are one state's."""

    def key(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        """``(n,)`` ``sign * raw(X)``: larger is better."""
        return self.sign * self.raw(X, groups)


class IntentMargin(Score):
    """The intent's margin (module docstring) of an :class:`IntentFilter`'s predictions."""

    def __init__(self, flt: IntentFilter) -> None:
        if not isinstance(flt, IntentFilter):
            raise InvalidInputError(f"IntentMargin needs an IntentFilter, got {type(flt).__name__}")
        self.filter = flt
        self.default_threshold = -flt.epsilon
        self.name = f"margin({flt.intent!r})"
        self._boxes = _margin_boxes(flt)

    def __repr__(self) -> str:
        return f"IntentMargin({self.filter!r})"

    def raw(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        if self._boxes is None:
            if groups is not None and getattr(self.filter, "relative", False):
                return -self.filter.scores(X, groups)
            return -self.filter.scores(X)
        Y = self.filter.predict(X)  # (n, m)
        ms = self.filter.measurements
        scale = dict(getattr(self.filter.metric, "scale", None) or {})
        best = np.full(Y.shape[0], -np.inf)  # (n,)
        for box in self._boxes:
            slack = np.full(Y.shape[0], np.inf)  # (n,)
            for name, (lo, hi) in box.items():
                j = measurement_index(ms, name)
                y, s = Y[:, j], scale.get(name, 1.0)
                m_lo, m_hi = ms[j].resolved_bounds
                # a side at the measurement's own bound (drop >= 0) is no constraint inside it: it
                # counts only where a prediction crosses it, as it does for the set distance
                for side, at_bound in ((y - lo, lo <= m_lo), (hi - y, hi >= m_hi)):
                    if np.isfinite(side).any():
                        slack = np.minimum(slack, np.where(at_bound & (side >= 0), np.inf, side) / s)
            best = np.maximum(best, slack)
        return best


def _margin_boxes(flt: IntentFilter) -> tuple[Mapping[str, tuple[float, float]], ...] | None:
    """The intent's boxes when the margin is the signed set distance; None when the score is -d
    (another metric or norm, an intent with a distance of its own, or one that is not a set)."""
    metric = flt.metric
    if type(metric) is not SetDistance or metric.norm != "max":
        return None
    intent = flt.intent
    if getattr(intent, "own_distance", type(intent).distance is not Intent.distance) or getattr(
            intent, "relative", False):  # the intent measures itself, or compares a state's candidates
        return None
    try:
        boxes = flt.intent.boxes()
    except (InvalidIntentError, NotImplementedError):
        return None
    return tuple(boxes) if boxes else None


class PredictedMeasurement(Score):
    """A predictor's point prediction of one measurement: ``sense="max"`` (e.g. success; accept
    y_hat >= t) or ``"min"`` (e.g. drop; accept y_hat <= t)."""

    def __init__(self, predictor: AffordancePredictor, name: str, sense: Sense = "max") -> None:
        if not isinstance(predictor, AffordancePredictor):
            raise InvalidInputError(
                f"predictor must have .measurements and .predict(X), got {type(predictor).__name__}")
        if sense not in ("max", "min"):
            raise InvalidInputError(f"sense must be 'max' or 'min', got {sense!r}")
        self.predictor = predictor
        self._column = measurement_index(predictor.measurements, name)
        self.name, self.sense = name, sense
        self.sign = 1.0 if sense == "max" else -1.0
        self.default_threshold = -math.inf if sense == "max" else math.inf

    def __repr__(self) -> str:
        return f"PredictedMeasurement({type(self.predictor).__name__}, {self.name!r}, sense={self.sense!r})"

    def raw(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        X = validate_features(X)
        Y = np.asarray(self.predictor.predict(X), dtype=float)
        if Y.ndim != 2 or Y.shape[0] != X.shape[0] or Y.shape[1] != len(self.predictor.measurements):
            raise ShapeError(f"{type(self.predictor).__name__}.predict returned shape {Y.shape}, expected "
                             f"({X.shape[0]}, {len(self.predictor.measurements)})")
        return _finite(Y[:, self._column], self.name)


class CallableScore(Score):
    """Your own score: ``fn(X) -> (n,)`` finite floats, ``sense="max"`` (larger is better) or
    ``"min"``."""

    def __init__(self, fn: Callable[[np.ndarray], Any], sense: Sense = "max", name: str | None = None) -> None:
        if not callable(fn):
            raise InvalidInputError(f"score must be callable as fn(X) -> (n,), got {type(fn).__name__}")
        if sense not in ("max", "min"):
            raise InvalidInputError(f"sense must be 'max' or 'min', got {sense!r}")
        self.fn, self.sense = fn, sense
        self.name = name or getattr(fn, "__name__", "score")
        self.sign = 1.0 if sense == "max" else -1.0
        self.default_threshold = -math.inf if sense == "max" else math.inf

    def __repr__(self) -> str:
        return f"CallableScore({self.name}, sense={self.sense!r})"

    def raw(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        X = validate_features(X)
        s = as_float_array(self.fn(X), f"score {self.name}(X)")
        if s.shape != (X.shape[0],):
            raise ShapeError(f"score {self.name}(X) returned shape {s.shape}, expected ({X.shape[0]},)")
        return _finite(s, self.name)


def _finite(s: np.ndarray, name: str) -> np.ndarray:
    if not np.isfinite(s).all():
        from affordance.errors import NonFiniteError

        raise NonFiniteError(f"score {name} holds {int((~np.isfinite(s)).sum())} NaN/inf values")
    return s


def as_score(
    source: Any,
    intent: Intent | None = None,
    *,
    by: str | None = None,
    sense: Sense = "max",
    metric: Metric | None = None,
    epsilon: float = 0.0,
) -> Score:
    """A :class:`Score` from what a user has at hand.

    - a :class:`Score`: itself;
    - an :class:`IntentFilter`, or a predictor with ``intent`` (and optionally ``metric`` and
      ``epsilon``): the intent's margin;
    - a predictor with ``by="<measurement>"``: that predicted measurement in ``sense``;
    - a callable ``fn(X) -> (n,)``: :class:`CallableScore` in ``sense``.
    """
    if isinstance(source, Score):
        return source
    if isinstance(source, IntentFilter):
        if intent is not None or by is not None:
            raise InvalidInputError("an IntentFilter already holds its intent; pass intent=/by= with a predictor")
        return IntentMargin(source)
    if isinstance(source, AffordancePredictor):
        if (intent is None) == (by is None):
            raise InvalidInputError("with a predictor pass exactly one of intent=<Intent> (score by its margin) "
                                    "or by=<measurement name> (score by that prediction)")
        if intent is not None:
            return IntentMargin(IntentFilter(source, intent, metric=metric, epsilon=epsilon))
        assert by is not None
        return PredictedMeasurement(source, by, sense)
    if callable(source):
        return CallableScore(source, sense)
    raise InvalidInputError(
        f"a score is a Score, an IntentFilter, a predictor (with intent= or by=) or a callable fn(X) -> (n,), "
        f"got {type(source).__name__}")


# ---------------------------------------------------------------------- rules
class DecisionRule(ABC):
    """Chooses among one state's candidates. Subclasses implement :meth:`_decide`.

    Args:
        score, intent, by, sense, metric, epsilon: the acceptance score, as :func:`as_score`
            takes them (a score, a filter, a predictor with ``intent=`` or ``by=``, a callable).
        threshold: the raw threshold t (None: the score's default, see the module docstring).
        k: candidates considered per state (the first k rows; None: all rows given).
        fallback: ``"abstain"``, ``"first"`` or ``"best"`` when nothing is accepted (None: the
            rule's ``default_fallback``).
    """

    default_fallback: Fallback = "abstain"

    def __init__(self, score: Any, intent: Intent | None = None, *, by: str | None = None,
                 sense: Sense = "max", metric: Metric | None = None, epsilon: float = 0.0,
                 threshold: float | None = None, k: int | None = None, fallback: Fallback | None = None) -> None:
        self.score: Score = as_score(score, intent, by=by, sense=sense, metric=metric, epsilon=epsilon)
        fallback = self.default_fallback if fallback is None else fallback
        if fallback not in FALLBACKS:
            raise InvalidInputError(f"fallback must be one of {list(FALLBACKS)}, got {fallback!r}")
        if k is not None and (not is_integer(k) or int(k) < 1):
            raise InvalidInputError(f"k must be a positive integer or None, got {k!r}")
        self.k: int | None = None if k is None else int(k)
        self.fallback: Fallback = fallback
        self.threshold: float = self._check_threshold(self.score.default_threshold if threshold is None
                                                      else threshold)

    @staticmethod
    def _check_threshold(t: Any) -> float:
        if isinstance(t, bool) or not isinstance(t, int | float | np.integer | np.floating) or math.isnan(t):
            raise InvalidInputError(f"threshold must be a number (inf allowed), got {t!r}")
        return float(t)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.score!r}, threshold={self.threshold!r}, k={self.k!r}, "
                f"fallback={self.fallback!r})")

    def with_threshold(self: _R, threshold: float) -> _R:
        """A copy of the rule with raw threshold ``threshold`` (``inf`` for a max-score accepts
        nothing)."""
        new = copy.copy(self)
        new.threshold = self._check_threshold(threshold)
        return new

    # -- the table of per-candidate numbers a rule decides from --------------------------------
    def table(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        """``(N, c)`` per-row numbers the rule decides from; column 0 is the acceptance key
        ``sign * score`` (larger is better). One ``predict`` call for all rows; ``groups`` (N,)
        the state of each row (None: one state)."""
        return self.score.key(validate_features(X), groups)[:, None]

    @abstractmethod
    def _decide(self, T: np.ndarray, valid: np.ndarray, keys: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised decisions for b states at J thresholds: ``T`` (b, k, c) tables, ``valid``
        (b, k) the candidates considered (a prefix of each state's rows), ``keys`` (J,) the
        thresholds on the acceptance key. Returns ``index`` (J, b) (-1 = abstain), ``accepted``
        (J, b) bool and ``n_drawn`` (J, b) int."""

    def decide(self, T: np.ndarray, valid: np.ndarray, threshold: float | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decisions for b states from their :meth:`padded_table` ``T`` (b, k, c) and ``valid``
        (b, k), at raw ``threshold`` (None: the rule's): ``index``, ``accepted``, ``n_drawn``,
        each (b,)."""
        t = self.threshold if threshold is None else self._check_threshold(threshold)
        index, accepted, n_drawn = self.decide_many(T, valid, np.array([t]))
        return index[0], accepted[0], n_drawn[0]

    def decide_many(self, T: np.ndarray, valid: np.ndarray, thresholds: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`decide` at each of the raw ``thresholds`` (J,) at once: arrays (J, b)."""
        valid = np.asarray(valid, dtype=bool)
        if self.k is not None:
            valid = valid & (np.cumsum(valid, axis=1) <= self.k)
        keys = self.score.sign * np.asarray(thresholds, dtype=float).reshape(-1)
        if np.isnan(keys).any():
            raise InvalidInputError("thresholds must be numbers (inf allowed), got NaN")
        return self._decide(np.asarray(T, dtype=float), valid, keys)

    def _fallback(self, A: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """``(b,)`` the fallback's index per state (-1 = abstain or no candidate)."""
        if self.fallback == "abstain":
            return np.full(A.shape[0], -1, dtype=np.int64)
        if self.fallback == "first":
            return first_true(valid)
        return _argmax(A, valid)

    def _finish(self, chosen: np.ndarray, A: np.ndarray, valid: np.ndarray, n_drawn: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(index, accepted, n_drawn) from the accepted choice ``chosen`` (J, b) (-1 = none)."""
        accepted = chosen >= 0
        index = np.where(accepted, chosen, self._fallback(A, valid)[None, :])
        return index, accepted, np.broadcast_to(n_drawn, chosen.shape)

    # -- one state, many states ----------------------------------------------------------------
    def choose(self, X: np.ndarray) -> Choice:
        """The rule's choice among one state's candidates ``X`` (k, d), in the order drawn (only
        the first ``self.k`` rows are scored when ``k`` is set)."""
        X = validate_features(X)
        if X.shape[0] == 0:
            raise InvalidInputError("choose needs at least one candidate row, got X of shape (0, d)")
        X = X[: self.k] if self.k is not None else X
        T = self.table(X)[None]  # (1, k, c)
        index, accepted, n_drawn = self.decide(T, np.ones((1, X.shape[0]), dtype=bool))
        i = int(index[0])
        score = math.nan if i < 0 else float(T[0, i, 0] * self.score.sign)
        return Choice(None if i < 0 else i, bool(accepted[0]), int(n_drawn[0]), score)

    def choose_batch(self, X: np.ndarray, groups: Any = None) -> Choices:
        """The rule's choices in many states at once.

        Args:
            X: ``(n, k, d)`` candidates of n states, or ``(N, d)`` rows with ``groups``.
            groups: ``(N,)`` state label of each row of a 2-D ``X``; a state's rows, in the
                order they appear, are its candidates in the order drawn.
        """
        T, valid, rows, states = self.padded_table(X, groups)
        index, accepted, n_drawn = self.decide(T, valid)
        b = np.arange(index.shape[0])
        safe = np.maximum(index, 0)
        score = np.where(index >= 0, T[b, safe, 0] * self.score.sign, np.nan)
        return Choices(states=states, index=index, row=np.where(index >= 0, rows[b, safe], -1),
                       accepted=accepted, n_drawn=n_drawn, score=score)

    def padded_table(self, X: np.ndarray, groups: Any = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The rule's :meth:`table` of rows grouped by state, padded to ``(n, kmax, c)``, with
        ``valid`` (n, kmax), ``rows`` (n, kmax) (row of ``X``, -1 = padding) and the state
        labels (n,). Only a state's first ``self.k`` rows are scored when ``k`` is set (so a
        relative intent compares the candidates the rule considers)."""
        arr = np.asarray(X, dtype=float)
        if arr.ndim == 3:
            if groups is not None:
                raise InvalidInputError("groups apply to 2-D rows X (N, d); an (n, k, d) X is grouped already")
            n, k_all, d = arr.shape
            k = k_all if self.k is None else min(self.k, k_all)
            T = self.table(arr[:, :k].reshape(n * k, d), np.repeat(np.arange(n), k))
            rows3 = np.arange(n * k_all).reshape(n, k_all)[:, :k]
            return T.reshape(n, k, -1), np.ones((n, k), dtype=bool), rows3, np.arange(n)
        if arr.ndim != 2 or groups is None:
            raise ShapeError(f"choose_batch takes X (n, k, d), or X (N, d) with groups (N,); got X of shape "
                             f"{arr.shape} and groups={'None' if groups is None else 'given'}")
        g = np.asarray(groups)
        if g.shape != (arr.shape[0],):
            raise ShapeError(f"groups must have shape ({arr.shape[0]},), got {g.shape}")
        states, first, inverse = np.unique(g, return_index=True, return_inverse=True)
        order = np.argsort(first, kind="stable")  # states in order of first appearance
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        sid = rank[inverse.reshape(-1)]  # (N,) state position of each row
        pos = np.zeros(arr.shape[0], dtype=np.int64)  # (N,) candidate position within its state
        by_state = np.argsort(sid, kind="stable")
        counts = np.bincount(sid, minlength=order.size)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        pos[by_state] = np.arange(arr.shape[0]) - np.repeat(starts, counts)
        keep = np.flatnonzero(pos < (self.k if self.k is not None else arr.shape[0] + 1))  # rows considered
        sid, pos = sid[keep], pos[keep]
        T = self.table(arr[keep], sid)  # (N', c)
        n = order.size
        kmax = int(pos.max()) + 1 if pos.size else 0
        padded = np.zeros((n, kmax, T.shape[1]))
        padded[sid, pos] = T
        valid = np.zeros((n, kmax), dtype=bool)
        valid[sid, pos] = True
        rows = np.full((n, kmax), -1, dtype=np.int64)
        rows[sid, pos] = keep
        return padded, valid, rows, states[order]


def _argmax(A: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Position of the largest ``A`` (..., k) among ``mask`` (..., k) along the last axis (first
    on ties), -1 where none is masked. ``A`` is finite (scores are checked), so a masked-out
    -inf never wins over a candidate."""
    best = np.argmax(np.where(mask, A, -np.inf), axis=-1)
    return np.where(mask.any(axis=-1), best, -1)


class FirstAccepted(DecisionRule):
    """Draw the candidates in order and take the first with score >= t (the paper's rule).

    ``n_drawn`` counts the candidates up to the accepted one (all k when none is), so
    ``n_drawn - accepted`` are the discarded ones.
    """

    def _decide(self, T: np.ndarray, valid: np.ndarray, keys: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A = T[..., 0]  # (b, k)
        first = first_true(valid & (A >= keys[:, None, None]))  # (J, b)
        index, accepted, _ = self._finish(first, A, valid, np.zeros(()))
        return index, accepted, np.where(accepted, first + 1, valid.sum(axis=1))


class BestOfK(DecisionRule):
    """Score all k candidates and take the best, accepted when its score is >= t.

    ``fallback="best"`` (the default) takes the best even when it fails the threshold, which is
    "always act on the best-scored candidate"; ``"abstain"`` acts only when the best passes.
    """

    default_fallback: Fallback = "best"

    def _decide(self, T: np.ndarray, valid: np.ndarray, keys: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A = T[..., 0]  # (b, k)
        best = _argmax(A, valid)  # (b,)
        best_key = A[np.arange(A.shape[0]), np.maximum(best, 0)]  # (b,)
        passes = (best >= 0) & (best_key >= keys[:, None])  # (J, b)
        return self._finish(np.where(passes, best, -1), A, valid, valid.sum(axis=1))


class IntentThenBest(DecisionRule):
    """Accept by the intent (margin >= t), then take the accepted candidate with the best
    predicted ``by`` measurement (``sense``); ``fallback="best"`` takes the candidate with the
    largest margin (the one closest to satisfying the intent).

    Args:
        source: an :class:`IntentFilter`, or a predictor with ``intent``.
        by, sense: the tie-break measurement of the filter's predictor and its direction.
    """

    def __init__(self, source: IntentFilter | AffordancePredictor, intent: Intent | None = None, *, by: str,
                 sense: Sense = "max", metric: Metric | None = None, epsilon: float = 0.0,
                 threshold: float | None = None, k: int | None = None, fallback: Fallback = "abstain") -> None:
        if not isinstance(source, IntentFilter | AffordancePredictor):
            raise InvalidInputError(f"IntentThenBest needs an IntentFilter or a predictor with intent=, got "
                                    f"{type(source).__name__}")
        flt = source if isinstance(source, IntentFilter) else IntentFilter(source, intent,  # type: ignore[arg-type]
                                                                             metric=metric, epsilon=epsilon)
        if isinstance(source, IntentFilter) and intent is not None:
            raise InvalidInputError("an IntentFilter already holds its intent; pass intent= with a predictor")
        measurement_index(flt.measurements, by)
        if sense not in ("max", "min"):
            raise InvalidInputError(f"sense must be 'max' or 'min', got {sense!r}")
        self.filter, self.by, self.sense = flt, by, sense
        super().__init__(IntentMargin(flt), threshold=threshold, k=k, fallback=fallback)

    def table(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        X = validate_features(X)
        Y = self.filter.predict(X)  # (N, m): one predict for the tie-break
        key = -measurement_key(Y, self.filter.measurements, self.by, self.sense)  # larger is better
        return np.column_stack([self.score.key(X, groups), key])

    def _decide(self, T: np.ndarray, valid: np.ndarray, keys: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A = T[..., 0]  # (b, k)
        acc = valid & (A >= keys[:, None, None])  # (J, b, k)
        best = _argmax(np.broadcast_to(T[..., 1], acc.shape), acc)  # (J, b) best tie-break
        return self._finish(best, A, valid, valid.sum(axis=1))


class ParetoChoice(DecisionRule):
    """Among the candidates with score >= t, one that no other accepted candidate dominates in
    the predicted measurements ``senses`` (e.g. ``{"success": "max", "ngom": "min"}``).

    ``pick="first"`` takes the first drawn member of the front (a random member when the
    proposals are drawn at random); ``"compromise"`` the member closest to the state's ideal
    point (the best value of each measurement among the front), in the Chebyshev distance with
    each measurement scaled by its range over the front.

    Args:
        source: an :class:`IntentFilter` (acceptance by its margin), a predictor with ``intent``,
            or a bare predictor (every candidate accepted).
    """

    def __init__(self, source: IntentFilter | AffordancePredictor, senses: Mapping[str, Sense],
                 intent: Intent | None = None, *, pick: Literal["first", "compromise"] = "first",
                 metric: Metric | None = None, epsilon: float = 0.0, threshold: float | None = None,
                 k: int | None = None, fallback: Fallback = "abstain") -> None:
        if isinstance(source, IntentFilter):
            self.predictor: AffordancePredictor = source.predictor
            score: Score = IntentMargin(source)
        elif isinstance(source, AffordancePredictor):
            self.predictor = source
            score = (IntentMargin(IntentFilter(source, intent, metric=metric, epsilon=epsilon)) if intent is not None
                     else CallableScore(lambda X: np.zeros(len(X)), name="accept_all"))
        else:
            raise InvalidInputError(f"ParetoChoice needs an IntentFilter or a predictor, got {type(source).__name__}")
        if not isinstance(senses, Mapping) or not senses:
            raise InvalidInputError(f"senses must map measurement names to 'max'/'min', got {senses!r}")
        for name, s in senses.items():
            measurement_index(self.predictor.measurements, name)
            if s not in ("max", "min"):
                raise InvalidInputError(f"sense of {name!r} must be 'max' or 'min', got {s!r}")
        if pick not in ("first", "compromise"):
            raise InvalidInputError(f"pick must be 'first' or 'compromise', got {pick!r}")
        self.senses, self.pick = dict(senses), pick
        super().__init__(score, threshold=threshold, k=k, fallback=fallback)

    def table(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        X = validate_features(X)
        Y = np.asarray(self.predictor.predict(X), dtype=float)  # (N, m)
        cols = [-measurement_key(Y, self.predictor.measurements, name, s) for name, s in self.senses.items()]
        return np.column_stack([self.score.key(X, groups), *cols])  # objectives: larger is better

    def _decide(self, T: np.ndarray, valid: np.ndarray, keys: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A, Z = T[..., 0], T[..., 1:]  # (b, k), (b, k, c): objectives, larger is better
        J, (b, k, c) = keys.size, Z.shape
        acc = valid & (A >= keys[:, None, None])  # (J, b, k)
        front = nondominated(np.broadcast_to(-Z, (J, b, k, c)).reshape(J * b, k, c),
                             acc.reshape(J * b, k)).reshape(J, b, k)
        if self.pick == "first":
            chosen = first_true(front)
        else:
            f = front[..., None]  # (J, b, k, 1)
            big = np.where(f, Z, -np.inf).max(axis=2, keepdims=True)  # (J, b, 1, c) the ideal point
            small = np.where(f, Z, np.inf).min(axis=2, keepdims=True)
            span = np.where(np.isfinite(big - small) & (big > small), big - small, 1.0)
            regret = np.where(f, (big - Z) / span, np.inf).max(axis=3)  # (J, b, k)
            chosen = _argmax(-regret, front)
        return self._finish(chosen, A, valid, valid.sum(axis=1))
