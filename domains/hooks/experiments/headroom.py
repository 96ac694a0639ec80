"""How much can the CM actions matter? (``gam study headroom``)

After a grasp (a TAG) the CM agent plays three of the twelve CM actions and the env lifts; the
episode's outcome is success, drop and NGOM. If the grasp alone decided the outcome, no action
policy could gain over uniformly random actions (RandomCM), whatever it learns. This study
measures that headroom on a finished run's held-out TAGs, from the run's own episode (its
``config.json``: the task, ``max_actions``, the gripper of every episode after the grasp,
:meth:`~domains.hooks.experiments.config.RunConfig.episode_gripper`).

From each TAG of the chosen split (``test``, ``validation`` or ``held-out`` = both; ``n_tags``
of them drawn with ``SeedSequence([seed, 0])``, or all) it rolls out, with the labelling's
episode (restore the scene and the recorded grasp, play the actions, the env's lift):

* the 12 *constant* sequences ("a three times" for each CM action a), through
  :class:`~domains.hooks.experiments.fixed_search.SequenceRolloutTask` (FixedCM's rollouts);
* ``k`` RandomCM episodes (:class:`~domains.hooks.experiments.labels.RolloutTask`, policy
  RandomCM, one rollout per row, draw ``j`` seeded by ``SeedSequence([seed, 1, j])``);
* optionally one greedy episode of a trained CM agent (the run's ``agents/CM-s<train seed>``
  or a ``policy.npz`` given);
* the 12 constants again from ``perturbations`` perturbed grasps of each TAG (the grasped hook
  moved and turned by ``sigma_position`` m / ``sigma_rotation`` rad per axis, replicate ``j``
  of row ``r`` drawn as ``gam study signal`` draws it:
  :class:`~domains.hooks.experiments.signal._PerturbedTask`, the same perturbed grasp for every
  constant), to tell an oracle that exploits a TAG's robust preference for an action from one
  that picks whichever sequence happens to succeed from that exact state.

The physics is deterministic, so each (TAG, sequence) has one outcome. Per measurement
(success; drop) it reports, each with a percentile interval from resampling whole scenes
(:mod:`affordance.statistics`; TAGs of one scene share its tangle):

* RandomCM's rate (the mean over its ``k`` draws per TAG), each constant sequence's rate, the
  best constant chosen on these TAGs (optimistic) and chosen leave-one-scene-out (each scene
  gets the constant best on the others), the agent's rate, and each row minus RandomCM paired
  per TAG;
* the *oracles*: a TAG counts as a success if any sequence of a set succeeds (the 12
  constants; the ``k`` random ones; every sequence rolled; and, for ``k`` < 12, ``k`` of the
  constants, averaged exactly over every k-subset, to compare with the random draws at the same
  count). The oracle over the constants is
  what a policy that sees the TAG and picks one of the 12 constants perfectly would get: a lower
  bound on the ceiling of any policy that sees the TAG. For drops the oracle counts a TAG as
  dropped only if every sequence drops it;
* from the perturbed grasps: the % of (TAG, constant) success outcomes that flip, the oracle
  over the constants there, and the *recorded grasp's oracle picks* scored there (per TAG the
  mean over the constants that succeeded from the recorded grasp, all 12 where none did): what
  a policy that knew every outcome of the recorded grasp would get from a grasp a hair away;
* the *spread*: the fraction of TAGs where every sequence of a set fails (0), every one
  succeeds (1) -- there the grasp decides -- and the rest (mixed);
* the *variance shares*: for the constants (a full TAG x action table without replication) the
  sums of squares of the TAG main effect, the action main effect (what a fixed sequence can
  exploit) and their interaction (what only a policy that tells TAGs apart can exploit) as
  fractions of the total; for the random draws the one-way random-effects (ANOVA) share of the
  between-TAG variance, ``s_b / (s_b + s_w)`` with ``s_b = max(0, (MSB - MSW) / k)``,
  ``s_w = MSW``.

Every finished chunk of rollouts (one sequence or draw on ``label.chunk_rows`` rows) is kept at
once in ``<output>/parts/`` by the core's :class:`~affordance.store.ChunkStore`, keyed by the
TAG dataset's identity, the episode's settings and the chunk's sequence, seed and inputs, so a
killed study resumes with the missing chunks alone. Writes ``<output>/`` (default
``<run>/headroom/``): ``headroom.json`` (:class:`HeadroomResults`), ``headroom.md``,
``headroom.png`` and ``episodes.csv`` (every episode: row, scene, set, sequence, seed, success,
drop, NGOM), from which every figure can be recomputed; ``sequences/`` holds the constants'
sequence files the perturbed rollouts play.
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordance.atomic import write_json_atomic, write_text_atomic
from affordance.execution import ExecutorOptions, executor_for, imap
from affordance.statistics import cluster_bootstrap_ratio
from affordance.store import ChunkStore, sha256_file
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig, RunError
from domains.hooks.experiments.evaluation import _chunk_identity, paired_scene_bootstrap
from domains.hooks.experiments.fixed_search import SequenceRolloutTask
from domains.hooks.experiments.labels import (
    ChunkResult,
    RolloutJob,
    RolloutTask,
    TAGTable,
    load_tags,
    run_rollouts,
    tags_identity,
)
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from domains.hooks.experiments.results import Interval

__all__ = ["SPLIT_CHOICES", "Estimate", "HeadroomResults", "SequenceRow", "Share", "Spread", "format_headroom",
           "headroom_outcomes", "study_headroom"]

SPLIT_CHOICES = ("test", "validation", "held-out")
"""The TAG rows a study may draw from: one held-out split, or both (``held-out``)."""
N_BOOT = 2000
EPISODES_FILE = "episodes.csv"
_MEASURES = ("success", "drop")


@dataclass(frozen=True)
class Estimate:
    """A rate in % (or a difference in points) with its scene-bootstrap interval; ``value``
    None when undefined (e.g. a variance share of a table without variance)."""

    value: float | None
    ci: Interval

    def to_json(self) -> dict[str, Any]:
        return {"value": self.value, "ci": self.ci.to_json()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Estimate:
        return cls(value=data["value"], ci=Interval.from_json(data["ci"]))

    def cell(self, digits: int = 1) -> str:
        if self.value is None:
            return "-"
        if self.ci.lo is None or self.ci.hi is None:
            return f"{self.value:.{digits}f}"
        return f"{self.value:.{digits}f} [{self.ci.lo:.{digits}f}, {self.ci.hi:.{digits}f}]"


@dataclass(frozen=True)
class SequenceRow:
    """One row of the table: a policy or set of sequences (``kind``: random, constant, best
    constant, agent, oracle), its success and drop rates (%) and each minus RandomCM paired per
    TAG (points)."""

    name: str
    kind: str
    success: Estimate
    drop: Estimate
    success_vs_random: Estimate
    drop_vs_random: Estimate

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "success": self.success.to_json(), "drop": self.drop.to_json(),
                "success_vs_random": self.success_vs_random.to_json(), "drop_vs_random": self.drop_vs_random.to_json()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SequenceRow:
        return cls(name=data["name"], kind=data["kind"], success=Estimate.from_json(data["success"]),
                   drop=Estimate.from_json(data["drop"]),
                   success_vs_random=Estimate.from_json(data["success_vs_random"]),
                   drop_vs_random=Estimate.from_json(data["drop_vs_random"]))


@dataclass(frozen=True)
class Spread:
    """Of the TAGs, the % where every sequence of ``sequences`` gives ``measure`` = 0, = 1, and
    the rest (mixed)."""

    sequences: str
    measure: str
    all_zero: Estimate
    all_one: Estimate
    mixed: Estimate

    def to_json(self) -> dict[str, Any]:
        return {"sequences": self.sequences, "measure": self.measure, "all_zero": self.all_zero.to_json(),
                "all_one": self.all_one.to_json(), "mixed": self.mixed.to_json()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Spread:
        return cls(sequences=data["sequences"], measure=data["measure"], all_zero=Estimate.from_json(data["all_zero"]),
                   all_one=Estimate.from_json(data["all_one"]), mixed=Estimate.from_json(data["mixed"]))


@dataclass(frozen=True)
class Share:
    """The variance of ``measure`` over (TAG, sequence) of ``sequences``, split in % (module
    docstring): ``tag`` (between TAGs), ``action`` (the constants' action main effect; None for
    random draws) and ``rest`` (the constants' TAG x action interaction; the random draws'
    within-TAG share)."""

    sequences: str
    measure: str
    tag: Estimate
    action: Estimate | None
    rest: Estimate

    def to_json(self) -> dict[str, Any]:
        return {"sequences": self.sequences, "measure": self.measure, "tag": self.tag.to_json(),
                "action": None if self.action is None else self.action.to_json(), "rest": self.rest.to_json()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Share:
        return cls(sequences=data["sequences"], measure=data["measure"], tag=Estimate.from_json(data["tag"]),
                   action=None if data["action"] is None else Estimate.from_json(data["action"]),
                   rest=Estimate.from_json(data["rest"]))


@dataclass(frozen=True)
class HeadroomResults:
    """``headroom.json``: what was rolled out (run, task, hold and gripper, split, rows and their
    scenes, seeds, the agent, the perturbed replicates and their sigmas (m, rad)) and the figures
    (:class:`SequenceRow`, :class:`Spread`, :class:`Share`, the % of the constants' success
    outcomes a perturbed grasp flips); ``episodes_rolled`` and ``seconds`` are of the call that
    wrote it."""

    run: str
    task: str
    hold: str
    gripper: Mapping[str, Any]
    max_actions: int
    split: str
    n_tags: int
    n_scenes: int
    rows: tuple[int, ...]
    seed: int
    random_sequences: int
    random_seeds: tuple[int, ...]
    agent: str | None
    agent_sha256: str | None
    confidence: float
    rows_table: tuple[SequenceRow, ...]
    spreads: tuple[Spread, ...]
    shares: tuple[Share, ...]
    perturbations: int
    sigmas: tuple[float, float]
    flips: Estimate | None
    episodes: int
    episodes_rolled: int
    seconds: float

    def to_json(self) -> dict[str, Any]:
        return {"run": self.run, "task": self.task, "hold": self.hold, "gripper": dict(self.gripper),
                "max_actions": self.max_actions, "split": self.split, "n_tags": self.n_tags,
                "n_scenes": self.n_scenes, "rows": list(self.rows), "seed": self.seed,
                "random_sequences": self.random_sequences, "random_seeds": list(self.random_seeds),
                "agent": self.agent, "agent_sha256": self.agent_sha256, "confidence": self.confidence,
                "table": [r.to_json() for r in self.rows_table], "spreads": [s.to_json() for s in self.spreads],
                "shares": [s.to_json() for s in self.shares], "perturbations": self.perturbations,
                "sigmas": list(self.sigmas), "flips": None if self.flips is None else self.flips.to_json(),
                "episodes": self.episodes,
                "episodes_rolled": self.episodes_rolled, "seconds": self.seconds}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> HeadroomResults:
        return cls(run=data["run"], task=data["task"], hold=data["hold"], gripper=dict(data["gripper"]),
                   max_actions=data["max_actions"], split=data["split"], n_tags=data["n_tags"],
                   n_scenes=data["n_scenes"], rows=tuple(data["rows"]), seed=data["seed"],
                   random_sequences=data["random_sequences"], random_seeds=tuple(data["random_seeds"]),
                   agent=data["agent"], agent_sha256=data["agent_sha256"], confidence=data["confidence"],
                   rows_table=tuple(SequenceRow.from_json(r) for r in data["table"]),
                   spreads=tuple(Spread.from_json(s) for s in data["spreads"]),
                   shares=tuple(Share.from_json(s) for s in data["shares"]), perturbations=data["perturbations"],
                   sigmas=(data["sigmas"][0], data["sigmas"][1]),
                   flips=None if data["flips"] is None else Estimate.from_json(data["flips"]), episodes=data["episodes"],
                   episodes_rolled=data["episodes_rolled"], seconds=data["seconds"])

    @classmethod
    def load(cls, path: str | Path) -> HeadroomResults:
        return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))

    def row(self, name: str) -> SequenceRow:
        """The table's row called ``name`` (KeyError naming the rows otherwise)."""
        for r in self.rows_table:
            if r.name == name:
                return r
        raise KeyError(f"no row {name!r}; rows: {', '.join(r.name for r in self.rows_table)}")


