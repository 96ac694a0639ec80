"""AffordancePolicy: best of 12 CM actions under a MAP over (observation, action).

Fake problems with a known best action (the policy must pick it), the data builder's step
targets against the episodes they came from, the file round trip, and the core's policy
protocol. The hook env itself runs only in the slow test.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordance import BaselinePolicy
from affordance.checks import check_predictor
from affordance.errors import DatasetError, DatasetIntegrityError
from affordance.policies import is_deterministic
from affordance.rollouts import as_policy
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
from domains.hooks.rl.affordance_policy import (
    AffordancePolicy,
    AffordanceTrainingConfig,
    EpisodeRecord,
    StepData,
    action_features,
    collect_round,
    fit_step_model,
    record_episode,
    step_data,
)

N = 12
SMALL = AffordanceTrainingConfig(hidden_sizes=(32,), max_epochs=40, batch_size=128, learning_rate=1e-2,
                                 weight_decay=0.0, patience=40)


def _best_action(obs: np.ndarray) -> np.ndarray:
    """The fake problem's best action: 3 where obs[0] > 0, else 9."""
    return np.where(np.asarray(obs)[..., 0] > 0, 3, 9)


def _fake_data(rng: np.random.Generator, n: int = 1500, tie: bool = False) -> StepData:
    """Rows of (obs in R^2, a uniform action): success 1 exactly for the best action (for
    ``tie``, also for action 5, which moves the other hooks more); ngom 0.01 for the best
    action, 0.05 otherwise."""
    obs = rng.normal(size=(n, 2)).astype(np.float32)
    a = rng.integers(N, size=n)
    best = _best_action(obs)
    success = (a == best) | (tie & (a == 5))
    ngom = np.where(a == best, 0.01, 0.05)
    Y = np.column_stack([success, np.zeros(n), ngom]).astype(float)
    return StepData(obs, a.astype(np.int64), Y, groups=np.arange(n) // 10, episodes=n, env_actions=n)


def _policy(data: StepData, rule: str = "success", seed: int = 0) -> AffordancePolicy:
    pred, shift, scale = fit_step_model(data, SMALL, N, seed=seed, measurements=HOOK_MEASUREMENTS)
    return AffordancePolicy(pred, shift, scale, n_actions=N, rule=rule, meta={"task": "fake"})


@pytest.fixture(scope="module")
def fitted() -> AffordancePolicy:
    return _policy(_fake_data(np.random.default_rng(0)))


def test_the_policy_picks_the_known_best_action(fitted):
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(200, 2)).astype(np.float32)
    obs = obs[np.abs(obs[:, 0]) > 0.2]  # away from the boundary between the two answers
    chosen = np.array([fitted.act(o, rng) for o in obs])
    assert (chosen == _best_action(obs)).mean() >= 0.97
    p = fitted.predict(obs[0])
    assert p.shape == (N, 3) and int(np.argmax(p[:, 0])) == int(_best_action(obs[0]))


@pytest.mark.slow
def test_the_iv_rule_breaks_a_tie_in_success_by_the_least_movement():
    # actions 5 and the best one both succeed; only the best one leaves the other hooks still
    data = _fake_data(np.random.default_rng(2), tie=True)
    iv = _policy(data, rule="iv")
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(150, 2)).astype(np.float32)
    obs = obs[np.abs(obs[:, 0]) > 0.2]
    chosen = np.array([iv.act(o, rng) for o in obs])
    assert (chosen == _best_action(obs)).mean() >= 0.95
    # the success rule alone sees two (near) equally good actions: it takes 5 in some states
    pred = iv.predict(obs[0])
    assert pred[5, 0] > 0.8 and pred[5, 2] > pred[int(_best_action(obs[0])), 2] + 0.02


def test_action_features_hold_the_scaled_observation_and_a_one_hot_per_action():
    obs = np.array([[1.0, 2.0], [3.0, 5.0]], dtype=np.float32)
    X = action_features(obs, np.array([1.0, 1.0], np.float32), np.array([2.0, 1.0], np.float32), 4)
    assert X.shape == (8, 6)
    np.testing.assert_array_equal(X[5], [1.0, 4.0, 0, 1, 0, 0])
    np.testing.assert_array_equal(X[:4, 2:], np.eye(4))
    with pytest.raises(InvalidConfigError, match="2 numbers each"):
        action_features(np.zeros((1, 3)), np.zeros(2, np.float32), np.ones(2, np.float32), 4)


def _record(outcome: dict[str, float], before: list[float], explore: int | None, group: int = 7) -> EpisodeRecord:
    T = len(before)
    return EpisodeRecord(observations=np.arange(T * 2, dtype=np.float32).reshape(T, 2),
                         actions=np.arange(T, dtype=np.int64) + 4, ngom_before=np.array(before),
                         outcome=outcome, explore_step=explore, group=group)


