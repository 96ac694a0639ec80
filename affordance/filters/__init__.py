"""Filters over candidate actions: the ``Filter`` protocol, ``IntentFilter`` (the paper's MAGF
in general form), selection over a candidate stream, and the paper's strategies I-IV.

>>> from affordance.filters import PAPER_INTENTS
>>> PAPER_INTENTS["IV:0.8-0.2"].measurement_names
('success', 'ngom')
"""

from affordance.filters.base import Filter, validate_features
from affordance.filters.intent_filter import IntentFilter
from affordance.filters.selection import Selection, Sense, best_ranked, first_accepted, pareto_front
from affordance.filters.strategies import (
    PAPER_INTENTS,
    PAPER_THRESHOLDS,
    parse_strategy_label,
    strategy_I,
    strategy_II,
    strategy_III,
    strategy_IV,
    strategy_label,
)

__all__ = [
    "PAPER_INTENTS",
    "PAPER_THRESHOLDS",
    "Filter",
    "IntentFilter",
    "Selection",
    "Sense",
    "best_ranked",
    "first_accepted",
    "pareto_front",
    "parse_strategy_label",
    "strategy_I",
    "strategy_II",
    "strategy_III",
    "strategy_IV",
    "strategy_label",
    "validate_features",
]
