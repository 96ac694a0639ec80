"""Composite intents ``AllOf`` (conjunction) and ``AnyOf`` (disjunction), and JSON loading.

- ``AllOf([I_1, ..., I_r])``: Y+ = Y+_1 ∩ ... ∩ Y+_r (the paper's strategy IV is
  ``AllOf([AtLeast("success", t1), AtMost("ngom", t3)])``);
- ``AnyOf([I_1, ..., I_r])``: Y+ = Y+_1 ∪ ... ∪ Y+_r.

Both keep Y+ as a union of boxes (AllOf multiplies its children's unions out, dropping empty
intersections), so set metrics measure the exact combined set. An ``AllOf`` whose set is empty
(``AtLeast("x", 0.8)`` and ``AtMost("x", 0.2)``) is rejected at construction.

``intent_from_json`` / ``Intent.model_validate_json`` restore any intent, nested or not, from
the ``type`` tag every intent carries: built-in ones and any user-defined subclass of
:class:`~affordance.intents.base.Intent` that declares its own ``type`` tag (subclasses register
themselves when they are defined; see :func:`~affordance.intents.base.intent_types`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Literal

from pydantic import Field, SerializeAsAny, field_validator, model_validator

from affordance.errors import InvalidIntentError
from affordance.intents.base import Box, Intent, intent_from_tagged, intersect_boxes
from affordance.intents.distribution import MatchesDistribution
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


def _is_set_intent(intent: Intent) -> bool:
    if isinstance(intent, MatchesDistribution):
        return False
    if isinstance(intent, AllOf | AnyOf):
        return all(_is_set_intent(c) for c in intent.intents)
    return True


AnyIntent = SerializeAsAny[Intent]
"""Any intent, built-in or user-defined, serialised with its own fields and ``type`` tag."""


class _Composite(Intent):
    intents: tuple[AnyIntent, ...]

    @field_validator("intents", mode="before")
    @classmethod
    def _restore_children(cls, value: Any) -> Any:
        # dicts (from JSON) become the intent class their ``type`` tag names
        if isinstance(value, list | tuple):
            return tuple(intent_from_dict(v) if isinstance(v, Mapping) else v for v in value)
        return value

    @model_validator(mode="after")
    def _check_children(self) -> _Composite:
        if len(self.intents) == 0:
            raise ValueError(f"{type(self).__name__} needs at least one intent")
        if _is_set_intent(self) and len(self.boxes()) == 0:
            raise ValueError(
                f"the desired set is empty: no value satisfies all of {list(self.intents)!r}"
            )
        return self

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return _unique_names(self.intents)

    def _check_against(self, measurements: Sequence[Measurement]) -> None:
        for child in self.intents:
            child._check_against(measurements)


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


def intent_from_json(text: str | bytes | bytearray) -> Intent:
    """Restore an intent (any registered type, nested) from ``intent.model_dump_json()``.

    Raises:
        InvalidIntentError: malformed JSON, an unknown ``type`` tag, or invalid values.
    """
    out: Intent = Intent.model_validate_json(text)
    return out


def intent_from_dict(data: Any) -> Intent:
    """Restore an intent from ``intent.model_dump()`` (a dict with ``type`` tags)."""
    return intent_from_tagged(data)
