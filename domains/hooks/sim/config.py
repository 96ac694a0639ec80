"""Configuration of the hook simulator: physics options and scene layout.

Both are :class:`~domains.hooks.config.FrozenConfig` models (frozen, ``extra="forbid"``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from domains.hooks.config import FrozenConfig

__all__ = ["MAX_TIMESTEP", "PhysicsConfig", "SceneConfig"]

MAX_TIMESTEP = 0.004
"""Largest supported physics timestep (s). Measured on this scene: 0.004 s keeps scripted
grasps working, 0.005 s breaks every one of them (docs/reference.md, *Physics*)."""


class PhysicsConfig(FrozenConfig):
    """MuJoCo options of the hook scene.

    ``hook_solref = (timeconst, dampratio)``: hooks use stiff contacts (time constant twice the
    timestep) because MuJoCo's default 0.02 s lets the 14 mm bars sink 4-10 mm into each other
    during a drop. ``sleep`` enables MuJoCo's island sleeping (``<flag sleep="enable"/>``,
    ``mjENBL_SLEEP``): bodies at rest stop being integrated until touched.
    """

    timestep: float = Field(default=0.002, description="physics timestep (s)")
    integrator: Literal["Euler", "RK4", "implicit", "implicitfast"] = "Euler"
    cone: Literal["pyramidal", "elliptic"] = "elliptic"
    impratio: float = Field(default=10.0, gt=0.0)
    solver: Literal["PGS", "CG", "Newton"] = "Newton"
    iterations: int = Field(default=100, ge=1)
    ls_iterations: int = Field(default=50, ge=1)
    tolerance: float = Field(default=1e-8, ge=0.0)
    sleep: bool = True
    sleep_tolerance: float = Field(default=1e-3, gt=0.0, description="MuJoCo sleep velocity tolerance (its default)")
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    hook_solref: tuple[float, float] = (0.004, 1.0)
    hook_solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    hook_joint_damping: float = Field(default=0.01, ge=0.0, description="free-joint damping (N s/m)")

    @field_validator("timestep")
    @classmethod
    def _timestep_supported(cls, value: float) -> float:
        if not 0.0 < value <= MAX_TIMESTEP:
            raise ValueError(
                f"timestep must be in (0, {MAX_TIMESTEP}] s, got {value}: at 0.005 s every "
                "scripted grasp of this scene failed"
            )
        return value

    @field_validator("hook_solref")
    @classmethod
    def _solref_positive(cls, value: tuple[float, float]) -> tuple[float, float]:
        if value[0] <= 0.0 or value[1] <= 0.0:
            raise ValueError(f"hook_solref must be (timeconst > 0, dampratio > 0), got {value}")
        return value


class SceneConfig(FrozenConfig):
    """Layout of the scene around the plate: cameras and lights.

    The top camera sits ``camera_height`` above the plate centre, looking straight down;
    at 0.6 m with ``fovy`` 30 deg and 240 rows a pixel covers about 1.3 mm of the plate.
    """

    camera_width: int = Field(default=320, ge=8, le=4096)
    camera_height_px: int = Field(default=240, ge=8, le=4096)
    camera_height: float = Field(default=0.6, gt=0.1, le=3.0, description="top camera above the plate (m)")
    fovy: float = Field(default=30.0, gt=1.0, lt=170.0, description="vertical field of view (deg)")
    side_camera_distance: float = Field(default=0.35, gt=0.05, description="side camera to plate centre (m)")
    side_camera_elevation: float = Field(default=35.0, ge=0.0, le=89.0, description="degrees above the plate")
    hook_rgba: tuple[tuple[float, float, float, float], ...] = (
        (0.85, 0.35, 0.2, 1.0),
        (0.2, 0.45, 0.85, 1.0),
        (0.3, 0.7, 0.3, 1.0),
        (0.85, 0.75, 0.2, 1.0),
    )
