"""What a ``gam run`` configuration costs: core-hours per stage from measured per-unit costs
(``gam run --plan`` before a run; ``gam study cost --run runs/NAME`` for a run folder).

``run_cost(config)`` multiplies the configuration's counts by the per-unit costs of
:class:`UnitCosts` (one core each), so a user sees before starting what a configuration (for
example ``--scale paper``) asks of their machine or cluster:

=========  =====================================================================
stage      count x cost
=========  =====================================================================
collect    ``grasps`` stable TAGs x ``per_tag``
train      DQN agents x ``train.steps`` x (``per_env_step`` + ``per_dqn_update``)
           + FixedCM's search per seed: its episodes (:func:`fixed_search_episodes`) x ``per_rollout``
           + AffCM per seed: ``env_actions`` x ``per_env_step`` + ``rounds`` x validation TAGs
           x ``per_rollout`` (each round's policy scored on the validation TAGs)
           + AffSeq per seed: 12 constant-sequence episodes from each of its K train TAGs
           (:func:`~domains.hooks.experiments.sequence_affordance_training.sequence_tags`)
           x ``per_rollout``
label      ``grasps`` x sum of the policies' rollouts per TAG x ``per_rollout``
map        policies x 2 inputs (pose+latent, pose) x sum(``map.steps_grid``) x ``per_map_step``
           scaled by the network's flops and batch against the paper's 268-512-512-256 at 1024
evaluate   seeds x TAGs drawn per seed (every test TAG when ``draws`` is None) x policies
           x ``per_rollout``
=========  =====================================================================

The critical path is one agent's steps, which are sequential (one update per step): the
train stage cannot take less wall time than that, however many workers the other stages get.
The train stage runs FixedCM's search first, on every worker, and AffCM's policy iteration in
one process, before the DQN agents (:mod:`.train_stage`); the wall time counts them so.

:data:`MEASURED_COSTS` are ``gam bench``'s figures recorded in docs/results/benchmarks.md (with
the machine and the commands that measured them); ``gam bench scale`` measures them again on
yours, and :func:`study_cost` takes yours in their place. :func:`run_cost` returns a
:class:`RunCost`; :func:`study_cost` writes ``<run>/cost/cost.json`` (its :meth:`RunCost.to_json`)
and ``cost.md``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["MEASURED_COSTS", "PAPER_MAP_FLOP_PER_SAMPLE", "RunCost", "StudiedCost", "UnitCosts",
           "affseq_episodes", "fixed_search_episodes", "format_cost", "run_cost", "study_cost"]


@dataclass(frozen=True)
class UnitCosts:
    """Core-seconds per unit of work (one core)."""

    per_tag: float  # per stable TAG collected
    per_rollout: float  # per labelling / evaluation rollout (N actions + the lift)
    per_env_step: float  # per RL environment step (one action)
    per_dqn_update: float  # per double-DQN update (batch 128, 3 x 256)
    per_map_step: float  # per MAP training step of the paper's network at batch 1024
    agent_step_wall: float  # wall seconds per training step of one agent with 2 env workers


MEASURED_COSTS = UnitCosts(per_tag=0.381, per_rollout=0.125, per_env_step=0.0353, per_dqn_update=0.010,
                           per_map_step=0.0774, agent_step_wall=1 / 19.0)
"""The per-unit costs ``gam bench`` measured on 3C scenes, as recorded in
docs/results/benchmarks.md (the machine, date and commands are there): ``per_tag`` from ``gam
bench collect``, ``per_rollout`` from the labelling rollouts, ``per_env_step`` and
``per_dqn_update`` from ``gam bench rl``, ``per_map_step`` from ``gam bench map`` and
``agent_step_wall`` from one agent's training with 2 env workers. ``gam bench scale`` measures
them on another machine."""

_PAPER_LAYERS = (268, 512, 512, 256, 3)
PAPER_MAP_FLOP_PER_SAMPLE = 6 * sum(a * b for a, b in itertools.pairwise(_PAPER_LAYERS))
"""Forward + backward matmul flops per sample of the paper's MAP (3.19 MFLOP)."""


def _map_flop_per_sample(n_features: int, hidden: tuple[int, ...], n_heads: int = 3) -> int:
    layers = (n_features, *hidden, n_heads)
    return 6 * sum(a * b for a, b in itertools.pairwise(layers))


@dataclass(frozen=True)
class RunCost:
    """What :func:`run_cost` estimates: core-hours per stage, their total, the critical path
    (one agent's sequential training, wall hours), the per-unit costs used, and the train
    stage's core-hours per kind of policy (``train_parts``: "DQN", "FixedCM", "AffCM", those
    the configuration trains)."""

    core_hours: Mapping[str, float]
    total_core_hours: float
    agent_hours: float
    costs: UnitCosts
    train_parts: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"core_hours": dict(self.core_hours), "total_core_hours": self.total_core_hours,
                "agent_hours": self.agent_hours, "costs": dataclasses.asdict(self.costs),
                "train_parts": dict(self.train_parts)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunCost:
        return cls(core_hours=dict(data["core_hours"]), total_core_hours=data["total_core_hours"],
                   agent_hours=data["agent_hours"], costs=UnitCosts(**data["costs"]),
                   train_parts=dict(data.get("train_parts", {})))  # older cost.json files lack the parts


