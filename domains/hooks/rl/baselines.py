"""Baseline manipulation policies pi_hat for the hook domain: ``SLM`` and ``RandomCM``.

Both satisfy :class:`affordance.policies.BaselinePolicy` (``name`` + ``act(observation, rng)``)
and are followed after a grasp (a TAG) in :mod:`domains.hooks.experiments.rollouts`.

* ``SLM`` (straight lift motion, paper section 5): no manipulation action; the grasped hook is
  lifted straight up by ``lift_height`` (0.15 m in the paper, 0.10 m in the authors' code;
  docs/reference.md, *RL*). Its single action is a :class:`FinalLift`, which the rollout adapter
  executes and which ends the episode. Deterministic (``deterministic = True``, read by
  :func:`affordance.policies.is_deterministic`): the generator is not read.
* ``RandomCM``: uniform random CM actions, a_t ~ U{0, ..., 11}, drawn from the generator
  passed to ``act``; the environment ends the episode after N of them (N = 3) with its own
  scripted 0.1 m lift. A stochastic stand-in for the paper's double-DQN CM agent (which is
  trained in a later stage of the project), so its consequences are estimated from several
  rollouts per TAG (``deterministic = False``).

The third reference, FixedCM (the best constant sequence of CM actions, chosen on the train
TAGs), is :class:`domains.hooks.rl.fixed_sequence.FixedSequence`, read from the file the train
stage writes (:func:`make_policy` with its ``agent_path``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from affordance.policies import RandomPolicy
from domains.hooks.errors import InvalidConfigError

__all__ = ["BASELINES", "SLM", "FinalLift", "RandomCM", "load_trained_policy", "make_baseline", "make_policy"]

PAPER_SLM_LIFT_HEIGHT = 0.15  # m, the paper; the authors' code lifted 0.10 m
N_CM_ACTIONS = 12  # +-x, +-y, +-z, +-rx, +-ry, +-rz


@dataclass(frozen=True)
class FinalLift:
    """Lift the grasped hook straight up by ``height`` (m) and end the episode."""

    height: float

    def __post_init__(self) -> None:
        if not (isinstance(self.height, int | float) and math.isfinite(self.height) and 0.0 < self.height <= 0.3):
            raise InvalidConfigError(f"FinalLift height must be in (0, 0.3] m, got {self.height!r}")


class SLM:
    """Straight-lift baseline: ``act`` always returns ``FinalLift(lift_height)``."""

    deterministic = True

    def __init__(self, lift_height: float = PAPER_SLM_LIFT_HEIGHT) -> None:
        self._lift = FinalLift(lift_height)

    @property
    def name(self) -> str:
        return "SLM"

    @property
    def lift_height(self) -> float:
        return self._lift.height

    def act(self, observation: Any, rng: np.random.Generator) -> FinalLift:
        return self._lift

    def __repr__(self) -> str:
        return f"SLM(lift_height={self.lift_height})"


class RandomCM(RandomPolicy):
    """Uniformly random CM action indices ``0 .. n_actions-1`` from the caller's generator: the
    core's :class:`affordance.policies.RandomPolicy` over the CM actions, named "RandomCM"."""

    deterministic = False

    def __init__(self, n_actions: int = N_CM_ACTIONS) -> None:
        if isinstance(n_actions, bool) or not isinstance(n_actions, int) or n_actions < 1:
            raise InvalidConfigError(f"RandomCM needs n_actions >= 1, got {n_actions!r}")
        super().__init__(n_actions, name="RandomCM")
        self.n_actions = n_actions

    def __repr__(self) -> str:
        return f"RandomCM(n_actions={self.n_actions})"


BASELINES = ("SLM", "RandomCM")
"""Names accepted by :func:`make_baseline`."""


def make_baseline(name: str, *, slm_lift_height: float = PAPER_SLM_LIFT_HEIGHT) -> SLM | RandomCM:
    """The baseline policy called ``name`` (one of :data:`BASELINES`)."""
    if name == "SLM":
        return SLM(slm_lift_height)
    if name == "RandomCM":
        return RandomCM()
    raise InvalidConfigError(f"unknown baseline policy {name!r}; expected one of {', '.join(BASELINES)}")


def load_trained_policy(path: str, name: str | None = None) -> Any:
    """The policy a train stage's file holds: a :class:`~domains.hooks.rl.fixed_sequence.FixedSequence`
    (FixedCM), an :class:`~domains.hooks.rl.affordance_policy.AffordancePolicy` (AffCM), a
    :class:`~domains.hooks.rl.sequence_affordance.SequenceAffordancePolicy` (AffSeq) or a
    :class:`~domains.hooks.rl.agent.DQNPolicy`, told apart by the file's format; ``name`` renames
    it. All have ``meta`` (``actions``, ``observation``, ``gripper``) and ``n_actions``."""
    from domains.hooks.rl.affordance_policy import AffordancePolicy, is_affordance_policy_file
    from domains.hooks.rl.fixed_sequence import FixedSequence, is_fixed_sequence_file
    from domains.hooks.rl.sequence_affordance import (
        SequenceAffordancePolicy,
        is_sequence_affordance_file,
    )

    if is_fixed_sequence_file(path):
        return FixedSequence.load(path, name=name)
    if is_affordance_policy_file(path):
        return AffordancePolicy.load(path, name=name)
    if is_sequence_affordance_file(path):
        return SequenceAffordancePolicy.load(path, name=name)
    from domains.hooks.rl.agent import DQNPolicy

    return DQNPolicy.load(path, name=name)


def make_policy(name: str, *, slm_lift_height: float = PAPER_SLM_LIFT_HEIGHT, agent_path: str | None = None) -> Any:
    """A baseline (:func:`make_baseline`) or, with ``agent_path``, the policy stored there
    (:func:`load_trained_policy`: a trained DQN agent or FixedCM's sequence, named ``name``)."""
    if agent_path is None:
        if name == "FixedCM":
            raise InvalidConfigError("FixedCM is searched by the train stage: give its file (agents/FixedCM-s<seed>/"
                                     "policy.npz) as agent_path")
        return make_baseline(name, slm_lift_height=slm_lift_height)
    return load_trained_policy(agent_path, name=name)
