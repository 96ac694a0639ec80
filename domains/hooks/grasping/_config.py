"""Base of the grasping package's configuration models: frozen, ``extra="forbid"``, and
raising :class:`~domains.hooks.sim.errors.InvalidConfigError` (a ``ValueError``) on bad values."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from domains.hooks.sim.errors import InvalidConfigError

__all__ = ["FrozenConfig"]


class FrozenConfig(BaseModel):
    """Frozen, strict pydantic model; JSON round-trips through ``model_dump_json``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as err:
            raise InvalidConfigError(f"invalid {type(self).__name__}: {err}") from err