# -- the rollouts ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Outcomes:
    """Every episode of the study, aligned with ``rows``: ``constant`` (t, 12, 3), ``random``
    (t, k, 3), ``agent`` (t, 3) or None; the last axis is success, drop, NGOM (m); ``length``: the
    episode's actions (each constant sequence plays its action that often); ``perturbed``
    (t, 12, p, 3) or None: the constants from ``p`` perturbed grasps of each TAG."""

    rows: np.ndarray
    scenes: np.ndarray
    constant: np.ndarray
    random: np.ndarray
    agent: np.ndarray | None
    length: int
    perturbed: np.ndarray | None = None


def draw_rows(table: TAGTable, split: str, n_tags: int | None, seed: int) -> np.ndarray:
    """The study's TAG rows (sorted): the split's (``held-out``: validation and test), all of
    them or ``n_tags`` drawn with ``SeedSequence([seed, 0])``."""
    if split not in SPLIT_CHOICES:
        raise InvalidConfigError(f"split must be one of {', '.join(SPLIT_CHOICES)}, got {split!r}")
    held = (np.concatenate([table.rows_of("validation"), table.rows_of("test")]) if split == "held-out"
            else table.rows_of(split))
    if held.size == 0:
        raise InvalidConfigError(f"the run's TAGs have no {split} rows")
    if n_tags is None or n_tags >= held.size:
        return np.sort(held)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0]))
    return np.sort(rng.choice(held, size=n_tags, replace=False))


