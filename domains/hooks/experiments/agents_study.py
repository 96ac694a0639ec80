"""The policies on the same held-out test TAGs: SLM, RandomCM and trained CM / HM agents over
several training seeds (issue "the paper's manipulation policy", item 4; paper Fig. 7 rows
SLM, HM, CM).

For a run folder with a TAG dataset (``runs/NAME/tags``), every *test*-split TAG is executed
by each policy: SLM and the greedy agents once (they are deterministic), RandomCM
``random_rollouts`` times with rollout stream ``SeedSequence(seed, spawn_key=(row, r))``. An
agent row pools its training seeds: success % of all (seed, TAG) episodes with a two-sided
Clopper-Pearson interval, plus each seed's own rate. The agents are trained first when their
folder ``runs/NAME/agents/<A>-s<seed>/policy.npz`` is missing (:func:`train_hook_agent`, train
scenes only; their curves use validation scenes), so test scenes are seen only here.
``FixedCM`` among the agents is the run's best constant sequence of each training seed
(``agents/FixedCM-s<seed>/``, issue 24's reference row), searched first on the train TAGs when
missing (:func:`~domains.hooks.experiments.fixed_search.train_fixed_sequence`, the train stage's
search); every DQN agent is then also compared with it, paired by TAG.

Every episode is the run's: the settings come from the run folder's ``config.json`` (its
:class:`~domains.hooks.experiments.config.RunConfig`: ``label.max_actions``,
``label.slm_lift_height``, the ``gripper`` overrides, e.g. of ``gam run --grip-force``), and a
missing agent is trained with the run's ``train.observation``, gripper and ``max_actions`` and
the run's ``train`` section (its steps, env workers and DQN fields; ``train_overrides`` replaces
some of them by name). A folder of ``gam collect``
alone has no ``config.json``; it is studied with :class:`RunConfig`'s defaults for its task. An
agent already in the folder whose recorded task, actions, ``max_actions`` or gripper differ from
the run's is refused (:class:`~domains.hooks.errors.InvalidConfigError`), not measured. The
settings used are in ``results.json`` (``settings``).

Beside the separate intervals, each agent is compared with each baseline *paired by TAG*: the
mean over test TAGs of (the agent's success over its seeds minus the baseline's over its
rollouts), with a 95 % interval from resampling whole test scenes (TAGs of one tangle share
their fate, so the TAG-level Clopper-Pearson intervals are too narrow for a comparison). With
several training seeds, each seed is also compared on its own, with RandomCM and with FixedCM
of the same seed (``seed`` on the pair; ``per_tag_success`` then holds ``<policy>-s<seed>``
too), and every pair records whether the two Clopper-Pearson intervals are disjoint.

Output ``runs/NAME/study-agents/``: ``results.json`` (config, per policy and seed the counts and
rates, the paired differences, the test rows and scenes and every policy's per-TAG success
rate, from which an independent script can recompute every figure), ``table.md`` and
``policies.png`` (success, drop and NGOM bars with intervals) and ``curves.png`` (every agent's
learning curve, one line per seed), and ``outcomes/<policy>/`` (each policy's per-TAG
outcomes in the core's chunk store, :class:`affordance.store.ChunkStore`, keyed by the TAG
manifest, the rollout settings and the policy file, one chunk per 32 rows: a rerun, e.g. with
another agent added, rolls out only what is new, and a killed study resumes by chunk).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordance.atomic import write_json_atomic, write_text_atomic
from affordance.execution import ExecutorOptions
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.evaluation import binomial_interval, paired_scene_bootstrap
from domains.hooks.experiments.labels import RolloutJob, load_tags, run_rollouts
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from domains.hooks.experiments.results import Interval, PolicyFigures
from domains.hooks.figures import save_figure
from domains.hooks.rl.fixed_sequence import FIXED_CM
from domains.hooks.rl.hook_training import gripper_json
from domains.hooks.rl.learning_curve import plot_seed_curves, read_curve

__all__ = ["AgentsStudyResults", "PairedDifference", "StudiedPolicy", "format_agents_table", "study_agents"]


def _outcomes_key(tags: Path, job: RolloutJob) -> dict[str, Any]:
    """What decides one policy's per-TAG outcomes (the chunk store's key; each chunk adds its
    rows): the TAG manifest (its SHA-256), the rollout settings and the policy file (SHA-256)."""
    import dataclasses
    import hashlib

    fields = {f.name: getattr(job, f.name) for f in dataclasses.fields(job) if f.name not in ("tags_path", "agent_path")}
    return {"what": "agents study: per-TAG mean outcomes [success, drop, ngom]",
            "tags_manifest": hashlib.sha256((tags / "manifest.json").read_bytes()).hexdigest(),
            "job": json.loads(json.dumps(fields, sort_keys=True, default=str)),
            "agent_sha256": None if job.agent_path is None else hashlib.sha256(Path(job.agent_path).read_bytes()).hexdigest()}


def run_settings(run_dir: str | Path, task: str) -> tuple[RunConfig, bool]:
    """The run's :class:`RunConfig` (``run_dir/config.json``) and True, or, for a folder without
    one (``gam collect`` alone), RunConfig's defaults for ``task`` and False. A config whose task
    is not the TAGs' raises :class:`InvalidConfigError`."""
    path = Path(run_dir) / "config.json"
    if not path.exists():
        return RunConfig(task=task), False
    config = RunConfig.load(path)
    if config.task != task:
        raise InvalidConfigError(f"{str(path)!r} is a run of task {config.task}, but its TAGs are of task {task}")
    return config, True


