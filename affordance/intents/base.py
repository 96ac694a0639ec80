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

A user's intent is a subclass with its own ``type`` tag and either ``boxes()`` (a set intent:
every metric measures it, its measurement names come from the boxes) or ``distance()`` (an
intent that is not a union of boxes, e.g. a linear constraint on expected values, measured by
its own distance, which :class:`~affordance.filters.IntentFilter` calls). A *relative* intent
(``relative`` is True, e.g. :class:`~affordance.intents.relative.NearBest`) compares a candidate
with the other candidates of its state: its ``distance`` takes ``groups``, an ``(n,)`` array of
state labels (rows with equal labels are the candidates of one state; ``None``: all rows are).
"""

from __future__ import annotations

import importlib
import json
import math
from abc import ABC
from collections.abc import Callable, Collection, Mapping, Sequence
from contextvars import ContextVar
from numbers import Real
from typing import Annotated, Any, Protocol

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    SerializerFunctionWrapHandler,
    ValidationError,
    model_serializer,
    model_validator,
)

from affordance.errors import InvalidInputError, InvalidIntentError, NonFiniteError, ShapeError
from affordance.measurements import Measurement, check_measurement_names, measurement_index

__all__ = [
    "AllowImport",
    "Box",
    "DistanceMetric",
    "Intent",
    "Interval",
    "Number",
    "check_epsilon",
    "format_validation_error",
    "intent_distance",
    "intent_from_tagged",
    "intent_type",
    "intent_types",
    "set_default_metric",
    "state_codes",
    "validate_points",
]

Interval = tuple[float, float]
Box = Mapping[str, Interval]
AllowImport = bool | Collection[str]
"""Which modules loading may import to find a user's intent class: False (none, the default),
True (any module a JSON names), or a collection of module names."""

MODULE_KEY = "module"
"""The key under which a user-defined intent's JSON names the module that defines its class."""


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


def _given(**keywords: Any) -> dict[str, Any]:
    """The keywords a caller gave (not None), so a call forwards only what this pydantic knows:
    ``extra`` arrived in 2.11 and ``by_alias``/``by_name`` in 2.11-2.12, after the declared floor."""
    return {k: v for k, v in keywords.items() if v is not None}


