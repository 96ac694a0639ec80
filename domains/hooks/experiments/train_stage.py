"""The ``gam run`` train stage: each agent trained in a folder of its own invocation, then
committed by the parent.

A worker never writes a run's final outputs. Each invocation of the stage draws a token
(its process id and 8 random hex digits) and trains agent ``<A>-s<seed>`` in
``agents/.staging/<A>-s<seed>.<token>/``; when the agent's training returns, this process
checks the staged ``policy.npz`` against the configuration
(:func:`~domains.hooks.rl.hook_training.agent_mismatches`) and moves the folder to
``agents/<A>-s<seed>/`` (the old folder, if any, is moved aside first and then deleted; both
are renames on one file system). A stale process of an earlier invocation (an orphaned worker
of a killed ``gam run``) writes only into its own token's folder, whose path no later
invocation commits from, so it can never overwrite what a later invocation committed.

Identity: every policy the stage makes records its own fingerprint
(:meth:`~domains.hooks.experiments.config.RunConfig.agent_fingerprint`: the collection, its
name and seed, the train settings but ``train.agents`` and ``train.seeds``, the gripper), so a
run that adds a training seed or an agent trains only the new ones; the others, and their
labels (keyed by the agent's weights, :mod:`domains.hooks.experiments.labels`), are kept.

Resume: before training, the agent's most advanced checkpoint of this configuration (the
agent fingerprint recorded in its meta, the same :class:`~domains.hooks.rl.dqn.DQNConfig`
but for the total) among the agent's final folder and its staging folders is moved into this
invocation's folder, and training continues from it (bitwise the same as uninterrupted,
:mod:`domains.hooks.rl.dqn`); the other folders are deleted. An agent whose final folder
already holds this configuration's finished agent is not trained again.

FixedCM (``train.agents`` naming it): its "training" is the fixed-sequence search on the train
TAGs (:mod:`domains.hooks.experiments.fixed_search`), run first, for each training seed, in a
staging folder of its own and committed the same way. AffCM (the affordance policy over the CM
actions) is trained by policy iteration likewise (:mod:`domains.hooks.experiments.affordance_training`),
and AffSeq (the affordance over the 12 constant sequences) from the constants rolled out on
the train TAGs (:mod:`domains.hooks.experiments.sequence_affordance_training`).

Progress: each worker rewrites ``progress.json`` in its folder about once a second (a
:class:`~domains.hooks.rl.dqn.TrainProgress`); the parent's bar sums the agents' steps and
shows each agent's steps, rate, epsilon and last greedy success.
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import shutil
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from affordance.archive import read_archive
from affordance.atomic import replace_folder, write_json_atomic
from affordance.errors import AffordanceError
from affordance.execution import ExecutorOptions, imap
from domains.hooks.errors import HookDomainError
from domains.hooks.experiments.affordance_training import AFF_CM, affordance_mismatches
from domains.hooks.experiments.config import RunConfig, RunError, agent_identity_problems
from domains.hooks.rl.dqn import TrainProgress
from domains.hooks.rl.fixed_sequence import FIXED_CM, fixed_sequence_dir
from domains.hooks.rl.hook_training import agent_dir, agent_mismatches
from domains.hooks.rl.sequence_affordance import AFF_SEQ

__all__ = ["STAGING", "TrainAgentTask", "train_agents", "train_mismatches"]

STAGING = ".staging"
"""The folder under ``agents/`` that holds each invocation's agents while they train."""
PROGRESS_FILE = "progress.json"
"""A worker's :class:`~domains.hooks.rl.dqn.TrainProgress`, rewritten about once a second."""


@dataclass(frozen=True)
class _Agent:
    """One agent of the stage: its action space, seed, configuration (JSON) and folders."""

    actions: str
    seed: int
    dqn_json: str
    final: Path
    work: Path
    identity: dict[str, str]  # RunConfig.agent_identity: what its meta records


