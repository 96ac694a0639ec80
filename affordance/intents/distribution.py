"""``MatchesDistribution``: an intent whose desired outcome is a target distribution.

This is Khetarpal et al.'s original kind of intent (a desired distribution rather than a set),
applied to one measurement. The target is either

- a (weighted) discrete distribution: ``samples`` x_1..x_T with probabilities ``weights``
  (uniform when omitted). Pass recorded outcomes for an empirical target, or bin centres and
  bin masses for a histogram target; or
- a Bernoulli outcome with success probability ``bernoulli`` (for a probability measurement,
  whose predicted value p is the mean of a Bernoulli outcome).

Only distribution metrics (:class:`~affordance.intents.metrics.TotalVariation`,
:class:`~affordance.intents.metrics.Wasserstein1`) can measure it; it has no desired set.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from affordance.errors import InvalidIntentError
from affordance.intents.base import Box, DistanceMetric, Number
from affordance.intents.sets import SingleMeasurementIntent
from affordance.measurements import Measurement, measurement_index

__all__ = ["MatchesDistribution"]


class MatchesDistribution(SingleMeasurementIntent):
    """Desire the distribution of ``measurement`` to match a target distribution.

    Args:
        measurement: the measurement's name.
        samples: support points of a discrete target (finite, at least one).
        weights: their probabilities (>= 0, positive sum; normalised). Uniform if None.
        bernoulli: success probability q of a Bernoulli target, instead of ``samples``.
    """

    type: Literal["matches_distribution"] = Field("matches_distribution", repr=False)
    samples: tuple[Number, ...] | None = None
    weights: tuple[Number, ...] | None = None
    bernoulli: Number | None = None

    def __init__(self, measurement: str | None = None, /, **data: Any) -> None:
        if measurement is not None:
            data["measurement"] = measurement
        for key in ("samples", "weights"):
            if isinstance(data.get(key), np.ndarray):
                data[key] = tuple(data[key].tolist())
        self._init_checked(data)

    @model_validator(mode="after")
    def _check_target(self) -> MatchesDistribution:
        if (self.samples is None) == (self.bernoulli is None):
            raise ValueError("give exactly one of samples=... or bernoulli=...")
        if self.bernoulli is not None:
            if self.weights is not None:
                raise ValueError("weights only apply to samples=..., not to bernoulli=...")
            if not 0.0 <= self.bernoulli <= 1.0:
                raise ValueError(f"bernoulli must be a probability in [0, 1], got {self.bernoulli!r}")
            return self
        assert self.samples is not None
        if len(self.samples) == 0:
            raise ValueError("samples must hold at least one value")
        if not all(math.isfinite(x) for x in self.samples):
            raise ValueError(f"samples must be finite, got {list(self.samples)!r}")
        if self.weights is not None:
            if len(self.weights) != len(self.samples):
                raise ValueError(
                    f"weights has {len(self.weights)} entries but samples has {len(self.samples)}"
                )
            if not all(math.isfinite(w) and w >= 0.0 for w in self.weights) or sum(self.weights) <= 0.0:
                raise ValueError(
                    f"weights must be finite, >= 0 and not all zero, got {list(self.weights)!r}"
                )
        return self

    @property
    def is_bernoulli(self) -> bool:
        return self.bernoulli is not None

    def target(self) -> tuple[np.ndarray, np.ndarray]:
        """The target as support points ``(T,)`` and probabilities ``(T,)`` summing to 1."""
        if self.bernoulli is not None:
            return np.array([0.0, 1.0]), np.array([1.0 - self.bernoulli, self.bernoulli])
        assert self.samples is not None
        values = np.asarray(self.samples, dtype=float)  # (T,)
        if self.weights is None:
            probs = np.full(values.shape, 1.0 / values.size)
        else:
            w = np.asarray(self.weights, dtype=float)
            probs = w / w.sum()
        return values, probs

    def boxes(self) -> tuple[Box, ...]:
        raise InvalidIntentError(
            f"{self!r} names a target distribution, not a desired set; measure it with "
            "TotalVariation or Wasserstein1"
        )

    @property
    def has_boxes(self) -> bool:
        return False

    def check_metric(self, metric: DistanceMetric | None) -> None:
        kind = getattr(metric, "kind", None)
        if metric is None or kind in ("set_distance", "violation_probability"):
            raise InvalidIntentError(
                f"{self!r} names a target distribution, which {metric!r} cannot measure (it needs a "
                "desired set); measure it with TotalVariation or Wasserstein1"
            )

    @property
    def interval(self) -> tuple[float, float]:
        raise InvalidIntentError(f"{self!r} has no desired interval")

    def _check_against(self, measurements: Sequence[Measurement]) -> None:
        m = measurements[measurement_index(measurements, self.measurement)]
        if self.bernoulli is not None:
            if m.kind != "probability":
                raise InvalidIntentError(
                    f"{self!r}: a Bernoulli target needs a probability measurement, but "
                    f"{m.name!r} has kind {m.kind!r}"
                )
            return
        lo, hi = m.resolved_bounds
        values, _ = self.target()
        if values.min() < lo or values.max() > hi:
            raise InvalidIntentError(
                f"{self!r}: target samples span [{float(values.min())!r}, {float(values.max())!r}] but "
                f"{m.name!r} takes values in [{lo!r}, {hi!r}]"
            )
