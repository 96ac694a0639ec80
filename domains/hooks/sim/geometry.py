"""Hook geometry, the workspace constants and the task table.

Hooks are rigid composites of boxes with a square 0.014 m x 0.014 m cross-section, on free
joints (the authors' MJCF; docs/reference.md, *Hook geometry*). Sizes are MuJoCo box half-sizes in metres,
masses in kilograms, positions in the hook's body frame (the frame of its free joint):

* ``C``: a back bar along x with two arms rising along +z at its ends.
* ``C+``: the C with longer arms and inward end bars on top (a nearly closed loop).
* ``S``: a centre bar, two vertical bars (one up at +x, one down at -x) and two end bars.

Keypoints are the points the RL state reports per hook (centre first).

This module owns every geometric constant of the domain; the scene, the gripper and the
measurements import them from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from domains.hooks.errors import UnknownTaskError

__all__ = [
    "GRIPPER_GROUP",
    "HOOK_BAR_HALF_WIDTH",
    "HOOK_GROUP",
    "HOOK_TYPES",
    "PLATE_HALF_SIZE",
    "PLATE_HALF_THICKNESS",
    "PLATE_TOP_Z",
    "TABLE_HALF_SIZE",
    "TASKS",
    "WORKSPACE_HALF_SIZE",
    "WORLD_GROUP",
    "Box",
    "HookType",
    "TaskSpec",
    "get_task",
    "hook_boxes",
    "hook_keypoint_names",
    "hook_keypoints",
    "hook_mass",
]

HookType = Literal["C", "C+", "S"]
HOOK_TYPES: tuple[HookType, ...] = get_args(HookType)

HOOK_BAR_HALF_WIDTH = 0.007
"""Half of the bars' square cross-section side (m): every bar is 0.014 m thick."""

PLATE_HALF_SIZE = 0.15
"""Half side of the square work plate (m): the plate is 0.3 m x 0.3 m."""
WORKSPACE_HALF_SIZE = PLATE_HALF_SIZE
"""The gripper tip leaving ``|x|, |y| < WORKSPACE_HALF_SIZE`` ends an episode."""
PLATE_HALF_THICKNESS = 0.005
"""Half thickness of the plate (m)."""
PLATE_TOP_Z = 0.0
"""World height of the plate's top surface, the work surface (m). Heights above the plate
are world z."""
TABLE_HALF_SIZE = (0.4, 0.4, 0.2)
"""Half-size of the table box under the plate (m)."""

WORLD_GROUP = 0
"""Geom group of the table and the plate."""
HOOK_GROUP = 1
"""Geom group of the hooks' bars."""
GRIPPER_GROUP = 2
"""Geom group of the gripper (the top camera hides it)."""

_W = HOOK_BAR_HALF_WIDTH


@dataclass(frozen=True)
class Box:
    """One box of a hook composite: centre ``pos`` (3,) and ``half_size`` (3,) in the hook's
    body frame (m), ``mass`` (kg)."""

    pos: tuple[float, float, float]
    half_size: tuple[float, float, float]
    mass: float


_BOXES: dict[str, tuple[Box, ...]] = {
    "C": (
        Box((0.0, 0.0, 0.0), (0.05, _W, _W), 0.02),  # back bar
        Box((0.043, 0.0, 0.018), (_W, _W, 0.025), 0.01),  # left arm (+x)
        Box((-0.043, 0.0, 0.018), (_W, _W, 0.025), 0.01),  # right arm (-x)
    ),
    "C+": (
        Box((0.0, 0.0, 0.0), (0.05, _W, _W), 0.02),
        Box((0.043, 0.0, 0.023), (_W, _W, 0.03), 0.01),
        Box((-0.043, 0.0, 0.023), (_W, _W, 0.03), 0.01),
        Box((0.035, 0.0, 0.046), (0.015, _W, _W), 0.01),  # left end bar, pointing inward
        Box((-0.035, 0.0, 0.046), (0.015, _W, _W), 0.01),
    ),
    "S": (
        Box((0.0, 0.0, 0.0), (0.025, _W, _W), 0.02),  # centre bar
        Box((0.018, 0.0, 0.032), (_W, _W, 0.025), 0.01),  # upper vertical bar
        Box((-0.018, 0.0, -0.032), (_W, _W, 0.025), 0.01),  # lower vertical bar
        Box((0.0, 0.0, 0.064), (0.025, _W, _W), 0.01),  # upper end bar
        Box((0.0, 0.0, -0.064), (0.025, _W, _W), 0.01),  # lower end bar
    ),
}