class Intent(BaseModel, ABC):
    """A general intent: the desired set Y+ over one or more named measurements.

    Intents are frozen pydantic models: they compare by value, hash, and round-trip through
    JSON (the ``type`` field tags the subclass; see :func:`affordance.intents.intent_from_json`).
    Invalid arguments raise :class:`~affordance.errors.InvalidIntentError` (a ``ValueError``).

    A subclass declares a ``type`` tag (``type: Literal["my_tag"] = "my_tag"``) and defines
    either :meth:`boxes` (Y+ as a union of boxes; everything else has defaults derived from
    them) or :meth:`distance` together with :attr:`measurement_names` (an intent that is not a
    union of boxes). The JSON of a subclass defined outside :mod:`affordance` also names its
    module (``"module": "my_lab.intents"``), so a loader in another process can say what to import.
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
        if MODULE_KEY in cls.model_fields:
            raise InvalidIntentError(
                f"{cls.__qualname__} has a field named {MODULE_KEY!r}, which is reserved: the JSON of "
                "a user-defined intent names the module of its class there; rename the field"
            )
        if cls.boxes is Intent.boxes and cls.distance is Intent.distance:
            raise InvalidIntentError(
                f"{cls.__qualname__} (type {tag!r}) must define boxes() (its desired set Y+ as a "
                "union of boxes) or distance() (its own d(Y+, y_hat), for an intent that is not "
                "a union of boxes)"
            )
        if cls.boxes is Intent.boxes and cls.measurement_names is Intent.measurement_names:
            raise InvalidIntentError(
                f"{cls.__qualname__} (type {tag!r}) defines distance() but no boxes(), so it must "
                "also define the measurement_names property (the names of the measurements it reads)"
            )
        known = _INTENT_TYPES.get(tag)
        if known is not None and known.__qualname__ != cls.__qualname__:
            raise InvalidIntentError(
                f"intent type tag {tag!r} of {cls.__qualname__} is already used by "
                f"{known.__module__}.{known.__qualname__}; choose another tag"
            )
        _INTENT_TYPES[tag] = cls

    def __init__(self, **data: Any) -> None:
        # a user's subclass gets InvalidIntentError for bad arguments, as the built-in ones do
        cls = type(self)
        if not cls.__pydantic_complete__:  # names left unresolved: look in the caller's namespace
            cls.model_rebuild(_parent_namespace_depth=3, raise_errors=False)  # as pydantic's __init__ does
        init_checked(self, data)

    def _init_checked(self, data: dict[str, Any]) -> None:
        """Run pydantic's ``__init__`` and turn a ``ValidationError`` into ``InvalidIntentError``."""
        init_checked(self, data)

    @model_validator(mode="before")
    @classmethod
    def _drop_module_key(cls, data: Any) -> Any:
        if cls is Intent:
            raise ValueError("Intent is the base class: instantiate a subclass (AtLeast, AllOf, your own, ...)")
        # the JSON of a user-defined intent names its module; the class itself has no such field
        if isinstance(data, Mapping) and MODULE_KEY in data and MODULE_KEY not in cls.model_fields:
            module = data[MODULE_KEY]
            if not isinstance(module, str):
                raise ValueError(f"{MODULE_KEY!r} must name a module, got {module!r}")
            data = {k: v for k, v in data.items() if k != MODULE_KEY}
        return data

    @model_serializer(mode="wrap")
    def _serialize_with_module(self, handler: SerializerFunctionWrapHandler) -> Any:
        data = handler(self)
        module = type(self).__module__
        if isinstance(data, dict) and "type" in data and not _is_library_module(module):
            out = {"type": data["type"], MODULE_KEY: module}
            out.update((k, v) for k, v in data.items() if k != "type")
            return out
        return data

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
            return intent_from_tagged(data, allow_import=_allow_import_of(context))
        try:
            return super().model_validate_json(json_data, **_given(
                strict=strict, extra=extra, context=context, by_alias=by_alias, by_name=by_name))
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
            return intent_from_tagged(obj, allow_import=_allow_import_of(context))
        try:
            return super().model_validate(obj, **_given(
                strict=strict, extra=extra, from_attributes=from_attributes, context=context, by_alias=by_alias,
                by_name=by_name))
        except ValidationError as exc:
            raise reraise_intent_error(exc, f"invalid {cls.__name__}") from None

    # -- the desired set ---------------------------------------------------------------------

    @property
    def measurement_names(self) -> tuple[str, ...]:
        """Names of the measurements this intent constrains, without repeats, in first-use order.

        By default the names its :meth:`boxes` constrain; an intent without boxes defines it.
        """
        names: list[str] = []
        for box in self.boxes():
            names.extend(n for n in box if n not in names)
        return tuple(names)

    def boxes(self) -> tuple[Box, ...]:
        """Y+ as a union of closed axis-aligned boxes (empty boxes already removed).

        Raises:
            InvalidIntentError: the intent is not a union of boxes (it names a target
                distribution, or it is measured by a distance of its own).
        """
        raise InvalidIntentError(
            f"{type(self).__name__} defines no boxes(): its desired set is not a union of boxes, so "
            "only its own distance() measures it (intent.distance(Y, measurements), as IntentFilter "
            "does), not a metric's distance(intent, ...)"
        )

    @property
    def has_boxes(self) -> bool:
        """Whether :meth:`boxes` describes Y+ (False for a target distribution and for an intent
        that only has a distance of its own)."""
        return type(self).boxes is not Intent.boxes

    @property
    def own_distance(self) -> bool:
        """Whether this intent (or one of its components) computes its distance itself rather
        than through the metric (it overrides :meth:`distance`)."""
        return type(self).distance is not Intent.distance

    @property
    def relative(self) -> bool:
        """Whether a candidate's distance depends on the other candidates of its state (then
        :meth:`distance` takes ``groups``). False for every set intent."""
        return False

    def _check_against(self, measurements: Sequence[Measurement]) -> None:
        """Raise if this intent is invalid for these measurements (beyond its names being known
        and its desired set meeting their bounds, which :meth:`check_measurements` checks)."""

    def check_metric(self, metric: DistanceMetric | None) -> None:
        """Raise ``InvalidIntentError`` if this intent cannot be measured with ``metric``
        (called by :class:`~affordance.filters.IntentFilter` at construction). Accepts all."""

    def check_measurements(self, measurements: Sequence[Measurement]) -> tuple[Measurement, ...]:
        """Validate the intent against a predictor's measurements; return them as a tuple.

        Raises:
            UnknownMeasurementError: the intent names a measurement not in ``measurements``
                (the message lists the known names).
            InvalidIntentError: a threshold on a probability measurement lies outside [0, 1],
                a target distribution lies outside the measurement's bounds, a box constrains a
                measurement the intent does not name, or the desired set is empty within the
                measurements' bounds (e.g. ``AtMost("x", -5)`` where x takes values in [0, 30]).
            MeasurementMismatchError: ``measurements`` is empty or repeats a name.
        """
        ms = self._bind(measurements)
        self._check_nonempty(ms)
        return ms

    def _bind(self, measurements: Sequence[Measurement]) -> tuple[Measurement, ...]:
        """The checks of :meth:`check_measurements` that every distance computation repeats:
        the measurements are valid, the intent's names among them, its thresholds fit them."""
        ms = check_measurement_names(measurements)
        for name in self.measurement_names:
            measurement_index(ms, name)
        self._check_against(ms)
        return ms

    def _check_nonempty(self, measurements: Sequence[Measurement]) -> None:
        """Raise ``InvalidIntentError`` if the boxes name a measurement the intent does not, or
        the desired set misses the measurements' bounds (checked once, by
        :meth:`check_measurements`, not on every distance)."""
        if self.has_boxes:
            check_boxes_meet_bounds(self, self.boxes(), self.measurement_names, measurements)

    def contains(
        self, Y: np.ndarray, measurements: Sequence[Measurement], *, groups: Any = None
    ) -> np.ndarray:
        """Whether each row of ``Y`` (n, m) lies in Y+ (closed boxes): ``(n,)`` bool. An intent
        without boxes contains the rows its own distance puts at 0."""
        if not self.has_boxes or self.own_distance:
            return intent_distance(self, Y, measurements, None, groups) <= 0.0
        ms = self._bind(measurements)
        Y = validate_points(Y, ms)
        return boxes_contain(self.boxes(), Y, ms)

    def columns(self, Y: np.ndarray, measurements: Sequence[Measurement]) -> dict[str, np.ndarray]:
        """The columns of point predictions ``Y`` (n, m) this intent reads, by measurement name,
        after checking the intent against ``measurements`` and ``Y``'s shape and finiteness:
        the first line of a user's :meth:`distance`."""
        ms = self._bind(measurements)
        Y = validate_points(Y, ms)
        return {name: Y[:, measurement_index(ms, name)] for name in self.measurement_names}

    # -- satisfaction ------------------------------------------------------------------------

    def distance(
        self,
        Y: np.ndarray,
        measurements: Sequence[Measurement],
        metric: DistanceMetric | None = None,
        *,
        groups: Any = None,
    ) -> np.ndarray:
        """``d(Y+, y_hat)`` for every row: ``(n,)`` floats >= 0.

        Args:
            Y: predicted consequences, ``(n, m)`` point predictions, or ``(k, n, m)`` samples for
                a metric that takes samples.
            measurements: the ``m`` measurements naming the columns of ``Y``.
            metric: the distance d; :class:`~affordance.intents.metrics.SetDistance` if None.
                An intent with a distance of its own may ignore it, or raise
                ``InvalidIntentError`` for a metric it cannot honour.
            groups: for a relative intent, the state label of each row (rows with equal labels
                are one state's candidates; None: all rows are). Ignored by the others.
        """
        return _default_metric(metric).distance(self, Y, measurements)

    def satisfied(
        self,
        Y: np.ndarray,
        measurements: Sequence[Measurement],
        epsilon: float = 0.0,
        metric: DistanceMetric | None = None,
        *,
        groups: Any = None,
    ) -> np.ndarray:
        """Definition 2: ``d(Y+, y_hat) <= epsilon`` for every row, ``(n,)`` bool."""
        eps = check_epsilon(epsilon)
        return intent_distance(self, Y, measurements, metric, groups) <= eps


