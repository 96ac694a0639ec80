"""The run folder of ``gam run`` (:class:`RunFolder`, its paths and ``status.json``) and where a
trained agent's policy lies in it (:func:`agent_policy_path`); what in a trained policy's folder
differs from what the run asks of it (:func:`policy_meta_mismatches`).

Below the stages (:mod:`domains.hooks.experiments.stages`) and the pipeline
(:mod:`domains.hooks.experiments.pipeline`, which re-exports both names), so that the stage
functions and the studies reading a run folder import neither. The folder's layout is in the
pipeline's module docstring.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from domains.hooks.experiments.config import RunConfig, RunError

__all__ = ["RunFolder", "agent_policy_path", "policy_meta_mismatches"]


@dataclass(frozen=True)
class RunFolder:
    """Paths of one run folder."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def status(self) -> Path:
        return self.root / "status.json"

    @property
    def tags(self) -> Path:
        return self.root / "tags"

    @property
    def labels(self) -> Path:
        return self.root / "labels"

    def agent(self, actions: str, seed: int) -> Path:
        """Folder of the trained agent with action space ``actions`` and training seed ``seed``
        (FixedCM: the searched sequence's, ``agents/FixedCM-s<seed>``)."""
        from domains.hooks.rl.fixed_sequence import FIXED_CM, fixed_sequence_dir
        from domains.hooks.rl.hook_training import agent_dir

        return fixed_sequence_dir(self.root, seed) if actions == FIXED_CM else agent_dir(self.root, actions, seed)

    @property
    def maps(self) -> Path:
        return self.root / "maps"

    @property
    def evaluation(self) -> Path:
        return self.root / "evaluation"

    @property
    def report(self) -> Path:
        return self.root / "report"

    def label_file(self, policy: str) -> Path:
        return self.labels / f"{policy}.npz"

    def read_status(self) -> dict[str, Any]:
        """``status.json``: per finished stage a record with its ``fingerprint``; {} when absent.
        A file that is not such a record raises :class:`RunError` saying to delete it."""
        if not self.status.exists():
            return {}
        hint = "delete it to rerun every stage"
        try:
            data = json.loads(self.status.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:  # ValueError: not JSON, not UTF-8
            raise RunError(f"cannot read {str(self.status)!r}: {err}; {hint}") from err
        if not isinstance(data, dict):
            raise RunError(f"{str(self.status)!r} holds a JSON {type(data).__name__}, expected an object of "
                           f"stage records; {hint}")
        for stage, record in data.items():
            if not (isinstance(record, dict) and isinstance(record.get("fingerprint"), str)):
                raise RunError(f"{str(self.status)!r}: stage {stage!r} has the record {record!r}, expected an "
                               f"object with a \"fingerprint\" string; {hint}")
        return data


def agent_policy_path(folder: RunFolder, config: RunConfig, policy: str, seed_index: int = 0) -> str | None:
    """``policy.npz`` of a trained agent's folder (its ``seed_index``-th training seed,
    :attr:`RunConfig.agent_seeds`; FixedCM's sequence file too), or None for a baseline (SLM, RandomCM)."""
    if policy not in config.train.agents:
        return None
    seeds = config.agent_seeds
    if not 0 <= seed_index < len(seeds):
        raise RunError(f"agent {policy} has training seeds 0..{len(seeds) - 1}, not {seed_index}")
    return str(folder.agent(policy, seeds[seed_index]) / "policy.npz")


def policy_meta_mismatches(folder: str | Path, load: Callable[[Path], Any], want: Mapping[str, Any],
                           identity: Callable[[str, Mapping[str, Any]], list[str]] | None = None) -> list[str]:
    """What in the agent folder ``folder`` differs from ``want`` ([] when nothing does): a missing
    ``policy.npz``, one ``load`` (a policy class's reader) cannot read, a meta entry of the loaded
    policy other than ``want``'s, gripper overrides in a policy when the run has none, and what
    ``identity`` (called with the folder's name and the policy's meta, e.g. a partial of
    :func:`~domains.hooks.experiments.config.agent_identity_problems`) finds."""
    from affordance.errors import AffordanceError
    from domains.hooks.errors import HookDomainError

    name = Path(folder).name
    path = Path(folder) / "policy.npz"
    if not path.is_file():
        return [f"{name}: no policy.npz"]
    try:
        policy = load(path)
    except (OSError, ValueError, AffordanceError, HookDomainError) as err:
        return [f"{name}: policy.npz does not load: {err}"]
    meta = policy.meta
    problems = [f"{name}: {k} is {meta.get(k)!r}, the run's is {v!r}" for k, v in want.items() if meta.get(k) != v]
    if "gripper" not in want and meta.get("gripper"):
        problems.append(f"{name}: trained with the gripper overrides {meta['gripper']}, the run uses the default gripper")
    return problems + (identity(name, meta) if identity is not None else [])