_KEYPOINTS: dict[str, tuple[tuple[str, tuple[float, float, float]], ...]] = {
    "C": (
        ("centre", (0.0, 0.0, 0.0)),
        ("left", (0.036, 0.0, 0.018)),
        ("right", (-0.036, 0.0, 0.018)),
    ),
    "C+": (
        ("centre", (0.0, 0.0, 0.0)),
        ("left", (0.036, 0.0, 0.023)),
        ("right", (-0.036, 0.0, 0.023)),
        ("left_end", (0.02, 0.0, 0.046)),
        ("right_end", (-0.02, 0.0, 0.046)),
    ),
    "S": (
        ("centre", (0.0, 0.0, 0.0)),
        ("left", (0.011, 0.0, 0.032)),
        ("left_end", (0.0, 0.0, 0.057)),
        ("right", (-0.011, 0.0, -0.032)),
        ("right_end", (0.0, 0.0, -0.057)),
    ),
}


def _check_hook_type(hook_type: str) -> None:
    if hook_type not in _BOXES:
        raise UnknownTaskError(
            f"unknown hook type {hook_type!r}; expected one of {', '.join(map(repr, HOOK_TYPES))}"
        )


def hook_boxes(hook_type: HookType) -> tuple[Box, ...]:
    """The boxes of one hook, body frame; the first box contains the body origin."""
    _check_hook_type(hook_type)
    return _BOXES[hook_type]


def hook_keypoints(hook_type: HookType) -> np.ndarray:
    """Keypoints of one hook in its body frame, centre first: (k, 3) float64."""
    _check_hook_type(hook_type)
    return np.array([p for _, p in _KEYPOINTS[hook_type]], dtype=np.float64)  # (k, 3)


def hook_keypoint_names(hook_type: HookType) -> tuple[str, ...]:
    """Names of :func:`hook_keypoints`' rows (``"centre"``, ``"left"``, ...)."""
    _check_hook_type(hook_type)
    return tuple(name for name, _ in _KEYPOINTS[hook_type])


def hook_mass(hook_type: HookType) -> float:
    """Total mass of one hook (kg)."""
    return float(sum(b.mass for b in hook_boxes(hook_type)))


@dataclass(frozen=True)
class TaskSpec:
    """A task: its name and the type of each hook (all hooks of a task share a type)."""

    name: str
    hook_types: tuple[HookType, ...]

    @property
    def n_hooks(self) -> int:
        return len(self.hook_types)


TASKS: dict[str, TaskSpec] = {
    "2C": TaskSpec("2C", ("C",) * 2),
    "3C": TaskSpec("3C", ("C",) * 3),
    "4C": TaskSpec("4C", ("C",) * 4),
    "3C+": TaskSpec("3C+", ("C+",) * 3),
    "3S": TaskSpec("3S", ("S",) * 3),
}


def get_task(name: str | TaskSpec) -> TaskSpec:
    """The :class:`TaskSpec` called ``name`` (a TaskSpec passes through unchanged)."""
    if isinstance(name, TaskSpec):
        for hook_type in name.hook_types:
            _check_hook_type(hook_type)
        return name
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise UnknownTaskError(
            f"unknown task {name!r}; expected one of {', '.join(map(repr, TASKS))}"
        ) from None
