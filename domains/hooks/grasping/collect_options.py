"""The collection options a user picks, defined once: :class:`~domains.hooks.grasping.collect.
CollectConfig` (``gam collect``) and the run config's collect section (``gam run``) both derive
from :class:`CollectOptions`, and the CLI reads its flags' defaults and help from these fields.

Light to import (no MuJoCo), so ``gam --help`` stays fast.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from domains.hooks.config import FrozenConfig

__all__ = ["CollectOptions"]


class CollectOptions(FrozenConfig):
    """How scenes are grouped and how many grasps of each are tested."""

    scenes_per_shard: int = Field(8, ge=1, description="scenes per shard (the unit of work and of resuming)")
    grasps_per_scene: int = Field(6, ge=1, description="generator's top-k candidates per scene")
    camera_backend: Literal["auto", "gl", "raycast"] = Field(
        "raycast",
        description="depth rendering: raycast (no OpenGL needed, identical everywhere), gl or auto",
    )
