"""The paper's grasp-filtering strategies I-IV as intent presets (section 4.3, epsilon = 0).

With measurements y1 = P(success), y2 = P(drop), y3 = NGOM (normalised movement of the
other objects) and desired values y+:

- I:   accept if y1_hat >= y1+            -> ``AtLeast(success, y1+)``
- II:  accept if y2_hat <= y2+            -> ``AtMost(drop, y2+)``
- III: accept if y3_hat <= y3+            -> ``AtMost(ngom, y3+)``
- IV:  I and III                          -> ``AllOf([AtLeast(success, y1+), AtMost(ngom, y3+)])``

``PAPER_INTENTS`` maps the paper's case labels ("I:0.8", ..., "IV:0.9-0.1") to the intents
evaluated in its section 5. The label grammar is ``"<strategy>:<t>"`` for I-III and
``"IV:<t1>-<t3>"`` for IV (thresholds written with ``%g``); :func:`strategy_label` writes a
label, :func:`parse_strategy_label` reads one at any threshold ("I:0.5" is strategy I at 0.5).
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from affordance.errors import InvalidIntentError
from affordance.intents.base import Intent
from affordance.intents.compose import AllOf
from affordance.intents.sets import AtLeast, AtMost

__all__ = [
    "PAPER_INTENTS",
    "PAPER_THRESHOLDS",
    "parse_strategy_label",
    "strategy_I",
    "strategy_II",
    "strategy_III",
    "strategy_IV",
    "strategy_label",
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


_STRATEGIES = {"I": strategy_I, "II": strategy_II, "III": strategy_III}


def strategy_label(strategy: str, threshold: float | tuple[float, float]) -> str:
    """The case label of ``strategy`` ("I" .. "IV") at ``threshold`` (a pair ``(t1, t3)`` for
    IV): ``strategy_label("IV", (0.8, 0.2)) == "IV:0.8-0.2"``."""
    if strategy == "IV":
        if not (isinstance(threshold, tuple) and len(threshold) == 2):
            raise InvalidIntentError(f"strategy IV takes a threshold pair (t1, t3), got {threshold!r}")
        return f"IV:{float(threshold[0]):g}-{float(threshold[1]):g}"
    if strategy not in _STRATEGIES or isinstance(threshold, tuple):
        raise InvalidIntentError(
            f"expected strategy 'I', 'II' or 'III' with one threshold, or 'IV' with two; "
            f"got {strategy!r} with {threshold!r}")
    return f"{strategy}:{float(threshold):g}"


def parse_strategy_label(label: str) -> Intent:
    """The intent of a case label: ``"I:t"``, ``"II:t"``, ``"III:t"`` or ``"IV:t1-t3"`` at any
    threshold (the paper's are :data:`PAPER_INTENTS`). Measurement names are the defaults
    ("success", "drop", "ngom"); check them against a predictor with
    ``intent.check_measurements``.

    Raises:
        InvalidIntentError: the label does not follow the grammar.
    """
    if not isinstance(label, str):
        raise InvalidIntentError(f"a strategy label is a string, got {type(label).__name__}")
    strategy, sep, value = label.partition(":")
    try:
        if not sep:
            raise ValueError("no ':'")
        if strategy == "IV":
            t1, t3 = (float(v) for v in value.split("-"))
            return strategy_IV(t1, t3)
        return _STRATEGIES[strategy](float(value))
    except (KeyError, ValueError) as err:
        if isinstance(err, InvalidIntentError):
            raise
        raise InvalidIntentError(
            f"strategy label {label!r} is not 'I:t', 'II:t', 'III:t' or 'IV:t1-t3' "
            f"(e.g. 'I:0.8', 'IV:0.8-0.2')") from None


def _paper_intents() -> dict[str, Intent]:
    labels = [strategy_label(s, t) for s, ts in PAPER_THRESHOLDS.items() for t in ts]
    return {label: parse_strategy_label(label) for label in labels}


PAPER_INTENTS: Mapping[str, Intent] = MappingProxyType(_paper_intents())
"""Case label (as in the paper's tables, without the "CM-" prefix) -> intent; 14 cases."""
