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
* a budget of 1e4-1e5 environment steps on two cores instead of 2e6 (``--steps``);
* the egocentric observation (:class:`HookDisentangleEnv`, ``observation="egocentric"``: the
  grasped hook first, keypoints relative to the tip) instead of the paper's world-frame state
  with a one-hot; ``observation="world"`` trains on the paper's.

The end-to-end variant (:func:`train_end_to_end_agent`, paper 6.1) starts instead from the
settled scenes of the train split (no grasp), evaluates on the validation scenes, and writes
``runs/NAME/agents/E2E-<ACTIONS>-s<SEED>/``.

Agent folders: ``runs/NAME/agents/<ACTIONS>-s<SEED>/`` (``config.json``, ``checkpoint.npz``,
``policy.npz``, ``curve.csv``, ``curve.png``), see :func:`agent_dir`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.grasping.dataset import TAGDataset
from domains.hooks.rl.dqn import (
    Callback,
    DQNConfig,
    ObservationScaling,
    TrainProgress,
    TrainResult,
    train_dqn,
)
from domains.hooks.rl.env import GraspStart, HookDisentangleEnv
from domains.hooks.sim.gripper import GripperConfig

__all__ = [
    "ACTION_SPACES",
    "DEFAULT_OBSERVATION",
    "agent_dir",
    "agent_mismatches",
    "end_to_end_agent_dir",
    "end_to_end_episode_metrics",
    "hook_episode_metrics",
    "load_scene_starts",
    "load_starts",
    "make_end_to_end_env",
    "make_hook_env",
    "scene_subset",
    "train_end_to_end_agent",
    "train_hook_agent",
    "train_scenes_fraction",
]

ACTION_SPACES = ("CM", "HM")
DEFAULT_OBSERVATION = "egocentric"  # the agents' observation (docs/hooks.md, "Deviations")


def agent_dir(run_dir: str | Path, actions: str, seed: int) -> Path:
    """``run_dir/agents/<ACTIONS>-s<seed>``: where :func:`train_hook_agent` writes."""
    return Path(run_dir) / "agents" / f"{actions.upper()}-s{int(seed)}"


def load_starts(tags_path: str | Path, split: str,
                scenes: Sequence[int] | None = None) -> tuple[GraspStart, ...]:
    """Every TAG of ``split`` as an episode start (post-grasp state, grasped hook, row meta);
    ``scenes``: only the TAGs of these scene ids (None: every scene of the split; an id that is
    not a ``split`` scene with TAGs raises :class:`InvalidConfigError`)."""
    ds = TAGDataset.open(tags_path)
    part = ds.split(split)
    states, hooks = part.states(), part.column("hook")
    ids = np.asarray(part.scene_ids, np.int64)
    if len(hooks) == 0:
        raise InvalidConfigError(f"the TAG dataset {str(tags_path)!r} has no {split} TAGs")
    rows = np.arange(len(hooks))
    if scenes is not None:
        want = np.asarray(sorted({int(s) for s in scenes}), np.int64)
        missing = np.setdiff1d(want, ids)
        if want.size == 0 or missing.size:
            raise InvalidConfigError(f"scenes {missing.tolist() or '[]'} have no {split} TAGs in {str(tags_path)!r}")
        rows = np.flatnonzero(np.isin(ids, want))
    return tuple(GraspStart(states[i], int(hooks[i]), "tag", {"scene_id": int(ids[i])}) for i in rows)


