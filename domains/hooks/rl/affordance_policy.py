"""Affordances over the manipulation actions: ``AffordancePolicy`` (issue 24, item 3).

The paper applies general affordances to the choice of grasp. Here the same core pieces choose
the manipulation actions: in every state s of an episode the 12 CM actions are the proposals,
a MAP over (observation, action) predicts the measurements (success, drop, NGOM) of taking
action a and then following a *base policy* pi_b, and the core's decision rule picks one of the
12. Acting greedily on such a model is one step of policy improvement over pi_b (a rollout
policy with a learned model); repeating it with the improved policy as the next base is
policy iteration.

* **Features** (:func:`action_features`): ``concat((obs - shift) / scale, one_hot(a))``, one row
  per action, so one batched ``predict`` scores all 12 (``shift`` and ``scale`` are the mean and
  standard deviation of the training observations; a constant entry gets scale 1).
* **The decision rule** (:data:`RULES`, the core's :mod:`affordance.selection`):
  ``"success"`` is :class:`~affordance.selection.BestOfK` by the predicted success (the best of
  12, success first); ``"iv"`` is :class:`~affordance.selection.IntentThenBest` under the
  relative intent :class:`~affordance.intents.NearBest` ``("success", delta)``, broken by the
  least predicted NGOM: strategy IV's pairing of success with movement, as a per-state rule.
  Ties go to the lower action index. The policy is deterministic (``act`` reads no generator).
* **Data** (:func:`record_episode`, :func:`step_data`): an episode from a recorded TAG start
  records at every step t the observation o_t and action a_t, and at its end the episode's
  measurements. Step t's targets are the outcome of "a_t, then the behaviour that followed":
  success and drop are the episode's; NGOM is the movement from step t on (the episode's NGOM
  minus what the earlier steps moved). For these to be the base policy's continuation, the
  only action not drawn from pi_b is the explored one: each episode takes a uniformly random
  action at one step t* (drawn uniformly) and pi_b's action everywhere else, and keeps the rows
  t >= t* (all rows when the episode ended before t*). With a uniformly random base
  (:class:`~domains.hooks.rl.baselines.RandomCM`, round 0) every action is already random and
  every row is kept.
* **Policy iteration** (:func:`fit_policy_iteration`): round 0's base is RandomCM; round k+1's
  is round k's policy. Each round spends ``env_actions // rounds`` environment actions on
  fresh episodes from the *train* scenes' TAGs (the data cost, counted as ``env.step`` calls,
  which is what a DQN step is), fits a new MAP on that round's rows alone (its targets are of
  that round's base), and scores the greedy policy once on every *validation* TAG. Rounds stop
  when the validation success no longer rises by more than ``min_gain``; the round with the
  best validation success is the deployed policy. Test scenes are never read.
* **The file** (``policy.npz``, :meth:`AffordancePolicy.save`): the core's checksummed,
  pickle-free archive (format :data:`AFFORDANCE_POLICY_FORMAT`) holding the observation scaling,
  the rule and its parameter, the meta (task, actions, observation, ``max_actions``, gripper,
  training record) and the predictor's own archive as bytes, read back with
  :func:`affordance.load_predictor` (so its checksums are verified twice).
  :func:`~domains.hooks.rl.baselines.make_policy` reads it by its format, so ``gam run`` labels,
  filters and evaluates it like the DQN agents.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from affordance import load_predictor
from affordance.archive import read_archive, write_archive
from affordance.atomic import write_json_atomic
from affordance.intents import NearBest
from affordance.measurements import Measurement
from affordance.predictors import AffordancePredictor
from affordance.selection import BestOfK, DecisionRule, IntentThenBest
from domains.hooks.config import FrozenConfig
from domains.hooks.errors import InvalidConfigError

__all__ = [
    "AFFORDANCE_POLICY_FORMAT",
    "RULES",
    "AffordancePolicy",
    "AffordanceTrainingConfig",
    "EpisodeRecord",
    "RoundRecord",
    "StepData",
    "action_features",
    "fit_policy_iteration",
    "fit_step_model",
    "is_affordance_policy_file",
    "predictor_blob",
    "predictor_from_blob",
    "record_episode",
    "step_data",
    "train_affordance_agent",
]

AFFORDANCE_POLICY_FORMAT = "gam-hooks-affordance-policy"
AFFORDANCE_POLICY_VERSION = 1
RULES = ("success", "iv")
"""The decision rules over the 12 actions (module docstring)."""
Rule = Literal["success", "iv"]


def _checked_rule(rule: str, delta: float) -> None:
    if rule not in RULES:
        raise InvalidConfigError(f"unknown affordance-policy rule {rule!r}; expected one of {', '.join(RULES)}")
    if isinstance(delta, bool) or not isinstance(delta, int | float) or not (math.isfinite(delta) and delta >= 0):
        raise InvalidConfigError(f"the iv rule's delta must be a finite number >= 0, got {delta!r}")


def action_features(observations: np.ndarray, shift: np.ndarray, scale: np.ndarray, n_actions: int) -> np.ndarray:
    """``(n * n_actions, d + n_actions)`` float32: for each observation (row of ``observations``
    (n, d), or one (d,)) its ``n_actions`` rows ``concat((obs - shift) / scale, one_hot(a))``,
    a = 0 .. n_actions - 1 in order."""
    obs = np.atleast_2d(np.asarray(observations, dtype=np.float32))
    if obs.ndim != 2 or obs.shape[1] != shift.shape[0]:
        raise InvalidConfigError(f"observations must have {shift.shape[0]} numbers each, got shape {obs.shape}")
    z = (obs - shift) / scale  # (n, d)
    n = z.shape[0]
    X = np.empty((n, n_actions, z.shape[1] + n_actions), dtype=np.float32)
    X[:, :, : z.shape[1]] = z[:, None, :]
    X[:, :, z.shape[1]:] = np.eye(n_actions, dtype=np.float32)[None]
    return X.reshape(n * n_actions, -1)


def step_features(observations: np.ndarray, actions: np.ndarray, shift: np.ndarray, scale: np.ndarray,
                  n_actions: int) -> np.ndarray:
    """``(n, d + n_actions)`` float32: the feature row of each recorded (observation, action)."""
    obs = np.asarray(observations, dtype=np.float32)
    a = np.asarray(actions, dtype=np.int64)
    if obs.ndim != 2 or a.shape != (obs.shape[0],):
        raise InvalidConfigError(f"step_features needs observations (n, d) and actions (n,), got {obs.shape} and {a.shape}")
    if a.size and (a.min() < 0 or a.max() >= n_actions):
        raise InvalidConfigError(f"actions must be in 0..{n_actions - 1}, got {int(a.min())}..{int(a.max())}")
    onehot = np.zeros((obs.shape[0], n_actions), dtype=np.float32)
    onehot[np.arange(obs.shape[0]), a] = 1.0
    return np.concatenate([(obs - shift) / scale, onehot], axis=1)


def observation_scaling(observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(shift, scale) float32 (d,): mean and standard deviation of ``observations`` (n, d), a
    standard deviation below 1e-6 replaced by 1 (a constant entry)."""
    obs = np.asarray(observations, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[0] == 0:
        raise InvalidConfigError(f"observation_scaling needs observations (n >= 1, d), got shape {obs.shape}")
    std = obs.std(axis=0)
    return obs.mean(axis=0).astype(np.float32), np.where(std < 1e-6, 1.0, std).astype(np.float32)


def predictor_blob(predictor: AffordancePredictor) -> np.ndarray:
    """The predictor's own archive as uint8 bytes, to embed in a policy's archive."""
    with tempfile.TemporaryDirectory(prefix="gam-policy-") as tmp:
        inner = Path(tmp) / "predictor.npz"
        predictor.save(inner)  # type: ignore[attr-defined]
        return np.frombuffer(inner.read_bytes(), dtype=np.uint8).copy()


def predictor_from_blob(blob: np.ndarray) -> AffordancePredictor:
    """The predictor :func:`predictor_blob` embedded (its checksums verified by ``load_predictor``)."""
    with tempfile.TemporaryDirectory(prefix="gam-policy-") as tmp:
        inner = Path(tmp) / "predictor.npz"
        inner.write_bytes(np.asarray(blob, dtype=np.uint8).tobytes())
        return load_predictor(inner)


class AffordancePolicy:
    """Best of ``n_actions`` under a MAP over (observation, action) (module docstring).

    Args:
        predictor: a fitted :class:`affordance.predictors.AffordancePredictor` with the
            measurements ``success`` and (for ``rule="iv"``) ``ngom``, of
            ``d + n_actions`` features.
        shift, scale: (d,) the observation scaling.
        n_actions: the proposals per step (12 CM actions).
        rule: ``"success"`` or ``"iv"`` (:data:`RULES`); ``delta``: the iv rule's tolerance on
            the predicted success.
        name: recorded in dataset metadata; ``meta``: what the file records beside (task,
            actions, observation, max_actions, gripper, training).
    """

    deterministic = True

    def __init__(self, predictor: AffordancePredictor, shift: np.ndarray, scale: np.ndarray, *,
                 n_actions: int = 12, rule: Rule | str = "success", delta: float = 0.05, name: str = "AffCM",
                 meta: Mapping[str, Any] | None = None) -> None:
        if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer) or n_actions < 1:
            raise InvalidConfigError(f"AffordancePolicy needs n_actions >= 1, got {n_actions!r}")
        _checked_rule(rule, delta)
        if not isinstance(predictor, AffordancePredictor):
            raise InvalidConfigError(f"AffordancePolicy needs a fitted affordance predictor, got {type(predictor).__name__}")
        self._shift = np.asarray(shift, dtype=np.float32).reshape(-1)
        self._scale = np.asarray(scale, dtype=np.float32).reshape(-1)
        if self._shift.shape != self._scale.shape or not (np.isfinite(self._shift).all() and
                                                          np.isfinite(self._scale).all() and (self._scale > 0).all()):
            raise InvalidConfigError("AffordancePolicy's shift and scale must be finite (d,) arrays, scale > 0")
        n_in = getattr(predictor, "n_features_in_", None)
        if n_in is not None and int(n_in) != self._shift.shape[0] + int(n_actions):
            raise InvalidConfigError(f"the predictor takes {n_in} features; {self._shift.shape[0]} observation "
                                     f"numbers + {n_actions} actions make {self._shift.shape[0] + int(n_actions)}")
        self.predictor = predictor
        self.n_actions = int(n_actions)
        self.rule: str = str(rule)
        self.delta = float(delta)
        self._name = str(name)
        self.meta = dict(meta or {})
        self._rule = self._make_rule()
        self._onehot = np.eye(self.n_actions, dtype=np.float32)

    def _make_rule(self) -> DecisionRule:
        if self.rule == "success":
            return BestOfK(self.predictor, by="success")
        return IntentThenBest(self.predictor, NearBest("success", self.delta), by="ngom", sense="min", fallback="best")

    @property
    def name(self) -> str:
        return self._name

    @property
    def obs_dim(self) -> int:
        return int(self._shift.shape[0])

    @property
    def decision_rule(self) -> DecisionRule:
        """The core's rule that chooses among one state's ``n_actions`` feature rows."""
        return self._rule

    def features(self, observation: np.ndarray) -> np.ndarray:
        """``(n_actions, d + n_actions)`` float32: one state's candidate rows."""
        obs = np.asarray(observation, dtype=np.float32).reshape(-1)
        if obs.shape[0] != self.obs_dim:
            raise InvalidConfigError(f"AffordancePolicy expects observations of {self.obs_dim} numbers, got {obs.shape[0]}")
        X = np.empty((self.n_actions, self.obs_dim + self.n_actions), dtype=np.float32)
        X[:, : self.obs_dim] = (obs - self._shift) / self._scale
        X[:, self.obs_dim:] = self._onehot
        return X

    def predict(self, observation: np.ndarray) -> np.ndarray:
        """``(n_actions, m)``: the predicted measurements of each action in this state."""
        return np.asarray(self.predictor.predict(self.features(observation)), dtype=float)

    def act(self, observation: Any, rng: np.random.Generator) -> int:
        choice = self._rule.choose(self.features(observation))
        assert choice.index is not None  # both rules fall back to the best: they never abstain
        return int(choice.index)

    # ------------------------------------------------------------------------------ the file
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the policy to one archive at ``path`` (atomic; module docstring)."""
        blob = predictor_blob(self.predictor)
        manifest = {"format": AFFORDANCE_POLICY_FORMAT, "format_version": AFFORDANCE_POLICY_VERSION,
                    "policy_name": self._name, "n_actions": self.n_actions, "rule": self.rule, "delta": self.delta,
                    "meta": self.meta}
        return write_archive(path, manifest, {"shift": self._shift, "scale": self._scale, "predictor": blob})

    @classmethod
    def load(cls, path: str | os.PathLike[str], name: str | None = None) -> AffordancePolicy:
        """Read a policy :meth:`save` wrote (checksums verified, the predictor's too)."""
        manifest, arrays = read_archive(path, expected_format=AFFORDANCE_POLICY_FORMAT,
                                        supported_versions=(AFFORDANCE_POLICY_VERSION,))
        try:
            blob, shift, scale = arrays["predictor"], arrays["shift"], arrays["scale"]
        except KeyError as err:
            raise InvalidConfigError(f"{str(path)!r} lacks the array {err.args[0]!r} of an affordance policy") from None
        predictor = predictor_from_blob(blob)
        meta = manifest.get("meta", {})
        return cls(predictor, shift, scale, n_actions=int(manifest.get("n_actions", 12)),
                   rule=str(manifest.get("rule", "success")), delta=float(manifest.get("delta", 0.05)),
                   name=name or str(manifest.get("policy_name", "AffCM")),
                   meta=meta if isinstance(meta, dict) else {})

    def __repr__(self) -> str:
        return (f"AffordancePolicy(name={self._name!r}, obs_dim={self.obs_dim}, n_actions={self.n_actions}, "
                f"rule={self.rule!r}, predictor={type(self.predictor).__name__})")


def is_affordance_policy_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is an archive of :data:`AFFORDANCE_POLICY_FORMAT` (its manifest's format
    alone is read; :meth:`AffordancePolicy.load` verifies the rest)."""
    from affordance.archive import is_archive_of

    return is_archive_of(path, AFFORDANCE_POLICY_FORMAT)


# ---------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class EpisodeRecord:
    """One recorded episode: per step t its observation, action and the episode's NGOM before
    it; the episode's measurements at the end; the explored step t* (None: every action was
    drawn uniformly, so every row is the base's continuation)."""

    observations: np.ndarray  # (T, d) float32
    actions: np.ndarray  # (T,) int64
    ngom_before: np.ndarray  # (T,) float64: the episode's NGOM before step t
    outcome: Mapping[str, float]  # success, drop, ngom (and the flags) of the whole episode
    explore_step: int | None = None
    group: int = 0  # the start's scene id

    @property
    def n_steps(self) -> int:
        return int(self.actions.shape[0])

    def kept_steps(self) -> np.ndarray:
        """The steps whose targets are the base policy's continuation (module docstring)."""
        t = np.arange(self.n_steps)
        if self.explore_step is None or self.explore_step >= self.n_steps:
            return t
        return t[t >= self.explore_step]


@dataclass(frozen=True)
class StepData:
    """Rows of (observation, action) -> measurements (success, drop, NGOM from the step on)."""

    observations: np.ndarray  # (n, d) float32
    actions: np.ndarray  # (n,) int64
    Y: np.ndarray  # (n, 3) float64
    groups: np.ndarray  # (n,) int64 scene ids
    episodes: int
    env_actions: int  # env.step calls of every episode recorded (the data cost)

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def step_data(records: Sequence[EpisodeRecord], measurements: Sequence[str] = ("success", "drop", "ngom")) -> StepData:
    """The rows of ``records``: for each kept step t of an episode, (o_t, a_t) and the targets
    success and drop of the episode, NGOM from step t on (episode NGOM minus ``ngom_before[t]``)."""
    obs, acts, ys, groups = [], [], [], []
    for rec in records:
        keep = rec.kept_steps()
        final = np.array([float(rec.outcome[m]) for m in measurements])
        for t in keep:
            y = final.copy()
            if "ngom" in measurements:
                j = list(measurements).index("ngom")
                y[j] = max(0.0, final[j] - float(rec.ngom_before[t]))
            obs.append(rec.observations[t])
            acts.append(int(rec.actions[t]))
            ys.append(y)
            groups.append(rec.group)
    d = records[0].observations.shape[1] if records else 0
    return StepData(
        observations=np.asarray(obs, dtype=np.float32).reshape(len(obs), d),
        actions=np.asarray(acts, dtype=np.int64), Y=np.asarray(ys, dtype=np.float64).reshape(len(ys), len(measurements)),
        groups=np.asarray(groups, dtype=np.int64), episodes=len(records),
        env_actions=int(sum(r.n_steps for r in records)))


def record_episode(env: Any, start: Any, choose: Callable[[int, np.ndarray], int], *,
                   explore_step: int | None = None, seed: int | None = None) -> EpisodeRecord:
    """Run one episode of ``env`` (a :class:`~domains.hooks.rl.env.HookDisentangleEnv`) from
    ``start`` (a :class:`~domains.hooks.rl.env.GraspStart`), the action at step t being
    ``choose(t, observation)``, and record it (:class:`EpisodeRecord`)."""
    obs, _ = env.reset(seed=seed, options={"start": start})
    observations: list[np.ndarray] = []
    actions: list[int] = []
    before: list[float] = []
    done = False
    while not done:
        t = len(actions)
        a = int(choose(t, np.asarray(obs)))
        observations.append(np.asarray(obs, dtype=np.float32))
        actions.append(a)
        before.append(float(env.episode_outcome.ngom))
        obs, _, terminated, truncated, _ = env.step(a)
        done = bool(terminated or truncated)
    group = int(getattr(start, "meta", {}).get("scene_id", 0)) if isinstance(getattr(start, "meta", None), dict) else 0
    return EpisodeRecord(observations=np.stack(observations), actions=np.asarray(actions, dtype=np.int64),
                         ngom_before=np.asarray(before), outcome=dict(env.episode_outcome.measurements()),
                         explore_step=explore_step, group=group)


# ---------------------------------------------------------------------------------- training
class AffordanceTrainingConfig(FrozenConfig):
    """Policy iteration for :class:`AffordancePolicy` (module docstring). ``env_actions`` is the
    data budget over all rounds (environment actions, the unit of a DQN step)."""

    env_actions: int = Field(default=3_000, ge=1, description="environment actions of data, all rounds together")
    rounds: int = Field(default=3, ge=1, description="at most this many rounds of policy iteration")
    min_gain: float = Field(default=0.0, ge=0.0, description="a round pays when its validation success beats the "
                                                              "best so far by more than this")
    rule: Literal["success", "iv"] = "success"
    delta: float = Field(default=0.05, ge=0.0, le=1.0, description="the iv rule's tolerance on predicted success")
    learner: Literal["mlp", "gb"] = Field(default="mlp", description="the MAP: the core's network (mlp) or "
                                          "gradient boosting (gb)")
    hidden_sizes: tuple[int, ...] = (64, 64)
    learning_rate: float = Field(default=1e-3, gt=0.0)
    batch_size: int = Field(default=128, ge=2)
    max_epochs: int = Field(default=200, ge=1)
    weight_decay: float = Field(default=1e-2, ge=0.0)
    patience: int = Field(default=10, ge=1)
    validation_fraction: float = Field(default=0.2, gt=0.0, lt=1.0, description="rows (grouped by scene) held out "
                                                                                "for the MAP's early stopping")
    gb_max_iter: int = Field(default=200, ge=1, description="boosting iterations at most (early stopping)")
    validation_tags: int = Field(default=0, ge=0, description="validation TAGs each round's policy is scored on "
                                                              "(0: every one)")
    seed: int = Field(default=0, ge=0)


@dataclass(frozen=True)
class RoundRecord:
    """What one round of policy iteration cost and achieved."""

    round: int
    base: str
    episodes: int
    rows: int
    env_actions: int  # this round's data
    cumulative_env_actions: int
    validation_success: float
    validation_episodes: int
    validation_env_actions: int
    fit_seconds: float
    seconds: float


def fit_step_model(data: StepData, config: AffordanceTrainingConfig, n_actions: int, seed: int,
                   measurements: Sequence[Measurement]) -> tuple[AffordancePredictor, np.ndarray, np.ndarray]:
    """Fit the MAP (``config.learner``) on ``data``'s rows, whose ``Y`` columns are
    ``measurements`` (the hook pipeline's ``HOOK_MEASUREMENTS``): (predictor, shift, scale)."""
    from affordance import MLPAffordancePredictor

    if len(data) < 4:
        raise InvalidConfigError(f"too few rows ({len(data)}) to fit the affordance policy's MAP")
    shift, scale = observation_scaling(data.observations)
    X = step_features(data.observations, data.actions, shift, scale, n_actions)
    n_groups = len(np.unique(data.groups))
    frac = config.validation_fraction if n_groups >= 2 else 0.0
    if config.learner == "gb":
        from affordance import GradientBoostingAffordancePredictor

        gb = GradientBoostingAffordancePredictor(
            measurements=list(measurements), max_iter=config.gb_max_iter,
            validation_fraction=config.validation_fraction, random_state=int(seed), n_threads=1)
        return gb.fit(X, data.Y), shift, scale
    pred = MLPAffordancePredictor(
        measurements=list(measurements), hidden_sizes=tuple(config.hidden_sizes),
        learning_rate=config.learning_rate, batch_size=config.batch_size, max_epochs=config.max_epochs,
        weight_decay=config.weight_decay, validation_fraction=frac, early_stopping=frac > 0,
        patience=config.patience, random_state=int(seed), n_threads=1)
    pred.fit(X, data.Y, groups=data.groups if frac > 0 else None)
    return pred, shift, scale


def _episode_seed(seed: int, round_: int, kind: int, i: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), 24, int(round_), int(kind), int(i)]))


