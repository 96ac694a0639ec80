"""Composite intents ``AllOf`` (conjunction) and ``AnyOf`` (disjunction), and JSON loading.

- ``AllOf([I_1, ..., I_r])``: Y+ = Y+_1 ∩ ... ∩ Y+_r (the paper's strategy IV is
  ``AllOf([AtLeast("success", t1), AtMost("ngom", t3)])``);
- ``AnyOf([I_1, ..., I_r])``: Y+ = Y+_1 ∪ ... ∪ Y+_r.

Both keep Y+ as a union of boxes (AllOf multiplies its children's unions out, dropping empty
intersections), so set metrics measure the exact combined set. An ``AllOf`` whose set is empty
(``AtLeast("x", 0.8)`` and ``AtMost("x", 0.2)``) is rejected at construction.

A composite with a component that measures itself (an intent with its own ``distance()``, such
as a relative intent) has no joint set to measure: its distance combines the components'
distances, the max for ``AllOf`` and the min for ``AnyOf`` (so at epsilon = 0 ``AllOf`` is
satisfied exactly when every component is, ``AnyOf`` when one is). It is relative when a
component is, and then passes ``groups`` to the relative components.

``intent_from_json`` / ``Intent.model_validate_json`` restore any intent, nested or not, from
the ``type`` tag every intent carries: built-in ones and any user-defined subclass of
:class:`~affordance.intents.base.Intent` that declares its own ``type`` tag (subclasses register
themselves when they are defined; see :func:`~affordance.intents.base.intent_types`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Literal

import numpy as np
from pydantic import Field, SerializeAsAny, ValidationInfo, field_validator, model_validator

from affordance.errors import InvalidIntentError
from affordance.intents.base import (
    AllowImport,
    Box,
    DistanceMetric,
    Intent,
    _allow_import_of,
    intent_distance,
    intent_from_tagged,
    intersect_boxes,
)
from affordance.measurements import Measurement

__all__ = ["MAX_BOXES", "AllOf", "AnyIntent", "AnyOf", "intent_from_dict", "intent_from_json"]

MAX_BOXES = 4096
"""Largest number of boxes an intent's desired set may expand to (AllOf of AnyOfs multiplies)."""


def _collect(intents: Iterable[Any] | None, cls_name: str, data: dict[str, Any]) -> None:
    if intents is None:
        return
    if isinstance(intents, Intent):
        raise InvalidIntentError(
            f"{cls_name} takes a list of intents, got a single {type(intents).__name__}; "
            f"write {cls_name}([{intents!r}])"
        )
    data["intents"] = tuple(intents)


def _unique_names(intents: Sequence[Intent]) -> tuple[str, ...]:
    names: list[str] = []
    for child in intents:
        names.extend(n for n in child.measurement_names if n not in names)
    return tuple(names)


AnyIntent = SerializeAsAny[Intent]
"""Any intent, built-in or user-defined, serialised with its own fields and ``type`` tag."""


class _Composite(Intent):
    intents: tuple[AnyIntent, ...]

    @field_validator("intents", mode="before")
    @classmethod
    def _restore_children(cls, value: Any, info: ValidationInfo) -> Any:
        # dicts (from JSON) become the intent class their ``type`` tag names
        if isinstance(value, list | tuple):
            allow = _allow_import_of(info.context)
            return tuple(intent_from_dict(v, allow) if isinstance(v, Mapping) else v for v in value)
        return value

    @model_validator(mode="after")
    def _check_children(self) -> _Composite:
        if len(self.intents) == 0:
            raise ValueError(f"{type(self).__name__} needs at least one intent")
        if self.has_boxes and len(self.boxes()) == 0:
            raise ValueError(
                f"the desired set is empty: no value satisfies all of {list(self.intents)!r}"
            )
        return self

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return _unique_names(self.intents)

    @property
    def has_boxes(self) -> bool:
        return all(c.has_boxes for c in self.intents)

    @property
    def own_distance(self) -> bool:
        return any(c.own_distance for c in self.intents)

    @property
    def relative(self) -> bool:
        return any(c.relative for c in self.intents)

    def _check_against(self, measurements: Sequence[Measurement]) -> None:
        for child in self.intents:
            child._check_against(measurements)

    def _check_nonempty(self, measurements: Sequence[Measurement]) -> None:
        super()._check_nonempty(measurements)  # the joint set
        for child in self.intents:  # and each component's own (one no value can reach is a mistake)
            child._check_nonempty(measurements)

    def check_metric(self, metric: DistanceMetric | None) -> None:
        for child in self.intents:
            child.check_metric(metric)

    def distance(
        self,
        Y: np.ndarray,
        measurements: Sequence[Measurement],
        metric: DistanceMetric | None = None,
        *,
        groups: Any = None,
    ) -> np.ndarray:
        if not self.own_distance:  # the metric measures the whole tree (its joint set)
            return super().distance(Y, measurements, metric)
        self._bind(measurements)
        parts = np.stack([intent_distance(c, Y, measurements, metric, groups) for c in self.intents])
        return parts.max(axis=0) if isinstance(self, AllOf) else parts.min(axis=0)


class AllOf(_Composite):
    """Desire every child intent at once: Y+ is the intersection of the children's sets."""

    type: Literal["all_of"] = Field("all_of", repr=False)

    def __init__(self, intents: Iterable[Any] | None = None, /, **data: Any) -> None:
        _collect(intents, "AllOf", data)
        self._init_checked(data)

    def boxes(self) -> tuple[Box, ...]:
        acc: list[Box] = [{}]
        for child in self.intents:
            nxt = []
            for a in acc:
                for b in child.boxes():
                    both = intersect_boxes(a, b)
                    if both is not None:
                        nxt.append(both)
            if len(nxt) > MAX_BOXES:
                raise InvalidIntentError(
                    f"{type(self).__name__} expands to more than {MAX_BOXES} boxes; simplify it"
                )
            acc = nxt
        return tuple(acc)


class AnyOf(_Composite):
    """Desire at least one child intent: Y+ is the union of the children's sets."""

    type: Literal["any_of"] = Field("any_of", repr=False)

    def __init__(self, intents: Iterable[Any] | None = None, /, **data: Any) -> None:
        _collect(intents, "AnyOf", data)
        self._init_checked(data)

    def boxes(self) -> tuple[Box, ...]:
        out: list[Box] = []
        for child in self.intents:
            out.extend(child.boxes())
        if len(out) > MAX_BOXES:
            raise InvalidIntentError(f"AnyOf expands to more than {MAX_BOXES} boxes; simplify it")
        return tuple(out)


def intent_from_json(text: str | bytes | bytearray, allow_import: AllowImport = False) -> Intent:
    """Restore an intent (any registered type, nested) from ``intent.model_dump_json()``.

    A user-defined intent's JSON names the module defining its class (``"module"``). If that
    class is not defined in this process, loading fails with an error saying which module to
    import, unless ``allow_import`` is True or a collection holding the module's name: then the
    module is imported (which runs its code: allow only modules you trust).

    Raises:
        InvalidIntentError: malformed JSON, an unknown ``type`` tag, or invalid values.
    """
    out: Intent = Intent.model_validate_json(text, context={"allow_import": allow_import})
    return out


def intent_from_dict(data: Any, allow_import: AllowImport = False) -> Intent:
    """Restore an intent from ``intent.model_dump()`` (a dict with ``type`` tags); see
    :func:`intent_from_json` for ``allow_import``."""
    return intent_from_tagged(data, allow_import)
