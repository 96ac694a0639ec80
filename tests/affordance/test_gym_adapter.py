"""affordance.adapters.gym on real Gymnasium environments: restoring a saved state reproduces the
continued trajectory exactly; rollouts, the wrapper and the action mask do what they say."""

from __future__ import annotations

import pickle
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from affordance import Measurement, estimate_consequences
from affordance.adapters.gym import (
    AffordanceWrapper,
    GymSimulator,
    GymState,
    action_mask,
    state_accessors,
)
from affordance.consequences import as_policy
from affordance.errors import InvalidInputError


def _continue(env: Any, actions: list[Any]) -> list[tuple[Any, float, bool, bool]]:
    out = []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        out.append((np.array(obs, copy=True), float(reward), terminated, truncated))
        if terminated or truncated:
            break
    return out


def _same(a: list[tuple[Any, float, bool, bool]], b: list[tuple[Any, float, bool, bool]]) -> bool:
    return len(a) == len(b) and all(np.array_equal(x[0], y[0]) and x[1:] == y[1:] for x, y in zip(a, b, strict=True))


def _mujoco_available() -> bool:
    try:
        gym.make("InvertedDoublePendulum-v5").close()
    except Exception:  # gymnasium[mujoco] needs imageio and mujoco
        return False
    return True


DETERMINISTIC = ["CartPole-v1", "Pendulum-v1", "FrozenLake-v1"]
if _mujoco_available():
    DETERMINISTIC += ["InvertedDoublePendulum-v5", "Reacher-v5"]


@pytest.mark.parametrize("env_id", DETERMINISTIC)
def test_restoring_a_saved_state_reproduces_the_continued_trajectory_exactly(env_id: str) -> None:
    kwargs = {"is_slippery": False} if env_id.startswith("FrozenLake") else {}
    env = gym.make(env_id, **kwargs)
    env.reset(seed=3)
    env.action_space.seed(3)
    for _ in range(4):
        env.step(env.action_space.sample())
    get, set_ = state_accessors(env)
    saved = get(env.unwrapped)
    actions = [env.action_space.sample() for _ in range(12)]
    reference = _continue(env, actions)
    assert len(reference) >= 1
    env.reset(seed=99)  # somewhere else entirely, then back
    for _ in range(3):
        env.step(env.action_space.sample())
    set_(env.unwrapped, saved)
    assert _same(_continue(env, actions), reference)


def test_a_slippery_lake_continues_identically_from_the_same_rollout_generator() -> None:
    sim = GymSimulator(lambda: gym.make("FrozenLake-v1", is_slippery=True),
                       measure=lambda ep: {"goal": float(ep.total_reward > 0)})
    state = sim.sample_states(lambda obs, rng: int(rng.integers(4)), n_episodes=1, seed=0, skip=2)[0]
    trajectories = []
    for _ in range(2):
        rng = np.random.default_rng(5)
        sim.reset_to(state, rng)
        done, obs_seen = False, []
        while not done:
            obs, done = sim.step(1)
            obs_seen.append(obs)
        trajectories.append(obs_seen)
    assert trajectories[0] == trajectories[1]
    # the slippery ice draws from the env's generator, reseeded from the rollout's: other seeds differ
    outcomes = set()
    for seed in range(20):
        sim.reset_to(state, np.random.default_rng(seed))
        done, path = False, []
        while not done:
            obs, done = sim.step(1)
            path.append(obs)
        outcomes.add(tuple(path))
    assert len(outcomes) > 1


def test_estimate_consequences_runs_on_the_gym_simulator_with_a_bare_callable_policy() -> None:
    def keep_upright(obs: np.ndarray) -> int:  # a one-argument callable: the policy needs no generator
        return int(obs[2] + 0.5 * obs[3] > 0)

    measurements = [Measurement(name="survives", kind="probability"),
                    Measurement(name="steps", kind="value", bounds=(0, 60))]
    sim = GymSimulator(gym.make("CartPole-v1"), horizon=60,
                       measure=lambda ep: {"survives": float(not ep.terminated), "steps": float(ep.length)})
    states = sim.sample_states(keep_upright, n_episodes=3, seed=1, every=10)
    assert all(isinstance(s, GymState) for s in states) and len({s.group for s in states}) == 3
    actions = [a for _ in states for a in (0, 1)]
    pairs = [s for s in states for _ in (0, 1)]
    data = estimate_consequences(sim, keep_upright, pairs, actions, lambda s, a: [*s.observation, a],
                                 measurements, n_rollouts=2, seed=0, groups=[s.group for s in pairs], progress=False)
    assert data.metadata["policy"] == "test_estimate_consequences_runs_on_the_gym_simulator_with_a_bare_callable_" \
                                      "policy.<locals>.keep_upright"
    assert data.Y.shape == (len(pairs), 2) and np.all(data.Y[:, 1] >= 1) and np.all(data.Y[:, 1] <= 60)
    # the balancing controller keeps the pole up from most states it visits
    assert data.Y[:, 0].mean() > 0.5
    again = estimate_consequences(sim, keep_upright, pairs, actions, lambda s, a: [*s.observation, a],
                                  measurements, n_rollouts=2, seed=0, progress=False)
    assert np.array_equal(again.Y, data.Y)


