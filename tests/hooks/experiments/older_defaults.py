"""RunConfig as it was before FixedCM became a default policy: the train, label and evaluate
sections that every run folder made before then names in its ``config.json``."""

from __future__ import annotations

from typing import Any

from domains.hooks.experiments.config import RunConfig

BEFORE_FIXED_DEFAULT: dict[str, dict[str, Any]] = {
    "train": {"agents": ["CM", "HM"]},
    "label": {"policies": ["SLM", "RandomCM", "CM", "HM"], "rollouts": {"SLM": 1, "RandomCM": 1, "CM": 1, "HM": 1}},
    "evaluate": {"intents": {
        "CM": ["I:0.8", "I:0.9", "I:0.95", "I:0.98", "II:0.1", "II:0.2", "II:0.3", "III:0.1", "III:0.2", "III:0.3",
               "IV:0.8-0.2", "IV:0.8-0.1", "IV:0.9-0.2", "IV:0.9-0.1", "I:0.5"],
        "RandomCM": ["I:0.8", "IV:0.8-0.2", "I:0.5"], "SLM": ["I:0.8", "IV:0.8-0.2", "I:0.5"]}},
}


def before_fixed_default(scale: str = "default", **fields: Any) -> RunConfig:
    """The configuration of ``scale`` with ``fields`` as the code before FixedCM's default made it
    (its sections over :data:`BEFORE_FIXED_DEFAULT`; the paper scale names its agents and
    policies itself, and took the default cases)."""
    if scale == "paper":
        return RunConfig.at_scale("paper", **{"evaluate": BEFORE_FIXED_DEFAULT["evaluate"], **fields})
    return RunConfig.at_scale(scale, **{**BEFORE_FIXED_DEFAULT, **fields})