def collect_round(env: Any, starts: Sequence[Any], base: Any, budget: int, seed: int, round_: int,
                  n_actions: int) -> list[EpisodeRecord]:
    """Episodes from uniformly drawn ``starts`` until ``budget`` environment actions are spent
    (the last episode completes): with ``base=None`` every action uniformly random; else a
    uniformly random action at one uniformly drawn step, ``base.act`` elsewhere. Episode i is
    seeded by (seed, round, i) alone."""
    max_actions = int(env.episode_task.max_actions)
    records: list[EpisodeRecord] = []
    spent, i = 0, 0
    while spent < budget:
        rng = _episode_seed(seed, round_, 0, i)
        start = starts[int(rng.integers(len(starts)))]
        if base is None:
            explore, choose = None, (lambda t, o, r=rng: int(r.integers(n_actions)))
        else:
            explore = int(rng.integers(max_actions))

            def choose(t: int, o: np.ndarray, r: np.random.Generator = rng, e: int = explore) -> int:
                return int(r.integers(n_actions)) if t == e else int(base.act(o, r))

        rec = record_episode(env, start, choose, explore_step=explore, seed=int(rng.integers(2**31)))
        records.append(rec)
        spent += rec.n_steps
        i += 1
    return records


def greedy_success(env: Any, starts: Sequence[Any], policy: Any, seed: int = 0) -> tuple[float, int]:
    """(success rate, env actions) of ``policy`` from every start, once each."""
    wins, spent = 0.0, 0
    rng = np.random.default_rng(seed)
    for start in starts:
        rec = record_episode(env, start, lambda t, o: int(policy.act(o, rng)))
        wins += float(rec.outcome["success"])
        spent += rec.n_steps
    return (wins / len(starts) if starts else math.nan), spent


