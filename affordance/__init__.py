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
    "BestOfK",
    "CallablePolicy",
    "ConvAffordancePredictor",
    "DistributionalPredictor",
    "EnsembleAffordancePredictor",
    "Evaluation",
    "FirstAccepted",
    "GradientBoostingAffordancePredictor",
    "IntentFilter",
    "IntentThenBest",
    "MLPAffordancePredictor",
    "Measurement",
    "ParetoChoice",
    "Proposals",
    "RandomPolicy",
    "RolloutSimulator",
    "add_rollouts",
    "calibrate",
    "calibration_set",
    "estimate_consequences",
    "evaluate",
    "group_split",
    "label_noise",
    "load_predictor",
    "select_learner",
]
__version__ = "0.1.0"

if TYPE_CHECKING:
    from affordance.boosting import GradientBoostingAffordancePredictor
    from affordance.calibration import calibrate, calibration_set
    from affordance.conv import ConvAffordancePredictor
    from affordance.ensemble import EnsembleAffordancePredictor
    from affordance.evaluation import Evaluation, Proposals, evaluate
    from affordance.filters.intent_filter import IntentFilter
    from affordance.labelling import add_rollouts, label_noise
    from affordance.mlp import MLPAffordancePredictor
    from affordance.model_selection import select_learner
    from affordance.selection import BestOfK, FirstAccepted, IntentThenBest, ParetoChoice
    from affordance.splits import group_split

# Names loaded on first use (public name -> module), so `import affordance` and
# `import affordance.intents` stay light: the concrete predictors need torch or scikit-learn's
# boosting, the filters the intents. Each name here is also in __all__ and in dir(affordance).
_LAZY = {
    # predictors
    "MLPAffordancePredictor": "affordance.mlp",
    "ConvAffordancePredictor": "affordance.conv",
    "EnsembleAffordancePredictor": "affordance.ensemble",
    "GradientBoostingAffordancePredictor": "affordance.boosting",
    # filtering
    "IntentFilter": "affordance.filters.intent_filter",
    # splits by group and learner selection on grouped validation
    "group_split": "affordance.splits",
    "select_learner": "affordance.model_selection",
    # evaluation of a decision rule on held-out states
    "evaluate": "affordance.evaluation",
    "Evaluation": "affordance.evaluation",
    "Proposals": "affordance.evaluation",
    # decision rules and their calibration
    "FirstAccepted": "affordance.selection",
    "BestOfK": "affordance.selection",
    "IntentThenBest": "affordance.selection",
    "ParetoChoice": "affordance.selection",
    "calibrate": "affordance.calibration",
    "calibration_set": "affordance.calibration",
    # real jobs: more rollouts where labels are least certain, their noise
    "add_rollouts": "affordance.labelling",
    "label_noise": "affordance.labelling",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module 'affordance' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
