"""A picklable toy simulator for the labelling tests: a noisy coin whose bias is the state plus
the action, and a slow variant a test can kill mid-job. Module-level so spawned workers import it."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from affordance import Measurement

COIN_MEASUREMENTS = [Measurement(name="success", kind="probability"),
                     Measurement(name="steps", kind="value", bounds=(0.0, 100.0))]


class CoinSimulator:
    """State p in [0, 1], action a: each policy step flips a coin of bias clip(p + a); the episode
    ends at the first head or after 5 steps. ``success``: a head came; ``steps``: steps taken."""

    def __init__(self, delay: float = 0.0) -> None:
        self.delay = delay

    def reset_to(self, state: Any, rng: np.random.Generator) -> Any:
        self.p, self.rng, self.t, self.head = float(state), rng, 0, False
        return self.p

    def step(self, action: Any) -> tuple[Any, bool]:
        if self.delay:
            time.sleep(self.delay)
        bias = min(1.0, max(0.0, self.p + float(action)))
        self.head = bool(self.rng.random() < bias)
        self.t += 1
        return self.p, self.head or self.t >= 5

    def measure(self) -> dict[str, float]:
        return {"success": float(self.head), "steps": float(self.t)}


def make_coin(delay: float = 0.0) -> CoinSimulator:
    return CoinSimulator(delay)


def zero_policy(obs: Any, rng: np.random.Generator) -> float:
    return 0.0


def featurize(state: Any, action: Any) -> list[float]:
    return [float(state), float(action)]
