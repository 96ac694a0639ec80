"""Baseline policies: the pi_hat whose consequences a measurement describes.

A measurement y^pi_hat(s, a) is the consequence of taking action a in state s and then
following the baseline policy pi_hat (paper, Definition 1). Any object with a ``name`` and an
``act(observation, rng)`` method is a baseline policy; the random generator is passed in, so
a policy never reads global randomness and a rollout is reproducible from its seed.

A policy declares ``deterministic = True`` when ``act`` never reads the generator (a greedy
agent, a scripted motion): with deterministic physics one rollout then gives the exact label and
repeating an episode repeats its outcome, so callers may roll it out once
(:func:`is_deterministic` reads the declaration). A policy that declares nothing counts as
stochastic, the safe reading.

A policy with memory within an episode (an open-loop sequence of actions, a recurrent agent)
may define ``start_episode()``: :func:`affordance.rollouts.run_episode`, through which every
rollout of the core runs, calls it once per episode, after the action and before the policy's
first ``act``, so the policy can forget the previous episode (which may have ended early).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from affordance.errors import InvalidInputError

__all__ = ["BaselinePolicy", "CallablePolicy", "RandomPolicy", "is_deterministic"]


@runtime_checkable
class BaselinePolicy(Protocol):
    """``act(observation, rng) -> action``; ``name`` is recorded in dataset metadata.

    A policy may also have a ``deterministic`` attribute (bool; see the module docstring and
    :func:`is_deterministic`). It is not part of the ``isinstance`` check, so a policy written
    before it existed is still a baseline policy (and counts as stochastic).
    """

    @property
    def name(self) -> str: ...

    def act(self, observation: Any, rng: np.random.Generator) -> Any: ...


def is_deterministic(policy: Any) -> bool:
    """Whether ``policy`` declares that ``act`` reads no randomness (``policy.deterministic``);
    False when it declares nothing. Raises InvalidInputError for a declaration that is not a bool."""
    value = getattr(policy, "deterministic", False)
    if not isinstance(value, bool | np.bool_):
        name = getattr(policy, "name", type(policy).__name__)
        raise InvalidInputError(f"policy {name!r} declares deterministic={value!r}; expected True or False")
    return bool(value)


class RandomPolicy:
    """Uniformly random actions, drawn from the generator passed to :meth:`act`.

    ``deterministic`` is False: every action is a draw.

    Args:
        actions: one of
            - an ``int`` n: actions are the integers ``0 .. n-1``;
            - a space with ``seed(int)`` and ``sample()`` (a gymnasium space): it is reseeded
              from ``rng`` before each draw, so the draw depends only on ``rng``;
            - a callable ``sampler(rng) -> action``.
        name: recorded in dataset metadata.
    """

    deterministic = False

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
    """Wrap ``fn(observation, rng) -> action`` as a named baseline policy (e.g. a trained agent).

    ``deterministic``: declare True when ``fn`` never reads ``rng`` (a greedy agent); the
    default False is always safe.
    """

    def __init__(self, fn: Callable[[Any, np.random.Generator], Any], name: str, deterministic: bool = False) -> None:
        if not callable(fn):
            raise InvalidInputError(f"CallablePolicy needs a callable, got {type(fn).__name__}")
        if not isinstance(name, str) or not name:
            raise InvalidInputError(f"CallablePolicy needs a non-empty name, got {name!r}")
        if not isinstance(deterministic, bool | np.bool_):
            raise InvalidInputError(f"CallablePolicy deterministic must be True or False, got {deterministic!r}")
        self._fn = fn
        self._name = name
        self._deterministic = bool(deterministic)

    @property
    def deterministic(self) -> bool:
        return self._deterministic

    @property
    def name(self) -> str:
        return self._name

    def act(self, observation: Any, rng: np.random.Generator) -> Any:
        return self._fn(observation, rng)

    def __repr__(self) -> str:
        return f"CallablePolicy({self._fn!r}, name={self._name!r}, deterministic={self._deterministic})"
