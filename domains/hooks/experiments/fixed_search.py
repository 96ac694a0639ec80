"""The train stage's FixedCM: the fixed-sequence search rolled out from a run's *train* TAGs.

``train.agents`` naming "FixedCM" makes the train stage choose, for each training seed, the
best constant sequence of ``label.max_actions`` CM actions by
:func:`domains.hooks.rl.fixed_sequence.search_sequence` ("training" FixedCM is the search;
``train.fixed`` overrides :class:`~domains.hooks.rl.fixed_sequence.FixedSearchConfig`). The
evaluator rolls each sequence out from TAG rows of the train split alone (the validation and
test rows are never passed to it), one episode per row, with the labelling's episode (restore
the scene, restore the recorded grasp, play the sequence, the env's lift;
:class:`~domains.hooks.experiments.labels.RolloutTask`) and its seeding (row ``i``'s episode
from ``SeedSequence(seed, spawn_key=(i, 0))``), on the run's executor: every work item is one
sequence on one chunk of rows, and each worker builds its environment once for the whole
search.

It works in ``agents/.staging/FixedCM-s<seed>.<token>/`` and writes there, after every scored
batch, ``scores.json`` (each scored (rows, sequence) with its fingerprint), so an interrupted
search resumes from it and rolls out only what is missing; when the search returns, the folder
gets ``policy.npz`` (:class:`~domains.hooks.rl.fixed_sequence.FixedSequence`, its meta: the
train fingerprint, seed, task, episode length, gripper and the search's summary),
``search.csv`` (every sequence scored: stage, rows, success, drop, NGOM) and ``search.json``
(the summary, the rows used, the wall seconds), is checked (:func:`fixed_mismatches`) and moved
to ``agents/FixedCM-s<seed>/``.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordance.atomic import replace_folder, write_json_atomic, write_text_atomic
from affordance.execution import ExecutorOptions, WorkerPool
from domains.hooks.experiments.config import RunConfig, RunError, agent_identity_problems
from domains.hooks.rl.fixed_sequence import (
    FIXED_CM,
    FixedSearchConfig,
    FixedSequence,
    FixedSequenceError,
    SearchResult,
    cm_action_names,
    fixed_sequence_dir,
    search_sequence,
)

__all__ = ["SequenceRolloutTask", "fixed_mismatches", "search_config", "train_fixed_sequence"]

SCORES_FILE = "scores.json"


def search_config(config: RunConfig) -> FixedSearchConfig:
    """The search settings of ``config`` (``train.fixed`` over the defaults)."""
    return FixedSearchConfig(**dict(config.train.fixed))


@dataclass(frozen=True)
class SequenceRolloutTask:
    """The search's :class:`~affordance.execution.WorkerTask`: ``setup`` is the labelling's
    (:meth:`~domains.hooks.experiments.labels.RolloutTask.setup`: the CM environment and the TAG
    table); ``run(state, (sequence, rows, seed))`` rolls the sequence out once from each row and
    returns ``(rows (k,), Y (k, 3))``: success, drop, NGOM."""

    tags_path: str
    task: str
    max_actions: int
    gripper: tuple[tuple[str, Any], ...] = ()

    def setup(self) -> Any:
        from domains.hooks.experiments.labels import RolloutTask

        return RolloutTask(self.tags_path, self.task, self.max_actions, "CM", "world", self.gripper).setup()

    def run(self, state: Any, item: tuple[tuple[int, ...], Sequence[int], int]) -> tuple[np.ndarray, np.ndarray]:
        from affordance import estimate_consequences
        from domains.hooks.experiments.rollouts import HOOK_MEASUREMENTS, SceneState, TAGAction
        from domains.hooks.rl.env import GraspStart

        sequence, rows, seed = item
        sim, table = state
        row_list = [int(i) for i in rows]
        states = [SceneState(int(table.scene_ids[i]), table.scene_states[int(table.scene_ids[i])]) for i in row_list]
        actions = [TAGAction(i, int(table.scene_ids[i]), GraspStart(table.states[i], int(table.hooks[i])))
                   for i in row_list]
        ds = estimate_consequences(sim, FixedSequence(sequence), states, actions, featurize=lambda s, a: [a.row],
                                   measurements=HOOK_MEASUREMENTS, n_rollouts=1, seed=int(seed), progress=False,
                                   row_ids=row_list, warn_noise=False)
        return np.asarray(row_list), np.asarray(ds.Y, dtype=np.float64)


def _rows_key(rows: np.ndarray) -> str:
    return hashlib.sha256(np.asarray(rows, dtype=np.int64).tobytes()).hexdigest()[:16]


class _Scorer:
    """``score(sequences, rows)`` over a worker pool, with the scores already in ``scores.json``
    (this configuration's) taken from it and every new batch saved to it."""

    def __init__(self, pool: WorkerPool[Any, Any], seed: int, chunk_rows: int, cache_file: Path, key: dict[str, Any],
                 progress: bool, train_rows: np.ndarray) -> None:
        self.pool, self.seed, self.chunk_rows = pool, seed, chunk_rows
        self.cache_file, self.key, self.progress = cache_file, key, progress
        self.train_rows = set(int(i) for i in train_rows)
        self.cache: dict[str, list[float]] = {}
        self.rolled = 0
        try:
            data = json.loads(cache_file.read_text())
            if data.get("key") == key:
                self.cache = {str(k): [float(x) for x in v] for k, v in data["scores"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass

    def __call__(self, sequences: list[tuple[int, ...]], rows: np.ndarray) -> np.ndarray:
        rows = np.asarray(rows, dtype=np.int64)
        if not set(int(i) for i in rows) <= self.train_rows:  # the search is handed train rows alone
            raise RunError("the fixed-sequence search asked for rows outside the train split")
        rk = _rows_key(rows)
        todo = [s for s in sequences if f"{rk}:{list(s)}" not in self.cache]
        if todo:
            chunks = [rows[i:i + self.chunk_rows] for i in range(0, rows.size, self.chunk_rows)]
            items = [(s, ch, self.seed) for s in todo for ch in chunks]
            done: dict[int, np.ndarray] = {}
            for k, (_rows, Y) in self.pool.imap(items, weight=lambda it: len(it[1]), progress=self.progress,
                                               desc=f"FixedCM search ({len(todo)} sequences x {rows.size} TAGs)",
                                               unit="episode"):
                done[k] = Y
            self.rolled += len(todo) * rows.size
            n = len(chunks)  # each sequence's rows in order: the same sums for any worker count
            means = [np.concatenate([done[j * n + c] for c in range(n)]).mean(axis=0) for j in range(len(todo))]
            for s, y in zip(todo, means, strict=True):
                self.cache[f"{rk}:{list(s)}"] = [float(v) for v in y]
            write_json_atomic(self.cache_file, {"key": self.key, "scores": self.cache})
        return np.asarray([self.cache[f"{rk}:{list(s)}"] for s in sequences])


def _meta(config: RunConfig, seed: int, result: SearchResult | None = None) -> dict[str, Any]:
    from domains.hooks.rl.hook_training import gripper_json

    return {"actions": "CM", "observation": "world", "gripper": gripper_json(config.gripper_items()),
            "seed": int(seed), "task": config.task,
            "max_actions": config.label.max_actions, "search_config": search_config(config).model_dump(mode="json"),
            **({} if result is None else {"search": result.summary()})}


def fixed_mismatches(folder: Path, config: RunConfig, seed: int) -> list[str]:
    """What in the FixedCM folder ``folder`` differs from what ``config`` asks of the seed
    ``seed``'s search ([] when it is this configuration's): a missing or unreadable
    ``policy.npz``, another train fingerprint, seed, task, episode length, gripper or search."""
    path = Path(folder) / "policy.npz"
    if not path.is_file():
        return [f"{Path(folder).name}: no policy.npz"]
    try:
        policy = FixedSequence.load(path)
    except FixedSequenceError as err:
        return [str(err)]
    want = _meta(config, seed)
    problems = [f"{Path(folder).name}: {k} is {policy.meta.get(k)!r}, the run's is {v!r}"
                for k, v in want.items() if policy.meta.get(k) != v]
    problems += agent_identity_problems(Path(folder).name, policy.meta, config, FIXED_CM, seed)
    if len(policy.sequence) != config.label.max_actions:
        problems.append(f"{Path(folder).name}: its sequence has {len(policy.sequence)} actions, an episode "
                        f"{config.label.max_actions}")
    return problems


def _table_csv(result: SearchResult) -> str:
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=["stage", "rows", "n_rows", "sequence", "names", "success", "drop", "ngom"],
                       lineterminator="\n")
    w.writeheader()
    for r in result.table:
        w.writerow({**r, "sequence": " ".join(map(str, r["sequence"]))})
    return out.getvalue()


def train_fixed_sequence(root: str | Path, config: RunConfig, seed: int, workers: ExecutorOptions,
                         token: str, progress: bool = True) -> Path:
    """Search FixedCM of training seed ``seed`` on the run ``root``'s train TAGs (module
    docstring) and commit it to ``agents/FixedCM-s<seed>/``; returns that folder."""
    from domains.hooks.experiments.labels import load_tags

    root = Path(root)
    final = fixed_sequence_dir(root, seed)
    staging = root / "agents" / ".staging"
    work = staging / f"{final.name}.{token}"
    cfg = search_config(config)
    key = {"agent_fingerprint": config.agent_fingerprint(FIXED_CM, seed), "seed": int(seed),
           "max_actions": config.label.max_actions}
    work.mkdir(parents=True, exist_ok=True)
    for old in sorted(staging.glob(f"{final.name}.*")):  # an interrupted search's scores, then its folder
        if old == work:
            continue
        if not (work / SCORES_FILE).exists() and (old / SCORES_FILE).is_file():
            shutil.copyfile(old / SCORES_FILE, work / SCORES_FILE)
        shutil.rmtree(old, ignore_errors=True)
    table = load_tags(root / "tags")
    train_rows = table.rows_of("train")
    if train_rows.size == 0:
        raise RunError(f"the run {str(root)!r} has no train TAGs to search FixedCM on")
    task = SequenceRolloutTask(str(root / "tags"), config.task, config.label.max_actions, config.gripper_items())
    t0 = time.perf_counter()
    with WorkerPool(task, workers) as pool:
        scorer = _Scorer(pool, int(seed), cfg.chunk_rows, work / SCORES_FILE, key, progress, train_rows)
        result = search_sequence(scorer, train_rows, length=config.label.max_actions, n_actions=12, config=cfg,
                                 seed=int(seed), names=cm_action_names())
    seconds = time.perf_counter() - t0
    FixedSequence(result.sequence, meta={**_meta(config, seed, result), **config.agent_identity(FIXED_CM, seed)}
                  ).save(work / "policy.npz")
    write_text_atomic(work / "search.csv", _table_csv(result))
    write_json_atomic(work / "search.json", {**result.summary(), "screen_rows": list(result.screen_rows),
                                             "confirm_rows": list(result.confirm_rows), "train_tags": int(train_rows.size),
                                             "episodes_rolled_here": scorer.rolled, "seconds": round(seconds, 3)})
    problems = fixed_mismatches(work, config, seed)
    if problems:
        raise RunError(f"FixedCM searched in {str(work)!r} does not match the run's configuration: {'; '.join(problems)}")
    (work / SCORES_FILE).unlink(missing_ok=True)
    return replace_folder(work, final)

