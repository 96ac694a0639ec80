"""Baseline policies: the pi_hat whose consequences a measurement describes.

A measurement y^pi_hat(s, a) is the consequence of taking action a in state s and then
following the baseline policy pi_hat (paper, Definition 1). Any object with a ``name`` and an
``act(observation, rng)`` method is a baseline policy; the random generator is passed in, so
a policy never reads global randomness and a rollout is reproducible from its seed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from affordance.errors import InvalidInputError

__all__ = ["BaselinePolicy", "CallablePolicy", "RandomPolicy"]


@runtime_checkable
class BaselinePolicy(Protocol):
    """``act(observation, rng) -> action``; ``name`` is recorded in dataset metadata."""

    @property
    def name(self) -> str: ...

    def act(self, observation: Any, rng: np.random.Generator) -> Any: ...


class RandomPolicy:
    """Uniformly random actions, drawn from the generator passed to :meth:`act`.

    Args:
        actions: one of
            - an ``int`` n: actions are the integers ``0 .. n-1``;
            - a space with ``seed(int)`` and ``sample()`` (a gymnasium space): it is reseeded
              from ``rng`` before each draw, so the draw depends only on ``rng``;
            - a callable ``sampler(rng) -> action``.
        name: recorded in dataset metadata.
    """

    def __init__(self, actions: int | Any | Callable[[np.random.Generator], Any], name: str = "random") -> None:
        if isinstance(actions, bool) or (isinstance(actions, int | np.integer) and int(actions) < 1):
            raise InvalidInputError(f"RandomPolicy needs n_actions >= 1, got {actions!r}")
        is_space = callable(getattr(actions, "sample", None)) and callable(getattr(actions, "seed", None))
        if not (isinstance(actions, int | np.integer) or is_space or callable(actions)):
            raise InvalidInputError(
                "RandomPolicy(actions) expects an int number of actions, a space with "
                f"seed()/sample(), or a callable sampler(rng); got {type(actions).__name__}"
            )
        self._actions = actions
        self._is_space = is_space
        self._name = str(name)

    @property
    def name(self) -> str:
        return self._name

    def act(self, observation: Any, rng: np.random.Generator) -> Any:
        a: Any = self._actions
        if isinstance(a, int | np.integer):
            return int(rng.integers(int(a)))
        if self._is_space:
            a.seed(int(rng.integers(0, 2**63 - 1)))
            return a.sample()
        return a(rng)

    def __repr__(self) -> str:
        return f"RandomPolicy({self._actions!r}, name={self._name!r})"


class CallablePolicy:
    """Wrap ``fn(observation, rng) -> action`` as a named baseline policy (e.g. a trained agent)."""

    def __init__(self, fn: Callable[[Any, np.random.Generator], Any], name: str) -> None:
        if not callable(fn):
            raise InvalidInputError(f"CallablePolicy needs a callable, got {type(fn).__name__}")
        if not isinstance(name, str) or not name:
            raise InvalidInputError(f"CallablePolicy needs a non-empty name, got {name!r}")
        self._fn = fn
        self._name = name

    @property
    def name(self) -> str:
        return self._name

    def act(self, observation: Any, rng: np.random.Generator) -> Any:
        return self._fn(observation, rng)

    def __repr__(self) -> str:
        return f"CallablePolicy({self._fn!r}, name={self._name!r})"
