"""A tiny deterministic MDP with known optimal values, for the DQN tests (imports no torch, so
the spawned workers of a vector env start quickly)."""

from __future__ import annotations

import gymnasium
import numpy as np


class Chain(gymnasium.Env):
    """A 5-state chain: start in state 0; action 1 moves right, action 0 moves left (or stays
    at 0); reaching state 4 pays +1 and terminates; every other step pays 0; at most 20 steps.
    With gamma 0.9 the optimal values are Q*(s, right) = 0.9^(3 - s) and
    Q*(s, left) = 0.9 Q*(max(s - 1, 0), right)."""

    N = 5

    def __init__(self) -> None:
        self.observation_space = gymnasium.spaces.Box(0.0, 1.0, (self.N,), np.float32)
        self.action_space = gymnasium.spaces.Discrete(2)
        self.s = 0
        self.t = 0

    def _obs(self) -> np.ndarray:
        o = np.zeros(self.N, np.float32)
        o[self.s] = 1.0
        return o

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.t = 0, 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        self.s = min(self.s + 1, self.N - 1) if int(action) == 1 else max(self.s - 1, 0)
        done = self.s == self.N - 1
        return self._obs(), 1.0 if done else 0.0, done, self.t >= 20 and not done, {"at_goal": done}
