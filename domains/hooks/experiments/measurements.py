"""The three measurements of the hook pipeline (paper section 4.3), as core ``Measurement``s.

Outcomes per episode are defined in :mod:`domains.hooks.experiments.rollouts`.
"""

from __future__ import annotations

import math
from types import MappingProxyType

import numpy as np

from affordance import Measurement
from affordance.measurements import measurement_index

__all__ = ["HOOK_MEASUREMENTS", "MEASUREMENT_INDEX", "hook_column"]

HOOK_MEASUREMENTS: tuple[Measurement, ...] = (
    Measurement(name="success", kind="probability",
                description="the grasped hook is lifted alone (only gripper contacts) at the end"),
    Measurement(name="drop", kind="probability",
                description="the hook dropped during the episode or is not held after the lift"),
    Measurement(name="ngom", kind="value", bounds=(0.0, math.inf), unit="m",
                description="sum over motions of the mean centre translation of the other hooks"),
)
"""y1 = P(success), y2 = P(drop), y3 = NGOM (translation, m): the paper's three measurements."""

MEASUREMENT_INDEX = MappingProxyType({m.name: measurement_index(HOOK_MEASUREMENTS, m.name) for m in HOOK_MEASUREMENTS})
"""Column of each hook measurement in an outcome array ``(n, 3)`` (a rollout's ``Y``, a labels
file's ``Y``): ``Y[:, MEASUREMENT_INDEX["success"]]`` rather than ``Y[:, 0]``."""


def hook_column(Y: np.ndarray, name: str) -> np.ndarray:
    """Column ``name`` (``success``, ``drop`` or ``ngom``) of an outcome array ``Y`` of shape
    ``(n, 3)`` in :data:`HOOK_MEASUREMENTS` order; an unknown name raises
    :class:`~affordance.errors.UnknownMeasurementError` listing the three."""
    return np.asarray(Y)[:, measurement_index(HOOK_MEASUREMENTS, name)]
