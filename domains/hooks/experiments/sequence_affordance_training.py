"""AffSeq in the ``gam run`` train stage: the affordance over the 12 constant CM sequences.

When ``train.agents`` names ``AffSeq``, the train stage, for each training seed:

1. draws ``K = train.steps // (12 * label.max_actions)`` TAG rows of the *train* split (all of
   them when there are fewer), uniformly without replacement from ``SeedSequence([seed, 24,
   3])``, so the data costs at most ``train.steps`` environment actions, the DQN agents' steps;
2. from each drawn TAG, rolls out each of the 12 constant sequences ("action a,
   ``label.max_actions`` times", then the env's lift) once with the FixedCM search's episode
   (:class:`~domains.hooks.experiments.fixed_search.SequenceRolloutTask`: the labelling's
   restore, grasp and seeding), and reads the TAG's first ``"egocentric-sweep"`` observation
   (the scene restored, the recorded grasp restored: what the policy sees at its first ``act``),
   on the run's worker pool, one work item per ``chunk_tags`` TAGs;
3. fits the MAP (:func:`~domains.hooks.rl.sequence_affordance.fit_sequence_model`) and writes
   the policy.

It works in ``agents/.staging/AFFSEQ-s<seed>.<token>/``: every finished work item is saved
there as ``parts/<i>.npz`` under a ``parts/key.json`` of this configuration (train fingerprint,
seed, rows, episode length), so an interrupted training resumes from the parts (those of an
earlier staging folder are carried over) and rolls out only the missing chunks. When done the
folder gets ``policy.npz``, ``data.npz`` (rows, scene ids, observations, outcomes of every TAG
and sequence: the training data, for offline study) and ``training.json`` (rows, episodes, env
actions at most, seconds), is checked (:func:`sequence_mismatches`) and moved to
``agents/AFFSEQ-s<seed>/``. The label, map and evaluate stages then treat it like the agents
(:func:`~domains.hooks.rl.baselines.make_policy` reads its file by format).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from affordance.atomic import replace_folder, write_json_atomic
from affordance.execution import ExecutorOptions, WorkerPool
from domains.hooks.experiments.config import RunConfig, RunError, agent_identity_problems
from domains.hooks.rl.sequence_affordance import AFF_SEQ, OBSERVATION, SequenceAffordanceConfig

__all__ = ["AFF_SEQ", "SequenceTagTask", "sequence_config", "sequence_mismatches", "sequence_tags",
           "train_sequence_affordance"]

PARTS = "parts"


def sequence_tags(config: RunConfig) -> int:
    """K, the train TAGs AffSeq draws: ``train.steps // (12 * label.max_actions)`` (at least 2)."""
    return max(2, int(config.train.steps) // (12 * int(config.label.max_actions)))


def sequence_config(config: RunConfig, seed: int) -> SequenceAffordanceConfig:
    """The MAP settings of training seed ``seed`` (the defaults; the seed is the agent's)."""
    return SequenceAffordanceConfig(seed=int(seed))


def _meta(config: RunConfig, seed: int) -> dict[str, Any]:
    from domains.hooks.rl.hook_training import gripper_json

    grip = gripper_json(config.gripper_items())
    return {"actions": "CM", "observation": OBSERVATION, "seed": int(seed), "task": config.task, "max_actions": config.label.max_actions,
            "tags_drawn": sequence_tags(config), "sequence_config": sequence_config(config, seed).model_dump(mode="json"),
            **({"gripper": grip} if grip else {})}


def sequence_mismatches(folder: Path, config: RunConfig, seed: int) -> list[str]:
    """What in the AffSeq folder ``folder`` differs from what ``config`` asks of training seed
    ``seed`` ([] when it is this configuration's): a missing or unreadable ``policy.npz``,
    another train fingerprint, seed, task, episode length, K, gripper or MAP settings."""
    from domains.hooks.experiments.run_folder import policy_meta_mismatches
    from domains.hooks.rl.sequence_affordance import SequenceAffordancePolicy

    return policy_meta_mismatches(folder, SequenceAffordancePolicy.load, _meta(config, seed),
                                  identity=partial(agent_identity_problems, config=config, policy=AFF_SEQ, seed=seed))


@dataclass(frozen=True)
class SequenceTagTask:
    """The work item's :class:`~affordance.execution.WorkerTask`: ``setup`` builds the FixedCM
    search's rollout state (a ``world`` CM environment and the TAG table) and a second
    environment with the ``egocentric-sweep`` observation; ``run(state, (rows, seed))`` returns
    ``(rows (k,), observations (k, D), Y (k, 12, 3))``: each TAG's first observation and each
    constant sequence's success, drop and NGOM from it."""

    tags_path: str
    task: str
    max_actions: int
    gripper: tuple[tuple[str, Any], ...] = ()

    def _rollouts(self) -> Any:
        from domains.hooks.experiments.fixed_search import SequenceRolloutTask

        return SequenceRolloutTask(self.tags_path, self.task, self.max_actions, self.gripper)

    def setup(self) -> Any:
        from domains.hooks.experiments.labels import RolloutTask

        world = self._rollouts().setup()
        sweep_sim, _table = RolloutTask(self.tags_path, self.task, self.max_actions, "CM", OBSERVATION,
                                        self.gripper).setup()
        return world, sweep_sim

    def run(self, state: Any, item: tuple[Sequence[int], int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from domains.hooks.experiments.rollouts import SceneState, TAGAction
        from domains.hooks.rl.env import GraspStart

        rows, seed = item
        world, sim = state
        table = world[1]
        row_list = [int(i) for i in rows]
        obs = []
        for i in row_list:
            sid = int(table.scene_ids[i])
            sim.reset_to(SceneState(sid, table.scene_states[sid]), np.random.default_rng(0))
            o, _ = sim.step(TAGAction(i, sid, GraspStart(table.states[i], int(table.hooks[i]))))
            obs.append(np.asarray(o, dtype=np.float64))
        n_actions = len(sim.env.episode_task.action_names)
        rollouts = self._rollouts()
        Y = np.empty((len(row_list), n_actions, 3))
        for a in range(n_actions):
            _rows, y = rollouts.run(world, ((a,) * self.max_actions, row_list, int(seed)))
            Y[:, a, :] = y
        return np.asarray(row_list, dtype=np.int64), np.stack(obs), Y


def _base_size(task: str, max_actions: int) -> int:
    from domains.hooks.rl.env import HookDisentangleEnv

    env = HookDisentangleEnv(task=task, action_space="CM", max_actions=max_actions, observation=OBSERVATION)
    try:
        return int(env._observe.base_size)  # type: ignore[attr-defined]
    finally:
        env.close()


def _save_part(path: Path, rows: np.ndarray, obs: np.ndarray, Y: np.ndarray) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, rows=rows, obs=obs, Y=Y)
    os.replace(tmp, path)


def _load_parts(parts: Path, key: dict[str, Any], n_chunks: int) -> dict[int, tuple[np.ndarray, ...]]:
    """The saved chunks of this configuration (``key``), by chunk index; none when the key differs."""
    try:
        if json.loads((parts / "key.json").read_text()) != key:
            return {}
    except (OSError, ValueError):
        return {}
    done: dict[int, tuple[np.ndarray, ...]] = {}
    for c in range(n_chunks):
        try:
            with np.load(parts / f"{c}.npz") as z:
                done[c] = (z["rows"], z["obs"], z["Y"])
        except (OSError, ValueError, KeyError):
            continue
    return done


def train_sequence_affordance(root: str | Path, config: RunConfig, seed: int, workers: ExecutorOptions,
                              token: str, progress: bool = True) -> Path:
    """Train AffSeq of training seed ``seed`` on the run ``root``'s train TAGs (module
    docstring) and commit it to ``agents/AFFSEQ-s<seed>/``; returns that folder."""
    from domains.hooks.experiments.labels import load_tags
    from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
    from domains.hooks.rl.hook_training import agent_dir
    from domains.hooks.rl.sequence_affordance import fit_sequence_model

    root = Path(root)
    final = agent_dir(root, AFF_SEQ, seed)
    staging = root / "agents" / ".staging"
    work = staging / f"{final.name}.{token}"
    parts = work / PARTS
    parts.mkdir(parents=True, exist_ok=True)
    for old in sorted(staging.glob(f"{final.name}.*")):  # an interrupted training's parts, then its folder
        if old == work:
            continue
        if (old / PARTS / "key.json").is_file() and not (parts / "key.json").exists():
            shutil.rmtree(parts)
            shutil.copytree(old / PARTS, parts)
        shutil.rmtree(old, ignore_errors=True)
    table = load_tags(root / "tags")
    train_rows = table.rows_of("train")
    if train_rows.size < 2:
        raise RunError(f"the run {str(root)!r} has {train_rows.size} train TAGs; AffSeq needs at least 2")
    k = min(sequence_tags(config), int(train_rows.size))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 24, 3]))
    rows = np.sort(rng.permutation(train_rows)[:k]).astype(np.int64)
    cfg = sequence_config(config, seed)
    key = {"agent_fingerprint": config.agent_fingerprint(AFF_SEQ, seed), "seed": int(seed),
           "max_actions": config.label.max_actions,
           "rows": [int(r) for r in rows]}
    chunks = [rows[i:i + cfg.chunk_tags] for i in range(0, rows.size, cfg.chunk_tags)]
    done = _load_parts(parts, key, len(chunks))
    if not done:
        for stale in parts.glob("*.npz"):
            stale.unlink()
        write_json_atomic(parts / "key.json", key)
    todo = [c for c in range(len(chunks)) if c not in done]
    task = SequenceTagTask(str(root / "tags"), config.task, config.label.max_actions, config.gripper_items())
    t0 = time.perf_counter()
    if todo:
        with WorkerPool(task, workers) as pool:
            items = [([int(x) for x in chunks[c]], int(seed)) for c in todo]
            for j, (r, o, y) in pool.imap(items, weight=lambda it: 12 * len(it[0]), progress=progress,
                                          desc=f"AffSeq ({rows.size} train TAGs x 12 sequences)", unit="episode"):
                _save_part(parts / f"{todo[j]}.npz", r, o, y)
                done[todo[j]] = (r, o, y)
    roll_s = time.perf_counter() - t0
    r_all = np.concatenate([done[c][0] for c in range(len(chunks))])
    obs = np.concatenate([done[c][1] for c in range(len(chunks))])
    Y = np.concatenate([done[c][2] for c in range(len(chunks))])
    if not np.array_equal(r_all, rows):
        raise RunError(f"AffSeq's saved parts in {str(parts)!r} hold other rows than drawn")
    n_episodes = int(Y.shape[0] * Y.shape[1])
    t1 = time.perf_counter()
    meta = {**_meta(config, seed), **config.agent_identity(AFF_SEQ, seed), "tags": int(rows.size), "episodes": n_episodes,
            "env_actions_at_most": n_episodes * config.label.max_actions,
            "title": f"affordance over the constant sequences, {config.task}, CM actions, seed {seed}"}
    policy = fit_sequence_model(obs, Y, cfg, base_size=_base_size(config.task, config.label.max_actions),
                                measurements=HOOK_MEASUREMENTS, max_actions=config.label.max_actions, meta=meta,
                                groups=table.scene_ids[rows])
    fit_s = time.perf_counter() - t1
    policy.save(work / "policy.npz")
    tmp = work / f".data.npz.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        np.savez(f, rows=rows, scene_ids=table.scene_ids[rows], observations=obs, Y=Y)
    os.replace(tmp, work / "data.npz")
    write_json_atomic(work / "training.json", {
        "tags": int(rows.size), "train_tags": int(train_rows.size), "rows": [int(r) for r in rows],
        "episodes": n_episodes, "env_actions_at_most": n_episodes * config.label.max_actions,
        "chunks_rolled_here": len(todo), "rollout_seconds": round(roll_s, 3), "fit_seconds": round(fit_s, 3)})
    problems = sequence_mismatches(work, config, seed)
    if problems:
        raise RunError(f"AffSeq trained in {str(work)!r} does not match the run's configuration: {'; '.join(problems)}")
    shutil.rmtree(parts, ignore_errors=True)
    return replace_folder(work, final)
