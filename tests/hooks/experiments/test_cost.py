"""``gam run --scale`` presets and the cost model of ``gam run --plan``."""

from __future__ import annotations

from pathlib import Path

import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.cost import MEASURED_COSTS, UnitCosts, run_cost

COSTS = UnitCosts(per_tag=2.0, per_rollout=0.5, per_env_step=0.03, per_dqn_update=0.01, per_map_step=0.1,
                  agent_step_wall=0.05)


def test_paper_scale_is_a_valid_config_and_overrides_merge_per_section() -> None:
    paper = RunConfig.at_scale("paper")
    tuned = RunConfig.at_scale("paper", train={"steps": 1000}, task="2C")
    assert tuned.train.steps == 1000 and tuned.task == "2C"
    assert tuned.train.agents == paper.train.agents and tuned.train.dqn == paper.train.dqn  # the rest kept
    assert RunConfig.at_scale("default") == RunConfig()
    with pytest.raises(InvalidConfigError, match=r"unknown scale 'huge'.*default, paper"):
        RunConfig.at_scale("huge")


def test_cost_follows_the_counts() -> None:
    base = RunConfig(grasps=1000, train={"agents": ["CM"], "steps": 100},
                     label={"policies": ["SLM", "CM"], "rollouts": {"SLM": 1, "CM": 1}},
                     evaluate={"intents": {"SLM": ["I:0.8"]}, "draws": 50, "n_seeds": 2},
                     map={"hidden_sizes": [512, 512, 256], "batch_size": 1024, "steps_grid": [10, 30]})
    h = run_cost(base, COSTS).core_hours
    assert h["collect"] == pytest.approx(1000 * 2.0 / 3600)
    assert h["train"] == pytest.approx(100 * 0.04 / 3600)
    assert h["label"] == pytest.approx(1000 * 2 * 0.5 / 3600)
    # the paper's network at batch 1024 costs per_map_step per step; 2 policies x 2 inputs
    assert h["map"] == pytest.approx(2 * 2 * 40 * 0.1 / 3600)
    assert h["evaluate"] == pytest.approx(2 * 50 * 2 * 0.5 / 3600)
    twice = run_cost(base.model_copy(update={"grasps": 2000}), COSTS).core_hours
    assert twice["collect"] == pytest.approx(2 * h["collect"]) and twice["label"] == pytest.approx(2 * h["label"])
    small_map = RunConfig(map={"hidden_sizes": [64, 64], "batch_size": 128, "steps_grid": [40]})
    paper_map = RunConfig(map={"hidden_sizes": [512, 512, 256], "batch_size": 1024, "steps_grid": [40]})
    assert run_cost(small_map, COSTS).core_hours["map"] < run_cost(paper_map, COSTS).core_hours["map"] / 50


