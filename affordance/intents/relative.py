"""Relative intents: a candidate is desired for how it compares with the other candidates of
its state, not for where its prediction lies.

- ``NearBest(y, delta)``: Y+(s) = {y >= max_{a' in C(s)} y_hat(s, a') - delta}, within ``delta``
  of the best candidate of the state (``sense="min"``: of the smallest, for a cost);
- ``TopK(y, k)``: the ``k`` best candidates of the state by ``y`` (ties with the k-th enter
  together, so more than k may be accepted).

Both need the candidate set C(s) of each state: ``distance(Y, measurements, groups=labels)``
reads ``groups``, an ``(n,)`` array of state labels (rows with equal labels are the candidates
of one state); ``groups=None`` takes all rows as the candidates of one state, which is what a
per-state decision (``IntentFilter.accept(X_state)``) passes. The distance is in the
measurement's unit (divided by ``SetDistance``'s ``scale`` for it, if any),

    NearBest: d = max(0, best(s) - delta - y_hat),   TopK: d = max(0, kth_best(s) - y_hat),

so it is 0 exactly on the desired candidates and epsilon loosens them as for a set intent.
They read point predictions: only :class:`~affordance.intents.metrics.SetDistance` measures them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from affordance.errors import InvalidIntentError
from affordance.intents.base import DistanceMetric, Number, state_codes, validate_points
from affordance.intents.metrics import SetDistance
from affordance.intents.sets import SingleMeasurementIntent
from affordance.measurements import Measurement, measurement_index

__all__ = ["NearBest", "RelativeIntent", "TopK"]


class RelativeIntent(SingleMeasurementIntent):
    """Base of the intents that rank a state's candidates by one measurement (``sense="max"``:
    larger is better; ``"min"``: smaller is better)."""

    sense: Literal["max", "min"] = "max"

    @property
    def relative(self) -> bool:
        return True

    def check_metric(self, metric: DistanceMetric | None) -> None:
        if metric is not None and not isinstance(metric, SetDistance):
            raise InvalidIntentError(
                f"{self!r} compares point predictions within a state; measure it with "
                f"SetDistance(), not {metric!r}"
            )

    def _oriented(
        self, Y: np.ndarray, measurements: Sequence[Measurement], metric: DistanceMetric | None, groups: Any
    ) -> tuple[np.ndarray, np.ndarray, int, float]:
        """The measurement's column, negated for ``sense="min"`` (so larger is better), the
        state codes, the number of states and the scale."""
        self.check_metric(metric)
        ms = self._bind(measurements)
        Y = validate_points(Y, ms)
        y = Y[:, measurement_index(ms, self.measurement)]  # (n,)
        codes, n_states = state_codes(groups, y.shape[0])
        scale = (metric.scale or {}).get(self.measurement, 1.0) if isinstance(metric, SetDistance) else 1.0
        return (y if self.sense == "max" else -y), codes, n_states, scale


class NearBest(RelativeIntent):
    """Desire a candidate within ``delta`` of its state's best by ``measurement``.

    Example: ``NearBest("success", 0.05)``: the candidates whose predicted success is at most
    0.05 below the best candidate of the same state.
    """

    type: Literal["near_best"] = Field("near_best", repr=False)
    delta: Number

    def __init__(self, measurement: str | None = None, delta: float | None = None, /, **data: Any) -> None:
        if measurement is not None:
            data["measurement"] = measurement
        if delta is not None:
            data["delta"] = delta
        self._init_checked(data)

    @model_validator(mode="after")
    def _check_delta(self) -> NearBest:
        if not (math.isfinite(self.delta) and self.delta >= 0.0):
            raise ValueError(f"delta must be finite and >= 0, got {self.delta!r}")
        return self

    def distance(
        self,
        Y: np.ndarray,
        measurements: Sequence[Measurement],
        metric: DistanceMetric | None = None,
        *,
        groups: Any = None,
    ) -> np.ndarray:
        y, codes, n_states, scale = self._oriented(Y, measurements, metric, groups)
        best = np.full(n_states, -np.inf)
        np.maximum.at(best, codes, y)
        return np.maximum(best[codes] - self.delta - y, 0.0) / scale


class TopK(RelativeIntent):
    """Desire one of the ``k`` best candidates of its state by ``measurement`` (a candidate tied
    with the k-th best is desired too; a state with at most k candidates desires them all)."""

    type: Literal["top_k"] = Field("top_k", repr=False)
    k: int = Field(ge=1)

    def __init__(self, measurement: str | None = None, k: int | None = None, /, **data: Any) -> None:
        if measurement is not None:
            data["measurement"] = measurement
        if k is not None:
            data["k"] = k
        self._init_checked(data)

    def distance(
        self,
        Y: np.ndarray,
        measurements: Sequence[Measurement],
        metric: DistanceMetric | None = None,
        *,
        groups: Any = None,
    ) -> np.ndarray:
        y, codes, n_states, scale = self._oriented(Y, measurements, metric, groups)
        if y.size == 0:
            return np.zeros(0)
        order = np.lexsort((-y, codes))  # by state, then best first
        sizes = np.bincount(codes, minlength=n_states)  # (states,)
        starts = np.cumsum(sizes) - sizes
        kth = y[order[starts + np.minimum(self.k, sizes) - 1]]  # (states,) the k-th best value
        return np.maximum(kth[codes] - y, 0.0) / scale