class DistanceMetric(Protocol):
    """What :meth:`Intent.distance` needs of a metric (every
    :class:`~affordance.intents.metrics.Metric` is one)."""

    def distance(self, intent: Intent, Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
        """``d(Y+, y_hat)`` for every row: ``(n,)`` floats >= 0."""
        ...


def intent_distance(
    intent: Intent,
    Y: np.ndarray,
    measurements: Sequence[Measurement],
    metric: DistanceMetric | None = None,
    groups: Any = None,
) -> np.ndarray:
    """``intent.distance(Y, measurements, metric)``, passing ``groups`` only to a relative intent
    (so a user's distance without a ``groups`` argument works)."""
    if intent.relative:
        return np.asarray(intent.distance(Y, measurements, metric, groups=groups), dtype=float)
    return np.asarray(intent.distance(Y, measurements, metric), dtype=float)


def _default_metric(metric: DistanceMetric | None) -> DistanceMetric:
    if metric is not None:
        return metric
    if _DEFAULT_METRIC is None:  # pragma: no cover - affordance.intents sets it on import
        raise InvalidIntentError("no default metric: import affordance.intents")
    return _DEFAULT_METRIC()


def _is_library_module(module: str) -> bool:
    return module == "affordance" or module.startswith("affordance.")


def check_boxes_meet_bounds(
    intent: Intent, boxes: Sequence[Box], names: Sequence[str], measurements: Sequence[Measurement]
) -> None:
    """Raise ``InvalidIntentError`` unless every box names only ``names`` and at least one box
    meets the measurements' bounds (a desired set that no value can reach is a mistake)."""
    bounds = {m.name: m.resolved_bounds for m in measurements}
    misses: list[str] = []
    for box in boxes:
        miss = None
        for name, (lo, hi) in box.items():
            if name not in names:
                raise InvalidIntentError(
                    f"{intent!r}: a box constrains {name!r}, which its measurement_names "
                    f"{tuple(names)!r} do not list"
                )
            blo, bhi = bounds[name]
            if miss is None and max(lo, blo) > min(hi, bhi):
                wanted = (f"{name} <= {hi!r}" if lo == -math.inf else f"{name} >= {lo!r}" if hi == math.inf
                          else f"{lo!r} <= {name} <= {hi!r}")
                miss = f"{wanted} but {name!r} takes values in [{blo!r}, {bhi!r}]"
        if miss is None:
            return
        misses.append(miss)
    shown = "; ".join(misses[:3]) + (f"; and {len(misses) - 3} more boxes" if len(misses) > 3 else "")
    raise InvalidIntentError(
        f"the desired set of {intent!r} is empty within the measurements' bounds: it needs {shown}"
        if misses else f"the desired set of {intent!r} is empty (it has no boxes)"
    )


def state_codes(groups: Any, n: int) -> tuple[np.ndarray, int]:
    """State labels ``groups`` (n,) (any sortable values; None: one state) as integer codes
    ``(n,)`` in ``[0, n_states)`` and the number of states.

    Raises:
        ShapeError: ``groups`` is not 1-D of length n.
        InvalidInputError: the labels cannot be compared (mixed types).
    """
    if groups is None:
        return np.zeros(n, dtype=np.intp), 1 if n else 0
    arr = np.asarray(groups)
    if arr.shape != (n,):
        raise ShapeError(f"groups must hold one state label per row, shape ({n},), got shape {arr.shape}")
    try:
        _, codes = np.unique(arr, return_inverse=True)
    except TypeError as exc:
        raise InvalidInputError(f"groups must be comparable state labels: {exc}") from None
    codes = codes.reshape(n).astype(np.intp)
    return codes, int(codes.max()) + 1 if n else 0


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


def intent_type(tag: Any, module: Any = None, allow_import: AllowImport = False) -> type[Intent]:
    """The intent class registered under ``tag``.

    ``module`` is the module a user-defined intent's JSON names: when ``tag`` is not registered
    yet and ``allow_import`` permits it (True, or a collection holding that name), the module
    is imported (which registers its intents) and the tag looked up again. Importing a module
    runs its code, so nothing is imported by default: the error then says which module to import.

    Raises:
        InvalidIntentError: the tag is unknown (the message lists the known tags and, when the
            JSON names one, the module to import), or importing the module failed.
    """
    cls = _INTENT_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is not None:
        return cls
    known = f"known types: {sorted(_INTENT_TYPES)}"
    if not isinstance(module, str) or not module:
        raise InvalidIntentError(
            f"unknown intent type {tag!r}; {known}. If it is a user-defined intent, import the "
            "module that defines its class before loading"
        )
    if module == "__main__":
        raise InvalidIntentError(
            f"unknown intent type {tag!r}: its class was defined in a script's __main__, which "
            "another process cannot import; define the class in an importable module (or run the "
            f"definition before loading); {known}"
        )
    allowed = allow_import is True or (
        not isinstance(allow_import, bool | str) and module in allow_import
    )
    if not allowed:
        raise InvalidIntentError(
            f"unknown intent type {tag!r}: it is defined in module {module!r}; run `import {module}` "
            f"before loading, or pass allow_import={{{module!r}}} (or True) to let the loader import "
            f"it (importing a module runs its code: allow only modules you trust); {known}"
        )
    try:
        importlib.import_module(module)
    except Exception as exc:  # any failure of the user's module, reported with its cause
        raise InvalidIntentError(
            f"unknown intent type {tag!r}: importing its module {module!r} failed: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    cls = _INTENT_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise InvalidIntentError(
            f"unknown intent type {tag!r}: module {module!r} was imported but defines no intent "
            f"with that type tag; {known}"
        )
    return cls


_ALLOW_IMPORT: ContextVar[AllowImport] = ContextVar("affordance_allow_import", default=False)
"""The ``allow_import`` of the load under way: nested intents are validated through their
class's ``__init__``, which pydantic's validation context does not reach."""


def _allow_import_of(context: Any) -> AllowImport:
    value = context.get("allow_import") if isinstance(context, Mapping) else None
    if isinstance(value, bool | Collection) and not isinstance(value, str):
        return value
    return _ALLOW_IMPORT.get()


def intent_from_tagged(data: Any, allow_import: AllowImport = False) -> Intent:
    """Restore an intent from ``intent.model_dump()`` (a dict with a registered ``type`` tag;
    a user-defined intent's dict also names its ``module``, imported only if ``allow_import``
    permits it; see :func:`intent_type`)."""
    if isinstance(data, Intent):
        return data
    if not isinstance(data, Mapping) or "type" not in data:
        raise InvalidIntentError(f"invalid intent {data!r}: expected a mapping with a 'type' tag")
    if isinstance(allow_import, str):
        raise InvalidInputError(
            f"allow_import must be True, False or a collection of module names, got the string "
            f"{allow_import!r}; write allow_import={{{allow_import!r}}}"
        )
    cls = intent_type(data["type"], data.get(MODULE_KEY), allow_import)
    token = _ALLOW_IMPORT.set(allow_import)
    try:
        out: Intent = cls.model_validate(dict(data), context={"allow_import": allow_import})
    finally:
        _ALLOW_IMPORT.reset(token)
    return out
