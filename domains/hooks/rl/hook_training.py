"""Training the paper's manipulation agent on the hook tasks (paper 4.4-5, docs/hooks.md).

Episodes start from the recorded post-grasp states of the TAG dataset's *train* scenes (a
:class:`~domains.hooks.rl.env.GraspStart` per TAG, drawn uniformly by the episode's reset seed);
the greedy evaluations that make the learning curve start from its *validation* scenes, so the
curve never sees the test scenes the evaluation protocol uses. Test scenes are never read here.

Deviations from the paper, and why (also in docs/hooks.md):

* observations are normalised inside the Q network by the mean and standard deviation of the
  observations at the training starts (positions are a few centimetres apart, quaternions are
  unit: without it the 3 x 256 network sees nearly constant inputs);
* episodes start from TAGs recorded by our own grasp pipeline rather than from the authors'
  GraspNet grasps;
* a budget of 1e4-1e5 environment steps on two cores instead of 2e6 (``--steps``).

Agent folders: ``runs/NAME/agents/<ACTIONS>-s<SEED>/`` (``config.json``, ``checkpoint.npz``,
``policy.npz``, ``curve.csv``, ``curve.png``), see :func:`agent_dir`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.grasping.dataset import TAGDataset
from domains.hooks.rl.dqn import DQNConfig, ObservationScaling, TrainResult, train_dqn
from domains.hooks.rl.env import GraspStart, HookDisentangleEnv

__all__ = [
    "ACTION_SPACES",
    "agent_dir",
    "hook_episode_metrics",
    "load_starts",
    "make_hook_env",
    "train_hook_agent",
]

ACTION_SPACES = ("CM", "HM")


def agent_dir(run_dir: str | Path, actions: str, seed: int) -> Path:
    """``run_dir/agents/<ACTIONS>-s<seed>``: where :func:`train_hook_agent` writes."""
    return Path(run_dir) / "agents" / f"{actions.upper()}-s{int(seed)}"


def load_starts(tags_path: str | Path, split: str) -> tuple[GraspStart, ...]:
    """Every TAG of ``split`` as an episode start (post-grasp state, grasped hook, row meta)."""
    ds = TAGDataset.open(tags_path)
    part = ds.split(split)
    states, hooks = part.states(), part.column("hook")
    scenes = part.scene_ids
    if len(hooks) == 0:
        raise InvalidConfigError(f"the TAG dataset {str(tags_path)!r} has no {split} TAGs")
    return tuple(GraspStart(states[i], int(hooks[i]), "tag", {"scene_id": int(scenes[i])})
                 for i in range(len(hooks)))


def make_hook_env(task: str, actions: str, tags_path: str, split: str, max_actions: int = 3) -> HookDisentangleEnv:
    """A :class:`HookDisentangleEnv` whose episodes start from ``split``'s TAGs (picklable via
    ``functools.partial``, so it can be built inside a worker process)."""
    return HookDisentangleEnv(task=task, action_space=actions.upper(),  # type: ignore[arg-type]
                              max_actions=max_actions, initial_states=load_starts(tags_path, split))


def hook_episode_metrics(infos: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """success (after the final lift), drop, out of workspace, unstable, NGOM (m: the episode's
    mean translation of the other hooks, its actions and the lift summed), of one episode."""
    last = infos[-1]
    return {
        "success": float(bool(last.get("success", False))),
        "drop": float(any(bool(i.get("dropped", False)) for i in infos)),
        "out_of_workspace": float(any(bool(i.get("out_of_workspace", False)) for i in infos)),
        "unstable": float(any(bool(i.get("unstable", False)) for i in infos)),
        "ngom": float(sum(float(i.get("ngom_translation", 0.0)) + float(i.get("lift_ngom_translation", 0.0))
                          for i in infos)),
    }


def start_scaling(env: HookDisentangleEnv, starts: Sequence[GraspStart], limit: int = 2000) -> ObservationScaling:
    """Mean and std of the observations at (up to ``limit``, evenly spaced) training starts."""
    idx = np.unique(np.linspace(0, len(starts) - 1, min(limit, len(starts))).astype(int))
    obs = np.stack([env.reset(options={"start": starts[i]})[0] for i in idx])
    return ObservationScaling.from_samples(obs)


def train_hook_agent(
    run_dir: str | Path,
    task: str,
    actions: Literal["CM", "HM"] | str,
    config: DQNConfig,
    *,
    max_actions: int = 3,
    out: str | Path | None = None,
    progress: bool = True,
    extra_meta: Mapping[str, Any] | None = None,
) -> TrainResult:
    """Train a CM or HM agent on the TAGs of ``run_dir/tags`` (train scenes), evaluating on the
    validation scenes; writes :func:`agent_dir` (or ``out``)."""
    actions = actions.upper()
    if actions not in ACTION_SPACES:
        raise InvalidConfigError(f"actions must be one of {', '.join(ACTION_SPACES)} (any case), got {actions!r}")
    tags = Path(run_dir) / "tags"
    if not (tags / "manifest.json").exists():
        raise InvalidConfigError(
            f"no TAG dataset at {str(tags)!r}: run `gam collect --out {run_dir}` or `gam run --stages collect` first")
    manifest_task = TAGDataset.open(tags).manifest.task
    if manifest_task != task:
        raise InvalidConfigError(f"the TAGs in {str(tags)!r} are of task {manifest_task!r}, not {task!r}")
    make_train = functools.partial(make_hook_env, task, actions, str(tags), "train", max_actions)
    make_eval = functools.partial(make_hook_env, task, actions, str(tags), "validation", max_actions)
    starts = load_starts(tags, "train")
    probe = HookDisentangleEnv(task=task, action_space=actions, max_actions=max_actions,  # type: ignore[arg-type]
                               initial_states=starts)
    try:
        scaling = start_scaling(probe, starts)
    finally:
        probe.close()
    meta = {"task": task, "actions": actions, "max_actions": max_actions, "policy_name": actions,
            "tags": str(tags), "title": f"double DQN, {task}, {actions} actions, seed {config.seed}",
            **(extra_meta or {})}
    return train_dqn(make_train, config, out or agent_dir(run_dir, actions, config.seed), make_eval_env=make_eval,
                     episode_metrics=hook_episode_metrics, scaling=scaling, meta=meta, progress=progress)
