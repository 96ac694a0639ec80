"""Labels: roll a baseline policy out from every recorded TAG -> ``AffordanceDataset``.

For TAG row i (scene s_i, grasp a_i) and rollout r = 1..R (:mod:`.rollouts` defines the
episode): y_hat_j(s_i, a_i) = (1/R) sum_r o_j^(r), through :func:`affordance.estimate_consequences`
with row ids = the TAG rows, so rollout r of row i uses ``SeedSequence(seed, spawn_key=(i, r))``
whatever the chunking or the worker count. The label set of policy p is saved as
``labels/<p>.npz`` (:meth:`AffordanceDataset.save`, pickle-free, checksummed):

* X (n, 12 + 256): the MAP input, camera-frame grasp position + row-major rotation, then the
  latent feature (:func:`~domains.hooks.grasping.protocol.map_inputs`);
* Y (n, 3): success rate, drop rate, mean NGOM (m); ``extras["Y_std"]`` the spread over rollouts;
* groups: scene ids; ``extras["row"]`` the TAG row, ``extras["split"]`` the split code
  (0 train, 1 validation, 2 test, :data:`~domains.hooks.grasping.split.SPLITS`);
* metadata: policy, seed, n_rollouts, split names, task, the TAG dataset's seed.

Work is done in chunks of rows (``chunk_rows``), each saved under ``labels/<p>.parts/`` (the
core's :class:`affordance.store.ChunkStore`, keyed by the labelling's settings and the TAG
dataset's identity, :func:`tags_identity`) as it
finishes, so an interrupted stage resumes at the first missing chunk. ``workers > 1`` spreads
chunks over workers (:mod:`affordance.execution`: spawned processes or Ray); each builds its
own environment once. Only the parent writes.
"""

from __future__ import annotations

import functools
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordance import AffordanceDataset
from affordance.errors import DatasetError
from affordance.execution import ExecutorOptions, executor_for, imap
from affordance.labelling import warn_label_noise
from affordance.store import ChunkStore
from domains.hooks.errors import AgentMismatchWarning, InvalidConfigError
from domains.hooks.grasping.dataset import TAGDataset
from domains.hooks.grasping.protocol import map_inputs
from domains.hooks.grasping.split import SPLITS, assign_splits

__all__ = ["RolloutJob", "RolloutTask", "TAGTable", "label_policy", "load_tags", "rollout_chunk", "run_rollouts"]


@dataclass(frozen=True)
class TAGTable:
    """A TAG dataset in memory, in row order: what labelling and evaluation need."""

    path: Path
    task: str
    dataset_seed: int
    scene_ids: np.ndarray  # (n,) int64
    hooks: np.ndarray  # (n,) int
    states: np.ndarray  # (n, state_size) post-grasp states
    inputs: np.ndarray  # (n, 12 + d) MAP input
    splits: np.ndarray  # (n,) int8 split code
    scene_states: dict[int, np.ndarray]  # scene id -> settled scene state (gripper parked)

    def __len__(self) -> int:
        return int(self.scene_ids.shape[0])

    def rows_of(self, split: str) -> np.ndarray:
        """Rows of split ``split`` (train, validation or test): (k,) int64."""
        if split not in SPLITS:
            raise InvalidConfigError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        return np.flatnonzero(self.splits == SPLITS.index(split))


def load_tags(path: str | os.PathLike[str]) -> TAGTable:
    """Read a TAG dataset folder (checksums verified) into a :class:`TAGTable`."""
    ds = TAGDataset.open(path)
    man = ds.manifest
    sid = ds.column("scene_id").astype(np.int64)
    inputs = map_inputs(ds.column("position_camera"), ds.column("rotation_camera"),
                        ds.column("features"))  # (n, 12 + d)
    table = ds.scene_table()
    return TAGTable(
        path=Path(path), task=man.task, dataset_seed=man.seed, scene_ids=sid,
        hooks=ds.column("hook").astype(np.int64), states=ds.states(), inputs=inputs,
        splits=assign_splits(sid, man.split).astype(np.int8),
        scene_states={int(i): np.asarray(s) for i, s in zip(table["scene_id"], table["state"], strict=True)},
    )


