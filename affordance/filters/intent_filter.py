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
"""

from __future__ import annotations

from typing import Any

import numpy as np

from affordance.errors import InvalidInputError, NonFiniteError, ShapeError
from affordance.filters.base import validate_features
from affordance.intents.base import Intent, check_epsilon, intent_distance, state_codes
from affordance.intents.metrics import Metric, SetDistance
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
        X = validate_features(X)
        Y = np.asarray(self.predictor.predict(X), dtype=float)
        self._check_output(Y, (X.shape[0], len(self.measurements)), "predict")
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
        Y = self.predict_samples(X) if self.metric.uses_samples else self.predict(X)
        return self.score_predictions(Y, groups)

    def score_predictions(self, Y: np.ndarray, groups: Any = None) -> np.ndarray:
        """The scores of predictions already made: ``Y`` is ``predict(X)`` (n, m), or
        ``predict_samples(X)`` (k, n, m) when the metric reads samples; ``groups`` as in
        :meth:`scores`. Through the intent's own distance when it has one."""
        arr = np.asarray(Y, dtype=float)
        if groups is not None:
            state_codes(groups, arr.shape[-2] if arr.ndim >= 2 else -1)
        return intent_distance(self.intent, arr, self.measurements, self.metric, groups)

    def accept(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
        """``d(Y+, y_hat(x)) <= epsilon`` per row of ``X`` (n, d): ``(n,)`` bool; ``groups`` as
        in :meth:`scores`."""
        scores = self.scores(X) if groups is None else self.scores(X, groups)  # a subclass may take X only
        return scores <= self.epsilon
