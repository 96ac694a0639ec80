"""The ``Intent`` base class: a desired set Y+ of measurement values (paper, Definition 1).

A general intent names the consequences that are wanted, for example "success probability at
least 0.9". Concrete intents live in :mod:`affordance.intents.sets` (thresholds and intervals),
:mod:`affordance.intents.compose` (conjunction and disjunction) and
:mod:`affordance.intents.distribution` (a target distribution). Satisfaction (Definition 2),

    I satisfied at (s, a)  <=>  d(Y+, y_hat(s, a)) <= epsilon,

is computed by :meth:`Intent.distance` / :meth:`Intent.satisfied` with a metric ``d`` from
:mod:`affordance.intents.metrics`.

Every set intent describes Y+ as a finite union of axis-aligned closed boxes
(:meth:`Intent.boxes`); a box maps each measurement it constrains to a closed interval
``[low, high]`` (``-inf``/``inf`` for an open side), and leaves the others free.
"""

from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from numbers import Real
from typing import Annotated, Any, Protocol

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, ValidationError

from affordance.errors import InvalidIntentError, NonFiniteError, ShapeError
from affordance.measurements import Measurement, check_measurement_names, measurement_index

__all__ = [
    "Box",
    "DistanceMetric",
    "Intent",
    "Interval",
    "Number",
    "check_epsilon",
    "format_validation_error",
    "intent_from_tagged",
    "intent_type",
    "intent_types",
    "set_default_metric",
    "validate_points",
]

Interval = tuple[float, float]
Box = Mapping[str, Interval]


def _as_real(value: Any) -> Any:
    """Accept any real number (int, float, numpy scalar) but not a bool or a string."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"expected a real number, got {type(value).__name__} {value!r}")
    return float(value)


Number = Annotated[float, BeforeValidator(_as_real)]
"""A float field that takes ints and numpy scalars but rejects bools and strings."""


def format_validation_error(exc: ValidationError) -> str:
    """A one-line, readable summary of a pydantic ``ValidationError``."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        msg = str(err["msg"]).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def reraise_intent_error(exc: ValidationError, prefix: str) -> InvalidIntentError:
    """The ``InvalidIntentError`` to raise for ``exc``: the intent's own error when pydantic only
    wrapped it (a custom ``__init__`` raised it), else one prefixed by ``prefix``."""
    errors = exc.errors()
    if len(errors) == 1 and not errors[0]["loc"]:
        inner = errors[0].get("ctx", {}).get("error")
        if isinstance(inner, InvalidIntentError):
            return inner
    return InvalidIntentError(f"{prefix}: {format_validation_error(exc)}")


def check_epsilon(epsilon: float) -> float:
    """Return ``epsilon`` as a float, raising ``InvalidIntentError`` unless it is >= 0 and not NaN.

    ``epsilon = inf`` is allowed: every intent is then satisfied (paper, section 3).
    """
    if isinstance(epsilon, bool) or not isinstance(epsilon, Real):
        raise InvalidIntentError(f"epsilon must be a real number >= 0, got {epsilon!r}")
    eps = float(epsilon)
    if math.isnan(eps) or eps < 0.0:
        raise InvalidIntentError(f"epsilon must be >= 0, got {eps!r}")
    return eps


def init_checked(model: BaseModel, data: dict[str, Any]) -> None:
    """``BaseModel.__init__(model, **data)``, a ``ValidationError`` raised as ``InvalidIntentError``
    naming the class and its arguments (used by intents and metrics)."""
    try:
        BaseModel.__init__(model, **data)
    except ValidationError as exc:
        shown = ", ".join(f"{k}={v!r}" for k, v in data.items())
        raise InvalidIntentError(
            f"invalid {type(model).__name__}({shown}): {format_validation_error(exc)}"
        ) from None