def random_seeds(seed: int, k: int) -> tuple[int, ...]:
    """The rollout seed of RandomCM draw ``j`` (``SeedSequence([seed, 1, j])``'s first word)."""
    return tuple(int(np.random.SeedSequence([seed, 1, j]).generate_state(1)[0]) for j in range(k))


def resolve_agent(run: Path, config: RunConfig, agent: str) -> str | None:
    """The CM agent's ``policy.npz``: ``none`` for no agent, ``run`` for the run's CM agent of
    its train seed (None when the run has none), else the path given (which must exist)."""
    from domains.hooks.experiments.run_folder import RunFolder, agent_policy_path

    if agent == "none":
        return None
    if agent == "run":
        path = agent_policy_path(RunFolder(run), config, "CM") if "CM" in config.train.agents else None
        return path if path is not None and Path(path).is_file() else None
    if not Path(agent).is_file():
        raise InvalidConfigError(f"--agent {agent!r}: no such file (give a CM agent's policy.npz, 'run' or 'none')")
    return str(agent)


def _store(table: TAGTable, config: RunConfig, root: Path) -> ChunkStore:
    from domains.hooks.rl.hook_training import gripper_json

    return ChunkStore(root, {"what": "headroom outcomes: success, drop, ngom (m); one episode per TAG row and "
                                     "sequence", "tags": tags_identity(table.path), "task": config.task,
                             "max_actions": config.label.max_actions,
                             "gripper": gripper_json(config.gripper_items())})