def _rollout_job(tags: Path, config: RunConfig, policy: str, n_rollouts: int, seed: int,
                 agent_path: str | None) -> RolloutJob:
    """The rollouts of ``policy`` under the run's settings (max actions, SLM lift, gripper)."""
    return RolloutJob(tags_path=str(tags), task=config.task, policy=policy,
                      slm_lift_height=config.label.slm_lift_height, max_actions=config.label.max_actions,
                      n_rollouts=n_rollouts, seed=seed, agent_path=agent_path, gripper=config.gripper_items())


def _agent_mismatches(folder: Path, actions: str, config: RunConfig) -> list[str]:
    """What of the agent in ``folder``'s recorded environment (task, actions, max actions,
    gripper) is not the run's: [] when its episodes are the run's. A policy that records no
    ``max_actions`` (written before it was recorded) is not judged on it; one without a
    ``gripper`` had the default gripper."""
    from domains.hooks.rl.agent import DQNPolicy
    from domains.hooks.rl.hook_training import gripper_json

    meta = DQNPolicy.load(folder / "policy.npz").meta
    want = {"task": config.task, "actions": actions.upper(), "max_actions": config.label.max_actions,
            "gripper": gripper_json(config.gripper_items()) or None}
    return [f"{k} is {meta.get(k)!r}, the run's is {v!r}" for k, v in want.items()
            if meta.get(k) != v and (k == "gripper" or k in meta)]


def _outcomes(job: RolloutJob, rows: np.ndarray, workers: int | ExecutorOptions, progress: bool, chunk: int = 32,
              cache: Path | None = None) -> np.ndarray:
    """Per-episode mean outcomes (len(rows), 3) [success, drop, ngom] of ``job`` from ``rows``;
    with ``cache`` (a folder), each chunk of ``chunk`` rows is kept there in the core's chunk store
    (:func:`_outcomes_key`) as it finishes, and only the chunks it lacks (or holds damaged) are
    rolled out; the outcomes are the store's aligned arrays of the chunks, in ``rows``' order."""
    from affordance.store import ChunkStore

    chunks = [np.asarray(rows[i:i + chunk], np.int64) for i in range(0, rows.size, chunk)]
    ids = [{"rows": c.tolist()} for c in chunks]
    store = None if cache is None else ChunkStore(cache, _outcomes_key(Path(job.tags_path), job))
    todo = [j for j in range(len(chunks)) if store is None or store.get(ids[j]) is None]
    out = np.zeros((rows.size, 3))
    pos = {int(r): i for i, r in enumerate(rows)}

    def keep(i: int, result: Any) -> None:
        r, Y, _std, _flags = result
        if store is not None:
            store.put(ids[todo[i]], {"row": np.asarray(r, np.int64), "outcomes": np.asarray(Y, np.float64)})
        for j, row in enumerate(r):
            out[pos[int(row)]] = Y[j]

    if todo:
        run_rollouts([(job, chunks[j]) for j in todo], keep, workers=workers, progress=progress,
                     desc=f"test {job.policy}")
    if store is None or not ids:
        return out
    store.retain(ids)  # the chunks of earlier settings go
    got = store.aligned(ids)
    if not np.array_equal(got["row"], np.asarray(rows, np.int64)):
        raise InvalidConfigError(f"the outcome chunks in {str(cache)!r} do not cover the rows asked for")
    return got["outcomes"]