def train_scenes_fraction(value: Any) -> float:
    """``value`` as a fraction of the train scenes (a number in (0, 1]); anything else raises
    :class:`InvalidConfigError` naming it. The one check of ``train_scenes`` wherever it is given."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 < float(value) <= 1.0:
        raise InvalidConfigError(f"train_scenes is a fraction in (0, 1], got {value!r}")
    return float(value)


def scene_subset(tags_path: str | Path, fraction: float, seed: int, split: str = "train") -> tuple[int, ...]:
    """The scene ids of a seeded ``fraction`` of ``split``'s scenes that have TAGs (at least one
    scene): the first ``ceil(fraction * n)`` of a permutation drawn from
    ``SeedSequence([seed, 13])``, so for one seed a smaller fraction's scenes are part of a
    larger one's. Sorted. ``fraction`` outside (0, 1] raises :class:`InvalidConfigError`. This is
    how a learner trains on fewer distinct scenes (``train_hook_agent(train_scenes=...)``)."""
    fraction = train_scenes_fraction(fraction)
    ids = np.unique(np.asarray(TAGDataset.open(tags_path).split(split).scene_ids, np.int64))
    if ids.size == 0:
        raise InvalidConfigError(f"the TAG dataset {str(tags_path)!r} has no {split} TAGs")
    order = np.random.default_rng(np.random.SeedSequence([int(seed), 13])).permutation(ids)
    keep = max(1, int(np.ceil(fraction * ids.size - 1e-9)))
    return tuple(int(s) for s in np.sort(order[:keep]))


def make_hook_env(task: str, actions: str, tags_path: str, split: str, max_actions: int = 3,
                  observation: str = "world", gripper: Mapping[str, Any] | None = None,
                  scenes: Sequence[int] | None = None) -> HookDisentangleEnv:
    """A :class:`HookDisentangleEnv` whose episodes start from ``split``'s TAGs (picklable via
    ``functools.partial``, so it can be built inside a worker process); ``gripper``:
    :class:`~domains.hooks.sim.gripper.GripperConfig` overrides (None: the default gripper);
    ``scenes``: only those scenes' TAGs (:func:`load_starts`)."""
    return HookDisentangleEnv(task=task, action_space=actions.upper(),  # type: ignore[arg-type]
                              max_actions=max_actions, initial_states=load_starts(tags_path, split, scenes),
                              observation=observation, gripper=gripper_config(gripper))


def gripper_config(overrides: Mapping[str, Any] | None) -> GripperConfig | None:
    """The :class:`~domains.hooks.sim.gripper.GripperConfig` of ``overrides`` (None or empty:
    None, the env's default gripper); an unknown field raises :class:`InvalidConfigError`."""
    if not overrides:
        return None
    unknown = sorted(set(overrides) - set(GripperConfig.model_fields))
    if unknown:
        raise InvalidConfigError(f"gripper overrides {unknown} are not GripperConfig fields")
    return GripperConfig(**dict(overrides))


