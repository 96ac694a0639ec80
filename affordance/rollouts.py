"""One rollout: the simulator protocol, policies as callables, and one episode's outcome.

The lowest layer of consequence estimation: :mod:`affordance.consequences` (the estimate over
many rows) and :mod:`affordance.labelling` (its chunks on the executor) both run episodes
through :func:`run_episode`.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from affordance.errors import InvalidInputError, UnknownMeasurementError
from affordance.measurements import Measurement
from affordance.policies import BaselinePolicy, CallablePolicy

__all__ = ["PolicyLike", "RolloutSimulator", "as_policy", "check_extras", "check_outcome", "rollout_outcome",
           "run_episode"]

PolicyLike = BaselinePolicy | Callable[..., Any]


def _positional_arity(fn: Callable[..., Any]) -> int | None:
    """How many positional arguments ``fn`` takes at most (None: any number or unknown)."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):  # some builtins have no signature
        return None
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        return None
    return sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)


class _ObservationOnly:
    """``fn(observation)`` called as ``fn(observation, rng)``; picklable when ``fn`` is (a lambda
    here would not be, and worker processes receive the policy by pickle)."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def __call__(self, observation: Any, rng: np.random.Generator) -> Any:
        return self.fn(observation)

    def __repr__(self) -> str:
        return f"_ObservationOnly({self.fn!r})"


def as_policy(policy: PolicyLike) -> BaselinePolicy:
    """A :class:`BaselinePolicy` for ``policy``: a policy is returned as it is; a bare callable
    ``fn(observation, rng) -> action`` or ``fn(observation) -> action`` (one that takes a single
    positional argument gets no generator) is wrapped in a :class:`CallablePolicy` named after
    the function."""
    if isinstance(policy, BaselinePolicy):
        return policy
    if not callable(policy):
        raise InvalidInputError(
            f"a policy must have name and act(observation, rng), or be a callable fn(observation, rng) -> action; "
            f"got {type(policy).__name__}")
    name = str(getattr(policy, "__qualname__", None) or getattr(policy, "__name__", None) or type(policy).__name__)
    if _positional_arity(policy) == 1:
        return CallablePolicy(_ObservationOnly(policy), name=name)
    return CallablePolicy(policy, name=name)


@runtime_checkable
class RolloutSimulator(Protocol):
    """What :func:`estimate_consequences` needs from a simulator. Three methods:

    - ``reset_to(state, rng) -> observation``: restore the simulator exactly to ``state`` (a
      value the caller recorded earlier) and reseed any randomness of its own from ``rng``;
      return the observation the policy sees in that state.
    - ``step(action) -> (observation, done)``: apply one action; ``done`` is True once the
      episode is over (success, failure, time limit), after which no more actions are applied.
    - ``measure() -> Mapping[str, float]``: the outcome of the episode just finished, one
      entry per measurement name (0/1 or a probability for probability measurements, a finite
      number within bounds for value measurements). It may return more entries: those named
      in ``estimate_consequences(extras=...)`` are averaged into the dataset's extras, the
      others are ignored.
    """

    def reset_to(self, state: Any, rng: np.random.Generator) -> Any: ...

    def step(self, action: Any) -> tuple[Any, bool]: ...

    def measure(self) -> Mapping[str, float]: ...


def check_outcome(outcome: Mapping[str, Any], measurements: Sequence[Measurement], where: str) -> np.ndarray:
    if not isinstance(outcome, Mapping):
        raise InvalidInputError(f"{where}: measure() must return a mapping name -> float, got {type(outcome).__name__}")
    row = np.empty(len(measurements))  # (m,)
    for j, m in enumerate(measurements):
        if m.name not in outcome:
            raise UnknownMeasurementError(
                f"{where}: measure() returned no value for measurement {m.name!r}; it returned {sorted(outcome)}"
            )
        try:
            v = float(outcome[m.name])
        except (TypeError, ValueError):
            raise InvalidInputError(f"{where}: measurement {m.name!r} is not a number: {outcome[m.name]!r}") from None
        lo, hi = m.resolved_bounds
        if not math.isfinite(v):
            raise InvalidInputError(f"{where}: measurement {m.name!r} is {v}; outcomes must be finite")
        if not lo <= v <= hi:
            expected = "a 0/1 outcome or a probability in [0, 1]" if m.is_probability else f"a value in [{lo}, {hi}]"
            raise InvalidInputError(f"{where}: measurement {m.name!r} is {v}, expected {expected}")
        row[j] = v
    return row


def check_extras(outcome: Mapping[str, Any], names: Sequence[str], where: str) -> np.ndarray:
    row = np.empty(len(names))  # (e,)
    for j, name in enumerate(names):
        if name not in outcome:
            raise UnknownMeasurementError(
                f"{where}: measure() returned no value for the extra {name!r}; it returned {sorted(outcome)}")
        try:
            v = float(outcome[name])
        except (TypeError, ValueError):
            raise InvalidInputError(f"{where}: extra {name!r} is not a number: {outcome[name]!r}") from None
        if not math.isfinite(v):
            raise InvalidInputError(f"{where}: extra {name!r} is {v}; extras must be finite")
        row[j] = v
    return row


def rollout_outcome(
    simulator: RolloutSimulator,
    policy: PolicyLike,
    state: Any,
    action: Any,
    measurements: Sequence[Measurement],
    rng: np.random.Generator,
    max_policy_steps: int = 10_000,
    where: str = "rollout",
) -> np.ndarray:
    """One rollout: restore ``state``, apply ``action``, follow ``policy`` until done; ``(m,)`` outcomes."""
    return check_outcome(run_episode(simulator, as_policy(policy), state, action, rng, max_policy_steps, where),
                          measurements, where)


def run_episode(simulator: RolloutSimulator, policy: BaselinePolicy, state: Any, action: Any,
                 rng: np.random.Generator, max_policy_steps: int, where: str) -> Mapping[str, Any]:
    """Restore ``state``, apply ``action``, follow ``policy`` until done; ``measure()``'s mapping.
    A policy with a ``start_episode()`` method (one with memory, e.g. a fixed sequence of actions,
    :mod:`affordance.policies`) has it called once per episode, before its first ``act``."""
    obs = simulator.reset_to(state, rng)
    obs, done = simulator.step(action)
    start = getattr(policy, "start_episode", None)
    if callable(start):  # a policy with memory (an open-loop sequence) starts its episode here
        start()
    steps = 0
    while not done:
        if steps >= max_policy_steps:
            raise InvalidInputError(
                f"{where}: the episode did not end within max_policy_steps={max_policy_steps} policy actions"
            )
        obs, done = simulator.step(policy.act(obs, rng))
        steps += 1
    outcome = simulator.measure()
    if not isinstance(outcome, Mapping):
        raise InvalidInputError(f"{where}: measure() must return a mapping name -> float, got {type(outcome).__name__}")
    return outcome