def headroom_outcomes(run: Path, config: RunConfig, table: TAGTable, rows: np.ndarray, seeds: Sequence[int],
                      agent_path: str | None, parts: Path, workers: int | ExecutorOptions, progress: bool,
                      seed: int, perturbations: int = 0, sigmas: tuple[float, float] = (1e-4, 1e-3)
                      ) -> tuple[Outcomes, int]:
    """Every episode of the study (resumed from the chunk store ``parts``) and the number rolled
    out by this call; the constants' sequence files of the perturbed rollouts go to
    ``parts/../sequences``."""
    from domains.hooks.rl.fixed_sequence import cm_action_names

    store = _store(table, config, parts)
    step = config.label.chunk_rows
    chunks = [rows[i:i + step] for i in range(0, rows.size, step)]
    ids = [_chunk_identity(table, c) for c in chunks]
    n_actions = len(cm_action_names())
    length = config.label.max_actions
    gripper = config.gripper_items()
    rolled = 0

    def ident(what: dict[str, Any], j: int) -> dict[str, Any]:
        return {**what, **ids[j]}

    # (a) the constant sequences, through FixedCM's rollout task
    const_what = [{"sequence": [a] * length, "seed": int(seed)} for a in range(n_actions)]
    todo = [(a, j) for a in range(n_actions) for j in range(len(chunks)) if store.get(ident(const_what[a], j)) is None]
    if todo:
        task = SequenceRolloutTask(str(table.path), config.task, length, gripper)
        items: list[tuple[tuple[int, ...], Sequence[int], int]] = [
            (tuple([a] * length), [int(r) for r in chunks[j]], int(seed)) for a, j in todo]
        for i, (r, Y) in imap(task, items, executor_for(workers), weight=lambda it: len(it[1]), progress=progress,
                              desc=f"constant sequences ({len(todo)} chunks)", unit="episode"):
            a, j = todo[i]
            store.put(ident(const_what[a], j), {"row": np.asarray(r, dtype=np.int64), "outcomes": np.asarray(Y)})
            rolled += int(np.asarray(r).size)

    # (b) RandomCM draws and (c) the agent, through the labelling's rollout task
    jobs: list[tuple[RolloutJob, dict[str, Any]]] = []
    for s in seeds:
        job = RolloutJob(tags_path=str(table.path), task=config.task, policy="RandomCM",
                         slm_lift_height=config.label.slm_lift_height, max_actions=length, n_rollouts=1,
                         seed=int(s), gripper=gripper)
        jobs.append((job, {"policy": "RandomCM", "seed": int(s)}))
    if agent_path is not None:
        job = RolloutJob(tags_path=str(table.path), task=config.task, policy="CM",
                         slm_lift_height=config.label.slm_lift_height, max_actions=length, n_rollouts=1,
                         seed=int(seed), agent_path=agent_path, gripper=gripper)
        jobs.append((job, {"policy": "CM", "seed": int(seed), "agent_sha256": sha256_file(agent_path)}))
    by_task: dict[RolloutTask, list[tuple[int, int]]] = {}
    for q, (job, what) in enumerate(jobs):
        for j in range(len(chunks)):
            if store.get(ident(what, j)) is None:
                by_task.setdefault(RolloutTask.of(job), []).append((q, j))
    for pending in by_task.values():  # one pool per environment (an agent on other observations gets its own)
        def save(i: int, result: ChunkResult, pending: list[tuple[int, int]] = pending) -> None:
            nonlocal rolled
            q, j = pending[i]
            r, Y, _std, _flags = result
            store.put(ident(jobs[q][1], j), {"row": np.asarray(r, dtype=np.int64), "outcomes": np.asarray(Y)})
            rolled += int(np.asarray(r).size)

        run_rollouts([(jobs[q][0], chunks[j]) for q, j in pending], save, workers=workers, progress=progress,
                     desc=f"RandomCM draws and agent ({len(pending)} chunks)")

    def gather(what: dict[str, Any]) -> np.ndarray:
        got = store.aligned([ident(what, j) for j in range(len(chunks))])
        if not np.array_equal(got["row"], rows):
            raise RunError(f"the headroom chunks of {what} do not cover the drawn rows")
        return np.asarray(got["outcomes"], dtype=np.float64)

    # (d) the constants again from perturbed grasps (the signal study's perturbation and task)
    pert_what = [[{"sequence": [a] * length, "perturbed": j, "sigmas": list(sigmas), "seed": int(seed)}
                  for j in range(perturbations)] for a in range(n_actions)]
    todo_p = [(a, p, j) for a in range(n_actions) for p in range(perturbations) for j in range(len(chunks))
              if store.get(ident(pert_what[a][p], j)) is None]
    if todo_p:
        from domains.hooks.experiments.signal import _PerturbedTask
        from domains.hooks.rl.fixed_sequence import FixedSequence
        from domains.hooks.rl.hook_training import gripper_json

        files = parts.parent / "sequences"
        files.mkdir(parents=True, exist_ok=True)
        seq_jobs = []
        for a in range(n_actions):
            path = FixedSequence([a] * length, meta={"gripper": gripper_json(gripper)}).save(files / f"const-{a}.npz")
            seq_jobs.append(RolloutJob(tags_path=str(table.path), task=config.task, policy="FixedCM",
                                       slm_lift_height=config.label.slm_lift_height, max_actions=length,
                                       n_rollouts=1, seed=int(seed), agent_path=str(path), gripper=gripper))
        p_items = [(seq_jobs[a], chunks[j], p, sigmas, int(seed)) for a, p, j in todo_p]
        for i, (r, Y, _std, _flags) in imap(_PerturbedTask(RolloutTask.of(seq_jobs[0])), p_items,
                                            executor_for(workers), weight=lambda it: len(it[1]), progress=progress,
                                            desc=f"constants from perturbed grasps ({len(todo_p)} chunks)",
                                            unit="episode"):
            a, p, j = todo_p[i]
            store.put(ident(pert_what[a][p], j), {"row": np.asarray(r, dtype=np.int64), "outcomes": np.asarray(Y)})
            rolled += int(np.asarray(r).size)

    constant = np.stack([gather(w) for w in const_what], axis=1)  # (t, 12, 3)
    random = np.stack([gather(w) for _job, w in jobs[:len(seeds)]], axis=1)  # (t, k, 3)
    agent = gather(jobs[-1][1]) if agent_path is not None else None
    perturbed = (np.stack([np.stack([gather(w) for w in ws], axis=1) for ws in pert_what], axis=1)
                 if perturbations else None)  # (t, 12, p, 3)
    return Outcomes(rows=rows, scenes=table.scene_ids[rows].astype(np.int64), constant=constant, random=random,
                    agent=agent, length=length, perturbed=perturbed), rolled


