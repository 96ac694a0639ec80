"""gam's core: general affordances over arbitrary measurements (domain-free).

An agent in state s considers an action a. A :class:`Measurement` names a consequence y(s, a)
of taking a and then following a baseline policy pi_hat. A general intent
(:mod:`affordance.intents`) names the desired values Y+; it is satisfied when a distance
d(Y+, y_hat(s, a)) <= epsilon. Fit a predictor of y from rollouts
(:func:`estimate_consequences` -> :class:`AffordanceDataset` -> :class:`MLPAffordancePredictor`
or :class:`GradientBoostingAffordancePredictor`)
and filter candidate actions by the intent (:class:`affordance.filters.IntentFilter`).
"""

from typing import TYPE_CHECKING

from affordance.consequences import RolloutSimulator, estimate_consequences
from affordance.data import AffordanceDataset
from affordance.errors import AffordanceError
from affordance.measurements import Measurement
from affordance.policies import BaselinePolicy, CallablePolicy, RandomPolicy
from affordance.predictors import AffordancePredictor, DistributionalPredictor, load_predictor

__all__ = [
    "AffordanceDataset",
    "AffordanceError",
    "AffordancePredictor",
    "BaselinePolicy",
    "CallablePolicy",
    "ConvAffordancePredictor",
    "DistributionalPredictor",
    "EnsembleAffordancePredictor",
    "GradientBoostingAffordancePredictor",
    "MLPAffordancePredictor",
    "Measurement",
    "RandomPolicy",
    "RolloutSimulator",
    "estimate_consequences",
    "load_predictor",
]
__version__ = "0.1.0"

if TYPE_CHECKING:
    from affordance.boosting import GradientBoostingAffordancePredictor
    from affordance.conv import ConvAffordancePredictor
    from affordance.ensemble import EnsembleAffordancePredictor
    from affordance.mlp import MLPAffordancePredictor

# The concrete predictors (torch, scikit-learn's boosting) load on first use, so
# `import affordance.intents` stays light.
_LAZY = {
    "MLPAffordancePredictor": "affordance.mlp",
    "ConvAffordancePredictor": "affordance.conv",
    "EnsembleAffordancePredictor": "affordance.ensemble",
    "GradientBoostingAffordancePredictor": "affordance.boosting",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'affordance' has no attribute {name!r}")
