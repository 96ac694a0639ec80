"""General intents (desired sets of measurement values) and how to tell they are satisfied.

>>> from affordance.intents import AtLeast, AtMost, AllOf
>>> intent = AllOf([AtLeast("success", 0.8), AtMost("ngom", 0.2)])  # the paper's strategy IV
>>> intent.measurement_names
('success', 'ngom')
"""

from affordance.intents.base import Box, Intent, Interval, check_epsilon, intent_type, intent_types
from affordance.intents.compose import AllOf, AnyIntent, AnyOf, intent_from_dict, intent_from_json
from affordance.intents.distribution import MatchesDistribution
from affordance.intents.metrics import (
    Metric,
    SetDistance,
    TotalVariation,
    ViolationProbability,
    Wasserstein1,
    metric_from_dict,
)
from affordance.intents.relative import NearBest, RelativeIntent, TopK
from affordance.intents.sets import AtLeast, AtMost, SingleMeasurementIntent, Within

__all__ = [
    "AllOf",
    "AnyIntent",
    "AnyOf",
    "AtLeast",
    "AtMost",
    "Box",
    "Intent",
    "Interval",
    "MatchesDistribution",
    "Metric",
    "NearBest",
    "RelativeIntent",
    "SetDistance",
    "SingleMeasurementIntent",
    "TopK",
    "TotalVariation",
    "ViolationProbability",
    "Wasserstein1",
    "Within",
    "check_epsilon",
    "intent_from_dict",
    "intent_from_json",
    "intent_type",
    "intent_types",
    "metric_from_dict",
]