def test_the_step_targets_are_the_episode_outcomes():
    win = {"success": 1.0, "drop": 0.0, "ngom": 0.09}
    lost = {"success": 0.0, "drop": 1.0, "ngom": 0.02}
    data = step_data([_record(win, [0.0, 0.03, 0.05], None), _record(lost, [0.0, 0.015], 1, group=8)])
    # every step of the random episode, steps >= t* = 1 of the explored one
    assert len(data) == 4 and data.episodes == 2 and data.env_actions == 5
    np.testing.assert_array_equal(data.actions, [4, 5, 6, 5])
    np.testing.assert_array_equal(data.Y[:, 0], [1, 1, 1, 0])  # success: the episode's
    np.testing.assert_array_equal(data.Y[:, 1], [0, 0, 0, 1])  # drop: the episode's
    np.testing.assert_allclose(data.Y[:, 2], [0.09, 0.06, 0.04, 0.005])  # ngom: from the step on
    np.testing.assert_array_equal(data.groups, [7, 7, 7, 8])
    np.testing.assert_array_equal(data.observations[3], [2.0, 3.0])
    # an episode that ended before the explored step followed the base throughout: all rows kept
    assert len(step_data([_record(lost, [0.0], 2)])) == 1


class _Outcome:
    def __init__(self, ngom: float, success: bool) -> None:
        self.ngom, self.success = ngom, success

    def measurements(self) -> dict[str, float]:
        return {"success": float(self.success), "drop": 0.0, "ngom": self.ngom}


class _Task:
    max_actions = 3


class _FakeEnv:
    """Three steps; each moves the other hooks by 0.01 * (action + 1); success iff the last
    action is 7. The observation is (t, last action)."""

    episode_task = _Task()

    def reset(self, seed=None, options=None):
        self.t, self.moved, self.last = 0, 0.0, -1
        return np.array([0.0, -1.0], np.float32), {}

    @property
    def episode_outcome(self) -> _Outcome:
        return _Outcome(self.moved, self.t == 3 and self.last == 7)

    def step(self, a):
        self.t, self.moved, self.last = self.t + 1, self.moved + 0.01 * (a + 1), int(a)
        return np.array([self.t, a], np.float32), 0.0, self.t == 3, False, {}


def test_recorded_episodes_give_their_final_measurements_to_every_kept_step():
    env = _FakeEnv()
    rec = record_episode(env, None, lambda t, o: [2, 0, 7][t], explore_step=1)
    assert rec.n_steps == 3 and list(rec.actions) == [2, 0, 7]
    np.testing.assert_allclose(rec.ngom_before, [0.0, 0.03, 0.04])
    np.testing.assert_array_equal(rec.observations[2], [2.0, 0.0])
    data = step_data([rec])
    np.testing.assert_array_equal(data.actions, [0, 7])
    np.testing.assert_allclose(data.Y, [[1, 0, 0.09], [1, 0, 0.08]])
    # a round's episodes: random at one step, the base's action elsewhere; the budget is env actions
    base = as_policy(lambda o: 7)
    records = collect_round(env, [None], base, budget=30, seed=0, round_=1, n_actions=N)
    assert sum(r.n_steps for r in records) == 30
    for r in records:
        others = [int(a) for t, a in enumerate(r.actions) if t != r.explore_step]
        assert others == [7] * 2
    again = collect_round(env, [None], base, budget=30, seed=0, round_=1, n_actions=N)
    assert [list(r.actions) for r in again] == [list(r.actions) for r in records]  # seeded


def test_save_and_load_give_identical_decisions(fitted, tmp_path):
    path = fitted.save(tmp_path / "policy.npz")
    back = AffordancePolicy.load(path)
    rng = np.random.default_rng(4)
    obs = rng.normal(size=(100, 2)).astype(np.float32)
    assert [back.act(o, rng) for o in obs] == [fitted.act(o, rng) for o in obs]
    np.testing.assert_array_equal(back.predict(obs[0]), fitted.predict(obs[0]))
    assert back.meta == {"task": "fake"} and back.rule == "success" and back.name == "AffCM"
    assert AffordancePolicy.load(path, name="other").name == "other"
    from domains.hooks.rl.baselines import make_policy

    made = make_policy("AffCM", agent_path=str(path))  # how labelling and the evaluation load it
    assert isinstance(made, AffordancePolicy) and made.name == "AffCM"
    assert [made.act(o, rng) for o in obs[:20]] == [fitted.act(o, rng) for o in obs[:20]]
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (tmp_path / "bad.npz").write_bytes(bytes(raw))
    with pytest.raises(DatasetIntegrityError):
        AffordancePolicy.load(tmp_path / "bad.npz")
    fitted.predictor.save(tmp_path / "map.npz")
    with pytest.raises(DatasetError, match="format"):
        AffordancePolicy.load(tmp_path / "map.npz")  # a predictor is not a policy


