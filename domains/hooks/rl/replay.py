"""``ReplayBuffer``: a fixed-capacity ring of transitions (s, a, r, s', terminated) for DQN.

Storage is preallocated lazily in chunks (a 1e6-transition buffer of 50-d float32 observations
would take 400 MB up front; one that only ever holds 1e5 takes 40 MB), so the paper's capacity
is the default without costing memory a short run never uses. Minibatches are drawn uniformly
with replacement from the filled part by the caller's ``numpy.random.Generator``.

A buffer made with ``multi_step=True`` also stores each transition's number of steps m (the
n-step returns of :mod:`domains.hooks.rl.dqn`: the target discounts its bootstrap by gamma^m);
without it every transition is one step and no such column exists.

``state_arrays()`` / ``from_state_arrays()`` give the buffer as plain arrays (the filled part,
in slot order, plus the write position), which the DQN checkpoint stores without pickle; a
buffer restored from them samples exactly what the original would.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from domains.hooks.errors import InvalidConfigError

__all__ = ["Batch", "ReplayBuffer"]

_GROW = 16_384  # slots added per growth step


class Batch(NamedTuple):
    """A minibatch: obs (B, d) float32, actions (B,) int64, rewards (B,) float32,
    next_obs (B, d) float32, terminated (B,) float32 (1.0 = no bootstrap), steps (B,) int64
    (the steps each transition spans; None for a buffer of one-step transitions)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    steps: np.ndarray | None = None


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions with ``obs_dim``-dimensional observations."""

    def __init__(self, capacity: int, obs_dim: int, multi_step: bool = False) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise InvalidConfigError(f"ReplayBuffer capacity must be an int >= 1, got {capacity!r}")
        if isinstance(obs_dim, bool) or not isinstance(obs_dim, int) or obs_dim < 1:
            raise InvalidConfigError(f"ReplayBuffer obs_dim must be an int >= 1, got {obs_dim!r}")
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.multi_step = bool(multi_step)
        self._pos = 0  # next slot to write
        self._size = 0  # filled slots
        self._alloc(0)

    def _alloc(self, n: int) -> None:
        d = self.obs_dim
        self._obs = np.zeros((n, d), np.float32)
        self._next = np.zeros((n, d), np.float32)
        self._act = np.zeros(n, np.int64)
        self._rew = np.zeros(n, np.float32)
        self._term = np.zeros(n, np.float32)
        self._steps = np.zeros(n if self.multi_step else 0, np.int64)

    def _grow(self, needed: int) -> None:
        n = min(self.capacity, max(needed, self._obs.shape[0] + _GROW))
        old: tuple[np.ndarray, ...] = (self._obs, self._next, self._act, self._rew, self._term, self._steps)
        k = old[0].shape[0]
        self._alloc(n)
        grown: tuple[np.ndarray, ...] = (self._obs, self._next, self._act, self._rew, self._term, self._steps)
        for new, o in zip(grown, old, strict=True):
            new[:k] = o

    def __len__(self) -> int:
        return self._size

    def add(self, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray, terminated: bool,
            steps: int = 1) -> None:
        """Store one transition (overwriting the oldest once full); ``steps``: the steps it
        spans (a ``multi_step`` buffer records it; any other must be given 1)."""
        if self._pos >= self._obs.shape[0]:
            self._grow(self._pos + 1)
        i = self._pos
        self._obs[i] = obs
        self._next[i] = next_obs
        self._act[i] = int(action)
        self._rew[i] = float(reward)
        self._term[i] = 1.0 if terminated else 0.0
        if self.multi_step:
            self._steps[i] = int(steps)
        elif steps != 1:
            raise InvalidConfigError(f"a one-step replay buffer cannot store a {steps}-step transition "
                                     "(make it with multi_step=True)")
        self._pos = (i + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self._size == 0:
            raise InvalidConfigError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self._size, size=batch_size)
        return Batch(self._obs[idx], self._act[idx], self._rew[idx], self._next[idx], self._term[idx],
                     self._steps[idx] if self.multi_step else None)

    def sample_into(self, out: Batch, rng: np.random.Generator) -> None:
        """:meth:`sample` of ``len(out.actions)`` transitions written into the preallocated
        arrays of ``out`` (the same draw from ``rng``, the same rows; ``out.steps`` is filled
        when this buffer is ``multi_step``): what a training loop reuses every update."""
        if self._size == 0:
            raise InvalidConfigError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self._size, size=out.actions.shape[0])
        # indices are in [0, size): "clip" never clips, and it writes into out unbuffered
        np.take(self._obs, idx, axis=0, out=out.obs, mode="clip")
        np.take(self._next, idx, axis=0, out=out.next_obs, mode="clip")
        np.take(self._act, idx, out=out.actions, mode="clip")
        np.take(self._rew, idx, out=out.rewards, mode="clip")
        np.take(self._term, idx, out=out.terminated, mode="clip")
        if self.multi_step:
            if out.steps is None:
                raise InvalidConfigError("sample_into: a multi-step buffer needs out.steps")
            np.take(self._steps, idx, out=out.steps, mode="clip")

    # -- persistence (plain arrays, no pickle) -----------------------------------------------
    def state_arrays(self) -> dict[str, np.ndarray]:
        n = self._size
        return {"obs": self._obs[:n], "next_obs": self._next[:n], "actions": self._act[:n],
                "rewards": self._rew[:n], "terminated": self._term[:n],
                **({"steps": self._steps[:n]} if self.multi_step else {}),
                "position": np.array([self._pos, self._size], np.int64)}

    @classmethod
    def from_state_arrays(cls, capacity: int, arrays: dict[str, np.ndarray]) -> ReplayBuffer:
        obs = np.asarray(arrays["obs"], np.float32)
        pos, size = (int(v) for v in np.asarray(arrays["position"]).tolist())
        if obs.ndim != 2 or size != obs.shape[0] or size > capacity or not 0 <= pos < capacity:
            raise InvalidConfigError(
                f"replay buffer arrays do not fit capacity {capacity}: {obs.shape[0]} rows, "
                f"size {size}, position {pos}")
        buf = cls(capacity, int(obs.shape[1]), multi_step="steps" in arrays)
        buf._alloc(size)
        buf._obs[:] = obs
        buf._next[:] = arrays["next_obs"]
        buf._act[:] = arrays["actions"]
        buf._rew[:] = arrays["rewards"]
        buf._term[:] = arrays["terminated"]
        if buf.multi_step:
            buf._steps[:] = arrays["steps"]
        buf._pos, buf._size = pos, size
        return buf