# -- the figures ---------------------------------------------------------------------------


def _pct_interval(scenes: np.ndarray, per_tag: np.ndarray, confidence: float, seed: int) -> Estimate:
    """The mean of a per-TAG value in %, with its scene-bootstrap interval."""
    lo, hi = cluster_bootstrap_ratio(scenes, per_tag, np.ones(per_tag.size), confidence, N_BOOT, seed)
    return Estimate(100.0 * float(per_tag.mean()), Interval(100.0 * lo, 100.0 * hi))


def _paired(scenes: np.ndarray, diff: np.ndarray, confidence: float, seed: int) -> Estimate:
    return Estimate(100.0 * float(diff.mean()), Interval(*paired_scene_bootstrap(scenes, diff, confidence, N_BOOT,
                                                                                  seed)))


def _scene_resamples(scenes: np.ndarray, seed: int, stream: int) -> list[np.ndarray]:
    """``N_BOOT`` resamples of the TAG positions, whole scenes drawn with replacement from
    ``default_rng(SeedSequence([seed, G, 2, stream]))`` (G scenes)."""
    ids, inv = np.unique(scenes, return_inverse=True)
    members = [np.flatnonzero(inv == g) for g in range(ids.size)]
    rng = np.random.default_rng(np.random.SeedSequence([seed, ids.size, 2, stream]))
    draws = rng.integers(0, ids.size, size=(N_BOOT, ids.size))
    return [np.concatenate([members[g] for g in d]) for d in draws]


def _bootstrapped(stat: Callable[[np.ndarray], tuple[float | None, ...]], data: np.ndarray, scenes: np.ndarray,
                  confidence: float, seed: int, stream: int) -> list[Estimate]:
    """Each component of ``stat(data)`` (fractions, None when undefined) in %, with the
    percentile interval of the same statistic over scene resamples (resamples where it is
    undefined skipped)."""
    point = stat(data)
    boot = [stat(data[idx]) for idx in _scene_resamples(scenes, seed, stream)]
    out = []
    for c, v in enumerate(point):
        vals = np.asarray([b[c] for b in boot if b[c] is not None], dtype=float)
        if v is None or vals.size == 0:
            out.append(Estimate(None if v is None else 100.0 * v, Interval(None, None)))
            continue
        lo, hi = np.quantile(vals, [0.5 - confidence / 2.0, 0.5 + confidence / 2.0])
        out.append(Estimate(100.0 * v, Interval(100.0 * float(lo), 100.0 * float(hi))))
    return out


def two_way_shares(y: np.ndarray) -> tuple[float | None, float | None, float | None]:
    """For a (t, a) table without replication: the TAG, action and interaction sums of squares
    as fractions of the total (None when the table has no variance)."""
    grand = y.mean()
    total = float(((y - grand) ** 2).sum())
    if total <= 0.0 or y.shape[0] < 2:
        return None, None, None
    tag = float(y.shape[1] * ((y.mean(axis=1) - grand) ** 2).sum())
    action = float(y.shape[0] * ((y.mean(axis=0) - grand) ** 2).sum())
    return tag / total, action / total, max(0.0, total - tag - action) / total


def random_effects_share(y: np.ndarray) -> tuple[float | None, float | None]:
    """For (t, k) draws: the one-way random-effects (ANOVA) between-TAG and within-TAG shares
    (module docstring); None when undefined (k < 2, t < 2 or no variance)."""
    t, k = y.shape
    if t < 2 or k < 2:
        return None, None
    means = y.mean(axis=1)
    msb = k * float(((means - means.mean()) ** 2).sum()) / (t - 1)
    msw = float(((y - means[:, None]) ** 2).sum()) / (t * (k - 1))
    between = max(0.0, (msb - msw) / k)
    if between + msw <= 0.0:
        return None, None
    return between / (between + msw), msw / (between + msw)


def subset_oracle(y: np.ndarray, k: int, any_one: bool) -> np.ndarray:
    """Per row of the 0/1 table ``y`` (t, n), the mean over every k-subset of its columns of
    the subset's oracle: P(some column of the subset is 1) (``any_one``) or P(every one is 1),
    ``1 - C(n - m, k) / C(n, k)`` and ``C(m, k) / C(n, k)`` with m ones in the row."""
    from math import comb

    n = y.shape[1]
    m = (y >= 0.5).sum(axis=1)
    if any_one:
        return np.array([1.0 - comb(n - int(i), k) / comb(n, k) for i in m])
    return np.array([comb(int(i), k) / comb(n, k) for i in m])