def _fixed_sequence(run_dir: Path, config: RunConfig, seed: int, workers: int | ExecutorOptions,
                    progress: bool) -> tuple[Path, dict[str, Any]]:
    """The run's FixedCM of training seed ``seed`` (its folder and what the study records of it),
    searched on the train TAGs first when the folder is missing; one of another configuration
    (another gripper, episode length, search or fingerprint) raises :class:`InvalidConfigError`."""
    import os
    import secrets

    from domains.hooks.experiments.fixed_search import fixed_mismatches, train_fixed_sequence
    from domains.hooks.rl.fixed_sequence import FixedSequence, fixed_sequence_dir

    d = fixed_sequence_dir(run_dir, seed)
    if not (d / "policy.npz").exists():
        options = workers if isinstance(workers, ExecutorOptions) else ExecutorOptions(workers=workers)
        train_fixed_sequence(run_dir, config, seed, options, f"{os.getpid()}-{secrets.token_hex(4)}", progress)
    problems = fixed_mismatches(d, config, seed)
    if problems:
        raise InvalidConfigError(f"the FixedCM sequence at {str(d)!r} is not this run's search: {'; '.join(problems)} "
                                 "(delete it to search one with the run's settings)")
    policy = FixedSequence.load(d / "policy.npz")
    return d, {"sequence": list(policy.action_names), "searched_on": "train TAGs"}


def _dqn_agent(run_dir: Path, task: str, config: RunConfig, actions: str, seed: int,
               train_overrides: Mapping[str, Any] | None, progress: bool) -> tuple[Path, dict[str, Any]]:
    """The run's ``actions`` agent of training seed ``seed`` (its folder and what the study
    records of it), trained first with the run's settings when its folder is missing; one
    trained in other episodes (task, actions, max actions, gripper) raises :class:`InvalidConfigError`."""
    from domains.hooks.rl.hook_training import agent_dir, train_hook_agent

    d = agent_dir(run_dir, actions, seed)
    if not (d / "policy.npz").exists():
        agent_dqn = _training(config, seed, train_overrides)
        train_hook_agent(run_dir, task, actions, agent_dqn, max_actions=config.label.max_actions,
                         observation=config.train.observation, gripper=config.episode_gripper(), progress=progress)
    problems = _agent_mismatches(d, actions, config)
    if problems:
        raise InvalidConfigError(f"the agent at {str(d)!r} was not trained in this run's episodes: "
                                 f"{'; '.join(problems)} (delete it to train one with the run's settings)")
    meta = json.loads((d / "config.json").read_text())
    return d, {"steps": meta["dqn"]["total_steps"], "config": meta["dqn"],
               "observation": meta["meta"].get("observation", "world")}