@dataclass(frozen=True)
class TrainAgentTask:
    """The train stage's :class:`~affordance.execution.WorkerTask`: one item = one agent,
    trained (or resumed from its checkpoint) by :func:`~domains.hooks.rl.hook_training.train_hook_agent`
    inside the worker into the item's staging folder; returns ``(steps, seconds)``. A worker
    killed mid-training is retried by the executor and resumes from the folder's last
    checkpoint to the same result."""

    run_dir: str
    task: str
    max_actions: int
    observation: str
    gripper: tuple[tuple[str, Any], ...] = ()
    item_timeout: ClassVar[float | None] = None  # an agent trains for hours: no executor time limit

    def setup(self) -> None:
        return None

    def run(self, state: None, item: tuple[str, str, str, dict[str, str]]) -> tuple[int, float]:
        from domains.hooks.rl.dqn import DQNConfig
        from domains.hooks.rl.hook_training import train_hook_agent

        agent, config_json, out, identity = item

        def report(p: TrainProgress) -> None:  # read by the parent's bar (_Board)
            write_json_atomic(Path(out) / PROGRESS_FILE, dataclasses.asdict(p))

        result = train_hook_agent(self.run_dir, self.task, agent, DQNConfig.model_validate_json(config_json),
                                  max_actions=self.max_actions, observation=self.observation, out=out,
                                  progress=False, extra_meta=identity,
                                  gripper=dict(self.gripper), report=report)
        return result.steps, result.seconds