@dataclass
class PolicyIterationResult:
    """The deployed policy, every round's policy and record."""

    policy: AffordancePolicy
    policies: list[AffordancePolicy] = field(default_factory=list)
    rounds: list[RoundRecord] = field(default_factory=list)
    deployed_round: int = 0

    @property
    def env_actions(self) -> int:
        """Environment actions of data over the rounds run (the simulation cost)."""
        return self.rounds[-1].cumulative_env_actions if self.rounds else 0


def fit_policy_iteration(env: Any, train_starts: Sequence[Any], validation_starts: Sequence[Any],
                         config: AffordanceTrainingConfig, *, measurements: Sequence[Measurement],
                         n_actions: int = 12, name: str = "AffCM",
                         meta: Mapping[str, Any] | None = None,
                         on_round: Callable[[RoundRecord], None] | None = None) -> PolicyIterationResult:
    """Policy iteration (module docstring) on ``env`` from the train and validation starts."""
    if not train_starts or not validation_starts:
        raise InvalidConfigError("policy iteration needs train and validation starts")
    val = list(validation_starts)
    if config.validation_tags:
        pick = np.random.default_rng(np.random.SeedSequence([config.seed, 24, 99])).permutation(len(val))
        val = [val[i] for i in sorted(pick[: config.validation_tags])]
    per_round = max(1, config.env_actions // config.rounds)
    result: PolicyIterationResult | None = None
    base: AffordancePolicy | None = None
    best = -math.inf
    spent = 0
    policies: list[AffordancePolicy] = []
    rounds: list[RoundRecord] = []
    for k in range(config.rounds):
        t0 = time.perf_counter()
        records = collect_round(env, train_starts, base, per_round, config.seed, k, n_actions)
        data = step_data(records, [m.name for m in measurements])
        spent += data.env_actions
        t1 = time.perf_counter()
        pred, shift, scale = fit_step_model(data, config, n_actions, seed=config.seed * 1000 + k,
                                            measurements=measurements)
        fit_s = time.perf_counter() - t1
        record_meta = dict(meta or {})
        policy = AffordancePolicy(pred, shift, scale, n_actions=n_actions, rule=config.rule, delta=config.delta,
                                  name=name, meta=record_meta)
        success, val_actions = greedy_success(env, val, policy)
        rec = RoundRecord(round=k, base="RandomCM" if base is None else f"round {k - 1}", episodes=data.episodes,
                          rows=len(data), env_actions=data.env_actions, cumulative_env_actions=spent,
                          validation_success=success, validation_episodes=len(val),
                          validation_env_actions=val_actions, fit_seconds=fit_s, seconds=time.perf_counter() - t0)
        rounds.append(rec)
        policies.append(policy)
        if on_round is not None:
            on_round(rec)
        pays = success > best + config.min_gain
        if pays:
            best = success
            result = PolicyIterationResult(policy, deployed_round=k)
        base = policy
        if not pays:
            break
    assert result is not None
    result.policies, result.rounds = policies, rounds
    return result


def train_affordance_agent(run_dir: str | Path, task: str, config: AffordanceTrainingConfig, out: str | Path, *,
                           measurements: Sequence[Measurement], max_actions: int = 3, observation: str = "egocentric",
                           gripper: Mapping[str, Any] | None = None, extra_meta: Mapping[str, Any] | None = None,
                           log: Callable[[str], None] | None = None) -> PolicyIterationResult:
    """Policy iteration on ``run_dir/tags`` (train scenes; validation scenes score the rounds):
    writes ``out/policy.npz`` (the deployed round's policy, its meta recording every round),
    ``out/round-<k>.npz`` (each round's policy) and ``out/rounds.json``. ``measurements``: the
    MAP's (``HOOK_MEASUREMENTS``: success, drop, NGOM)."""
    from domains.hooks.grasping.dataset import TAGDataset
    from domains.hooks.rl.env import HookDisentangleEnv
    from domains.hooks.rl.hook_training import gripper_config, gripper_json, load_starts

    tags = Path(run_dir) / "tags"
    if not (tags / "manifest.json").exists():
        raise InvalidConfigError(f"no TAG dataset at {str(tags)!r}: run `gam run --stages collect` first")
    if TAGDataset.open(tags).manifest.task != task:
        raise InvalidConfigError(f"the TAGs in {str(tags)!r} are not of task {task!r}")
    grip = dict(gripper or {})
    env = HookDisentangleEnv(task=task, action_space="CM", max_actions=max_actions,
                             observation=observation, gripper=gripper_config(grip))
    meta = {"task": task, "actions": "CM", "max_actions": max_actions, "observation": observation,
            "policy_name": "AffCM", **({"gripper": gripper_json(grip)} if grip else {}),
            "steps": config.env_actions, "seed": config.seed, "affordance_config": config.model_dump(mode="json"),
            "tags": str(tags), "title": f"affordance policy ({config.rule}), {task}, CM actions, seed {config.seed}",
            **(extra_meta or {})}
    out = Path(out)

    def on_round(rec: RoundRecord) -> None:
        if log is not None:
            log(f"[AffCM] round {rec.round}: {rec.episodes} episodes, {rec.rows} rows, {rec.env_actions} env actions "
                f"(total {rec.cumulative_env_actions}), validation success {rec.validation_success:.3f} "
                f"on {rec.validation_episodes} TAGs, {rec.seconds:.0f} s")

    try:
        result = fit_policy_iteration(env, load_starts(tags, "train"), load_starts(tags, "validation"), config,
                                      measurements=measurements, n_actions=len(env.episode_task.action_names),
                                      meta=meta, on_round=on_round)
    finally:
        env.close()
    rounds = [vars(r) for r in result.rounds]
    final_meta = {**meta, "rounds": rounds, "deployed_round": result.deployed_round,
                  "data_env_actions": result.env_actions}
    deployed = AffordancePolicy(result.policy.predictor, result.policy._shift, result.policy._scale,
                                n_actions=result.policy.n_actions, rule=result.policy.rule,
                                delta=result.policy.delta, name="AffCM", meta=final_meta)
    result.policy = deployed
    out.mkdir(parents=True, exist_ok=True)
    for k, pol in enumerate(result.policies):  # every round's policy, for the record
        AffordancePolicy(pol.predictor, pol._shift, pol._scale, n_actions=pol.n_actions, rule=pol.rule,
                         delta=pol.delta, name=f"AffCM-round{k}", meta={**final_meta, "round": k}
                         ).save(out / f"round-{k}.npz")
    deployed.save(out / "policy.npz")
    write_json_atomic(out / "rounds.json", {"rounds": rounds, "deployed_round": result.deployed_round,
                                            "data_env_actions": result.env_actions})
    return result
