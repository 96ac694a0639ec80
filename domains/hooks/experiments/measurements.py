"""The three measurements of the hook pipeline (paper section 4.3), as core ``Measurement``s.

Outcomes per episode are defined in :mod:`domains.hooks.experiments.rollouts`.
"""

from __future__ import annotations

import math

from affordance import Measurement

__all__ = ["HOOK_MEASUREMENTS"]

HOOK_MEASUREMENTS: tuple[Measurement, ...] = (
    Measurement(name="success", kind="probability",
                description="the grasped hook is lifted alone (only gripper contacts) at the end"),
    Measurement(name="drop", kind="probability",
                description="the hook dropped during the episode or is not held after the lift"),
    Measurement(name="ngom", kind="value", bounds=(0.0, math.inf), unit="m",
                description="sum over motions of the mean centre translation of the other hooks"),
)
"""y1 = P(success), y2 = P(drop), y3 = NGOM (translation, m): the paper's three measurements."""
