"""The base of every configuration of the hook domain.

Every config (physics, scene, gripper, motions, grasps, stability, collection, runs) is a
frozen pydantic model with ``extra="forbid"``, so a typo is an error and a configuration can be
written next to every result as JSON (``model_dump_json``).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from domains.hooks.errors import InvalidConfigError

__all__ = ["FrozenConfig", "describe_validation_error"]


def _shown(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_BOUNDS = (("greater than or equal to", ">="), ("less than or equal to", "<="),
           ("greater than", ">"), ("less than", "<"))


def describe_validation_error(err: ValidationError) -> str:
    """pydantic's error as one line: per problem, the field (dotted path), the value given and
    what is expected, e.g. ``grasps = 0: expected a value >= 1``; problems joined by ``; ``."""
    parts = []
    for e in err.errors(include_url=False):
        loc = ".".join(str(p) for p in e["loc"])
        inner = e.get("ctx", {}).get("error")
        msg = str(inner) if inner is not None else str(e["msg"]).removeprefix("Value error, ")
        if isinstance(inner, InvalidConfigError) and msg.startswith("invalid "):
            msg = msg.partition(": ")[2]  # a nested config's own one-line message
            parts.append(f"{loc}: {msg}" if loc else msg)
        elif e["type"] == "missing":
            parts.append(f"{loc}: missing (required)")
        elif e["type"] == "extra_forbidden":
            parts.append(f"{loc} = {_shown(e['input'])}: unknown field")
        elif not loc or e["type"] == "value_error":
            parts.append(f"{loc}: {msg}" if loc else msg)
        else:
            expected = msg[:1].lower() + msg[1:]
            expected = expected.removeprefix("input should be ")
            for words, sign in _BOUNDS:
                expected = expected.replace(words, sign)
            parts.append(f"{loc} = {_shown(e['input'])}: expected {expected}")
    return "; ".join(parts)


class FrozenConfig(BaseModel):
    """Base of every domain config: frozen, ``extra="forbid"``, finite numbers only (NaN and
    infinity are refused by every float field, ``allow_inf_nan=False``: no physical or learning
    parameter here means anything at infinity), JSON round-trips through ``model_dump_json``; a
    bad value raises :class:`InvalidConfigError` naming the model."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as err:
            raise InvalidConfigError(
                f"invalid {type(self).__name__}: {describe_validation_error(err)}") from None
