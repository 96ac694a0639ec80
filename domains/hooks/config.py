"""The base of every configuration of the hook domain.

Every config (physics, scene, gripper, motions, grasps, stability, collection, runs) is a
frozen pydantic model with ``extra="forbid"``, so a typo is an error and a configuration can be
written next to every result as JSON (``model_dump_json``).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from domains.hooks.errors import InvalidConfigError

__all__ = ["FrozenConfig"]


class FrozenConfig(BaseModel):
    """Base of every domain config: frozen, ``extra="forbid"``, JSON round-trips through
    ``model_dump_json``; a bad value raises :class:`InvalidConfigError` naming the model."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as err:
            raise InvalidConfigError(f"invalid {type(self).__name__}: {err}") from err
