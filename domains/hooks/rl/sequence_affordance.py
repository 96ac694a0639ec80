"""``SequenceAffordancePolicy`` ("AffSeq"): an affordance over the 12 constant CM sequences.

The 12 constant sequences ("one CM action, ``max_actions`` times") are the proposals of one
decision per episode: at the episode's first step the policy scores each action a by a MAP over
(state, a) that predicts the measurements (success, drop, NGOM) of playing a to the end of the
episode, takes the best and repeats it at every later step. It is a policy of one decision, so
it needs no base policy's continuation: each training row is one rolled-out constant sequence.

* **Observation**: ``"egocentric-sweep"`` (:class:`~domains.hooks.rl.sweep.EgocentricSweepObservation`):
  the egocentric observation (``base_size`` numbers), then 10 kinematic sweep features per
  action (:data:`~domains.hooks.rl.sweep.FEATURES`, action-major). Another size is refused
  with :class:`~domains.hooks.errors.InvalidConfigError`.
* **Features** (:func:`candidate_features`): per action a, one row
  ``concat([z_base,] z_sweep(a), one_hot(a))``: the scaled sweep block of action a (``z`` =
  ``(obs - shift) / scale`` with the training observations' mean and standard deviation),
  preceded by the scaled base observation when ``features == "sweep+obs"``, so one batched
  ``predict`` scores all 12. The sweep block of action a is what moving along a would run
  into, so the same columns mean the same thing for every action. Training with
  ``features="auto"`` (the default) takes the set whose picks succeed more often on held-out
  training TAGs (:func:`choose_features`: scene-grouped folds; "sweep" on a tie).
* **The decision rule**: the core's :class:`~affordance.selection.IntentThenBest` under
  :class:`~affordance.intents.NearBest` ``("success", tie_delta)``, broken by the least
  predicted drop, falling back to the best by success: with ``tie_delta = 0`` this is the best
  of 12 by predicted success (:class:`~affordance.selection.BestOfK`'s choice) with ties
  going to the lower predicted drop, then the lower action index. The policy is deterministic
  (``act`` never reads the generator).
* **Memory**: :meth:`start_episode` (which :func:`affordance.rollouts.run_episode` calls
  before each episode) forgets the action; the decision is also taken again after every
  ``max_actions`` steps, so a caller that never calls it still decides once per episode.
* **The file** (``policy.npz``, :meth:`SequenceAffordancePolicy.save`): the core's checksummed,
  pickle-free archive (format :data:`SEQUENCE_AFFORDANCE_FORMAT`) holding the scaling, the
  layout (``base_size``, ``n_actions``, ``n_sweep``, ``max_actions``, ``features``), the rule's
  ``tie_delta``, the meta (task, actions, observation, max_actions, gripper, training record)
  and the predictor's own archive as bytes (read back with :func:`affordance.load_predictor`).
  :func:`~domains.hooks.rl.baselines.make_policy` reads it by its format.

Training (:func:`fit_sequence_model`) takes, per training TAG, its first observation and the
measured outcome of each of the 12 constant sequences from it
(:mod:`domains.hooks.experiments.sequence_affordance_training` rolls them out in a run).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from affordance.archive import read_archive, write_archive
from affordance.intents import NearBest
from affordance.measurements import Measurement
from affordance.predictors import AffordancePredictor
from affordance.selection import DecisionRule, IntentThenBest
from domains.hooks.config import FrozenConfig
from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.affordance_policy import predictor_blob, predictor_from_blob

__all__ = [
    "AFF_SEQ",
    "FEATURE_SETS",
    "SEQUENCE_AFFORDANCE_FORMAT",
    "SequenceAffordanceConfig",
    "SequenceAffordancePolicy",
    "candidate_features",
    "choose_features",
    "fit_sequence_model",
    "is_sequence_affordance_file",
]

AFF_SEQ = "AffSeq"
"""The policy's name in a run (``train.agents``, ``label.policies``)."""
SEQUENCE_AFFORDANCE_FORMAT = "gam-hooks-sequence-affordance-policy"
SEQUENCE_AFFORDANCE_VERSION = 1
OBSERVATION = "egocentric-sweep"
"""The observation the policy reads."""
FEATURE_SETS = ("sweep", "sweep+obs")
"""The candidate rows' inputs beside the one-hot action: the action's sweep block, or the scaled
base observation and the sweep block."""
FeatureSet = Literal["sweep", "sweep+obs"]