def _dqn_agents(config: Any) -> list[str]:
    """The agents the train stage trains by double DQN (CM, HM); FixedCM and AffCM are priced
    by what they roll out (:func:`fixed_search_episodes`, AffCM's ``env_actions``)."""
    return [a for a in config.train.agents if a in ("CM", "HM")]


def fixed_search_episodes(config: Any) -> int:
    """The episodes one FixedCM search of ``config`` rolls out at most
    (:class:`~domains.hooks.rl.fixed_sequence.FixedSearchConfig`'s bound, ``tags * (12 + 11 N
    rounds) + finalists * confirm_tags`` for N = ``label.max_actions`` actions, fewer when a round
    changes nothing), with the screening and confirmation rows capped by the train TAGs
    (``grasps`` x ``collect.train``, the expected count)."""
    from domains.hooks.rl.fixed_sequence import FixedSearchConfig

    cfg = FixedSearchConfig(**dict(config.train.fixed))
    n_train = int(config.grasps * config.collect.train)
    screen = min(cfg.tags, n_train)
    confirm = min(cfg.confirm_tags, max(0, n_train - screen))
    per_round = 11 * config.label.max_actions
    return screen * (12 + per_round * cfg.rounds) + cfg.finalists * confirm


def affseq_episodes(config: Any) -> int:
    """The episodes one AffSeq training of ``config`` rolls out: 12 per drawn train TAG (K, at
    most the expected train TAGs ``grasps`` x ``collect.train``)."""
    from domains.hooks.experiments.sequence_affordance_training import sequence_tags

    return 12 * min(sequence_tags(config), max(2, int(config.grasps * config.collect.train)))


def _affcm_seconds(config: Any, costs: UnitCosts, n_validation: float) -> float:
    """Core-seconds of one AffCM policy iteration: its ``env_actions`` of data at
    ``per_env_step``, and at most ``rounds`` scorings of the validation TAGs
    (``validation_tags``, 0: every one) at ``per_rollout``."""
    from domains.hooks.experiments.affordance_training import affordance_config

    a = affordance_config(config, 0)
    scored = a.validation_tags or n_validation
    return a.env_actions * costs.per_env_step + a.rounds * scored * costs.per_rollout


def run_cost(config: Any, costs: UnitCosts = MEASURED_COSTS, n_features: int = 268) -> RunCost:
    """Core-hours per stage of ``config`` (a :class:`~domains.hooks.experiments.config.RunConfig`),
    the total, and the critical path (one agent's sequential training, in hours).

    ``n_features``: the MAP's input width (268: pose, rotation and the 256-d height map)."""
    c = config
    test_fraction = 1.0 - c.collect.train - c.collect.validation
    n_test = c.grasps * test_fraction
    instances = c.instances()  # every baseline, every training seed of every agent
    n_agents = len(_dqn_agents(c)) * c.train.seeds
    parts = {"DQN": n_agents * c.train.steps * (costs.per_env_step + costs.per_dqn_update)} if n_agents else {}
    if "FixedCM" in c.train.agents:
        parts["FixedCM"] = c.train.seeds * fixed_search_episodes(c) * costs.per_rollout
    if "AffCM" in c.train.agents:
        parts["AffCM"] = c.train.seeds * _affcm_seconds(c, costs, c.grasps * c.collect.validation)
    if "AffSeq" in c.train.agents:
        parts["AffSeq"] = c.train.seeds * affseq_episodes(c) * costs.per_rollout
    map_scale = (c.map.mlp.batch_size / 1024) * (_map_flop_per_sample(n_features, tuple(c.map.mlp.hidden_sizes))
                                                 / PAPER_MAP_FLOP_PER_SAMPLE)
    per_agent_step = costs.per_env_step + costs.per_dqn_update
    seconds = {
        "collect": c.grasps * costs.per_tag,
        "train": sum(parts.values()),
        "label": c.grasps * sum(c.label.rollouts[i.policy] for i in instances) * costs.per_rollout,
        "map": len(instances) * 2 * sum(c.map.mlp.steps_grid) * costs.per_map_step * map_scale,
        "evaluate": (c.evaluate.n_seeds * (c.evaluate.draws if c.evaluate.draws is not None else n_test)
                     * len(instances) * costs.per_rollout),
    }
    core_hours = {k: v / 3600 for k, v in seconds.items()}
    # measured, not modelled: 2 env workers reached 1.3x one worker's actions/s here, and the
    # learner's updates take a part of the wall time that the workers cannot hide
    step_wall = costs.agent_step_wall if c.train.n_envs >= 2 else per_agent_step
    agent_wall_h = c.train.steps * step_wall / 3600
    return RunCost(core_hours=core_hours, total_core_hours=sum(core_hours.values()),
                   agent_hours=agent_wall_h if _dqn_agents(c) else 0.0, costs=costs,
                   train_parts={k: v / 3600 for k, v in parts.items()})


