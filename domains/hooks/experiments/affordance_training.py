"""AffCM in the ``gam run`` train stage: the affordance policy's policy iteration as an "agent".

When ``train.agents`` names ``AffCM``, the train stage runs, for each training seed,
:func:`~domains.hooks.rl.affordance_policy.train_affordance_agent` on the run's train TAGs
(validation TAGs score the rounds) in ``agents/.staging/AFFCM-s<seed>.<token>/`` and moves the
folder to ``agents/AFFCM-s<seed>/`` once its ``policy.npz`` matches the configuration. Its data
budget is ``train.steps`` environment actions, the DQN agents' steps, so AffCM and the CM agent
of one run cost the same simulation; ``train.affordance`` overrides any other
:class:`~domains.hooks.rl.affordance_policy.AffordanceTrainingConfig` field (``env_actions``
included). The label, map and evaluate stages then treat it like the agents: the policy file is
read by :func:`~domains.hooks.rl.baselines.make_policy`, and the grasp filter's MAP is fitted
on its labels.
"""

from __future__ import annotations

import shutil
from functools import partial
from pathlib import Path
from typing import Any

from affordance.atomic import replace_folder
from domains.hooks.experiments.config import RunConfig, RunError, agent_identity_problems

__all__ = ["AFF_CM", "affordance_config", "affordance_mismatches", "train_affordance_policy"]

AFF_CM = "AffCM"
"""The affordance policy's name in ``train.agents`` and ``label.policies``."""


def affordance_config(config: RunConfig, seed: int) -> Any:
    """The :class:`~domains.hooks.rl.affordance_policy.AffordanceTrainingConfig` of training seed
    ``seed``: ``env_actions = train.steps`` unless ``train.affordance`` says otherwise."""
    from domains.hooks.rl.affordance_policy import AffordanceTrainingConfig

    overrides = dict(getattr(config.train, "affordance", None) or {})
    return AffordanceTrainingConfig(**{"env_actions": config.train.steps, **overrides, "seed": int(seed)})


def _meta(config: RunConfig, seed: int) -> dict[str, Any]:
    from domains.hooks.rl.hook_training import gripper_json

    grip = gripper_json(config.gripper_items())
    return {"actions": "CM", "observation": config.train.observation, "seed": int(seed), "task": config.task, "max_actions": config.label.max_actions,
            "affordance_config": affordance_config(config, seed).model_dump(mode="json"),
            **({"gripper": grip} if grip else {})}


def affordance_mismatches(folder: Path, config: RunConfig, seed: int) -> list[str]:
    """What in the AffCM folder ``folder`` differs from what ``config`` asks of training seed
    ``seed`` ([] when it is this configuration's): a missing or unreadable ``policy.npz``,
    another train fingerprint, seed, task, episode length, observation, gripper or training
    configuration."""
    from domains.hooks.experiments.run_folder import policy_meta_mismatches
    from domains.hooks.rl.affordance_policy import AffordancePolicy

    return policy_meta_mismatches(folder, AffordancePolicy.load, _meta(config, seed),
                                  identity=partial(agent_identity_problems, config=config, policy=AFF_CM, seed=seed))


def train_affordance_policy(root: str | Path, config: RunConfig, seed: int, token: str,
                            log: Any = None) -> Path:
    """Train AffCM of training seed ``seed`` on the run ``root`` (module docstring) and commit it
    to ``agents/AFFCM-s<seed>/``; returns that folder. An interrupted training starts again
    (its rounds take minutes, not hours)."""
    from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
    from domains.hooks.rl.affordance_policy import train_affordance_agent
    from domains.hooks.rl.hook_training import agent_dir

    root = Path(root)
    final = agent_dir(root, AFF_CM, seed)
    staging = root / "agents" / ".staging"
    work = staging / f"{final.name}.{token}"
    for old in sorted(staging.glob(f"{final.name}.*")):
        if old != work:
            shutil.rmtree(old, ignore_errors=True)
    meta = _meta(config, seed)
    train_affordance_agent(root, config.task, affordance_config(config, seed), work, measurements=HOOK_MEASUREMENTS,
                           max_actions=config.label.max_actions, observation=config.train.observation,
                           gripper=meta.get("gripper"), extra_meta=config.agent_identity(AFF_CM, seed),
                           log=log)
    problems = affordance_mismatches(work, config, seed)
    if problems:
        raise RunError(f"AffCM trained in {str(work)!r} does not match the run's configuration: {'; '.join(problems)}")
    return replace_folder(work, final)