def _checked_layout(base_size: int, n_actions: int, n_sweep: int, max_actions: int, features: str) -> None:
    for name, v, least in (("base_size", base_size, 0), ("n_actions", n_actions, 1), ("n_sweep", n_sweep, 1),
                           ("max_actions", max_actions, 1)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < least:
            raise InvalidConfigError(f"SequenceAffordancePolicy needs {name} >= {least}, got {v!r}")
    if features not in FEATURE_SETS:
        raise InvalidConfigError(f"unknown AffSeq feature set {features!r}; expected one of {', '.join(FEATURE_SETS)}")


def candidate_features(observations: np.ndarray, shift: np.ndarray, scale: np.ndarray, *, base_size: int,
                       n_actions: int, n_sweep: int, features: str = "sweep") -> np.ndarray:
    """``(n * n_actions, f)`` float32: for each observation (rows of ``observations`` (n, D), or
    one (D,), D = ``base_size + n_actions * n_sweep``) its ``n_actions`` candidate rows
    ``concat([z_base,] z_sweep(a), one_hot(a))``, a = 0 .. n_actions - 1 in order (module
    docstring); ``z = (obs - shift) / scale``."""
    _checked_layout(base_size, n_actions, n_sweep, 1, features)
    obs = np.atleast_2d(np.asarray(observations, dtype=np.float32))
    d = base_size + n_actions * n_sweep
    if obs.ndim != 2 or obs.shape[1] != d or shift.shape != (d,) or scale.shape != (d,):
        raise InvalidConfigError(
            f"AffSeq expects {OBSERVATION!r} observations of {d} numbers ({base_size} egocentric + {n_actions} "
            f"actions x {n_sweep} sweep features), got shape {obs.shape}")
    z = (obs - shift) / scale
    n = z.shape[0]
    with_base = features == "sweep+obs"
    width = (base_size if with_base else 0) + n_sweep + n_actions
    X = np.zeros((n, n_actions, width), dtype=np.float32)
    col = 0
    if with_base:
        X[:, :, :base_size] = z[:, None, :base_size]
        col = base_size
    X[:, :, col:col + n_sweep] = z[:, base_size:].reshape(n, n_actions, n_sweep)
    X[:, :, col + n_sweep:] = np.eye(n_actions, dtype=np.float32)[None]
    return X.reshape(n * n_actions, width)


class _DecisionView:
    """The MAP's ``success`` and ``drop`` columns, which are all the rule reads, predicted once per
    state: the rule asks for the same rows twice (its margin and its tie-break), and a
    gradient-boosting MAP's fitted ``trees_`` let the view skip the NGOM model."""

    def __init__(self, predictor: AffordancePredictor) -> None:
        from affordance import GradientBoostingAffordancePredictor

        names = [m.name for m in predictor.measurements]
        self._cols = [names.index("success"), names.index("drop")]
        self.measurements = tuple(predictor.measurements[c] for c in self._cols)
        self._predictor = predictor
        trees = getattr(predictor, "trees_", None) if isinstance(predictor, GradientBoostingAffordancePredictor) else None
        self._trees = None if trees is None else [trees[c] for c in self._cols]
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def predict(self, X: np.ndarray) -> np.ndarray:
        X = np.ascontiguousarray(X, dtype=np.float64)
        last = self._last
        if last is not None and last[0].shape == X.shape and np.array_equal(last[0], X):
            return last[1].copy()
        if self._trees is not None:  # both probabilities: the predictor's own expit of its raw sums
            from scipy.special import expit

            Y = np.column_stack([expit(t.raw_predict(X)) for t in self._trees])
        else:
            Y = np.asarray(self._predictor.predict(X), dtype=np.float64)[:, self._cols]
        self._last = (X.copy(), Y)
        return Y.copy()


class SequenceAffordancePolicy:
    """The best of ``n_actions`` constant sequences under a MAP, chosen once per episode and
    repeated (module docstring).

    Args:
        predictor: a fitted :class:`affordance.predictors.AffordancePredictor` with the
            measurements ``success`` and ``drop``, taking :func:`candidate_features` rows.
        shift, scale: (D,) the observation scaling (``scale > 0``).
        base_size: the egocentric part's size; ``n_actions`` the proposals (12 CM actions);
            ``n_sweep`` the sweep features per action (10); ``max_actions`` the episode's
            actions (the decision is renewed after that many).
        features: ``"sweep"`` or ``"sweep+obs"`` (:data:`FEATURE_SETS`).
        tie_delta: the rule's tolerance on the predicted success within which the lower
            predicted drop decides (0: exact ties only).
        name: recorded in dataset metadata; ``meta``: what the file records beside.
    """

    deterministic = True

    def __init__(self, predictor: AffordancePredictor, shift: np.ndarray, scale: np.ndarray, *, base_size: int,
                 n_actions: int = 12, n_sweep: int = 10, max_actions: int = 3, features: FeatureSet | str = "sweep",
                 tie_delta: float = 0.0, name: str = AFF_SEQ, meta: Mapping[str, Any] | None = None) -> None:
        _checked_layout(base_size, n_actions, n_sweep, max_actions, features)
        if isinstance(tie_delta, bool) or not isinstance(tie_delta, int | float) or \
                not (math.isfinite(tie_delta) and tie_delta >= 0):
            raise InvalidConfigError(f"AffSeq's tie_delta must be a finite number >= 0, got {tie_delta!r}")
        if not isinstance(predictor, AffordancePredictor):
            raise InvalidConfigError(f"SequenceAffordancePolicy needs a fitted affordance predictor, got "
                                     f"{type(predictor).__name__}")
        names = [m.name for m in predictor.measurements]
        if "success" not in names or "drop" not in names:
            raise InvalidConfigError(f"AffSeq's MAP must predict success and drop, it predicts {names}")
        self.base_size, self.n_actions, self.n_sweep = int(base_size), int(n_actions), int(n_sweep)
        self.max_actions = int(max_actions)
        self.features_kind: str = str(features)
        d = self.base_size + self.n_actions * self.n_sweep
        self._shift = np.asarray(shift, dtype=np.float32).reshape(-1)
        self._scale = np.asarray(scale, dtype=np.float32).reshape(-1)
        if self._shift.shape != (d,) or self._scale.shape != (d,) or not (
                np.isfinite(self._shift).all() and np.isfinite(self._scale).all() and (self._scale > 0).all()):
            raise InvalidConfigError(f"AffSeq's shift and scale must be finite ({d},) arrays, scale > 0")
        width = (self.base_size if self.features_kind == "sweep+obs" else 0) + self.n_sweep + self.n_actions
        n_in = getattr(predictor, "n_features_in_", None)
        if n_in is not None and int(n_in) != width:
            raise InvalidConfigError(f"the predictor takes {n_in} features; AffSeq's {self.features_kind!r} rows "
                                     f"have {width}")
        self.predictor = predictor
        self.tie_delta = float(tie_delta)
        self._name = str(name)
        self.meta = dict(meta or {})
        self._view = _DecisionView(predictor)
        self._rule: DecisionRule = IntentThenBest(self._view, NearBest("success", self.tie_delta), by="drop",
                                                  sense="min", fallback="best")
        self._action: int | None = None
        self._t = 0

    @property
    def name(self) -> str:
        return self._name

    @property
    def obs_dim(self) -> int:
        return int(self._shift.shape[0])

    @property
    def decision_rule(self) -> DecisionRule:
        """The core's rule that chooses among one state's ``n_actions`` candidate rows."""
        return self._rule

    @property
    def action(self) -> int | None:
        """The action this episode repeats (None before its first ``act``)."""
        return self._action

    def features(self, observation: np.ndarray) -> np.ndarray:
        """``(n_actions, f)`` float32: one state's candidate rows."""
        return candidate_features(observation, self._shift, self._scale, base_size=self.base_size,
                                  n_actions=self.n_actions, n_sweep=self.n_sweep, features=self.features_kind)

    def predict(self, observation: np.ndarray) -> np.ndarray:
        """``(n_actions, m)``: the predicted measurements of each constant sequence from this state."""
        return np.asarray(self.predictor.predict(self.features(observation)), dtype=float)

    def choose(self, observation: np.ndarray) -> int:
        """The action whose constant sequence the rule picks in this state (no memory)."""
        choice = self._rule.choose(self.features(observation))
        assert choice.index is not None  # fallback "best": the rule never abstains
        return int(choice.index)

    def start_episode(self) -> None:
        """Forget the episode's action: the next ``act`` decides again."""
        self._action, self._t = None, 0

    def act(self, observation: Any, rng: np.random.Generator) -> int:
        if self._action is None or self._t % self.max_actions == 0:
            self._action = self.choose(np.asarray(observation))
            self._t = 0
        self._t += 1
        return self._action

    # ------------------------------------------------------------------------------ the file
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the policy to one archive at ``path`` (atomic; module docstring)."""
        blob = predictor_blob(self.predictor)
        manifest = {"format": SEQUENCE_AFFORDANCE_FORMAT, "format_version": SEQUENCE_AFFORDANCE_VERSION,
                    "policy_name": self._name, "base_size": self.base_size, "n_actions": self.n_actions,
                    "n_sweep": self.n_sweep, "max_actions": self.max_actions, "features": self.features_kind,
                    "tie_delta": self.tie_delta, "meta": self.meta}
        return write_archive(path, manifest, {"shift": self._shift, "scale": self._scale, "predictor": blob})

    @classmethod
    def load(cls, path: str | os.PathLike[str], name: str | None = None) -> SequenceAffordancePolicy:
        """Read a policy :meth:`save` wrote (checksums verified, the predictor's too)."""
        manifest, arrays = read_archive(path, expected_format=SEQUENCE_AFFORDANCE_FORMAT,
                                        supported_versions=(SEQUENCE_AFFORDANCE_VERSION,))
        try:
            blob, shift, scale = arrays["predictor"], arrays["shift"], arrays["scale"]
            layout = {k: int(manifest[k]) for k in ("base_size", "n_actions", "n_sweep", "max_actions")}
            features, tie = str(manifest["features"]), float(manifest["tie_delta"])
        except KeyError as err:
            raise InvalidConfigError(f"{str(path)!r} lacks {err.args[0]!r} of an AffSeq policy") from None
        predictor = predictor_from_blob(blob)
        meta = manifest.get("meta", {})
        return cls(predictor, shift, scale, **layout, features=features, tie_delta=tie,
                   name=name or str(manifest.get("policy_name", AFF_SEQ)), meta=meta if isinstance(meta, dict) else {})

    def __repr__(self) -> str:
        return (f"SequenceAffordancePolicy(name={self._name!r}, obs_dim={self.obs_dim}, n_actions={self.n_actions}, "
                f"features={self.features_kind!r}, predictor={type(self.predictor).__name__})")


def is_sequence_affordance_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is an archive of :data:`SEQUENCE_AFFORDANCE_FORMAT` (its manifest's format
    alone is read; :meth:`SequenceAffordancePolicy.load` verifies the rest)."""
    from affordance.archive import is_archive_of

    return is_archive_of(path, SEQUENCE_AFFORDANCE_FORMAT)


# ---------------------------------------------------------------------------------- training
class SequenceAffordanceConfig(FrozenConfig):
    """How AffSeq's MAP is fitted (the core's gradient boosting, one model per measurement).
    ``features="auto"`` chooses between the :data:`FEATURE_SETS` on the training TAGs alone
    (:func:`choose_features`)."""

    features: Literal["sweep", "sweep+obs", "auto"] = Field(
        default="auto", description="the candidate rows' inputs beside the one-hot action (FEATURE_SETS), or "
        "auto: the one whose picks succeed more often on held-out training TAGs (scene-grouped folds)")
    cv_folds: int = Field(default=5, ge=2, description="auto: scene-grouped folds of the training TAGs")
    cv_draws: int = Field(default=3, ge=1, description="auto: fold draws (seeded), the scores averaged")
    gb_max_iter: int = Field(default=100, ge=1, description="boosting iterations")
    gb_learning_rate: float = Field(default=0.05, gt=0.0)
    gb_max_leaf_nodes: int = Field(default=15, ge=2)
    gb_min_samples_leaf: int = Field(default=20, ge=1)
    tie_delta: float = Field(default=0.0, ge=0.0, le=1.0, description="tolerance on the predicted success within "
                             "which the lower predicted drop decides")
    chunk_tags: int = Field(default=8, ge=1, description="TAGs per resumable work item (12 sequences each)")
    seed: int = Field(default=0, ge=0)


def choose_features(observations: np.ndarray, Y: np.ndarray, groups: np.ndarray, config: SequenceAffordanceConfig,
                    *, base_size: int, measurements: Sequence[Measurement], n_sweep: int = 10
                    ) -> tuple[str, dict[str, float]]:
    """``(features, scores)``: for each of :data:`FEATURE_SETS`, the mean success (the recorded
    outcome in ``Y``) of the constant a policy fitted on the other folds picks for each held-out
    training TAG, over ``config.cv_draws`` seeded draws of ``config.cv_folds`` folds of whole
    scenes (``groups`` (K,)); the set with the higher score ("sweep", the smaller input, on a
    tie). Fewer scenes than folds, or fewer than 10 TAGs: ``("sweep", {})`` (nothing to compare on)."""
    obs, y, g = np.asarray(observations, dtype=np.float64), np.asarray(Y, dtype=np.float64), np.asarray(groups)
    scenes = np.unique(g)
    if obs.shape[0] < 10 or scenes.size < config.cv_folds:
        return "sweep", {}
    success = measurements.index(next(m for m in measurements if m.name == "success"))
    scores: dict[str, float] = {}
    for feats in FEATURE_SETS:
        sub = config.model_copy(update={"features": feats})
        got = []
        for draw in range(config.cv_draws):
            perm = np.random.default_rng(np.random.SeedSequence([int(config.seed), 24, 5, draw])).permutation(scenes)
            for fold in np.array_split(perm, config.cv_folds):
                held = np.isin(g, fold)
                policy = fit_sequence_model(obs[~held], y[~held], sub, base_size=base_size, measurements=measurements,
                                            n_sweep=n_sweep)
                got += [y[i, policy.choose(obs[i]), success] for i in np.flatnonzero(held)]
        scores[feats] = float(np.mean(got))
    return ("sweep+obs" if scores["sweep+obs"] > scores["sweep"] else "sweep"), scores


def fit_sequence_model(observations: np.ndarray, Y: np.ndarray, config: SequenceAffordanceConfig, *,
                       base_size: int, measurements: Sequence[Measurement], max_actions: int = 3, n_sweep: int = 10,
                       name: str = AFF_SEQ, meta: Mapping[str, Any] | None = None,
                       groups: np.ndarray | None = None) -> SequenceAffordancePolicy:
    """The policy fitted on ``observations`` (K, D) (each TAG's first observation) and ``Y``
    (K, n_actions, m): the measurements (columns ``measurements``) of each constant sequence
    from each TAG. No early stopping: ``config.gb_max_iter`` iterations on every row. With
    ``config.features == "auto"`` the feature set is :func:`choose_features`'s on ``groups``
    (each TAG's scene; required), recorded in the meta as ``feature_selection``."""
    from affordance import GradientBoostingAffordancePredictor

    if config.features == "auto":
        if groups is None:
            raise InvalidConfigError("AffSeq's features='auto' needs each TAG's scene (groups) to choose on")
        chosen, scores = choose_features(observations, Y, groups, config, base_size=base_size,
                                         measurements=measurements, n_sweep=n_sweep)
        config = config.model_copy(update={"features": chosen})
        meta = {**dict(meta or {}), "feature_selection": {"chosen": chosen, "scores": scores,
                                                          "folds": config.cv_folds, "draws": config.cv_draws}}
    obs = np.asarray(observations, dtype=np.float64)
    y = np.asarray(Y, dtype=np.float64)
    if obs.ndim != 2 or y.ndim != 3 or y.shape[0] != obs.shape[0] or y.shape[2] != len(measurements):
        raise InvalidConfigError(f"fit_sequence_model needs observations (K, D) and Y (K, A, {len(measurements)}), "
                                 f"got {obs.shape} and {y.shape}")
    if obs.shape[0] < 2:
        raise InvalidConfigError(f"too few TAGs ({obs.shape[0]}) to fit AffSeq's MAP (at least 2)")
    n_actions = int(y.shape[1])
    std = obs.std(axis=0)
    shift = obs.mean(axis=0).astype(np.float32)
    scale = np.where(std < 1e-6, 1.0, std).astype(np.float32)
    X = candidate_features(obs, shift, scale, base_size=base_size, n_actions=n_actions, n_sweep=n_sweep,
                           features=config.features)
    gb = GradientBoostingAffordancePredictor(
        measurements=list(measurements), max_iter=config.gb_max_iter, learning_rate=config.gb_learning_rate,
        max_leaf_nodes=config.gb_max_leaf_nodes, min_samples_leaf=config.gb_min_samples_leaf,
        early_stopping=False, validation_fraction=0.0, random_state=int(config.seed), n_threads=1)
    gb.fit(X, y.reshape(-1, y.shape[2]))
    return SequenceAffordancePolicy(gb, shift, scale, base_size=base_size, n_actions=n_actions, n_sweep=n_sweep,
                                    max_actions=max_actions, features=config.features, tie_delta=config.tie_delta,
                                    name=name, meta=meta)