class Intent(BaseModel, ABC):
    """A general intent: the desired set Y+ over one or more named measurements.

    Intents are frozen pydantic models: they compare by value, hash, and round-trip through
    JSON (the ``type`` field tags the subclass; see :func:`affordance.intents.intent_from_json`).
    Invalid arguments raise :class:`~affordance.errors.InvalidIntentError` (a ``ValueError``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        """Register every subclass that declares a ``type`` tag, so that JSON naming it (alone
        or nested in ``AllOf`` / ``AnyOf``) restores that subclass: user-defined intents too."""
        super().__pydantic_init_subclass__(**kwargs)
        field = cls.model_fields.get("type")
        declared = "type" in vars(cls).get("__annotations__", {})
        if not declared or field is None or not isinstance(field.default, str):
            return  # no tag of its own: it round-trips as the parent it inherits the tag from
        tag = field.default
        known = _INTENT_TYPES.get(tag)
        if known is not None and known.__qualname__ != cls.__qualname__:
            raise InvalidIntentError(
                f"intent type tag {tag!r} of {cls.__qualname__} is already used by "
                f"{known.__module__}.{known.__qualname__}; choose another tag"
            )
        _INTENT_TYPES[tag] = cls

    def _init_checked(self, data: dict[str, Any]) -> None:
        """Run pydantic's ``__init__`` and turn a ``ValidationError`` into ``InvalidIntentError``."""
        init_checked(self, data)

    @classmethod
    def model_validate_json(
        cls,
        json_data: str | bytes | bytearray,
        *,
        strict: bool | None = None,
        extra: Any = None,
        context: Any | None = None,
        by_alias: bool | None = None,
        by_name: bool | None = None,
    ) -> Any:
        """Parse JSON; on ``Intent`` itself, restore whichever subclass the ``type`` tag names.

        Raises:
            InvalidIntentError: the JSON is malformed or describes an invalid intent.
        """
        if cls is Intent:
            try:
                data = json.loads(json_data)
            except (TypeError, ValueError) as exc:
                raise InvalidIntentError(f"invalid intent JSON {json_data!r}: {exc}") from None
            return intent_from_tagged(data)
        try:
            return super().model_validate_json(
                json_data, strict=strict, extra=extra, context=context, by_alias=by_alias,
                by_name=by_name,
            )
        except ValidationError as exc:
            raise reraise_intent_error(exc, f"invalid {cls.__name__} JSON") from None

    @classmethod
    def model_validate(
        cls,
        obj: Any,
        *,
        strict: bool | None = None,
        extra: Any = None,
        from_attributes: bool | None = None,
        context: Any | None = None,
        by_alias: bool | None = None,
        by_name: bool | None = None,
    ) -> Any:
        """Validate a dict; on ``Intent`` itself, restore the subclass its ``type`` tag names.

        Raises:
            InvalidIntentError: the data describes no valid intent.
        """
        if cls is Intent:
            return intent_from_tagged(obj)
        try:
            return super().model_validate(
                obj, strict=strict, extra=extra, from_attributes=from_attributes, context=context,
                by_alias=by_alias, by_name=by_name,
            )
        except ValidationError as exc:
            raise reraise_intent_error(exc, f"invalid {cls.__name__}") from None

    # -- the desired set ---------------------------------------------------------------------

    @property
    @abstractmethod
    def measurement_names(self) -> tuple[str, ...]:
        """Names of the measurements this intent constrains, without repeats, in first-use order."""

    @abstractmethod
    def boxes(self) -> tuple[Box, ...]:
        """Y+ as a union of closed axis-aligned boxes (empty boxes already removed).

        Raises:
            InvalidIntentError: the intent is not a set (it names a target distribution).
        """

    @abstractmethod
    def _check_against(self, measurements: Sequence[Measurement]) -> None:
        """Raise if this intent is invalid for these measurements (names, probability range)."""

    def check_measurements(self, measurements: Sequence[Measurement]) -> tuple[Measurement, ...]:
        """Validate the intent against a predictor's measurements; return them as a tuple.

        Raises:
            UnknownMeasurementError: the intent names a measurement not in ``measurements``
                (the message lists the known names).
            InvalidIntentError: a threshold on a probability measurement lies outside [0, 1],
                or a target distribution lies outside the measurement's bounds.
            MeasurementMismatchError: ``measurements`` is empty or repeats a name.
        """
        ms = check_measurement_names(measurements)
        for name in self.measurement_names:
            measurement_index(ms, name)
        self._check_against(ms)
        return ms

    def contains(self, Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
        """Whether each row of ``Y`` (n, m) lies in Y+ (closed boxes): ``(n,)`` bool."""
        ms = self.check_measurements(measurements)
        Y = validate_points(Y, ms)
        return boxes_contain(self.boxes(), Y, ms)

    # -- satisfaction ------------------------------------------------------------------------

    def distance(
        self, Y: np.ndarray, measurements: Sequence[Measurement], metric: DistanceMetric | None = None
    ) -> np.ndarray:
        """``d(Y+, y_hat)`` for every row: ``(n,)`` floats >= 0.

        Args:
            Y: predicted consequences, ``(n, m)`` point predictions, or ``(k, n, m)`` samples for
                a metric that takes samples.
            measurements: the ``m`` measurements naming the columns of ``Y``.
            metric: the distance d; :class:`~affordance.intents.metrics.SetDistance` if None.
        """
        if metric is None:
            if _DEFAULT_METRIC is None:  # pragma: no cover - affordance.intents sets it on import
                raise InvalidIntentError("no default metric: import affordance.intents")
            metric = _DEFAULT_METRIC()
        return metric.distance(self, Y, measurements)

    def satisfied(
        self,
        Y: np.ndarray,
        measurements: Sequence[Measurement],
        epsilon: float = 0.0,
        metric: DistanceMetric | None = None,
    ) -> np.ndarray:
        """Definition 2: ``d(Y+, y_hat) <= epsilon`` for every row, ``(n,)`` bool."""
        eps = check_epsilon(epsilon)
        return self.distance(Y, measurements, metric) <= eps


class DistanceMetric(Protocol):
    """What :meth:`Intent.distance` needs of a metric (every
    :class:`~affordance.intents.metrics.Metric` is one)."""

    def distance(self, intent: Intent, Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
        """``d(Y+, y_hat)`` for every row: ``(n,)`` floats >= 0."""
        ...


_DEFAULT_METRIC: Callable[[], DistanceMetric] | None = None
"""Factory of the metric :meth:`Intent.distance` uses when given none; set by
:mod:`affordance.intents.metrics` (``SetDistance``) so that this module need not import it."""


def set_default_metric(factory: Callable[[], DistanceMetric]) -> None:
    """Make ``factory()`` the metric of :meth:`Intent.distance` when none is given."""
    global _DEFAULT_METRIC
    _DEFAULT_METRIC = factory


def validate_points(Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
    """``Y`` as a finite float ``(n, m)`` array with one column per measurement."""
    arr = np.asarray(Y, dtype=float)
    m = len(measurements)
    if arr.ndim != 2 or arr.shape[1] != m:
        raise ShapeError(
            f"expected predictions of shape (n, {m}) for measurements "
            f"{[x.name for x in measurements]}, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"predictions hold {int(np.sum(~np.isfinite(arr)))} NaN/inf values")
    return arr


def intersect_boxes(a: Box, b: Box) -> Box | None:
    """The intersection of two boxes, or None when it is empty."""
    out = dict(a)
    for name, (lo, hi) in b.items():
        if name in out:
            lo = max(lo, out[name][0])
            hi = min(hi, out[name][1])
        if lo > hi:
            return None
        out[name] = (lo, hi)
    return out


def boxes_contain(boxes: Sequence[Box], Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
    """Whether each row of ``Y`` (N, m) is inside at least one box: ``(N,)`` bool."""
    inside = np.zeros(Y.shape[0], dtype=bool)  # (N,)
    for box in boxes:
        in_box = np.ones(Y.shape[0], dtype=bool)
        for name, (lo, hi) in box.items():
            col = Y[:, measurement_index(measurements, name)]  # (N,)
            in_box &= (col >= lo) & (col <= hi)
        inside |= in_box
    return inside


_INTENT_TYPES: dict[str, type[Intent]] = {}
"""``type`` tag -> intent class, filled as intent classes are defined."""


def intent_types() -> dict[str, type[Intent]]:
    """The registered intent classes by ``type`` tag (built-in and user-defined)."""
    return dict(_INTENT_TYPES)


def intent_type(tag: Any) -> type[Intent]:
    """The intent class registered under ``tag``; ``InvalidIntentError`` lists the known tags."""
    cls = _INTENT_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise InvalidIntentError(f"unknown intent type {tag!r}; known types: {sorted(_INTENT_TYPES)}")
    return cls


def intent_from_tagged(data: Any) -> Intent:
    """Restore an intent from ``intent.model_dump()`` (a dict with a registered ``type`` tag)."""
    if isinstance(data, Intent):
        return data
    if not isinstance(data, Mapping) or "type" not in data:
        raise InvalidIntentError(f"invalid intent {data!r}: expected a mapping with a 'type' tag")
    out: Intent = intent_type(data["type"]).model_validate(dict(data))
    return out