class _Board:
    """One bar over the steps of every agent training in a worker, with each agent's line
    (steps, rate, epsilon, last greedy success), read once a second from the progress file
    each worker writes in its folder."""

    def __init__(self, agents: list[_Agent], totals: list[int], enabled: bool) -> None:
        from tqdm.auto import tqdm

        self.agents = agents
        self.bar = tqdm(total=sum(totals), desc="train", unit="step", disable=not enabled, dynamic_ncols=True)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True) if enabled else None
        if self._thread is not None:
            self._thread.start()

    def _poll(self) -> None:
        while not self._stop.wait(1.0):
            self.refresh()

    def refresh(self) -> None:
        lines, steps = [], 0
        for agent in self.agents:
            for folder in (agent.work, agent.final):  # the final folder once committed
                try:
                    p = TrainProgress(**json.loads((folder / PROGRESS_FILE).read_text()))
                except (OSError, ValueError, TypeError):
                    continue
                steps += p.step
                lines.append(f"{agent.final.name} {p.text()}")
                break
        self.bar.n = steps
        self.bar.set_postfix_str(" | ".join(lines), refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self.refresh()
        self.bar.close()


def _mismatches(folder: Path, actions: str, seed: int, config: RunConfig) -> list[str]:
    """What differs between the agent in ``folder`` and ``config``'s agent ``actions`` of seed
    ``seed``: its recorded learner, steps, task, observation and gripper
    (:func:`~domains.hooks.rl.hook_training.agent_mismatches`), then its fingerprint
    (:func:`~domains.hooks.experiments.config.agent_identity_problems`)."""
    return agent_mismatches(folder, config.task, actions, config.train.dqn_config(seed),
                            max_actions=config.label.max_actions, observation=config.train.observation,
                            gripper=config.episode_gripper(),
                            meta_check=lambda meta: agent_identity_problems(Path(folder).name, meta, config,
                                                                            actions, seed))


def _dqn_agents(config: RunConfig) -> list[str]:
    """The double-DQN agents of ``config.train.agents`` (all but FixedCM, which is searched, and
    AffCM, trained by policy iteration: :mod:`domains.hooks.experiments.affordance_training`, and
    AffSeq: :mod:`domains.hooks.experiments.sequence_affordance_training`)."""
    return [a for a in config.train.agents if a not in (FIXED_CM, AFF_CM, AFF_SEQ)]


def train_mismatches(root: str | Path, config: RunConfig) -> list[str]:
    """What in the run folder ``root``'s agents differs from what ``config`` asks (each agent's
    recorded configuration, step count, task, actions, observation, gripper and agent
    fingerprint; FixedCM's search, :func:`~domains.hooks.experiments.fixed_search.fixed_mismatches`):
    ``[]`` when every agent is this configuration's."""
    from domains.hooks.experiments.fixed_search import fixed_mismatches

    fixed = ([p for seed in config.agent_seeds for p in fixed_mismatches(fixed_sequence_dir(root, seed), config, seed)]
             if FIXED_CM in config.train.agents else [])
    fixed += ([p for seed in config.agent_seeds
               for p in affordance_mismatches(agent_dir(root, AFF_CM, seed), config, seed)]
              if AFF_CM in config.train.agents else [])
    if AFF_SEQ in config.train.agents:
        from domains.hooks.experiments.sequence_affordance_training import sequence_mismatches

        fixed += [p for seed in config.agent_seeds
                  for p in sequence_mismatches(agent_dir(root, AFF_SEQ, seed), config, seed)]
    return fixed + [p for a in _dqn_agents(config) for seed in config.agent_seeds
                    for p in _mismatches(agent_dir(root, a, seed), a, seed, config)]


def _checkpoint_step(folder: Path, agent: _Agent, config: RunConfig, dqn: Any) -> int | None:
    """The step of ``folder``'s checkpoint when it is one of this configuration's agent (its
    fingerprint, :func:`~domains.hooks.experiments.config.agent_identity_problems`, and learner
    but for the total steps) and loads, else None."""
    from domains.hooks.rl.dqn import CHECKPOINT_FORMAT, DQNConfig

    path = folder / "checkpoint.npz"
    if not path.is_file():
        return None
    try:
        manifest, _ = read_archive(path, expected_format=CHECKPOINT_FORMAT, supported_versions=(1,))
        same = (not agent_identity_problems(folder.name, manifest["meta"], config, agent.actions, agent.seed)
                and DQNConfig(**manifest["config"]).without_total() == dqn.without_total())
        step = int(manifest["step"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError, AffordanceError, HookDomainError):
        return None
    return step if same and step <= dqn.total_steps else None


def _remove(path: Path) -> None:
    if path.is_symlink():  # an agent folder linked in from elsewhere: drop the link, keep its target
        path.unlink()
        return
    # an orphan of an earlier invocation may still write here (the atomic writer recreates its
    # folder): what it leaves is under its own token's name, never committed
    shutil.rmtree(path, ignore_errors=True)


def _stage_folder(agent: _Agent, config: RunConfig, dqn: Any) -> None:
    """Move the agent's most advanced checkpoint of this configuration into ``agent.work``
    (none: a fresh start) and delete its other folders."""
    staging = agent.work.parent
    candidates = [agent.final, *sorted(p for p in staging.glob(f"{agent.final.name}.*") if p != agent.work)]
    best, best_step = None, -1
    for folder in candidates:
        step = _checkpoint_step(folder, agent, config, dqn)
        if step is not None and step > best_step:
            best, best_step = folder, step
    if best is not None and best.is_symlink():  # resume in a copy: never write through a link
        staging.mkdir(parents=True, exist_ok=True)
        shutil.copytree(best, agent.work)
    elif best is not None:
        staging.mkdir(parents=True, exist_ok=True)
        os.replace(best, agent.work)
    for folder in candidates:
        if folder != best and (folder.exists() or folder.is_symlink()):
            _remove(folder)


def _commit(agent: _Agent, config: RunConfig) -> None:
    """Check the staged agent against ``config`` and move it to its final folder."""
    problems = _mismatches(agent.work, agent.actions, agent.seed, config)
    if problems:
        raise RunError(f"agent {agent.final.name} trained in {str(agent.work)!r} does not match the run's "
                       f"configuration: {'; '.join(problems)}")
    for tmp in agent.work.glob(".*.tmp"):  # an interrupted writer's temporary (an earlier process's)
        tmp.unlink(missing_ok=True)
    replace_folder(agent.work, agent.final)


def train_agents(root: str | Path, config: RunConfig, workers: ExecutorOptions, progress: bool = True) -> None:
    """Train (or resume) each agent of ``config.train`` into the run folder ``root`` (module
    docstring). With ``train.n_envs == 1`` the agents train side by side, one per executor
    worker (each a single process: its environment and its learner); with more env workers per
    agent they train one after the other in this process, each with its own ``n_envs`` env
    processes (a pool's workers cannot start processes of their own)."""
    from domains.hooks.rl.dqn import DQNConfig
    from domains.hooks.rl.hook_training import train_hook_agent

    root = Path(root)
    token = f"{os.getpid()}-{secrets.token_hex(4)}"
    staging = root / "agents" / STAGING
    if FIXED_CM in config.train.agents:  # the search: minutes, before the agents' hours
        from domains.hooks.experiments.fixed_search import fixed_mismatches, train_fixed_sequence

        for seed in config.agent_seeds:
            final = fixed_sequence_dir(root, seed)
            if fixed_mismatches(final, config, seed):
                train_fixed_sequence(root, config, seed, workers, token, progress)
            for stale in staging.glob(f"{final.name}.*"):
                _remove(stale)
    if AFF_CM in config.train.agents:  # policy iteration with train.steps env actions of data
        from domains.hooks.experiments.affordance_training import train_affordance_policy

        for seed in config.agent_seeds:
            final = agent_dir(root, AFF_CM, seed)
            if affordance_mismatches(final, config, seed):
                train_affordance_policy(root, config, seed, token, log=print if progress else None)
            for stale in staging.glob(f"{final.name}.*"):
                _remove(stale)
    if AFF_SEQ in config.train.agents:  # 12 constant sequences from train.steps // 36 train TAGs
        from domains.hooks.experiments.sequence_affordance_training import (
            sequence_mismatches,
            train_sequence_affordance,
        )

        for seed in config.agent_seeds:
            final = agent_dir(root, AFF_SEQ, seed)
            if sequence_mismatches(final, config, seed):
                train_sequence_affordance(root, config, seed, workers, token, progress)
            for stale in staging.glob(f"{final.name}.*"):
                _remove(stale)
    agents: list[_Agent] = []
    for a in _dqn_agents(config):
        for seed in config.agent_seeds:
            final = agent_dir(root, a, seed)
            dqn = config.train.dqn_config(seed)
            agent = _Agent(a, seed, dqn.model_dump_json(), final, staging / f"{final.name}.{token}",
                           config.agent_identity(a, seed))
            if not _mismatches(final, a, seed, config):  # this configuration's agent, finished earlier
                for stale in staging.glob(f"{final.name}.*"):
                    _remove(stale)
                continue
            _stage_folder(agent, config, dqn)
            agents.append(agent)
    items = [(a.actions, a.dqn_json, str(a.work), a.identity) for a in agents]
    if config.train.n_envs == 1 and workers.workers > 1 and len(items) > 1:
        task = TrainAgentTask(str(root), config.task, config.label.max_actions, config.train.observation,
                              config.gripper_items())
        options = dataclasses.replace(workers, workers=min(workers.workers, len(items)))
        board = _Board(agents, [config.train.steps] * len(agents), progress)
        try:
            for index, _result in imap(task, items, options):
                _commit(agents[index], config)
        finally:
            board.close()
    else:
        for agent in agents:
            train_hook_agent(root, config.task, agent.actions, DQNConfig.model_validate_json(agent.dqn_json),
                             max_actions=config.label.max_actions, observation=config.train.observation,
                             out=agent.work, progress=progress, extra_meta=agent.identity,
                             gripper=config.episode_gripper())
            _commit(agent, config)
    try:
        staging.rmdir()  # empty unless an orphan still writes there
    except OSError:
        pass
