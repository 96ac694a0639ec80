"""The loss of a predictor's consequences, by measurement kind, and the score it makes.

:class:`KindLoss` is :func:`affordance.model_selection.select_learner`'s default validation
loss (its docstring gives the formula); :func:`kind_score` is minus that loss on the rows
scored, the ``score`` of every core predictor (:class:`ScoreByKind`), so scikit-learn's
``cross_val_score``, ``GridSearchCV`` and ``permutation_importance`` need no ``scoring``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from affordance._fit_inputs import check_features, check_targets
from affordance.data import AffordanceDataset
from affordance.errors import InvalidInputError, MeasurementMismatchError
from affordance.measurements import Measurement, check_measurement_names

__all__ = ["KindLoss", "ScoreByKind", "binary_cross_entropy", "kind_score"]

_EPS = 1e-6  # BCE clips predictions to [eps, 1 - eps]: a confident miss costs ~13.8 nats, not inf


def binary_cross_entropy(y: Any, p: Any, weights: Any = None) -> float:
    """BCE of rates ``y`` (n,) under predicted probabilities ``p`` (n,), in nats (p clipped);
    the weighted mean with ``weights`` (n,), the plain mean without."""
    p = np.clip(np.asarray(p, dtype=np.float64), _EPS, 1.0 - _EPS)
    y = np.asarray(y, dtype=np.float64)
    return float(-np.average(y * np.log(p) + (1.0 - y) * np.log(1.0 - p), weights=weights))


@dataclass(frozen=True)
class KindLoss:
    """The validation loss by measurement kind (:mod:`affordance.model_selection`'s docstring), read by name.

    Args:
        value_scales: divisor of each value measurement's mean absolute error, by name
            (:meth:`fitted_to` takes them from the training rows).
        names: the measurements summed (all of the validation set's when None).
    """

    value_scales: Mapping[str, float] = field(default_factory=dict)
    names: tuple[str, ...] | None = None

    @classmethod
    def fitted_to(cls, train: AffordanceDataset, names: Sequence[str] | None = None) -> KindLoss:
        """The loss with each value measurement scaled by its training standard deviation."""
        scales = {m.name: float(np.std(train.column(m.name))) or 1.0
                  for m in train.measurements if not m.is_probability}
        return cls(value_scales=scales, names=None if names is None else tuple(names))

    def terms(self, validation: AffordanceDataset, Y_hat: np.ndarray) -> dict[str, float]:
        """Each summed measurement's term, by name: BCE, or MAE over its scale."""
        by_name = {m.name: j for j, m in enumerate(validation.measurements)}
        names = validation.measurement_names if self.names is None else list(self.names)
        out: dict[str, float] = {}
        for name in names:
            if name not in by_name:
                raise MeasurementMismatchError(
                    f"the loss reads measurement {name!r}; the validation rows have {validation.measurement_names}")
            m: Measurement = validation.measurements[by_name[name]]
            y, y_hat = validation.column(name), Y_hat[:, by_name[name]]
            if m.is_probability:
                out[name] = binary_cross_entropy(y, y_hat)
            else:
                if name not in self.value_scales:
                    raise InvalidInputError(f"KindLoss has no scale for value measurement {name!r}; "
                                            f"it has {sorted(self.value_scales)} (use KindLoss.fitted_to(train))")
                out[name] = float(np.mean(np.abs(y - y_hat))) / self.value_scales[name]
        return out

    def __call__(self, validation: AffordanceDataset, Y_hat: np.ndarray) -> float:
        loss = 0.0
        for term in self.terms(validation, Y_hat).values():  # in measurement order
            loss += term
        return loss


def _aligned_predictions(predictor: Any, X: np.ndarray, validation: AffordanceDataset, name: str) -> np.ndarray:
    """``predictor.predict(X)`` with its columns in ``validation``'s measurement order (by name)."""
    raw = np.asarray(predictor.predict(X), dtype=np.float64)
    have = [m.name for m in getattr(predictor, "measurements", validation.measurements)]
    missing = [n for n in validation.measurement_names if n not in have]
    if missing:
        raise MeasurementMismatchError(f"candidate {name!r} predicts {have}, not {missing} of the validation rows")
    if raw.ndim != 2 or raw.shape != (X.shape[0], len(have)):
        raise MeasurementMismatchError(f"candidate {name!r} predicted shape {raw.shape}, expected "
                                       f"({X.shape[0]}, {len(have)})")
    if have == validation.measurement_names:
        return raw
    return raw[:, [have.index(n) for n in validation.measurement_names]]


def kind_score(predictor: Any, X: Any, Y: Any = None, sample_weight: Any = None) -> float:
    """A fitted predictor's score on ``(X, Y)``: minus the :class:`KindLoss`, with each value
    measurement scaled by the standard deviation of its column in ``Y`` (the rows scored, as
    R^2 reads their variance), so higher is better and 0 is a perfect fit.

    This is what the core predictors' ``score`` returns, the number scikit-learn's
    ``cross_val_score``, ``GridSearchCV`` and ``permutation_importance`` maximise when they are
    given no ``scoring``. ``X`` may be an :class:`AffordanceDataset` (``Y`` then comes from it and
    must not be passed). ``sample_weight`` (n,), finite and non-negative with a positive sum,
    weights every mean: the cross-entropy, the absolute error and the standard deviation.
    Without weights the score is exactly ``-KindLoss.fitted_to(rows)(rows, predictor.predict(X))``.
    """
    ms = check_measurement_names(predictor.measurements)
    if isinstance(X, AffordanceDataset):
        if Y is not None:
            raise InvalidInputError("score(dataset) takes Y from the dataset; do not pass Y as well")
        if X.measurement_names != [m.name for m in ms]:
            raise MeasurementMismatchError(
                f"dataset measurements {X.measurement_names} differ from the predictor's {[m.name for m in ms]}")
        X, Y = X.X, X.Y
    Xa = check_features(X)
    Ya = check_targets(Y, ms, Xa.shape[0])
    if Xa.shape[0] == 0:
        raise InvalidInputError("score needs at least one row")
    rows = AffordanceDataset(Xa, Ya, ms)
    Y_hat = _aligned_predictions(predictor, Xa, rows, type(predictor).__name__)
    if sample_weight is None:
        return -KindLoss.fitted_to(rows)(rows, Y_hat)
    try:
        w = np.asarray(sample_weight, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"sample_weight must be numeric: {exc}") from None
    if w.shape != (Xa.shape[0],):
        raise InvalidInputError(f"sample_weight must have shape ({Xa.shape[0]},), got {w.shape}")
    if not np.isfinite(w).all() or (w < 0).any() or not w.sum() > 0:
        raise InvalidInputError("sample_weight must be finite and non-negative, with a positive sum")
    loss = 0.0
    for j, m in enumerate(ms):
        y, y_hat = Ya[:, j], Y_hat[:, j]
        if m.is_probability:
            loss += binary_cross_entropy(y, y_hat, w)
        else:
            mean = np.average(y, weights=w)
            sd = float(np.sqrt(np.average((y - mean) ** 2, weights=w))) or 1.0
            loss += float(np.average(np.abs(y - y_hat), weights=w)) / sd
    return -loss


class ScoreByKind:
    """Mixin: ``score(X, Y=None, sample_weight=None)``, the scikit-learn estimator's score,
    as :func:`kind_score` (higher is better)."""

    def score(self, X: Any, Y: Any = None, sample_weight: Any = None) -> float:
        """Minus the kind loss on ``(X, Y)`` (:func:`affordance.model_selection.kind_score`):
        BCE for each probability measurement plus MAE over the rows' standard deviation for each
        value measurement, negated so that higher is better."""
        return kind_score(self, X, Y, sample_weight)