@dataclass(frozen=True)
class RolloutJob:
    """Everything a worker needs to roll ``policy`` out from TAG rows (picklable, small)."""

    tags_path: str
    task: str
    policy: str
    slm_lift_height: float
    max_actions: int
    n_rollouts: int
    seed: int
    agent_path: str | None = None  # policy.npz of a trained agent (CM, HM); None for a baseline
    gripper: tuple[tuple[str, Any], ...] = ()  # GripperConfig overrides of the episodes (sorted; () = default)

    @property
    def gripper_overrides(self) -> dict[str, Any]:
        """``gripper`` as JSON would hold it (a dict, tuples as lists): what the labels record."""
        from domains.hooks.rl.hook_training import gripper_json

        return gripper_json(self.gripper)

    @property
    def action_space(self) -> str:
        """The env's action space: HM for the HM agent, CM otherwise (SLM ignores it)."""
        return "HM" if self.policy == "HM" else "CM"

    @property
    def observation(self) -> str:
        """The env's observation: the one the agent was trained on (its policy meta; agents
        older than the option saw ``world``), ``world`` for a baseline (which reads none)."""
        return "world" if self.agent_path is None else agent_observation(self.agent_path)


@functools.lru_cache(maxsize=64)
def _agent_meta(path: str, mtime_ns: int) -> dict[str, Any]:
    from domains.hooks.rl.baselines import load_trained_policy  # a DQN agent or FixedCM's sequence

    return dict(load_trained_policy(path).meta)


def _read_agent_meta(agent_path: str) -> dict[str, Any]:
    """A trained agent's ``policy.npz`` meta (cached per file version)."""
    try:
        mtime = Path(agent_path).stat().st_mtime_ns
    except OSError as err:
        raise InvalidConfigError(f"cannot read the agent {agent_path!r}: {err}") from err
    return _agent_meta(str(agent_path), mtime)


def agent_observation(agent_path: str) -> str:
    """The observation a trained agent's ``policy.npz`` was trained on."""
    return str(_read_agent_meta(agent_path).get("observation", "world"))


def agent_gripper(agent_path: str) -> dict[str, Any]:
    """The GripperConfig overrides a trained agent was trained with, as its meta holds them
    (JSON: tuples as lists); ``{}`` for the default gripper (and agents older than the option)."""
    return dict(_read_agent_meta(agent_path).get("gripper", {}))


@functools.lru_cache(maxsize=64)
def _agent_n_actions(path: str, mtime_ns: int) -> int:
    from domains.hooks.rl.baselines import load_trained_policy

    return int(load_trained_policy(path).n_actions)


def check_agent_actions(job: RolloutJob) -> None:
    """Refuse a trained agent rolled out in another action space than its own (e.g. the HM
    agent's ``policy.npz`` given as the CM agent): the message names the policy, the agent's
    file and both action spaces, before any rollout (a worker would only see an action index
    outside the space)."""
    if job.agent_path is None:
        return
    from domains.hooks.sim.actions import make_action_space

    meta = _read_agent_meta(job.agent_path)
    n_agent = _agent_n_actions(str(job.agent_path), Path(job.agent_path).stat().st_mtime_ns)
    n_env = len(make_action_space(job.action_space))
    trained = str(meta.get("actions", "")).upper()
    if n_agent != n_env or (trained and trained != job.action_space):
        own = f"the {trained} action space" if trained else "another action space"
        raise InvalidConfigError(
            f"the agent {job.agent_path!r} given for policy {job.policy!r} was trained in {own} ({n_agent} "
            f"actions), but {job.policy} acts in the {job.action_space} action space ({n_env} actions); "
            f"give the {job.policy} agent's own policy.npz")


def warn_on_other_gripper(job: RolloutJob) -> None:
    """Warn (:class:`~domains.hooks.errors.AgentMismatchWarning`) when ``job`` rolls a trained
    agent out with another gripper than the one it was trained with: allowed, as a transfer
    experiment, but its outcomes are then not those of the agent's own setting."""
    if job.agent_path is None:
        return
    trained = agent_gripper(job.agent_path)
    if trained != job.gripper_overrides:
        def describe(overrides: dict[str, Any]) -> str:
            return f"the overrides {overrides}" if overrides else "the default gripper"

        warnings.warn(
            f"the agent {job.agent_path!r} was trained with {describe(trained)}, and these rollouts "
            f"use {describe(job.gripper_overrides)}: its outcomes measure a transfer to another gripper",
            AgentMismatchWarning, stacklevel=3)


