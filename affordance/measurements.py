"""Measurements: the named consequences y(s, a) an intent can talk about.

A measurement is any consequence of taking action ``a`` in state ``s`` and following a policy
thereafter (paper, Definition 1): the probability of success, of dropping the object, how far
the other objects moved, a cost, a time. ``kind`` decides how a predictor models it:

- ``"probability"``: a value in [0, 1], the mean of a Bernoulli outcome (sigmoid head, BCE loss);
- ``"value"``: a real number within ``bounds`` (linear head, smooth-L1 loss).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from affordance.errors import (
    InvalidMeasurementError,
    MeasurementMismatchError,
    UnknownMeasurementError,
)

__all__ = ["Measurement", "MeasurementKind", "check_measurement_names", "measurement_index"]

MeasurementKind = Literal["probability", "value"]
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")


def _one_line(data: dict[str, Any], exc: ValidationError) -> str:
    """pydantic's multi-line report as one line: which measurement, each bad field and value,
    and what was expected."""
    parts = []
    for err in exc.errors(include_url=False):
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        loc = ".".join(str(x) for x in err.get("loc", ()))
        parts.append(f"{loc} = {err.get('input')!r}: {msg}" if loc else msg)
    who = f"{data['name']!r}" if isinstance(data.get("name"), str) else f"{data!r}"
    return f"invalid Measurement {who}: " + "; ".join(parts)


class Measurement(BaseModel):
    """A named, typed consequence of an action under a policy.

    Args:
        name: identifier used by intents and datasets (letters, digits, ``_ . -``).
        kind: ``"probability"`` (values in [0, 1]) or ``"value"`` (real numbers).
        bounds: ``(low, high)`` of the values this measurement can take. Defaults to
            ``(0, 1)`` for probabilities and ``(-inf, inf)`` for values.
        unit: SI unit of a value measurement (``"m"``, ``"rad"``, ``"s"``); ``""`` if none.
        description: one sentence a reader of a report understands.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    kind: MeasurementKind = "value"
    bounds: tuple[float, float] | None = None
    unit: str = ""
    description: str = ""

    def __init__(self, name: str | None = None, /, **data: Any) -> None:
        if name is not None:
            data["name"] = name
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise InvalidMeasurementError(_one_line(data, exc)) from None

    @model_validator(mode="after")
    def _validate(self) -> Measurement:
        if not _NAME.match(self.name):
            raise ValueError(
                f"name {self.name!r} must start with a letter or '_' and contain only "
                "letters, digits, '_', '.', '-'"
            )
        lo, hi = self.resolved_bounds
        if math.isnan(lo) or math.isnan(hi) or not lo < hi:
            raise ValueError(f"bounds {self.bounds!r} must satisfy low < high with no NaN")
        if self.kind == "probability" and (lo < 0.0 or hi > 1.0):
            raise ValueError(f"a probability measurement needs bounds within [0, 1], got {self.bounds!r}")
        return self

    @property
    def resolved_bounds(self) -> tuple[float, float]:
        """``bounds`` with the kind's default filled in."""
        if self.bounds is not None:
            return (float(self.bounds[0]), float(self.bounds[1]))
        return (0.0, 1.0) if self.kind == "probability" else (-math.inf, math.inf)

    @property
    def is_probability(self) -> bool:
        return self.kind == "probability"


def measurement_index(measurements: Sequence[Measurement], name: str) -> int:
    """Column of ``name`` in ``measurements``; raises ``UnknownMeasurementError`` listing the valid names."""
    for i, m in enumerate(measurements):
        if m.name == name:
            return i
    raise UnknownMeasurementError(
        f"unknown measurement {name!r}; known measurements: {[m.name for m in measurements]}"
    )


def check_measurement_names(measurements: Iterable[Measurement]) -> tuple[Measurement, ...]:
    """Return the measurements as a tuple, raising if two share a name or one is not a Measurement."""
    out = tuple(measurements)
    for m in out:
        if not isinstance(m, Measurement):
            raise MeasurementMismatchError(f"expected Measurement objects, got {type(m).__name__}: {m!r}")
    names = [m.name for m in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise MeasurementMismatchError(f"measurement names must be unique, repeated: {dupes}")
    if not out:
        raise MeasurementMismatchError("at least one measurement is required")
    return out