def test_it_is_a_deterministic_baseline_policy_of_the_core(fitted):
    assert isinstance(fitted, BaselinePolicy) and as_policy(fitted) is fitted
    assert is_deterministic(fitted)
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    fitted.act(np.zeros(2, np.float32), rng)
    assert rng.bit_generator.state == state  # deterministic = True is honest: the generator is not read
    data = _fake_data(np.random.default_rng(6), n=200)
    X = action_features(data.observations[:20], fitted._shift, fitted._scale, N)
    assert check_predictor(fitted.predictor, X, np.zeros((X.shape[0], 3)), skip=("save_load",))
    with pytest.raises(InvalidConfigError, match="observations of 2 numbers"):
        fitted.act(np.zeros(3), rng)
    with pytest.raises(InvalidConfigError, match="unknown affordance-policy rule"):
        AffordancePolicy(fitted.predictor, fitted._shift, fitted._scale, rule="best")


# -- gam run with AffCM --------------------------------------------------------------------------


def test_the_run_config_trains_affcm_with_train_steps_of_data_and_checks_its_overrides():
    from domains.hooks.experiments.affordance_training import affordance_config
    from tests.hooks.tiny_run import tiny_config

    def with_affordance(**overrides: object) -> RunConfig:
        return tiny_config(train={**tiny_config().train.model_dump(), "agents": ["CM", "HM", "AffCM"],
                                  "affordance": overrides})

    config = with_affordance()
    assert affordance_config(config, 5).env_actions == config.train.steps and affordance_config(config, 5).seed == 5
    assert affordance_config(with_affordance(env_actions=99, rule="iv"), 5).env_actions == 99
    # an empty section hashes as before it existed; a setting is another training
    base = tiny_config(train={**tiny_config().train.model_dump(), "agents": ["CM", "HM", "AffCM"]})
    assert config.fingerprint("train") == base.fingerprint("train")
    assert with_affordance(rounds=2).fingerprint("train") != base.fingerprint("train")
    with pytest.raises(InvalidConfigError, match="rounds"):
        with_affordance(rounds=0)
    with pytest.raises(InvalidConfigError, match="cannot set seed"):
        with_affordance(seed=1)
    with pytest.raises(InvalidConfigError, match="agents must be distinct names"):
        tiny_config(train={**tiny_config().train.model_dump(), "agents": ["AffHM"]})


@pytest.mark.slow
def test_a_run_with_affcm_trains_it_on_train_tags_labels_filters_and_evaluates_it(tmp_path):
    import shutil

    from domains.hooks.experiments.affordance_training import affordance_mismatches
    from domains.hooks.experiments.pipeline import run_pipeline
    from domains.hooks.experiments.train_stage import train_mismatches
    from domains.hooks.rl.baselines import make_policy
    from domains.hooks.rl.hook_training import agent_dir
    from tests.hooks.tiny_run import tiny_config, tiny_run

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.tags, tmp_path / "tiny" / "tags")
    def with_steps(steps: int) -> RunConfig:
        return tiny_config(train={**tiny_config().train.model_dump(), "agents": ["CM", "AffCM"], "steps": steps},
                           label={"policies": ["SLM", "RandomCM", "CM", "AffCM"],
                                  "rollouts": {"SLM": 1, "RandomCM": 1, "CM": 1, "AffCM": 1}, "chunk_rows": 4},
                           evaluate={"n_seeds": 1, "intents": {"AffCM": ["I:0.5"]}})

    config = with_steps(24)
    done = run_pipeline(config, runs_dir=tmp_path, workers=1, progress=False, log=lambda _: None)
    assert set(done.stages.values()) == {"ran"}
    run = tmp_path / "tiny"
    seed = config.agent_seeds[0]
    folder = agent_dir(run, "AffCM", seed)
    policy = make_policy("AffCM", agent_path=str(folder / "policy.npz"))  # what labelling loads
    assert isinstance(policy, AffordancePolicy) and policy.meta["observation"] == "egocentric"
    rounds = json.loads((folder / "rounds.json").read_text())
    assert rounds["data_env_actions"] >= 24 // 3 and rounds["rounds"][0]["base"] == "RandomCM"
    assert affordance_mismatches(folder, config, seed) == [] and train_mismatches(run, config) == []
    assert affordance_mismatches(folder, with_steps(30), seed)  # another budget is another AffCM
    results = json.loads((run / "evaluation" / "results.json").read_text())
    cases = {c["name"] for c in results["cases"]}
    assert {"AffCM", "AffCM-I:0.5"} <= cases  # unfiltered, and the grasp filter on top of it
    assert (run / "labels" / "AffCM.npz").is_file() and (run / "maps" / "AffCM.npz").is_file()