@dataclass(frozen=True)
class RolloutTask:
    """The rollouts' :class:`~affordance.execution.WorkerTask`: ``setup`` builds the
    environment of (``task``, ``max_actions``) and reads the TAG dataset at ``tags_path`` once
    per worker; ``run(state, (job, rows))`` is :func:`rollout_chunk`."""

    tags_path: str
    task: str
    max_actions: int
    action_space: str = "CM"
    observation: str = "world"
    gripper: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def of(cls, job: RolloutJob) -> RolloutTask:
        return cls(job.tags_path, job.task, job.max_actions, job.action_space, job.observation, job.gripper)

    def setup(self) -> tuple[Any, TAGTable]:
        from domains.hooks.experiments.rollouts import HookRolloutSimulator
        from domains.hooks.rl.env import HookDisentangleEnv
        from domains.hooks.rl.hook_training import gripper_config

        env = HookDisentangleEnv(task=self.task, action_space=self.action_space,  # type: ignore[arg-type]
                                 max_actions=self.max_actions, observation=self.observation,
                                 gripper=gripper_config(dict(self.gripper)))
        return HookRolloutSimulator(env), load_tags(self.tags_path)

    def run(self, state: tuple[Any, TAGTable], item: tuple[RolloutJob, Sequence[int] | np.ndarray]) -> ChunkResult:
        job, rows = item
        if RolloutTask.of(job) != self:
            raise InvalidConfigError(f"a rollout job for {RolloutTask.of(job)} reached a worker built for {self}")
        return rollout_chunk(job, rows, state)


ChunkResult = tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]


def rollout_chunk(job: RolloutJob, rows: Sequence[int] | np.ndarray,
                  state: tuple[Any, TAGTable] | None = None) -> ChunkResult:
    """Roll ``job.policy`` out ``job.n_rollouts`` times from each TAG row, on ``state`` (a
    worker's simulator and TAG table, :meth:`RolloutTask.setup`; built here if None).

    Returns (rows (k,), Y mean (k, 3), Y std (k, 3), flags): flags ``unstable``,
    ``out_of_workspace`` and ``ngom_rotation`` (k,) are the mean over rollouts of those episode
    extras (:data:`~domains.hooks.experiments.rollouts.EPISODE_EXTRAS`)."""
    from affordance import estimate_consequences
    from domains.hooks.experiments.rollouts import (
        EPISODE_EXTRAS,
        HOOK_MEASUREMENTS,
        SceneState,
        TAGAction,
    )
    from domains.hooks.rl.baselines import make_policy
    from domains.hooks.rl.env import GraspStart

    check_agent_actions(job)  # every path to a rollout (cached per file version: a stat per chunk)
    sim, table = state if state is not None else RolloutTask.of(job).setup()
    policy = make_policy(job.policy, slm_lift_height=job.slm_lift_height, agent_path=job.agent_path)
    if job.observation != sim.env.observation:
        raise InvalidConfigError(f"the agent {job.agent_path!r} was trained on {job.observation!r} observations, "
                                 f"this worker's environment gives {sim.env.observation!r}")
    row_list = [int(i) for i in rows]
    states = [SceneState(int(table.scene_ids[i]), table.scene_states[int(table.scene_ids[i])]) for i in row_list]
    actions = [TAGAction(i, int(table.scene_ids[i]), GraspStart(table.states[i], int(table.hooks[i]))) for i in row_list]
    ds = estimate_consequences(
        sim, policy, states, actions, featurize=lambda s, a: [a.row], measurements=HOOK_MEASUREMENTS,
        n_rollouts=job.n_rollouts, seed=job.seed, progress=False, row_ids=row_list,
        extras=EPISODE_EXTRAS, warn_noise=False,  # per chunk; the stage reports the whole set
    )
    flags = {name: np.asarray(ds.extras[name]) for name in EPISODE_EXTRAS}
    return np.asarray(row_list), np.asarray(ds.Y), np.asarray(ds.extras["Y_std"]), flags