def gripper_items(overrides: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    """``overrides`` as a hashable, ordered key (sorted items, sequences as tuples): how a
    :class:`~domains.hooks.experiments.labels.RolloutJob` and its worker task hold them."""
    return tuple((k, tuple(v) if isinstance(v, list | tuple) else v) for k, v in sorted(overrides.items()))


def gripper_json(overrides: Mapping[str, Any] | Iterable[tuple[str, Any]]) -> dict[str, Any]:
    """``overrides`` (a mapping, or :func:`gripper_items`) as JSON holds them, in their order,
    sequences as lists: what an agent's meta and a labels file record."""
    pairs = overrides.items() if isinstance(overrides, Mapping) else overrides
    return {k: list(v) if isinstance(v, tuple | list) else v for k, v in pairs}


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
    """Mean and std of the observations at (up to ``limit``, evenly spaced) training starts; the
    env's ``unscaled_columns`` (constant at the starts, e.g. the step fraction) pass as they are
    (shift 0, scale 1)."""
    idx = np.unique(np.linspace(0, len(starts) - 1, min(limit, len(starts))).astype(int))
    obs = np.stack([env.reset(options={"start": starts[i]})[0] for i in idx])
    return ObservationScaling.from_samples(obs, unscaled=env.unscaled_columns)


def _checked_inputs(run_dir: str | Path, task: str, actions: str) -> tuple[str, Path]:
    """(ACTIONS upper-cased, the run's TAG folder) after checking both exist and fit ``task``."""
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
    return actions, tags


def train_hook_agent(
    run_dir: str | Path,
    task: str,
    actions: Literal["CM", "HM"] | str,
    config: DQNConfig,
    *,
    max_actions: int = 3,
    observation: str = DEFAULT_OBSERVATION,
    out: str | Path | None = None,
    progress: bool = True,
    extra_meta: Mapping[str, Any] | None = None,
    gripper: Mapping[str, Any] | None = None,
    report: Callable[[TrainProgress], None] | None = None,
    callbacks: Sequence[Callback] = (),
    train_scenes: float | None = None,
) -> TrainResult:
    """Train a CM or HM agent on the TAGs of ``run_dir/tags`` (train scenes), evaluating on the
    validation scenes; writes :func:`agent_dir` (or ``out``). ``observation`` is the env's
    (:data:`~domains.hooks.rl.env.OBSERVATIONS`), recorded in the policy's meta so that rollouts
    build the same one. ``gripper``: GripperConfig overrides of the episodes (the TAGs' recorded
    post-grasp states are restored as they are; the overrides act from the first control step),
    recorded in the meta when given. ``train_scenes``: train from the TAGs of only this fraction
    of the train scenes (:func:`scene_subset` with the training seed; None: every train scene),
    recorded in the meta with the scene count when given. ``report`` and ``callbacks``:
    :func:`~domains.hooks.rl.dqn.train_dqn`'s."""
    actions, tags = _checked_inputs(run_dir, task, actions)
    grip = dict(gripper or {})
    subset = None if train_scenes is None else scene_subset(tags, train_scenes, config.seed)
    make_train = functools.partial(make_hook_env, task, actions, str(tags), "train", max_actions, observation, grip,
                                   subset)
    make_eval = functools.partial(make_hook_env, task, actions, str(tags), "validation", max_actions, observation,
                                  grip)
    starts = load_starts(tags, "train", subset)
    probe = HookDisentangleEnv(task=task, action_space=actions, max_actions=max_actions,  # type: ignore[arg-type]
                               initial_states=starts, observation=observation,
                               gripper=gripper_config(grip))
    try:
        scaling = start_scaling(probe, starts)
    finally:
        probe.close()
    meta = {"task": task, "actions": actions, "max_actions": max_actions, "observation": observation,
            "policy_name": actions, **({"gripper": gripper_json(grip)} if grip else {}),
            **({"train_scenes": float(train_scenes), "train_scene_count": len(subset or ()),
                "train_start_count": len(starts)} if train_scenes is not None else {}),
            "tags": str(tags), "title": f"double DQN, {task}, {actions} actions, seed {config.seed}",
            **(extra_meta or {})}
    return train_dqn(make_train, config, out or agent_dir(run_dir, actions, config.seed), make_eval_env=make_eval,
                     episode_metrics=hook_episode_metrics, scaling=scaling, meta=meta, progress=progress,
                     report=report, callbacks=callbacks)


def agent_mismatches(
    folder: str | Path,
    task: str,
    actions: str,
    config: DQNConfig,
    *,
    max_actions: int = 3,
    observation: str = DEFAULT_OBSERVATION,
    gripper: Mapping[str, Any] | None = None,
    extra_meta: Mapping[str, Any] | None = None,
    meta_check: Callable[[Mapping[str, Any]], list[str]] | None = None,
    train_scenes: float | None = None,
) -> list[str]:
    """What differs between the agent in ``folder`` (its ``policy.npz``) and the one
    :func:`train_hook_agent` writes with these arguments: ``[]`` when it is that agent.

    Compared: the training configuration the policy records (every
    :class:`~domains.hooks.rl.dqn.DQNConfig` field: learning rate, hidden sizes, seed, total
    steps ...), the network's hidden sizes, the step count it reached, the task, action space,
    ``max_actions``, observation, gripper overrides, the fraction of train scenes it trained
    from (``train_scenes``) and each ``extra_meta`` entry (e.g. the
    run's fingerprint). A missing or damaged file is one entry saying so. A policy written
    before the configuration was recorded is judged by the rest (a run's fingerprint in
    ``extra_meta`` covers the configuration). ``meta_check``, when given, is called with the
    policy's meta once the rest matches, and its problems are added (e.g. a fingerprint rule
    that is not one equality)."""
    from affordance.errors import AffordanceError
    from domains.hooks.errors import HookDomainError
    from domains.hooks.rl.agent import DQNPolicy

    path = Path(folder) / "policy.npz"
    if not path.is_file():
        return [f"{str(path)!r} does not exist"]
    try:
        policy = DQNPolicy.load(path)
    except (OSError, ValueError, AffordanceError, HookDomainError) as err:
        return [f"{str(path)!r} does not load: {err}"]
    problems = []
    want = config.model_dump(mode="json")
    got = _filled(policy.training_config)
    if got is not None:
        for k in sorted(set(want) | set(got)):
            if got.get(k) != want.get(k):
                problems.append(f"dqn {k} is {got.get(k)!r}, expected {want.get(k)!r}")
    if policy.hidden_sizes != tuple(config.hidden_sizes):
        problems.append(f"the network's hidden sizes are {list(policy.hidden_sizes)}, "
                        f"expected {list(config.hidden_sizes)}")
    grip = dict(gripper or {})
    expected = {"task": task, "actions": actions.upper(), "max_actions": max_actions, "observation": observation,
                "steps": config.total_steps, "seed": config.seed, "gripper": gripper_json(grip) if grip else None,
                "train_scenes": None if train_scenes is None else float(train_scenes), **(extra_meta or {})}
    for k, v in expected.items():
        if policy.meta.get(k) != v:
            problems.append(f"{k} is {policy.meta.get(k)!r}, expected {v!r}")
    if not problems and meta_check is not None:
        return meta_check(policy.meta)
    return [f"{str(path)!r}: {p}" for p in problems]


def _filled(recorded: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """A recorded DQNConfig (JSON) with the fields added since it was written at their defaults
    (which keep the old behaviour), so an agent of an older version still matches; as it is
    when it does not validate (the comparison then names the odd fields)."""
    from domains.hooks.errors import HookDomainError

    if recorded is None:
        return None
    try:
        return DQNConfig(**recorded).model_dump(mode="json")
    except (HookDomainError, TypeError, ValueError):
        return dict(recorded)


# -- the end-to-end variant (paper 4.4 "End-to-end baselines", 6.1) ---------------------------------
def end_to_end_agent_dir(run_dir: str | Path, actions: str, seed: int) -> Path:
    """``run_dir/agents/E2E-<ACTIONS>-s<seed>``: where :func:`train_end_to_end_agent` writes."""
    return agent_dir(run_dir, f"E2E-{actions.upper()}", seed)


def load_scene_starts(tags_path: str | Path, split: str) -> tuple[Any, ...]:
    """The settled scenes (gripper parked) of ``split`` in a TAG dataset, as end-to-end
    :class:`~domains.hooks.rl.end_to_end.SceneStart` s (every scene, with or without TAGs)."""
    from domains.hooks.rl.end_to_end import SceneStart

    ds = TAGDataset.open(tags_path)
    table = ds.scene_table()
    ids = table["scene_id"]
    keep = np.flatnonzero(ds.split_of_scenes(ids) == split)
    if keep.size == 0:
        raise InvalidConfigError(f"the TAG dataset {str(tags_path)!r} has no {split} scenes")
    return tuple(SceneStart(table["state"][i], "tag-scene", {"scene_id": int(ids[i])}) for i in keep)


def make_end_to_end_env(task: str, actions: str, tags_path: str, split: str, max_actions: int = 30,
                        grasp_reward: float | None = None) -> HookDisentangleEnv:
    """An :class:`~domains.hooks.rl.end_to_end.EndToEndHookEnv` starting from ``split``'s
    settled scenes (picklable via ``functools.partial``)."""
    from domains.hooks.rl.end_to_end import DEFAULT_GRASP_REWARD, EndToEndHookEnv

    return EndToEndHookEnv(task=task, action_space=actions.upper(),  # type: ignore[arg-type]
                           max_actions=max_actions, initial_states=load_scene_starts(tags_path, split),
                           grasp_reward=DEFAULT_GRASP_REWARD if grasp_reward is None else grasp_reward)


def end_to_end_episode_metrics(infos: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Fig. 6's metrics of one end-to-end episode: success (after the final lift), grasped
    (a hook held after any action), grasped fraction (of its actions), out of workspace,
    unstable, drops (held -> not held transitions), NGOM while held (m, summed over the held
    steps; the lift's included when a hook was held before it)."""
    n = len(infos)
    held = [bool(i.get("held", False)) for i in infos]
    ngom = sum(float(i.get("ngom_translation", 0.0)) for i in infos)
    if held and held[-1]:
        ngom += float(infos[-1].get("lift_ngom_translation", 0.0))
    return {
        "success": float(bool(infos[-1].get("success", False))),
        "grasped": float(any(held)),
        "grasped_fraction": float(sum(held)) / max(n, 1),
        "drops": float(sum(bool(i.get("dropped", False)) for i in infos)),
        "out_of_workspace": float(any(bool(i.get("out_of_workspace", False)) for i in infos)),
        "unstable": float(any(bool(i.get("unstable", False)) for i in infos)),
        "ngom_held": ngom,
    }


def random_episode_scaling(env: Any, episodes: int, seed: int) -> ObservationScaling:
    """Mean and std of every observation along ``episodes`` uniform random episodes of ``env``
    (episode k reset and acted with ``SeedSequence([seed, 101, k])``)."""
    if episodes < 1:
        raise InvalidConfigError(f"scaling_episodes must be >= 1, got {episodes}")
    obs_list = []
    for k in range(episodes):
        rng = np.random.default_rng(np.random.SeedSequence([seed, 101, k]))
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        obs_list.append(obs)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
            obs_list.append(obs)
            done = terminated or truncated
    return ObservationScaling.from_samples(np.stack(obs_list))


def train_end_to_end_agent(
    run_dir: str | Path,
    task: str,
    actions: Literal["CM", "HM"] | str,
    config: DQNConfig,
    *,
    max_actions: int = 30,
    grasp_reward: float | None = None,
    scaling_episodes: int = 4,
    out: str | Path | None = None,
    progress: bool = True,
    extra_meta: Mapping[str, Any] | None = None,
    callbacks: Sequence[Callback] = (),
) -> TrainResult:
    """Train an end-to-end CM or HM agent (grasp and separate) from the settled *train* scenes
    of ``run_dir/tags``, evaluating on the validation scenes; writes
    :func:`end_to_end_agent_dir` (or ``out``). Observation scaling: mean and std of the
    observations along ``scaling_episodes`` uniform random episodes from the training starts
    (the gripper's entries are constant at the starts, so the starts alone would not do)."""
    from domains.hooks.rl.end_to_end import DEFAULT_GRASP_REWARD, EndToEndHookEnv

    actions, tags = _checked_inputs(run_dir, task, actions)
    c = DEFAULT_GRASP_REWARD if grasp_reward is None else float(grasp_reward)
    make_train = functools.partial(make_end_to_end_env, task, actions, str(tags), "train", max_actions, c)
    make_eval = functools.partial(make_end_to_end_env, task, actions, str(tags), "validation", max_actions, c)
    starts = load_scene_starts(tags, "train")
    probe = EndToEndHookEnv(task=task, action_space=actions, max_actions=max_actions,  # type: ignore[arg-type]
                            initial_states=starts, grasp_reward=c)
    try:
        scaling = random_episode_scaling(probe, scaling_episodes, config.seed)
    finally:
        probe.close()
    meta = {"task": task, "actions": actions, "max_actions": max_actions, "end_to_end": True,
            "grasp_reward": c, "policy_name": f"E2E-{actions}", "tags": str(tags),
            "title": f"double DQN end to end, {task}, {actions} + open/close, seed {config.seed}",
            **(extra_meta or {})}
    return train_dqn(make_train, config, out or end_to_end_agent_dir(run_dir, actions, config.seed),
                     make_eval_env=make_eval, episode_metrics=end_to_end_episode_metrics, scaling=scaling,
                     meta=meta, progress=progress, callbacks=callbacks)