def _spread(y: np.ndarray) -> tuple[float, float, float]:
    """Fractions of rows of the 0/1 table ``y`` (t, s) all 0, all 1, mixed."""
    zero = float(np.mean(y.max(axis=1) < 0.5))
    one = float(np.mean(y.min(axis=1) >= 0.5))
    return zero, one, 1.0 - zero - one


def _best_constant(success: np.ndarray, drop: np.ndarray, tags: np.ndarray) -> int:
    """The constant best on the TAGs ``tags``: highest success, then fewest drops, then the
    lower action index."""
    s, d = success[tags].mean(axis=0), drop[tags].mean(axis=0)
    return int(min(range(success.shape[1]), key=lambda a: (-s[a], d[a], a)))


def headroom_figures(out: Outcomes, confidence: float, seed: int) -> tuple[
        tuple[SequenceRow, ...], tuple[Spread, ...], tuple[Share, ...], Estimate | None]:
    """The table, spreads, variance shares and (with perturbed rollouts) the % of the
    constants' success outcomes a perturbed grasp flips, of the episodes ``out`` (module
    docstring)."""
    from domains.hooks.rl.fixed_sequence import cm_action_names

    sc = out.scenes
    si, di = MEASUREMENT_INDEX["success"], MEASUREMENT_INDEX["drop"]
    names = cm_action_names()
    rand = {m: out.random[:, :, MEASUREMENT_INDEX[m]] for m in _MEASURES}  # (t, k)
    const = {m: out.constant[:, :, MEASUREMENT_INDEX[m]] for m in _MEASURES}  # (t, 12)
    base = {m: rand[m].mean(axis=1) for m in _MEASURES}  # RandomCM per TAG
    rows: list[SequenceRow] = []

    def add(name: str, kind: str, success: np.ndarray, drop: np.ndarray) -> None:
        none = Estimate(None, Interval(None, None))  # RandomCM's own row: no difference to show
        rows.append(SequenceRow(name, kind, _pct_interval(sc, success, confidence, seed),
                                _pct_interval(sc, drop, confidence, seed),
                                none if kind == "random" else _paired(sc, success - base["success"], confidence, seed),
                                none if kind == "random" else _paired(sc, drop - base["drop"], confidence, seed)))

    k = out.random.shape[1]
    add(f"RandomCM ({k} draws per TAG)", "random", base["success"], base["drop"])
    for a, n in enumerate(names):
        add(f"{n} x{out.length}", "constant", const["success"][:, a], const["drop"][:, a])
    best = _best_constant(const["success"], const["drop"], np.arange(sc.size))
    add(f"best constant, chosen on these TAGs ({names[best]})", "best constant", const["success"][:, best],
        const["drop"][:, best])
    loso = np.zeros(sc.size, dtype=np.int64)
    for g in np.unique(sc):
        others = np.flatnonzero(sc != g)
        loso[sc == g] = _best_constant(const["success"], const["drop"], others) if others.size else best
    t_idx = np.arange(sc.size)
    add("best constant, chosen leave-one-scene-out", "best constant", const["success"][t_idx, loso],
        const["drop"][t_idx, loso])
    if out.agent is not None:
        add("CM agent (greedy)", "agent", out.agent[:, si], out.agent[:, di])
    sets: dict[str, dict[str, np.ndarray]] = {
        f"{k} random": rand, "12 constant": const,
        "all": {m: np.concatenate([const[m], rand[m], *([] if out.agent is None else
                                                        [out.agent[:, MEASUREMENT_INDEX[m]][:, None]])], axis=1)
                for m in _MEASURES}}
    for label, ys in sets.items():
        add(f"oracle over the {label} sequences" if label != "all" else "oracle over every sequence rolled",
            "oracle", ys["success"].max(axis=1), ys["drop"].min(axis=1))
        if label == f"{k} random" and k < const["success"].shape[1]:  # the constants' oracle at the same count
            add(f"oracle over {k} of the 12 constant sequences (mean over subsets)", "oracle",
                subset_oracle(const["success"], k, any_one=True), subset_oracle(const["drop"], k, any_one=False))
    flips = None
    if out.perturbed is not None:
        ps, pd = out.perturbed[..., si], out.perturbed[..., di]  # (t, 12, p)
        picks = const["success"] >= 0.5  # the recorded grasp's succeeding constants (all 12 where none)
        picks[~picks.any(axis=1)] = True
        w = picks[:, :, None] * np.ones(ps.shape[2])
        add("oracle over the 12 constant sequences, from perturbed grasps", "oracle", ps.max(axis=1).mean(axis=1),
            pd.min(axis=1).mean(axis=1))
        add("the recorded grasp's oracle picks, from perturbed grasps", "oracle",
            (ps * w).sum(axis=(1, 2)) / w.sum(axis=(1, 2)), (pd * w).sum(axis=(1, 2)) / w.sum(axis=(1, 2)))
        flipped = (ps >= 0.5) != (const["success"] >= 0.5)[:, :, None]
        flips = _pct_interval(sc, flipped.mean(axis=(1, 2)), confidence, seed)
    spreads: list[Spread] = []
    shares: list[Share] = []
    for stream, (label, ys) in enumerate(sets.items()):
        for m in _MEASURES:
            z, o, x = _bootstrapped(lambda y: _spread(y), ys[m], sc, confidence, seed, 10 * stream + _MEASURES.index(m))
            spreads.append(Spread(label, m, z, o, x))
    for m in _MEASURES:
        tag, action, rest = _bootstrapped(two_way_shares, const[m], sc, confidence, seed, 100 + _MEASURES.index(m))
        shares.append(Share("12 constant", m, tag, action, rest))
        tag_r, rest_r = _bootstrapped(random_effects_share, rand[m], sc, confidence, seed, 200 + _MEASURES.index(m))
        shares.append(Share(f"{k} random", m, tag_r, None, rest_r))
    return tuple(rows), tuple(spreads), tuple(shares), flips