def test_plan_prints_the_cost_and_runs_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from domains.hooks.cli import main

    assert main(["run", "--scale", "paper", "--plan", "--workers", "64", "--runs-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "250,000 TAGs" in out and "2,000,000 steps" in out and "total" in out
    paper = run_cost(RunConfig.at_scale("paper"), MEASURED_COSTS)
    assert f"{paper.total_core_hours:,.1f}" in out
    assert not any(tmp_path.iterdir())
    assert main(["run", "--scale", "paper", "--config", "x.json", "--plan"]) != 0
    assert "give one of them" in capsys.readouterr().err


def test_agent_seeds_multiply_the_agents_stages_and_the_flags_reach_the_config(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one = RunConfig(train={"agents": ["CM"], "steps": 100},
                    label={"policies": ["SLM", "CM"], "rollouts": {"SLM": 1, "CM": 1}},
                    evaluate={"intents": {"CM": ["I:0.8"]}, "draws": 50, "n_seeds": 1})
    three = RunConfig(**{**one.model_dump(mode="json", exclude={"seeds"}), "train": {
        **one.train.model_dump(mode="json"), "seeds": 3}})
    a, b = run_cost(one, COSTS).core_hours, run_cost(three, COSTS).core_hours
    assert b["train"] == pytest.approx(3 * a["train"])
    assert b["label"] == pytest.approx(a["label"] * (1 + 3) / (1 + 1))  # SLM once, CM thrice
    assert b["collect"] == pytest.approx(a["collect"])
    from domains.hooks.cli import main

    assert main(["run", "--task", "2C", "--agent-seeds", "3", "--grip-force", "10", "--pad-friction", "0.3",
                 "--plan", "--runs-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "x 3 seed(s)" in out and "'grip_force': 10.0" in out and "'pad_friction': [0.3, 0.005, 0.0001]" in out
    assert main(["run", "--agent-seeds", "0", "--plan"]) != 0
    assert "seeds" in capsys.readouterr().err


def test_fixedcm_is_priced_by_its_search_episodes_and_affcm_by_its_data_budget_not_as_dqn_steps(
        capsys: pytest.CaptureFixture[str]) -> None:
    from domains.hooks.experiments.cost import RunCost, fixed_search_episodes, format_cost

    def only(agent: str, steps: int, grasps: int = 1000, **train: object) -> RunConfig:
        return RunConfig(grasps=grasps, train={"agents": [agent], "steps": steps, **train},
                         label={"policies": ["SLM", agent], "rollouts": {"SLM": 1, agent: 1}},
                         evaluate={"intents": {"SLM": ["I:0.8"]}, "draws": 50, "n_seeds": 1})

    fixed = only("FixedCM", 100, fixed={"tags": 10, "rounds": 2, "finalists": 3, "confirm_tags": 20})
    assert fixed_search_episodes(fixed) == 10 * (12 + 33 * 2) + 3 * 20  # 3 actions: 3 x 11 new per round
    h = run_cost(fixed, COSTS)
    assert h.core_hours["train"] == pytest.approx(840 * 0.5 / 3600) and set(h.train_parts) == {"FixedCM"}
    assert run_cost(only("FixedCM", 10**6, fixed=dict(fixed.train.fixed)), COSTS).core_hours["train"] == \
        pytest.approx(h.core_hours["train"])  # train.steps is no FixedCM cost
    # the rows are train TAGs: 30 x 0.6 = 18 of them, 10 screening and 8 confirming
    assert fixed_search_episodes(only("FixedCM", 100, grasps=30, fixed=dict(fixed.train.fixed))) == 10 * 78 + 3 * 8
    seeds3 = only("FixedCM", 100, fixed=dict(fixed.train.fixed), seeds=3)
    assert run_cost(seeds3, COSTS).core_hours["train"] == pytest.approx(3 * h.core_hours["train"])
    # the search runs on every worker before the agents; AffCM in one process
    assert "FixedCM search: 840 episodes" in format_cost(fixed, h, 4)
    aff = only("AffCM", 100, affordance={"env_actions": 5000, "rounds": 2, "validation_tags": 40})
    a = run_cost(aff, COSTS)
    assert a.core_hours["train"] == pytest.approx((5000 * 0.03 + 2 * 40 * 0.5) / 3600) and set(a.train_parts) == {"AffCM"}
    every = only("AffCM", 2000, affordance={"rounds": 1})  # env_actions: train.steps; every validation TAG
    assert run_cost(every, COSTS).core_hours["train"] == pytest.approx((2000 * 0.03 + 1000 * 0.2 * 0.5) / 3600)
    assert RunCost.from_json(a.to_json()) == a
    older = {k: v for k, v in a.to_json().items() if k != "train_parts"}  # a cost.json written before the parts
    assert RunCost.from_json(older).train_parts == {}
    # the default run: two DQN agents, and the search beside them
    default = RunConfig()
    d = run_cost(default, COSTS)
    dqn = 2 * default.train.steps * (0.03 + 0.01)
    assert d.core_hours["train"] == pytest.approx((dqn + fixed_search_episodes(default) * 0.5) / 3600)
    from domains.hooks.cli import main

    assert main(["run", "--plan", "--workers", "2"]) == 0
    assert "FixedCM search: 1,728 episodes" in capsys.readouterr().out