def _training(config: RunConfig, seed: int, overrides: Mapping[str, Any] | None) -> Any:
    """The DQN configuration a missing agent of ``seed`` is trained with: the run's train
    section with ``overrides`` (DQNConfig fields) replaced; a field DQNConfig does not have, or
    a bad value, raises :class:`InvalidConfigError`."""
    from domains.hooks.rl.dqn import DQNConfig

    base = config.train.dqn_config(seed)
    if not overrides:
        return base
    bad = sorted(set(overrides) - set(DQNConfig.model_fields) | {"seed"} & set(overrides))
    if bad:
        raise InvalidConfigError(f"train_overrides cannot set {bad} (DQNConfig fields but the seed)")
    try:
        return DQNConfig(**{**base.model_dump(), **overrides})
    except ValueError as err:
        raise InvalidConfigError(f"train_overrides {dict(overrides)}: {err}") from None


def _summary(Y: np.ndarray, episodes_per_row: int, confidence: float) -> PolicyFigures:
    n = Y.shape[0] * episodes_per_row
    k_s = round(float(Y[:, MEASUREMENT_INDEX["success"]].sum()) * episodes_per_row)
    k_d = round(float(Y[:, MEASUREMENT_INDEX["drop"]].sum()) * episodes_per_row)
    lo, hi = binomial_interval(k_s, n, confidence)
    dlo, dhi = binomial_interval(k_d, n, confidence)
    ngom = Y[:, MEASUREMENT_INDEX["ngom"]]
    half = 1.959964 * float(ngom.std(ddof=1) / np.sqrt(ngom.size)) if ngom.size > 1 else None
    return PolicyFigures(episodes=n, successes=k_s, success_pct=100.0 * k_s / n,
                         success_ci=Interval(100.0 * (lo or 0.0), 100.0 * (hi or 0.0)), drops=k_d,
                         dropped_pct=100.0 * k_d / n, dropped_ci=Interval(100.0 * (dlo or 0.0), 100.0 * (dhi or 0.0)),
                         ngom_mean=float(ngom.mean()), ngom_ci_half=half)