def test_horizon_counts_the_first_action_and_ends_the_episode_as_truncated() -> None:
    sim = GymSimulator(gym.make("Pendulum-v1"), horizon=7, measure=lambda ep: {"n": float(ep.length)})
    state = sim.sample_states(lambda obs, rng: np.zeros(1, np.float32), n_episodes=1, seed=0)[0]
    sim.reset_to(state, np.random.default_rng(0))
    steps, done = 0, False
    while not done:
        _, done = sim.step(np.zeros(1, np.float32))
        steps += 1
    episode = sim.episode()
    assert steps == 7 and episode.truncated and not episode.terminated and len(episode.observations) == 8
    assert sim.measure() == {"n": 7.0}
    with pytest.raises(InvalidInputError, match="after the episode ended"):
        sim.step(np.zeros(1, np.float32))


def test_a_simulator_made_from_a_factory_pickles_without_its_env() -> None:
    sim = GymSimulator(lambda: gym.make("CartPole-v1"), measure=lambda ep: {})
    sim.sample_states(lambda obs: 0, n_episodes=1, seed=0)
    clone = pickle.loads(pickle.dumps(GymSimulator(_make_cartpole, measure=_no_measure)))
    assert clone._env is None and clone.env.unwrapped.__class__.__name__ == "CartPoleEnv"


def _make_cartpole() -> Any:
    return gym.make("CartPole-v1")


def _no_measure(ep: Any) -> dict[str, float]:
    return {}


def test_mistakes_are_named() -> None:
    with pytest.raises(InvalidInputError, match="cannot save and restore the state of Blackjack"):
        env = gym.make("Blackjack-v1")
        env.reset(seed=0)
        state_accessors(env)
    with pytest.raises(InvalidInputError, match="both get_state and set_state"):
        GymSimulator(gym.make("CartPole-v1"), measure=_no_measure, get_state=lambda u: u.state)
    with pytest.raises(InvalidInputError, match="expects a GymState"):
        GymSimulator(gym.make("CartPole-v1"), measure=_no_measure).reset_to([0, 0, 0, 0], np.random.default_rng())
    with pytest.raises(InvalidInputError, match="a policy must have name and act"):
        as_policy(3)


class _PreferAction:
    """A stand-in decision rule: choose the first candidate whose last feature is ``good``."""

    def __init__(self, good: float) -> None:
        self.good = good

    def choose(self, X: np.ndarray) -> Any:
        from types import SimpleNamespace

        hits = np.flatnonzero(X[:, -1] == self.good)
        if hits.size == 0:
            return SimpleNamespace(index=None, accepted=False, n_drawn=X.shape[0], score=float("nan"))
        return SimpleNamespace(index=int(hits[0]), accepted=True, n_drawn=int(hits[0]) + 1, score=1.0)

    def accept(self, X: np.ndarray) -> np.ndarray:
        return X[:, -1] == self.good


def test_the_wrapper_executes_the_rules_choice_and_reports_it() -> None:
    env = AffordanceWrapper(gym.make("CartPole-v1"), _PreferAction(1.0), features=lambda s, a: [*s.observation, a],
                            proposals=lambda state, rng: [0, 1])
    env.reset(seed=0)
    _, _, _, _, info = env.step(0)  # the agent asks for 0; the rule prefers 1, the second candidate
    assert info["affordance"] == {"chosen": 2, "accepted": True, "n_drawn": 3, "replaced": True, "action": 1}
    _, _, _, _, info = env.step(1)  # the agent's own action is accepted: kept
    assert info["affordance"]["chosen"] == 0 and not info["affordance"]["replaced"]
    abstaining = AffordanceWrapper(gym.make("CartPole-v1"), _PreferAction(7.0), features=lambda s, a: [a], k=3)
    abstaining.reset(seed=0)
    _, _, _, _, info = abstaining.step(0)
    assert info["affordance"]["chosen"] is None and info["affordance"]["action"] == 0