# -- the study -----------------------------------------------------------------------------


def _episodes_csv(out: Outcomes, seeds: Sequence[int]) -> str:
    from domains.hooks.rl.fixed_sequence import cm_action_names

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["row", "scene", "set", "sequence", "seed", "success", "drop", "ngom_m"])
    names = cm_action_names()

    def emit(t: int, which: str, seq: str, seed: int | str, y: np.ndarray) -> None:
        w.writerow([int(out.rows[t]), int(out.scenes[t]), which, seq, seed,
                    repr(float(y[MEASUREMENT_INDEX["success"]])), repr(float(y[MEASUREMENT_INDEX["drop"]])),
                    repr(float(y[MEASUREMENT_INDEX["ngom"]]))])

    for t in range(out.rows.size):
        for a, n in enumerate(names):
            emit(t, "constant", n, "", out.constant[t, a])
        for j, s in enumerate(seeds):
            emit(t, "random", f"draw {j}", s, out.random[t, j])
        if out.agent is not None:
            emit(t, "agent", "CM", "", out.agent[t])
        if out.perturbed is not None:
            for a, n in enumerate(names):
                for p in range(out.perturbed.shape[2]):
                    emit(t, "perturbed", f"{n} p{p}", "", out.perturbed[t, a, p])
    return buf.getvalue()


def study_headroom(run: str | Path, *, split: str = "test", n_tags: int | None = None, random_sequences: int = 12,
                   agent: str = "run", seed: int = 0, confidence: float = 0.95, output: str | Path | None = None,
                   perturbations: int = 1, sigma_position: float = 1e-4, sigma_rotation: float = 1e-3,
                   workers: int | ExecutorOptions = 1, progress: bool = True) -> HeadroomResults:
    """Roll the constant sequences, ``random_sequences`` RandomCM draws and the agent out from
    the held-out TAGs of the run folder ``run`` (module docstring); writes ``output`` (default
    ``run/headroom``) and returns its record."""
    folder = Path(run)
    if not (folder / "config.json").is_file() or not (folder / "tags").is_dir():
        raise InvalidConfigError(f"--run {str(folder)!r} is not a run folder with TAGs and a config.json")
    if isinstance(random_sequences, bool) or int(random_sequences) < 1:
        raise InvalidConfigError(f"random_sequences must be >= 1, got {random_sequences!r}")
    if isinstance(perturbations, bool) or int(perturbations) < 0 or min(sigma_position, sigma_rotation) < 0.0:
        raise InvalidConfigError(f"perturbations must be >= 0 and the sigmas >= 0, got {perturbations!r}, "
                                 f"{sigma_position!r}, {sigma_rotation!r}")
    if not 0.0 < float(confidence) < 1.0:
        raise InvalidConfigError(f"confidence must be in (0, 1), got {confidence!r}")
    config = RunConfig.load(folder / "config.json")
    dest = Path(output) if output is not None else folder / "headroom"
    if dest.resolve() == folder.resolve():
        raise InvalidConfigError(f"--output {str(dest)!r} is the run folder itself; give a folder of its own")
    table = load_tags(folder / "tags")
    rows = draw_rows(table, split, n_tags, seed)
    agent_path = resolve_agent(folder, config, agent)
    seeds = random_seeds(seed, int(random_sequences))
    t0 = time.perf_counter()
    sigmas = (float(sigma_position), float(sigma_rotation))
    out, rolled = headroom_outcomes(folder, config, table, rows, seeds, agent_path, dest / "parts", workers,
                                    progress, seed, int(perturbations), sigmas)
    table_rows, spreads, shares, flips = headroom_figures(out, float(confidence), seed)
    from domains.hooks.rl.hook_training import gripper_json

    episodes = int(out.constant[..., 0].size + out.random[..., 0].size + (0 if out.agent is None else out.rows.size)
                   + (0 if out.perturbed is None else out.perturbed[..., 0].size))
    result = HeadroomResults(
        run=folder.name, task=config.task, hold=config.hold, gripper=gripper_json(config.gripper_items()),
        max_actions=config.label.max_actions, split=split, n_tags=int(rows.size),
        n_scenes=int(np.unique(out.scenes).size), rows=tuple(int(r) for r in rows), seed=int(seed),
        random_sequences=int(random_sequences), random_seeds=seeds,
        agent=agent_path, agent_sha256=None if agent_path is None else sha256_file(agent_path),
        confidence=float(confidence), rows_table=table_rows, spreads=spreads, shares=shares,
        perturbations=int(perturbations), sigmas=sigmas, flips=flips, episodes=episodes,
        episodes_rolled=rolled, seconds=round(time.perf_counter() - t0, 3))
    dest.mkdir(parents=True, exist_ok=True)
    write_text_atomic(dest / EPISODES_FILE, _episodes_csv(out, seeds))
    write_json_atomic(dest / "headroom.json", result.to_json())
    write_text_atomic(dest / "headroom.md", format_headroom(result))
    _plot(result, dest / "headroom.png")
    return result