def format_cost(config: Any, cost: RunCost, workers: int) -> str:
    """A plain-text table of :func:`run_cost` and the wall time on ``workers`` one-core workers
    (the stages but training spread perfectly; training at most one agent per worker, after
    FixedCM's search on every worker and AffCM in one process)."""
    lines = [f"{'stage':<10}{'core-hours':>14}{'wall on ' + str(workers) + ' workers':>22}"]
    total_wall = 0.0
    parts = dict(cost.train_parts)
    for stage, h in cost.core_hours.items():
        if stage == "train" and parts:
            wall = parts.get("FixedCM", 0.0) / workers + parts.get("AffCM", 0.0) + parts.get("AffSeq", 0.0) / workers
            if _dqn_agents(config):
                # agents side by side, n_envs workers each; more agents than that run in waves
                n_agents = len(_dqn_agents(config)) * config.train.seeds
                waves = math.ceil(n_agents / max(1, workers // config.train.n_envs))
                wall += cost.agent_hours * waves
        else:
            wall = h / workers
        total_wall += wall
        lines.append(f"{stage:<10}{h:14,.1f}{_hours(wall):>22}")
    lines.append(f"{'total':<10}{cost.total_core_hours:14,.1f}{_hours(total_wall):>22}")
    lines.append(f"critical path: one agent's {config.train.steps:,} sequential steps take "
                 f"{_hours(cost.agent_hours)} (train.n_envs = {config.train.n_envs})")
    seeds = f" x {config.train.seeds} seeds" if config.train.seeds > 1 else ""
    if "FixedCM" in parts:
        lines.append(f"train includes the FixedCM search: {fixed_search_episodes(config):,} episodes{seeds} at "
                     f"most, {parts['FixedCM']:,.2f} core-hours")
    if "AffCM" in parts:
        from domains.hooks.experiments.affordance_training import affordance_config

        lines.append(f"train includes AffCM: {affordance_config(config, 0).env_actions:,} env actions{seeds} and "
                     f"its rounds' validation episodes, {parts['AffCM']:,.2f} core-hours")
    if "AffSeq" in parts:
        lines.append(f"train includes AffSeq: {affseq_episodes(config):,} constant-sequence episodes{seeds}, "
                     f"{parts['AffSeq']:,.2f} core-hours")
    return "\n".join(lines)


@dataclass(frozen=True)
class StudiedCost:
    """``gam study cost``'s result: the run's cost, the MAP input width and workers it assumed,
    and the table printed (``text``)."""

    run: str
    cost: RunCost
    n_features: int
    workers: int
    text: str

    def to_json(self) -> dict[str, Any]:
        return {"run": self.run, **self.cost.to_json(), "n_features": self.n_features, "workers": self.workers}


def study_cost(run_dir: str | Path, *, workers: int, n_features: int | None = None,
               costs: Mapping[str, float] | None = None) -> StudiedCost:
    """The cost of the run folder's configuration (``config.json``) on ``workers`` one-core
    workers, ``costs`` replacing measured per-unit costs by name; ``n_features`` None: the
    run's MAP input width (the TAGs' ``feature_dim`` + the pose, else 268). Writes
    ``cost/cost.json`` and ``cost/cost.md``."""
    from affordance.atomic import write_json_atomic, write_text_atomic
    from domains.hooks.experiments.config import RunConfig
    from domains.hooks.grasping.protocol import POSE_DIM

    run_dir = Path(run_dir)
    config = RunConfig.load(run_dir / "config.json")
    if n_features is None:
        manifest = run_dir / "tags" / "manifest.json"
        dim = json.loads(manifest.read_text(encoding="utf-8")).get("feature_dim") if manifest.is_file() else None
        n_features = POSE_DIM + int(dim) if isinstance(dim, int) else 268
    unit = dataclasses.replace(MEASURED_COSTS, **dict(costs or {}))
    cost = run_cost(config, unit, n_features=n_features)
    text = (f"run {config.name!r}: task {config.task}, {config.grasps:,} TAGs, MAP input {n_features}\n"
            + format_cost(config, cost, workers))
    result = StudiedCost(run=run_dir.name, cost=cost, n_features=n_features, workers=workers, text=text)
    write_json_atomic(run_dir / "cost" / "cost.json", result.to_json())
    write_text_atomic(run_dir / "cost" / "cost.md", "```\n" + text + "\n```\n")
    return result


def _hours(h: float) -> str:
    if h < 1 / 60:
        return f"{h * 3600:.0f} s"
    if h < 1:
        return f"{h * 60:.1f} min"
    if h < 48:
        return f"{h:.1f} h"
    return f"{h / 24:.1f} days"
