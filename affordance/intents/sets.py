"""Set intents on one measurement: ``AtLeast``, ``AtMost`` and ``Within``.

Each owns a closed interval of one measurement's values:

- ``AtLeast(y, t)``:      Y+ = {y >= t}        (the paper's strategy I: y1_hat >= y1+)
- ``AtMost(y, t)``:       Y+ = {y <= t}        (strategies II and III: y2_hat <= y2+, y3_hat <= y3+)
- ``Within(y, lo, hi)``:  Y+ = {lo <= y <= hi}

Bounds are inclusive, so with the set distance and epsilon = 0 the paper's comparisons are
reproduced exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

from pydantic import Field, model_validator

from affordance.errors import InvalidIntentError
from affordance.intents.base import Box, Intent, Number
from affordance.measurements import Measurement, measurement_index

__all__ = ["AtLeast", "AtMost", "SingleMeasurementIntent", "Within"]


def _check_finite(what: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")


class SingleMeasurementIntent(Intent):
    """An intent that constrains exactly one measurement, named by ``measurement``."""

    measurement: str

    @model_validator(mode="after")
    def _check_name(self) -> SingleMeasurementIntent:
        if not self.measurement:
            raise ValueError("measurement name must be a non-empty string")
        return self

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return (self.measurement,)

    @property
    def interval(self) -> tuple[float, float]:
        """The closed interval ``(low, high)`` of desired values."""
        (box,) = self.boxes()
        return box[self.measurement]

    def _check_against(self, measurements: Sequence[Measurement]) -> None:
        m = measurements[measurement_index(measurements, self.measurement)]
        if m.kind != "probability":
            return
        for what, value in self._thresholds():
            if not 0.0 <= value <= 1.0:
                raise InvalidIntentError(
                    f"{self!r}: {what} {value!r} is outside [0, 1] but {m.name!r} is a "
                    "probability measurement"
                )

    def _thresholds(self) -> list[tuple[str, float]]:
        return []


class AtLeast(SingleMeasurementIntent):
    """Desire ``y_measurement >= threshold`` (closed).

    Example: ``AtLeast("success", 0.9)``, the paper's strategy I at y1+ = 0.9.
    """

    type: Literal["at_least"] = Field("at_least", repr=False)
    threshold: Number

    def __init__(self, measurement: str | None = None, threshold: float | None = None, /, **data: Any) -> None:
        if measurement is not None:
            data["measurement"] = measurement
        if threshold is not None:
            data["threshold"] = threshold
        self._init_checked(data)

    @model_validator(mode="after")
    def _check_threshold(self) -> AtLeast:
        _check_finite("threshold", self.threshold)
        return self

    def boxes(self) -> tuple[Box, ...]:
        return ({self.measurement: (self.threshold, math.inf)},)

    def _thresholds(self) -> list[tuple[str, float]]:
        return [("threshold", self.threshold)]


class AtMost(SingleMeasurementIntent):
    """Desire ``y_measurement <= threshold`` (closed).

    Example: ``AtMost("ngom", 0.2)``, the paper's strategy III at y3+ = 0.2.
    """

    type: Literal["at_most"] = Field("at_most", repr=False)
    threshold: Number

    def __init__(self, measurement: str | None = None, threshold: float | None = None, /, **data: Any) -> None:
        if measurement is not None:
            data["measurement"] = measurement
        if threshold is not None:
            data["threshold"] = threshold
        self._init_checked(data)

    @model_validator(mode="after")
    def _check_threshold(self) -> AtMost:
        _check_finite("threshold", self.threshold)
        return self

    def boxes(self) -> tuple[Box, ...]:
        return ({self.measurement: (-math.inf, self.threshold)},)

    def _thresholds(self) -> list[tuple[str, float]]:
        return [("threshold", self.threshold)]


class Within(SingleMeasurementIntent):
    """Desire ``low <= y_measurement <= high`` (closed; ``low == high`` is a single value)."""

    type: Literal["within"] = Field("within", repr=False)
    low: Number
    high: Number

    def __init__(
        self,
        measurement: str | None = None,
        low: float | None = None,
        high: float | None = None,
        /,
        **data: Any,
    ) -> None:
        if measurement is not None:
            data["measurement"] = measurement
        if low is not None:
            data["low"] = low
        if high is not None:
            data["high"] = high
        self._init_checked(data)

    @model_validator(mode="after")
    def _check_interval(self) -> Within:
        _check_finite("low", self.low)
        _check_finite("high", self.high)
        if self.low > self.high:
            raise ValueError(f"low must be <= high, got low={self.low!r} > high={self.high!r}")
        return self

    def boxes(self) -> tuple[Box, ...]:
        return ({self.measurement: (self.low, self.high)},)

    def _thresholds(self) -> list[tuple[str, float]]:
        return [("low", self.low), ("high", self.high)]