@dataclass(frozen=True)
class StudiedPolicy:
    """One policy of the study: a ``baseline`` (SLM, RandomCM) or an ``agent`` pooled over its
    training seeds (``per_seed``: each seed's own figures)."""

    kind: str
    figures: PolicyFigures
    per_seed: tuple[tuple[int, PolicyFigures], ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {**self.figures.to_json(), "per_seed": [{"seed": s, **f.to_json()} for s, f in self.per_seed],
                "kind": self.kind}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> StudiedPolicy:
        return cls(kind=data["kind"], figures=PolicyFigures.from_json(data),
                   per_seed=tuple((int(d["seed"]), PolicyFigures.from_json(d)) for d in data["per_seed"]))


@dataclass(frozen=True)
class PairedDifference:
    """An agent against a baseline, paired by test TAG: the mean success difference (points)
    and its scene-bootstrap interval; ``seed``: that training seed of the agent alone (against
    FixedCM: FixedCM of the same seed), None for the seeds pooled; ``intervals_disjoint``:
    whether the two success Clopper-Pearson intervals do not overlap (None: not recorded)."""

    policy: str
    baseline: str
    difference_pts: float
    scene_bootstrap_ci: Interval
    seed: int | None = None
    intervals_disjoint: bool | None = None

    def to_json(self) -> dict[str, Any]:
        return {"policy": self.policy, "baseline": self.baseline, "difference_pts": self.difference_pts,
                "scene_bootstrap_ci": self.scene_bootstrap_ci.to_json(), "seed": self.seed,
                "intervals_disjoint": self.intervals_disjoint}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PairedDifference:
        return cls(policy=data["policy"], baseline=data["baseline"], difference_pts=data["difference_pts"],
                   scene_bootstrap_ci=Interval.from_json(data["scene_bootstrap_ci"]), seed=data.get("seed"),
                   intervals_disjoint=data.get("intervals_disjoint"))


def _disjoint(a: Interval, b: Interval) -> bool:
    """Whether two intervals (percent) do not overlap."""
    return (a.lo or 0.0) > (b.hi or 0.0) or (b.lo or 0.0) > (a.hi or 0.0)


@dataclass(frozen=True)
class AgentsStudyResults:
    """``study-agents/results.json`` (module docstring): the test TAGs, the settings used, per
    policy its :class:`StudiedPolicy`, the paired differences, the trained agents' records and
    every policy's per-TAG success rate."""

    task: str
    n_test_tags: int
    n_test_scenes: int
    seeds: tuple[int, ...]
    random_rollouts: int
    rollout_seed: int
    confidence: float
    settings: Mapping[str, Any]
    policies: Mapping[str, StudiedPolicy]
    paired: tuple[PairedDifference, ...]
    agents: Mapping[str, Mapping[str, Any]]
    test_rows: tuple[int, ...]
    test_scenes: tuple[int, ...]
    per_tag_success: Mapping[str, tuple[float, ...]]

    def to_json(self) -> dict[str, Any]:
        return {"task": self.task, "n_test_tags": self.n_test_tags, "n_test_scenes": self.n_test_scenes,
                "seeds": list(self.seeds), "random_rollouts": self.random_rollouts, "rollout_seed": self.rollout_seed,
                "confidence": self.confidence, "settings": dict(self.settings),
                "policies": {n: p.to_json() for n, p in self.policies.items()},
                "paired": [p.to_json() for p in self.paired], "agents": {k: dict(v) for k, v in self.agents.items()},
                "test_rows": list(self.test_rows), "test_scenes": list(self.test_scenes),
                "per_tag_success": {n: list(v) for n, v in self.per_tag_success.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> AgentsStudyResults:
        return cls(task=data["task"], n_test_tags=data["n_test_tags"], n_test_scenes=data["n_test_scenes"],
                   seeds=tuple(data["seeds"]), random_rollouts=data["random_rollouts"],
                   rollout_seed=data["rollout_seed"], confidence=data["confidence"], settings=dict(data["settings"]),
                   policies={n: StudiedPolicy.from_json(p) for n, p in data["policies"].items()},
                   paired=tuple(PairedDifference.from_json(p) for p in data["paired"]),
                   agents=dict(data["agents"]), test_rows=tuple(data["test_rows"]),
                   test_scenes=tuple(data["test_scenes"]),
                   per_tag_success={n: tuple(v) for n, v in data["per_tag_success"].items()})

    @classmethod
    def load(cls, path: str | Path) -> AgentsStudyResults:
        return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))


def study_agents(
    run_dir: str | Path,
    *,
    agents: Sequence[str] = ("CM", "HM"),
    seeds: Sequence[int] = (0, 1, 2),
    train_overrides: Mapping[str, Any] | None = None,
    random_rollouts: int = 3,
    rollout_seed: int = 0,
    confidence: float = 0.95,
    workers: int | ExecutorOptions = 1,
    progress: bool = True,
) -> AgentsStudyResults:
    """Train missing agents with the run's ``train`` section (:meth:`TrainSection.dqn_config` of
    each of ``seeds``) with the :class:`~domains.hooks.rl.dqn.DQNConfig` fields of
    ``train_overrides`` replaced (``total_steps``, ``n_envs``, ``epsilon_decay_steps`` ...),
    execute every policy on every test TAG under the run's settings, write ``study-agents/``
    (module doc)."""
    from domains.hooks.rl.hook_training import agent_dir

    run_dir = Path(run_dir)
    table = load_tags(run_dir / "tags")
    config, from_run = run_settings(run_dir, table.task)
    test = table.rows_of("test")
    if test.size == 0:
        raise InvalidConfigError(f"{run_dir}/tags has no test TAGs")
    cache = run_dir / "study-agents" / "outcomes"  # a rerun (e.g. with another agent) reuses these
    for legacy in cache.glob("*.npz"):  # one file per policy, before the chunk store: not read
        legacy.unlink()
    policies: dict[str, StudiedPolicy] = {}
    success: dict[str, np.ndarray] = {}  # per test TAG: success rate (over rollouts, or seeds)
    for name, reps in (("SLM", 1), ("RandomCM", random_rollouts)):
        Y = _outcomes(_rollout_job(table.path, config, name, reps, rollout_seed, None), test, workers, progress,
                      cache=cache / name)
        policies[name] = StudiedPolicy(kind="baseline", figures=_summary(Y, reps, confidence))
        success[name] = Y[:, MEASUREMENT_INDEX["success"]]
    trained: dict[str, Any] = {}
    by_seed: dict[tuple[str, int], np.ndarray] = {}  # (policy, seed): per test TAG success of that seed
    for a in agents:
        per_seed: list[tuple[int, PolicyFigures]] = []
        Ys = []
        for s in map(int, seeds):
            d, trained[f"{a}-s{s}"] = (_fixed_sequence(run_dir, config, s, workers, progress) if a == FIXED_CM else
                                       _dqn_agent(run_dir, table.task, config, a, s, train_overrides, progress))
            Y = _outcomes(_rollout_job(table.path, config, a, 1, rollout_seed, str(d / "policy.npz")), test,
                          workers, progress, cache=cache / f"{a}-s{s}")
            Ys.append(Y)
            per_seed.append((s, _summary(Y, 1, confidence)))
            by_seed[(a, s)] = Y[:, MEASUREMENT_INDEX["success"]]
        policies[a] = StudiedPolicy(kind="agent", figures=_summary(np.concatenate(Ys), 1, confidence),
                                    per_seed=tuple(per_seed))
        success[a] = np.mean([Y[:, MEASUREMENT_INDEX["success"]] for Y in Ys], axis=0)
    scenes = table.scene_ids[test]
    paired = []

    def pair(a: str, b: str, diff: np.ndarray, fa: PolicyFigures, fb: PolicyFigures,
             seed: int | None = None) -> PairedDifference:
        lo, hi = paired_scene_bootstrap(scenes, diff, confidence, seed=rollout_seed)
        return PairedDifference(policy=a, baseline=b, difference_pts=100.0 * float(diff.mean()),
                                scene_bootstrap_ci=Interval(lo, hi), seed=seed,
                                intervals_disjoint=_disjoint(fa.success_ci, fb.success_ci))

    for a in agents:
        for b in ("RandomCM", "SLM", *((FIXED_CM,) if FIXED_CM in agents and a != FIXED_CM else ())):
            paired.append(pair(a, b, success[a] - success[b], policies[a].figures, policies[b].figures))
    if len(seeds) > 1:  # each training seed on its own: against RandomCM, and FixedCM of the same seed
        fixed = dict(policies[FIXED_CM].per_seed) if FIXED_CM in agents else {}
        for a in agents:
            mine = dict(policies[a].per_seed)
            for s in map(int, seeds):
                paired.append(pair(a, "RandomCM", by_seed[(a, s)] - success["RandomCM"], mine[s],
                                   policies["RandomCM"].figures, s))
                if fixed and a != FIXED_CM:
                    paired.append(pair(a, FIXED_CM, by_seed[(a, s)] - by_seed[(FIXED_CM, s)], mine[s], fixed[s], s))
    results = AgentsStudyResults(
        task=table.task, n_test_tags=int(test.size), n_test_scenes=int(np.unique(scenes).size),
        seeds=tuple(map(int, seeds)), random_rollouts=random_rollouts, rollout_seed=rollout_seed,
        confidence=confidence, settings={"source": "config.json" if from_run else "RunConfig defaults",
                            "train_overrides": dict(train_overrides or {}),
                            "max_actions": config.label.max_actions,
                            "slm_lift_height": config.label.slm_lift_height,
                            "gripper": gripper_json(config.gripper_items()),
                            "observation": config.train.observation},
        policies=policies, paired=tuple(paired), agents=trained, test_rows=tuple(test.tolist()),
        test_scenes=tuple(scenes.tolist()),
        per_tag_success={**{name: tuple(v.tolist()) for name, v in success.items()},
                         **({f"{a}-s{s}": tuple(v.tolist()) for (a, s), v in by_seed.items()} if len(seeds) > 1 else {})})
    out = run_dir / "study-agents"
    write_json_atomic(out / "results.json", results.to_json())
    write_text_atomic(out / "table.md", format_agents_table(results))
    _figure(results, out / "policies.png")
    curves = {f"{a} seed {s}": read_curve(agent_dir(run_dir, a, s) / "curve.csv") for a in agents for s in seeds
              if a != FIXED_CM and (agent_dir(run_dir, a, s) / "curve.csv").exists()}
    if curves:
        plot_seed_curves(curves, out / "curves.png", title=f"{table.task}: double DQN, greedy on validation scenes")
    return results


def format_agents_table(results: AgentsStudyResults) -> str:
    """Markdown table: one row per policy (agents pooled over seeds, then each seed)."""
    lines = [f"Task {results.task}: {results.n_test_tags} test TAGs on {results.n_test_scenes} held-out "
             f"scenes; {100 * results.confidence:.0f} % Clopper-Pearson intervals.\n",
             "| policy | episodes | success % [CI] | dropped % [CI] | NGOM (m) |", "|---|---|---|---|---|"]

    def row(name: str, r: PolicyFigures) -> str:
        half = "" if r.ngom_ci_half is None else f" +- {r.ngom_ci_half:.3f}"
        return (f"| {name} | {r.episodes} | {r.success_pct:.1f} [{r.success_ci.lo or 0.0:.1f}, "
                f"{r.success_ci.hi or 0.0:.1f}] | {r.dropped_pct:.1f} [{r.dropped_ci.lo or 0.0:.1f}, "
                f"{r.dropped_ci.hi or 0.0:.1f}] | {r.ngom_mean:.3f}{half} |")

    for name, r in results.policies.items():
        label = name if r.kind == "baseline" else f"{name} (seeds {', '.join(map(str, results.seeds))} pooled)"
        lines.append(row(label, r.figures))
        for seed, f in r.per_seed:
            lines.append(row(f"&nbsp;&nbsp;{name} seed {seed}", f))
    if results.paired:
        lines += ["", "Paired by test TAG (the agent's success over its seeds, or one seed's, minus the baseline's "
                  "over its rollouts; against FixedCM per seed, FixedCM of the same seed), whole test scenes "
                  "resampled 2,000 times; \"CP\": whether the two Clopper-Pearson intervals above are disjoint:", "",
                  "| agent - baseline | seed | success difference (points) | scene-bootstrap CI | CP |",
                  "|---|---|---|---|---|"]
        for p in results.paired:
            lo, hi = p.scene_bootstrap_ci.lo or 0.0, p.scene_bootstrap_ci.hi or 0.0
            cp = {True: "disjoint", False: "overlap", None: ""}[p.intervals_disjoint]
            lines.append(f"| {p.policy} - {p.baseline} | {'pooled' if p.seed is None else p.seed} | "
                         f"{p.difference_pts:+.1f} | [{lo:+.1f}, {hi:+.1f}] | {cp} |")
    return "\n".join(lines) + "\n"


def _figure(results: AgentsStudyResults, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results.policies)
    figures = [results.policies[n].figures for n in names]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    for ax, (key, ci, label) in zip(axes, (("success_pct", "success_ci", "success % (95 % CI)"),
                                           ("dropped_pct", "dropped_ci", "dropped % (95 % CI)"),
                                           ("ngom_mean", None, "NGOM (m)")), strict=True):
        vals = [getattr(f, key) for f in figures]
        if ci:
            lo = [v - (getattr(f, ci).lo or 0.0) for f, v in zip(figures, vals, strict=True)]
            hi = [(getattr(f, ci).hi or 0.0) - v for f, v in zip(figures, vals, strict=True)]
            ax.bar(names, vals, yerr=[lo, hi], capsize=4, color="#7aa6c2")
        else:
            err = [f.ngom_ci_half or 0.0 for f in figures]
            ax.bar(names, vals, yerr=err, capsize=4, color="#c2a27a")
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{results.task}: policies on {results.n_test_tags} held-out test TAGs "
                 f"(agents: seeds {list(results.seeds)} pooled)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
