"""SLM and RandomCM baseline policies: actions, randomness from the caller, determinism of SLM."""

from __future__ import annotations

import numpy as np
import pytest

from affordance import BaselinePolicy
from affordance.policies import is_deterministic
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.labels import RolloutJob, load_tags, rollout_chunk
from domains.hooks.rl.agent import DQNPolicy
from domains.hooks.rl.baselines import BASELINES, SLM, FinalLift, RandomCM, make_baseline
from tests.hooks.tiny_run import tiny_run


def test_slm_lifts_the_papers_height_by_default_and_is_configurable():
    assert SLM().act(None, np.random.default_rng(0)) == FinalLift(0.15)
    assert SLM(0.10).lift_height == 0.10
    assert make_baseline("SLM", slm_lift_height=0.1).act(None, np.random.default_rng(0)).height == 0.1
    with pytest.raises(InvalidConfigError, match=r"height must be in \(0, 0.3\] m, got 0.0"):
        SLM(0.0)
    with pytest.raises(InvalidConfigError, match="got nan"):
        FinalLift(float("nan"))


def test_random_cm_draws_uniform_actions_from_the_callers_generator():
    pol = RandomCM()
    a = [pol.act(None, np.random.default_rng(5)) for _ in range(3)]
    assert len(set(a)) == 1  # the same generator state gives the same action
    rng = np.random.default_rng(0)
    draws = np.array([pol.act(None, rng) for _ in range(2400)])
    counts = np.bincount(draws, minlength=12)
    assert draws.min() == 0 and draws.max() == 11
    assert counts.min() > 150 and counts.max() < 250  # ~200 each
    with pytest.raises(InvalidConfigError, match="n_actions >= 1, got 0"):
        RandomCM(0)


def test_random_cm_is_the_cores_random_policy_over_the_cm_actions():
    from affordance.policies import RandomPolicy

    pol, core = RandomCM(), RandomPolicy(12)
    assert isinstance(pol, RandomPolicy) and pol.name == "RandomCM"
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    assert [pol.act(None, a) for _ in range(50)] == [core.act(None, b) for _ in range(50)]


def test_baselines_are_baseline_policies_with_names():
    for name in BASELINES:
        pol = make_baseline(name)
        assert isinstance(pol, BaselinePolicy) and pol.name == name
    assert SLM.deterministic and not RandomCM.deterministic
    # what the evaluation and the scale study read (the name rule they replaced: all but RandomCM)
    assert {n: is_deterministic(make_baseline(n)) for n in BASELINES} == {"SLM": True, "RandomCM": False}
    assert is_deterministic(DQNPolicy)  # the greedy trained agents (CM, HM)
    with pytest.raises(InvalidConfigError, match="unknown baseline policy 'DQN'; expected one of SLM, RandomCM"):
        make_baseline("DQN")


def test_slm_rollouts_do_not_depend_on_the_seed():
    _root, summary = tiny_run()
    table = load_tags(summary.folder.tags)

    def job(seed: int) -> RolloutJob:
        return RolloutJob(tags_path=str(table.path), task=table.task, policy="SLM", slm_lift_height=0.15,
                          max_actions=3, n_rollouts=1, seed=seed)

    rows = list(range(min(4, len(table))))
    np.testing.assert_array_equal(rollout_chunk(job(1), rows)[1], rollout_chunk(job(2), rows)[1])