def run_rollouts(
    work: Sequence[tuple[RolloutJob, Sequence[int] | np.ndarray]],
    on_chunk: Callable[[int, ChunkResult], None],
    workers: int | ExecutorOptions = 1,
    progress: bool = True,
    desc: str = "rollouts",
) -> None:
    """Run every work item ``(job, rows)`` (:func:`rollout_chunk`) on ``workers`` (a count of
    local processes, in-process for 1, or :class:`~affordance.execution.ExecutorOptions`)
    and hand each result to ``on_chunk(item_index, result)`` in the parent as soon as it
    finishes. One pool serves every item, so each worker builds its environment and reads the
    TAG dataset once; every job must share ``tags_path``, ``task`` and ``max_actions``."""
    options = executor_for(workers)
    if not work:
        return
    tasks = {RolloutTask.of(job) for job, _ in work}
    if len(tasks) > 1:
        raise InvalidConfigError(f"one run_rollouts call serves one TAG dataset and environment, got {sorted(map(str, tasks))}")
    for job in dict.fromkeys(job for job, _ in work):  # each distinct job once, in order
        check_agent_actions(job)
        warn_on_other_gripper(job)
    for k, result in imap(tasks.pop(), work, options, weight=lambda it: len(it[1]) * it[0].n_rollouts,
                          progress=progress, desc=desc, unit="rollout"):
        on_chunk(k, result)


def _labels_dataset(table: TAGTable, job: RolloutJob, rows: np.ndarray, Y: np.ndarray, Y_std: np.ndarray,
                    flags: dict[str, np.ndarray], agent_sha256: str | None) -> AffordanceDataset:
    from domains.hooks.experiments.rollouts import EPISODE_FLAGS, HOOK_MEASUREMENTS

    meta = {"policy": job.policy, "seed": job.seed, "n_rollouts": job.n_rollouts, "splits": list(SPLITS),
            "agent": job.agent_path,
            "task": table.task, "tags_seed": table.dataset_seed, "estimator": "monte_carlo_mean",
            "slm_lift_height": job.slm_lift_height, "max_actions": job.max_actions,
            "agent_sha256": agent_sha256,
            **({"gripper": job.gripper_overrides} if job.gripper else {})}
    extras = {"Y_std": Y_std, "row": rows.astype(np.int64), "split": table.splits[rows].astype(np.int64),
              "n_rollouts": np.full(rows.shape[0], job.n_rollouts, dtype=np.int64),
              **{f"rate_{k}": flags[k] for k in EPISODE_FLAGS}}  # labels keep the 0/1 flags only
    return AffordanceDataset(table.inputs[rows], Y, HOOK_MEASUREMENTS, groups=table.scene_ids[rows],
                             metadata=meta, extras=extras)


def _agent_digest(job: RolloutJob) -> str | None:
    import hashlib

    return None if job.agent_path is None else hashlib.sha256(Path(job.agent_path).read_bytes()).hexdigest()


def _earlier_labels(table: TAGTable, job: RolloutJob, out: Path, agent_sha256: str | None) -> AffordanceDataset | None:
    """The labels at ``out`` if they label rows ``0 .. m - 1`` of ``table`` (m >= 1: all of them,
    or a prefix when the collection has grown since, new shards appending rows) exactly as
    ``job`` would: the same inputs, scenes, splits, seed, rollouts, settings and agent weights
    (by SHA-256); else None."""
    if not out.exists():
        return None
    try:
        ds = AffordanceDataset.load(out)
    except DatasetError:
        return None
    m, n = ds.metadata, len(ds)
    same = (0 < n <= len(table) and np.array_equal(ds.extras["row"], np.arange(n))
            and np.array_equal(ds.X, table.inputs[:n])
            and ds.groups is not None and np.array_equal(ds.groups, table.scene_ids[:n])
            and np.array_equal(ds.extras["split"], table.splits[:n])
            and _same_settings(m, job, table.task, agent_sha256))
    return ds if same else None


