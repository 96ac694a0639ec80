"""Baseline policies: random (int / gymnasium space / sampler) and callable."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from affordance.errors import InvalidInputError
from affordance.policies import BaselinePolicy, CallablePolicy, RandomPolicy, is_deterministic


def draws(policy: RandomPolicy, seed: int, k: int = 50) -> list:
    rng = np.random.default_rng(seed)
    return [policy.act(None, rng) for _ in range(k)]


def test_random_int_policy_covers_actions_and_is_seeded() -> None:
    p = RandomPolicy(4)
    a = draws(p, 0)
    assert set(a) == {0, 1, 2, 3}
    assert a == draws(p, 0)
    assert a != draws(p, 1)
    assert isinstance(p, BaselinePolicy) and p.name == "random"


def test_random_policy_gymnasium_space_depends_only_on_rng() -> None:
    space = gym.spaces.Box(low=-1.0, high=1.0, shape=(2,))
    p = RandomPolicy(space, name="box-random")
    a = draws(p, 7, 5)
    space.seed(123)  # the space's own state does not matter
    b = draws(p, 7, 5)
    np.testing.assert_array_equal(np.stack(a), np.stack(b))
    assert all(space.contains(x) for x in a)
    d = RandomPolicy(gym.spaces.Discrete(3))
    assert set(draws(d, 0, 60)) == {0, 1, 2}


def test_random_policy_sampler_and_bad_input() -> None:
    p = RandomPolicy(lambda rng: float(rng.uniform(5, 6)))
    assert all(5 <= x <= 6 for x in draws(p, 0, 10))
    with pytest.raises(InvalidInputError, match="n_actions >= 1"):
        RandomPolicy(0)
    with pytest.raises(InvalidInputError, match="expects an int"):
        RandomPolicy("left")


def test_callable_policy() -> None:
    p = CallablePolicy(lambda obs, rng: obs * 2, name="double")
    assert p.act(3, np.random.default_rng(0)) == 6 and p.name == "double"
    assert isinstance(p, BaselinePolicy)
    with pytest.raises(InvalidInputError, match="non-empty name"):
        CallablePolicy(lambda o, r: 0, name="")
    with pytest.raises(InvalidInputError, match="callable"):
        CallablePolicy(3, name="x")  # type: ignore[arg-type]


def test_policies_declare_whether_they_read_the_generator() -> None:
    assert RandomPolicy(3).deterministic is False and is_deterministic(RandomPolicy(3)) is False
    greedy = CallablePolicy(lambda obs, rng: 0, name="greedy", deterministic=True)
    assert greedy.deterministic is True and is_deterministic(greedy) is True
    assert is_deterministic(CallablePolicy(lambda obs, rng: 0, name="default")) is False
    with pytest.raises(InvalidInputError, match="deterministic must be True or False, got 'yes'"):
        CallablePolicy(lambda o, r: 0, name="x", deterministic="yes")  # type: ignore[arg-type]

    class Undeclared:  # written before the attribute existed: still a policy, read as stochastic
        name = "old"

        def act(self, observation, rng):
            return 0

    assert isinstance(Undeclared(), BaselinePolicy) and is_deterministic(Undeclared()) is False

    class Odd(Undeclared):
        deterministic = "sometimes"

    with pytest.raises(InvalidInputError, match=r"policy 'old' declares deterministic='sometimes'; expected True or False"):
        is_deterministic(Odd())


class _Counting:
    """A policy with memory: its t-th action in an episode is t (0, 1, 2, ...)."""

    name = "counting"
    deterministic = True

    def __init__(self) -> None:
        self.t = 0

    def start_episode(self) -> None:
        self.t = 0

    def act(self, observation: object, rng: np.random.Generator) -> int:
        self.t += 1
        return self.t - 1


class _EndsAfter:
    """Episodes of ``state`` policy actions; success when the actions were 0, 1, 2, ... in order."""

    def reset_to(self, state: object, rng: np.random.Generator) -> None:
        self.left, self.taken = int(state), []  # type: ignore[call-overload]

    def step(self, action: object) -> tuple[None, bool]:
        if action != "start":
            self.taken.append(action)
            self.left -= 1
        return None, self.left <= 0

    def measure(self) -> dict[str, float]:
        return {"success": float(self.taken == list(range(len(self.taken))))}


def test_a_policy_with_memory_starts_every_core_rollout_afresh() -> None:
    from affordance import Measurement, estimate_consequences

    ds = estimate_consequences(_EndsAfter(), _Counting(), [2, 1, 3, 2], ["start"] * 4, lambda s, a: [0.0],
                               [Measurement(name="success", kind="probability")], n_rollouts=2, seed=0,
                               progress=False)
    assert ds.Y[:, 0].tolist() == [1.0, 1.0, 1.0, 1.0]  # without start_episode the 2nd episode would begin at 2