@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
def test_the_wrapped_env_passes_gymnasiums_env_checker() -> None:
    from gymnasium.utils.env_checker import check_env

    env = AffordanceWrapper(gym.make("FrozenLake-v1").unwrapped, _PreferAction(2.0),
                            features=lambda s, a: [s.observation, a], proposals=lambda state, rng: [2])
    check_env(env, skip_render_check=True)


def test_the_action_mask_allows_the_accepted_actions_and_never_none() -> None:
    env = gym.make("FrozenLake-v1", is_slippery=False)
    env.reset(seed=0)
    mask = action_mask(_PreferAction(2.0), features=lambda s, a: [s.observation, a])(env)
    assert mask.dtype == bool and mask.tolist() == [False, False, True, False]
    env.step(1)  # the mask reads the state the env is in now
    assert action_mask(_PreferAction(1.0), lambda s, a: [s.observation, a])(env).tolist() == [False, True, False, False]
    assert action_mask(_PreferAction(9.0), lambda s, a: [s.observation, a])(env).all()  # nothing accepted: all allowed
    with pytest.raises(InvalidInputError, match="Discrete action space"):
        action_mask(_PreferAction(1.0), lambda s, a: [0.0])(gym.make("Pendulum-v1"))


def test_the_wrapper_draws_proposals_from_a_box_action_space_reproducibly() -> None:
    class Smallest:  # choose the candidate with the smallest |force|
        def choose(self, X: np.ndarray) -> Any:
            from types import SimpleNamespace

            return SimpleNamespace(index=int(np.argmin(np.abs(X[:, -1]))), accepted=True, n_drawn=X.shape[0])

    forces = []
    for _ in range(2):
        env = AffordanceWrapper(gym.make("Pendulum-v1"), Smallest(), features=lambda s, a: [*s.observation, *a], k=5)
        env.reset(seed=4)
        _, _, _, _, info = env.step(np.array([2.0], dtype=np.float32))
        forces.append(info["affordance"]["action"])
        assert info["affordance"]["replaced"] and np.abs(forces[-1]).max() <= 2.0
        assert env.action_space.contains(forces[-1])
    assert np.array_equal(forces[0], forces[1])  # reset(seed=...) reseeds the proposals


def _cartpole_measure(ep: Any) -> dict[str, float]:
    return {"survives": float(not ep.terminated)}


def _push_right(obs: np.ndarray) -> int:
    return int(obs[2] > 0)


@pytest.mark.slow
def test_the_gym_simulator_labels_identically_in_worker_processes() -> None:
    sim = GymSimulator(_make_cartpole, _cartpole_measure, horizon=30)  # a factory: each worker makes its env
    states = sim.sample_states(_push_right, n_episodes=2, seed=0, every=8)
    pairs = [(s, a) for s in states for a in (0, 1)]
    ms = [Measurement(name="survives", kind="probability")]
    runs = [estimate_consequences(sim, _push_right, [s for s, _ in pairs], [a for _, a in pairs],
                                  _cartpole_features, ms, n_rollouts=2, seed=3, progress=False, workers=w,
                                  chunk_rows=3, warn_noise=False) for w in (1, 2)]
    assert np.array_equal(runs[0].Y, runs[1].Y) and np.array_equal(runs[0].X, runs[1].X)


def _cartpole_features(state: GymState, action: int) -> list[float]:
    return [*state.observation, action]


def test_states_hash_by_identity_and_a_saved_mujoco_state_is_read_only() -> None:
    sim = GymSimulator(gym.make("Pendulum-v1"), horizon=5, measure=_no_measure)
    a, b = sim.sample_states(lambda obs: np.zeros(1, np.float32), n_episodes=1, seed=0)[:2]
    assert len({a, b, a}) == 2 and a == a and a != b
    if "InvertedDoublePendulum-v5" in DETERMINISTIC:
        env = gym.make("InvertedDoublePendulum-v5")
        env.reset(seed=0)
        saved = state_accessors(env)[0](env.unwrapped)
        with pytest.raises(ValueError, match="read-only"):
            saved[0] = 1.0


def test_the_action_mask_of_an_intent_filter() -> None:
    from affordance.filters import IntentFilter
    from affordance.intents import AtLeast

    class MovesRight:  # predicts success 0.9 for "right" (2) and "down" (1), 0.1 otherwise
        measurements = (Measurement(name="success", kind="probability"),)

        def predict(self, X: np.ndarray) -> np.ndarray:
            return np.where(np.isin(X[:, -1], (1, 2)), 0.9, 0.1)[:, None]

    env = gym.make("FrozenLake-v1", is_slippery=False)
    env.reset(seed=0)
    mask_fn = action_mask(IntentFilter(MovesRight(), AtLeast("success", 0.5)), lambda s, a: [s.observation, a])
    assert mask_fn(env).tolist() == [False, True, True, False]