def _same_settings(meta: dict[str, Any], job: RolloutJob, task: str, agent_sha256: str | None) -> bool:
    """Whether labels (or a finished chunk of them) with metadata ``meta`` were made as ``job``
    would make them: the same policy, seed, rollouts, SLM lift, action budget, task, agent
    weights (by SHA-256) and gripper overrides. The one check for whole files and chunks."""
    return (all(meta.get(k) == v for k, v in (("policy", job.policy), ("seed", job.seed),
                                               ("n_rollouts", job.n_rollouts), ("slm_lift_height", job.slm_lift_height),
                                               ("max_actions", job.max_actions), ("task", task),
                                               ("agent_sha256", agent_sha256)))
            and meta.get("gripper", {}) == job.gripper_overrides)


def tags_identity(path: str | os.PathLike[str]) -> str:
    """The digest of the TAG dataset at ``path``: SHA-256 of its manifest's identity (task, seed,
    generator, every collection setting; not the shard list, so a grown collection keeps it and
    its earlier rows keep their content). Part of the key of every chunk made from its rows."""
    from affordance.store import key_digest

    return key_digest(TAGDataset.open(path, verify=False).manifest.identity())


def _settings_key(job: RolloutJob, task: str, agent_sha256: str | None) -> dict[str, Any]:
    """What decides a chunk's labels (the chunk store's key): the settings
    :func:`_same_settings` compares."""
    return {"policy": job.policy, "seed": job.seed, "n_rollouts": job.n_rollouts,
            "slm_lift_height": job.slm_lift_height, "max_actions": job.max_actions, "task": task,
            "agent_sha256": agent_sha256, "gripper": job.gripper_overrides}


def label_store(table: TAGTable, job: RolloutJob, out: Path, agent_sha256: str | None) -> ChunkStore:
    """The chunk store of :func:`label_policy`'s finished chunks for ``out``: ``<out>.parts/``,
    keyed by the labelling's settings (:func:`_settings_key`) and the TAG dataset's identity
    (:func:`tags_identity`), so chunks of another collection are never reused."""
    return ChunkStore(out.with_name(out.stem + ".parts"),
                      {**_settings_key(job, table.task, agent_sha256), "tags": tags_identity(table.path)})


def label_policy(
    table: TAGTable,
    job: RolloutJob,
    out: Path,
    chunk_rows: int,
    workers: int | ExecutorOptions = 1,
    progress: bool = True,
) -> AffordanceDataset:
    """Label every TAG of ``table`` with ``job.policy``; write ``out`` (a ``.npz`` archive).

    Finished chunks are kept in ``out.parts/`` (a :class:`~affordance.store.ChunkStore`) until the whole set is written, so a rerun after
    an interruption computes only the missing chunks (each chunk file is validated on load;
    a damaged one is recomputed). When ``out`` labels the first rows of ``table`` with the same
    settings (the collection has grown since), the chunks inside those rows are taken from it:
    rollout ``r`` of row ``i`` is seeded by ``(i, r)`` alone, so they are what a fresh labelling
    would give."""
    n = len(table)
    digest = _agent_digest(job)  # the agent's weights, hashed once for every check and chunk
    prefix = _earlier_labels(table, job, out, digest)
    if prefix is not None and len(prefix) == n:  # an interrupted stage had written this policy's labels already
        return prefix
    store = label_store(table, job, out, digest)
    chunks = [np.arange(s, min(s + chunk_rows, n)) for s in range(0, n, chunk_rows)]
    done: dict[int, AffordanceDataset] = {}
    for k, rows in enumerate(chunks):
        if prefix is not None and rows[-1] < len(prefix):
            done[k] = prefix.subset(rows)
            continue
        part = store.load(rows)  # a damaged chunk, or one made otherwise, is removed
        if part is not None:
            done[k] = part
    todo = [k for k in range(len(chunks)) if k not in done]

    def keep(i: int, result: ChunkResult) -> None:
        k = todo[i]
        rows, Y, Y_std, flags = result
        part = _labels_dataset(table, job, rows, Y, Y_std, flags, digest)
        store.save(rows, part)
        done[k] = part

    if todo:
        run_rollouts([(job, chunks[k]) for k in todo], keep, workers=workers, progress=progress,
                     desc=f"label {job.policy} ({len(todo)}/{len(chunks)} chunks)")
    merged = ChunkStore.merge([done[k] for k in range(len(chunks))])
    if job.n_rollouts > 1:  # one rollout: the configuration says the policy and physics are deterministic
        warn_label_noise(merged, deterministic=False)
    merged.save(out)
    store.clear()
    return merged