def format_headroom(result: HeadroomResults) -> str:
    """The study's tables (markdown)."""
    agent = "" if result.agent is None else f"; the CM agent `{Path(result.agent).parent.name}` greedy"
    lines = [f"# Headroom of the CM actions: {result.task}", "",
             f"{result.n_tags} {result.split} TAGs ({result.n_scenes} scenes) of `{result.run}`, hold "
             f"`{result.hold}`{' with ' + str(dict(result.gripper)) if result.gripper else ''}, "
             f"{result.max_actions} actions per episode: the 12 constant sequences, {result.random_sequences} "
             f"RandomCM draws per TAG (seed {result.seed}){agent}; {result.episodes} episodes. Intervals: "
             f"{100 * result.confidence:g} % percentile, {N_BOOT} resamples of whole scenes. Oracle rows: success = "
             "any sequence of the set succeeds; dropped = every sequence of the set drops.", "",
             "| policy or set | success % | minus RandomCM (points) | dropped % | minus RandomCM (points) |",
             "|---|---|---|---|---|"]
    for r in result.rows_table:
        lines.append(f"| {r.name} | {r.success.cell()} | {r.success_vs_random.cell()} | {r.drop.cell()} | "
                     f"{r.drop_vs_random.cell()} |")
    if result.flips is not None:
        lines += ["", f"From {result.perturbations} perturbed grasp(s) per TAG (the grasped hook moved by "
                  f"N(0, {result.sigmas[0]:g} m) per axis and turned by N(0, {result.sigmas[1]:g} rad) per axis, "
                  f"the perturbation of `gam study signal`), the 12 constants' success flips in {result.flips.cell()} % of "
                  "(TAG, sequence) pairs; the rows 'from perturbed grasps' above score the oracle there."]
    lines += ["", "Where the grasp decides: % of TAGs where every sequence of the set gives 0 (success: every one "
              "fails; drop: none drops), every one gives 1, and mixed.", "",
              "| sequences | measure | all 0 % | all 1 % | mixed % |", "|---|---|---|---|---|"]
    for s in result.spreads:
        lines.append(f"| {s.sequences} | {s.measure} | {s.all_zero.cell()} | {s.all_one.cell()} | {s.mixed.cell()} |")
    lines += ["", "Variance of the outcome over (TAG, sequence), in %: between TAGs; the constants' action main "
              "effect; the rest (constants: TAG x action interaction; random draws: within TAG).", "",
              "| sequences | measure | between TAGs % | action % | rest % |", "|---|---|---|---|---|"]
    for h in result.shares:
        lines.append(f"| {h.sequences} | {h.measure} | {h.tag.cell()} | "
                     f"{'-' if h.action is None else h.action.cell()} | {h.rest.cell()} |")
    return "\n".join(lines) + "\n"


def _plot(result: HeadroomResults, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from domains.hooks.figures import save_figure

    rows = result.rows_table
    fig, axes = plt.subplots(1, 2, figsize=(12, 0.32 * len(rows) + 1.8), gridspec_kw={"width_ratios": [3, 2]})
    ax = axes[0]
    colours = {"random": "tab:gray", "constant": "tab:blue", "best constant": "tab:purple", "agent": "tab:green",
               "oracle": "tab:orange"}
    vals = np.array([r.success.value for r in rows], dtype=float)
    lo = np.array([r.success.ci.lo for r in rows], dtype=float)
    hi = np.array([r.success.ci.hi for r in rows], dtype=float)
    ax.barh(range(len(rows)), vals, xerr=[vals - lo, hi - vals], color=[colours[r.kind] for r in rows], capsize=2)
    ax.axvline(vals[0], color="tab:gray", ls="--", lw=1)
    ax.set_yticks(range(len(rows)), [r.name for r in rows], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel(f"success % ({100 * result.confidence:g} % scene-bootstrap interval)")
    ax = axes[1]
    spreads = [s for s in result.spreads if s.measure == "success"]
    labels = [f"{s.sequences}" for s in spreads]
    z = np.array([s.all_zero.value for s in spreads], dtype=float)
    o = np.array([s.all_one.value for s in spreads], dtype=float)
    x = np.array([s.mixed.value for s in spreads], dtype=float)
    ax.barh(range(len(spreads)), z, height=0.5, color="tab:red", label="every sequence fails")
    ax.barh(range(len(spreads)), x, height=0.5, left=z, color="tab:olive", label="mixed")
    ax.barh(range(len(spreads)), o, height=0.5, left=z + x, color="tab:green", label="every sequence succeeds")
    ax.set_yticks(range(len(spreads)), labels, fontsize=8)
    ax.set_ylim(len(spreads) - 0.5, -1.1)  # inverted, with room for the legend above the bars
    ax.set_xlim(0, 100)
    ax.set_xlabel("% of TAGs (success over the set)")
    ax.legend(loc="upper center", fontsize=7, ncol=1)
    fig.suptitle(f"{result.task}, hold {result.hold}: {result.n_tags} {result.split} TAGs, "
                 f"{result.n_scenes} scenes", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
