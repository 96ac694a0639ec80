"""The paper's grasp-filtering strategies I-IV as intent presets (section 4.3, epsilon = 0).

With measurements y1 = P(success), y2 = P(drop), y3 = NGOM (normalised movement of the
other objects) and desired values y+:

- I:   accept if y1_hat >= y1+            -> ``AtLeast(success, y1+)``
- II:  accept if y2_hat <= y2+            -> ``AtMost(drop, y2+)``
- III: accept if y3_hat <= y3+            -> ``AtMost(ngom, y3+)``
- IV:  I and III                          -> ``AllOf([AtLeast(success, y1+), AtMost(ngom, y3+)])``

``PAPER_INTENTS`` maps the paper's case labels ("I:0.8", ..., "IV:0.9-0.1") to the intents
evaluated in its section 5.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from affordance.intents.base import Intent
from affordance.intents.compose import AllOf
from affordance.intents.sets import AtLeast, AtMost

__all__ = [
    "PAPER_INTENTS",
    "PAPER_THRESHOLDS",
    "strategy_I",
    "strategy_II",
    "strategy_III",
    "strategy_IV",
]


def strategy_I(t: float, success: str = "success") -> AtLeast:
    """Strategy I: accept when the predicted success probability is at least ``t``."""
    return AtLeast(success, t)


def strategy_II(t: float, drop: str = "drop") -> AtMost:
    """Strategy II: accept when the predicted drop probability is at most ``t``."""
    return AtMost(drop, t)


def strategy_III(t: float, ngom: str = "ngom") -> AtMost:
    """Strategy III: accept when the predicted movement of the other objects is at most ``t``."""
    return AtMost(ngom, t)


def strategy_IV(t1: float, t3: float, success: str = "success", ngom: str = "ngom") -> AllOf:
    """Strategy IV: strategies I (threshold ``t1``) and III (threshold ``t3``) together."""
    return AllOf([strategy_I(t1, success), strategy_III(t3, ngom)])


PAPER_THRESHOLDS: Mapping[str, tuple[float | tuple[float, float], ...]] = MappingProxyType(
    {
        "I": (0.8, 0.9, 0.95, 0.98),
        "II": (0.1, 0.2, 0.3),
        "III": (0.1, 0.2, 0.3),
        "IV": ((0.8, 0.2), (0.8, 0.1), (0.9, 0.2), (0.9, 0.1)),
    }
)
"""The desired values the paper evaluates for each strategy (section 5)."""


def _paper_intents() -> dict[str, Intent]:
    out: dict[str, Intent] = {}
    for t in (0.8, 0.9, 0.95, 0.98):
        out[f"I:{t:g}"] = strategy_I(t)
    for t in (0.1, 0.2, 0.3):
        out[f"II:{t:g}"] = strategy_II(t)
    for t in (0.1, 0.2, 0.3):
        out[f"III:{t:g}"] = strategy_III(t)
    for t1, t3 in ((0.8, 0.2), (0.8, 0.1), (0.9, 0.2), (0.9, 0.1)):
        out[f"IV:{t1:g}-{t3:g}"] = strategy_IV(t1, t3)
    return out


PAPER_INTENTS: Mapping[str, Intent] = MappingProxyType(_paper_intents())
"""Case label (as in the paper's tables, without the "CM-" prefix) -> intent; 14 cases."""
