"""``IntentFilter``: accept the candidates whose predicted consequences satisfy an intent.

This is the paper's manipulation-affordance-based grasp filter (MAGF) in general form: with a
predictor of y^pi_hat(s, a), an intent with desired set Y+, a metric d and a precision epsilon,

    accept(x)  <=>  d(Y+, predictor(x)) <= epsilon          (Definition 2)

With the default ``SetDistance`` and ``epsilon = 0`` this is exactly the paper's rule.

The distance is the intent's (:meth:`~affordance.intents.Intent.distance`): the metric's for a
set or distribution intent, the intent's own for one that is not a union of boxes. A relative
intent (:class:`~affordance.intents.NearBest`, :class:`~affordance.intents.TopK`) compares the
candidates of one state: ``accept(X, groups)`` takes the state label of each row, and without
``groups`` all rows of ``X`` are one state's candidates.

One decision is mostly fixed costs, so the common case has a fast path: an AllOf/AnyOf tree of
the library's AtLeast/AtMost/Within under ``SetDistance(norm="max")`` is compiled once per
filter into bound matrices (:func:`~affordance.intents.metrics.compile_set_distance`), and
features and predictions are checked in one pass each. It returns the general path's answers
bit for bit (``tests/affordance/test_filter_fast_path.py``); every other intent, metric, a
``groups`` argument and a subclass overriding a step of the decision take the general path.
``gam bench map`` times it against the bare forward pass.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from affordance.errors import InvalidInputError, NonFiniteError, ShapeError
from affordance.filters.base import validate_features
from affordance.intents.base import (
    Intent,
    check_epsilon,
    intent_distance,
    state_codes,
    validate_points,
)
from affordance.intents.metrics import (
    CompiledSetDistance,
    Metric,
    SetDistance,
    compile_set_distance,
)
from affordance.measurements import Measurement, check_measurement_names
from affordance.predictors import AffordancePredictor, DistributionalPredictor

__all__ = ["IntentFilter"]


class IntentFilter:
    """Filter candidates by whether a predictor's consequences satisfy an intent.

    Args:
        predictor: any :class:`~affordance.predictors.AffordancePredictor`; a metric with
            ``uses_samples`` needs a :class:`~affordance.predictors.DistributionalPredictor`.
        intent: the general intent; its measurement names must be among the predictor's.
        metric: the distance d (``SetDistance()`` if None).
        epsilon: the desired precision, >= 0 (0 in the paper).

    Raises:
        UnknownMeasurementError: the intent names a measurement the predictor lacks.
        MeasurementMismatchError: the predictor's measurements are empty or repeat a name.
        InvalidIntentError: a threshold does not fit a measurement, the desired set is empty
            within the measurements' bounds, the intent cannot be measured with the metric, or
            epsilon < 0.
        InvalidInputError: the predictor, intent or metric has the wrong type.
    """

    def __init__(
        self,
        predictor: AffordancePredictor,
        intent: Intent,
        metric: Metric | None = None,
        epsilon: float = 0.0,
    ) -> None:
        if not isinstance(predictor, AffordancePredictor):
            raise InvalidInputError(
                f"predictor must have .measurements and .predict(X), got {type(predictor).__name__}"
            )
        if not isinstance(intent, Intent):
            raise InvalidInputError(f"intent must be an Intent, got {type(intent).__name__}: {intent!r}")
        metric = SetDistance() if metric is None else metric
        if not isinstance(metric, Metric):
            raise InvalidInputError(f"metric must be a Metric, got {type(metric).__name__}: {metric!r}")
        if metric.uses_samples and not isinstance(predictor, DistributionalPredictor):
            raise InvalidInputError(
                f"{metric!r} reads samples, so the predictor needs predict_samples(X) "
                f"(a DistributionalPredictor); {type(predictor).__name__} has none. "
                "Pass samples=False to use point predictions."
            )
        self.measurements: tuple[Measurement, ...] = check_measurement_names(predictor.measurements)
        intent.check_measurements(self.measurements)
        intent.check_metric(metric)
        self.predictor = predictor
        self.intent = intent
        self.metric = metric
        self.epsilon = check_epsilon(epsilon)

    @property
    def relative(self) -> bool:
        """Whether the intent compares the candidates of a state (see :meth:`scores`)."""
        return self.intent.relative

    def __repr__(self) -> str:
        return (
            f"IntentFilter({type(self.predictor).__name__}, {self.intent!r}, "
            f"metric={self.metric!r}, epsilon={self.epsilon!r})"
        )

    def predict(self, X: np.ndarray) -> np.ndarray:
        """The predictor's point predictions ``(n, m)``, checked for shape and finiteness."""
        X, checked = _features(X, self.predictor)
        try:
            Y = np.asarray(self.predictor.predict(X), dtype=float)
        except Exception:
            if not checked:  # the predictor checked X itself: a bad X gets the filter's own error first
                _raise_features_error(X)
            raise
        shape = (X.shape[0], len(self.measurements))
        if Y.shape != shape or not np.isfinite(Y).all():  # the same two checks, one pass when all is well
            self._check_output(Y, shape, "predict")
        return Y

    def predict_samples(self, X: np.ndarray) -> np.ndarray:
        """The predictor's samples ``(k, n, m)``, checked for shape and finiteness."""
        X = validate_features(X)
        if not isinstance(self.predictor, DistributionalPredictor):
            raise InvalidInputError(f"{type(self.predictor).__name__} has no predict_samples(X)")
        S = np.asarray(self.predictor.predict_samples(X), dtype=float)
        k = S.shape[0] if S.ndim == 3 else -1
        self._check_output(S, (k, X.shape[0], len(self.measurements)), "predict_samples")
        return S

    def _check_output(self, Y: np.ndarray, shape: tuple[int, ...], method: str) -> None:
        if Y.shape != shape or (Y.ndim == 3 and Y.shape[0] < 1):
            raise ShapeError(
                f"{type(self.predictor).__name__}.{method} returned shape {Y.shape}, expected "
                f"{shape if shape[0] >= 0 else ('k', *shape[1:])} for measurements "
                f"{[m.name for m in self.measurements]}"
            )
        if not np.all(np.isfinite(Y)):
            raise NonFiniteError(
                f"{type(self.predictor).__name__}.{method} returned {int(np.sum(~np.isfinite(Y)))} "
                "NaN/inf values"
            )

    def scores(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        """``d(Y+, y_hat(x))`` per row of ``X`` (n, d): ``(n,)`` floats >= 0 (lower is better).

        ``groups`` matters for a relative intent (:attr:`relative`): the state label of each
        row, rows with equal labels being the candidates of one state; None (the default) takes
        all rows as the candidates of one state. Other intents score each row on its own.
        """
        if groups is None:
            fast = self._fast_distance()
            if fast is not None:
                return fast(self.predict(X))
        return self._scores_general(X, groups)

    def _scores_general(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        """:meth:`scores` through the intent's and metric's general ``distance`` (every intent,
        metric and ``groups``); the fast path must equal it bit for bit (tested)."""
        Y = self.predict_samples(X) if self.metric.uses_samples else self.predict(X)
        return self._score_predictions_general(Y, groups)

    def score_predictions(self, Y: np.ndarray, groups: Any = None) -> np.ndarray:
        """The scores of predictions already made: ``Y`` is ``predict(X)`` (n, m), or
        ``predict_samples(X)`` (k, n, m) when the metric reads samples; ``groups`` as in
        :meth:`scores`. Through the intent's own distance when it has one."""
        if groups is None:
            fast = self._fast_distance()
            if fast is not None:
                return fast(validate_points(Y, self.measurements))
        return self._score_predictions_general(Y, groups)

    def _score_predictions_general(self, Y: np.ndarray, groups: Any = None) -> np.ndarray:
        arr = np.asarray(Y, dtype=float)
        if groups is not None:
            state_codes(groups, arr.shape[-2] if arr.ndim >= 2 else -1)
        return intent_distance(self.intent, arr, self.measurements, self.metric, groups)

    def accept(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        """``d(Y+, y_hat(x)) <= epsilon`` per row of ``X`` (n, d): ``(n,)`` bool; ``groups`` as
        in :meth:`scores`."""
        if groups is None:
            fast = self._fast_distance()
            if fast is not None:
                return fast(self.predict(X)) <= self.epsilon
        scores = self.scores(X) if groups is None else self.scores(X, groups)  # a subclass may take X only
        return scores <= self.epsilon

    def _fast_distance(self) -> CompiledSetDistance | None:
        """The intent's distance precompiled for the point predictions of :meth:`predict`, or None
        where the general path must answer (see :func:`~affordance.intents.metrics.compile_set_distance`;
        also a subclass overriding a step of the decision). Compiled once and rebuilt when the
        intent, metric or measurements attribute is replaced or the metric's scale edited."""
        cached = self.__dict__.get("_fast")
        scale = getattr(self.metric, "scale", None)
        if (cached is not None and cached[0] is self.intent and cached[1] is self.metric
                and cached[2] is self.measurements and cached[3] is type(self) and cached[4] == scale):
            fast: CompiledSetDistance | None = cached[5]
            return fast
        cls = type(self)
        fast = None
        if all(getattr(cls, name) is getattr(IntentFilter, name) for name in _DECISION_STEPS):
            fast = compile_set_distance(self.intent, self.metric, self.measurements)
        self.__dict__["_fast"] = (self.intent, self.metric, self.measurements, cls,
                                  dict(scale) if isinstance(scale, dict) else scale, fast)
        return fast


_DECISION_STEPS = ("predict", "scores", "score_predictions", "_check_output", "_scores_general",
                   "_score_predictions_general")
"""The methods a decision goes through: a subclass overriding one gets the general path."""


def _features(X: Any, predictor: Any) -> tuple[np.ndarray, bool]:
    """:func:`validate_features` in one step for a float64 ``(n, d)`` array, the common case
    (the same array and the same errors), and whether ``X`` was checked. A predictor whose
    ``predict`` reads features as float32 and refuses NaN/inf in them (marked
    ``_float32_features``, as the library's networks are) checks a float64 or a C-contiguous
    float32 array itself, which it is given as is, with the same predictions; if it raises,
    :func:`_raise_features_error` raises what :func:`validate_features` would have first."""
    if type(X) is np.ndarray and X.ndim == 2 and X.dtype in _FLOATS:
        if getattr(getattr(type(predictor), "predict", None), "_float32_features", False) and (
                X.dtype == np.float64 or X.flags.c_contiguous):
            return X, False
        if X.dtype == np.float64 and np.isfinite(X).all():
            return X, True
    return validate_features(X), True


_FLOATS = (np.dtype(np.float64), np.dtype(np.float32))


def _raise_features_error(X: np.ndarray) -> None:
    """Raise :func:`validate_features`'s error for ``X`` if it has one (without the predictor's
    error as its context)."""
    try:
        validate_features(X)
    except (ShapeError, NonFiniteError) as exc:
        raise exc from None
