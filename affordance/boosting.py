"""GradientBoostingAffordancePredictor: one histogram gradient-boosting model per measurement.

Built on scikit-learn's ``HistGradientBoostingClassifier`` (probability measurements, log
loss) and ``HistGradientBoostingRegressor`` (value measurements, squared error). For
measurement j, after T_j boosting iterations with trees f_{j,1..T_j} and baseline b_j,

    z_j(x) = b_j + sum_t f_{j,t}(x)                      (summed in tree order, float64)
    y_hat_j = sigmoid(z_j)                               for a probability measurement
    y_hat_j = clip(z_j, bounds_j)                        for a value measurement

Rate targets. A probability target may be a rate y in [0, 1] (the mean of R rollouts). When
every rate is k/R for a common R <= 32, the classifier sees each row R times, k labelled 1 and
R - k labelled 0, without weights: the rollout rows themselves (``min_samples_leaf`` then
counts rollouts). Other rates are fitted with each row twice, labelled 1 with sample weight y
and 0 with weight 1 - y (rows of weight 0 are dropped). Both are exact for the log loss:

    y * (-log p) + (1 - y) * (-log(1 - p)) = BCE(p, y),

so gradients and hessians (and hence the trees) are those of the rate-target cross-entropy
the MLP minimises, the same as R binary rollout rows of weight 1/R each (up to the float32
rounding of scikit-learn's gradient sums, and its binning); binary targets give back the
plain binary classifier. The unweighted form is preferred because scikit-learn bins weighted
data with a weighted percentile per feature and bin, which is far slower.

Validation: with ``early_stopping`` a validation split (``validation_fraction``, grouped when
``groups`` are given, the same split as :class:`~affordance.MLPAffordancePredictor`'s) is
passed to scikit-learn as ``X_val``; boosting stops after ``n_iter_no_change`` iterations
without a ``tol`` improvement of the validation loss.

Persistence without pickle: the fitted trees are stored as arrays in the core's checksummed
archive (:mod:`affordance._persist`). Per measurement j: every field of scikit-learn's tree
node record (``TreePredictor.nodes``: value, count, feature_idx, num_threshold,
missing_go_to_left, left, right, gain, depth, is_leaf, bin_threshold, is_categorical,
bitset_idx), all trees concatenated, as ``m<j>.nodes.<field>``, with ``m<j>.tree_offsets``
(T_j + 1,) marking where each tree starts; ``baseline`` (m,) holds the b_j. Prediction walks
these arrays in numpy (left when x[feature] <= threshold; NaN never reaches it, inputs are
checked finite), the same arithmetic as scikit-learn's predictor, so predictions before and
after :meth:`save`/:meth:`load` are bit-identical, and equal scikit-learn's own. The node
layout was checked against scikit-learn 1.9.1 (see :data:`NODE_LAYOUT`); fitting with a
scikit-learn whose layout differs, or loading an archive written with another layout, raises
a clear error instead of misreading the trees.
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import expit
from sklearn.base import BaseEstimator

from affordance._fit_inputs import check_features, check_targets, split_validation
from affordance._persist import (
    json_dict,
    json_int,
    json_list,
    measurements_from_json,
    measurements_to_json,
    read_archive,
    write_archive,
)
from affordance._validation import check_int, check_real
from affordance.data import AffordanceDataset
from affordance.errors import (
    DatasetIntegrityError,
    IncompatibleLayoutError,
    InvalidInputError,
    MeasurementMismatchError,
    NotFittedError,
    ShapeError,
)
from affordance.losses import ScoreByKind
from affordance.measurements import Measurement, check_measurement_names

__all__ = [
    "BOOSTING_FORMAT",
    "NODE_LAYOUT",
    "GradientBoostingAffordancePredictor",
    "IncompatibleLayoutError",
    "TreeEnsemble",
]

BOOSTING_FORMAT = "gam.gradient_boosting_affordance_predictor"
BOOSTING_FORMAT_VERSION = 1
LAYOUT_CHECKED_WITH = "scikit-learn 1.9.1"
NODE_LAYOUT: tuple[tuple[str, str], ...] = (
    ("value", "<f8"), ("count", "<u4"), ("feature_idx", "<i8"), ("num_threshold", "<f8"),
    ("missing_go_to_left", "|u1"), ("left", "<u4"), ("right", "<u4"), ("gain", "<f8"),
    ("depth", "<u4"), ("is_leaf", "|u1"), ("bin_threshold", "|u1"), ("is_categorical", "|u1"),
    ("bitset_idx", "<u4"),
)
"""scikit-learn's ``PREDICTOR_RECORD_DTYPE`` (field, dtype) as of 1.9.1: the layout stored."""
_PREDICT_CHUNK = 8192


def _sklearn_layout() -> tuple[tuple[str, str], ...]:
    from sklearn.ensemble._hist_gradient_boosting.common import PREDICTOR_RECORD_DTYPE

    dt = np.dtype(PREDICTOR_RECORD_DTYPE)
    assert dt.names is not None and dt.fields is not None
    return tuple((name, dt.fields[name][0].str) for name in dt.names)


class TreeEnsemble:
    """The trees of one measurement as flat arrays, and their prediction.

    ``fields[name]`` (N,) concatenates the node records of T trees (child indices local to each
    tree); ``offsets`` (T + 1,) int64: tree t owns nodes ``offsets[t]:offsets[t + 1]``.
    Each tree is in depth-first pre-order (children after their parent), which
    :meth:`validate` checks, so a walk always ends at a leaf.
    """

    def __init__(self, fields: dict[str, np.ndarray], offsets: np.ndarray, baseline: float) -> None:
        self.fields = fields
        self.offsets = offsets
        self.baseline = baseline

    @classmethod
    def from_sklearn(cls, model: Any) -> TreeEnsemble:
        """The trees of a fitted single-output HistGradientBoosting{Classifier,Regressor}."""
        trees = [its[0].nodes for its in model._predictors]
        if any(len(its) != 1 for its in model._predictors):
            raise InvalidInputError("expected one tree per iteration (binary or regression model)")
        names = [name for name, _ in NODE_LAYOUT]
        fields = {n: (np.concatenate([t[n] for t in trees]) if trees else np.zeros(0, np.dtype(d)))
                  for n, d in NODE_LAYOUT}
        sizes = [t.shape[0] for t in trees]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        fields = {n: np.ascontiguousarray(fields[n]) for n in names}
        baseline = float(np.asarray(model._baseline_prediction).reshape(-1)[0])
        return cls(fields, offsets, baseline)

    @property
    def n_trees(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def first(self, k: int) -> TreeEnsemble:
        """The ensemble of the first ``k`` trees (boosting is sequential, so these are the trees
        a fit with ``max_iter=k`` grows when nothing is subsampled)."""
        k = max(0, min(int(k), self.n_trees))
        end = int(self.offsets[k])
        return TreeEnsemble({n: a[:end].copy() for n, a in self.fields.items()}, self.offsets[:k + 1].copy(),
                            self.baseline)

    def validate(self, n_features: int) -> None:
        """Raise InvalidInputError unless the arrays describe well-formed trees over ``n_features``."""
        for name, dtype in NODE_LAYOUT:
            a = self.fields.get(name)
            if a is None or a.dtype.str != dtype or a.ndim != 1:
                raise InvalidInputError(f"node field {name!r} must be a 1-D {dtype} array")
        n_nodes = self.fields["value"].shape[0]
        if any(a.shape[0] != n_nodes for a in self.fields.values()):
            raise InvalidInputError("node fields differ in length")
        off = self.offsets
        if off.dtype != np.int64 or off.ndim != 1 or off.shape[0] < 1 or off[0] != 0 or off[-1] != n_nodes \
                or np.any(np.diff(off) < 1):
            raise InvalidInputError(f"tree_offsets must rise from 0 to {n_nodes} in steps >= 1")
        if not math.isfinite(self.baseline) and self.n_trees:
            raise InvalidInputError("an infinite baseline is only stored for a constant model (no trees)")
        local = np.arange(n_nodes) - np.repeat(off[:-1], np.diff(off))  # (N,) index within its tree
        size = np.repeat(np.diff(off), np.diff(off))  # (N,) nodes of its tree
        leaf = self.fields["is_leaf"].astype(bool)
        inner = ~leaf
        left, right = self.fields["left"].astype(np.int64), self.fields["right"].astype(np.int64)
        if np.any(self.fields["is_categorical"][inner] != 0):
            raise InvalidInputError("categorical splits are not supported")
        if np.any(inner & ((left <= local) | (right <= local) | (left >= size) | (right >= size))):
            raise InvalidInputError("a split's children must come after it within its tree")
        feat = self.fields["feature_idx"]
        if np.any(inner & ((feat < 0) | (feat >= n_features))):
            raise InvalidInputError(f"a split uses a feature outside [0, {n_features})")
        if not np.isfinite(self.fields["value"][leaf]).all() or np.isnan(self.fields["num_threshold"][inner]).any():
            raise InvalidInputError("leaf values must be finite and thresholds not NaN")

    def _walk(self) -> tuple[Any, ...]:
        """The arrays a walk reads, made once per ensemble: global child indices with every leaf
        its own child (so a walk can take a fixed number of steps with no mask), the split
        feature (0 at leaves), threshold, NaN direction, leaf value and the deepest leaf's depth."""
        cached = getattr(self, "_walk_cache", None)
        if cached is not None:
            return cached
        f = self.fields
        n_nodes = int(self.offsets[-1])
        base = np.repeat(self.offsets[:-1], np.diff(self.offsets))
        own = np.arange(n_nodes, dtype=np.int64)
        is_leaf = f["is_leaf"].astype(bool)
        left = np.where(is_leaf, own, f["left"].astype(np.int64) + base)
        right = np.where(is_leaf, own, f["right"].astype(np.int64) + base)
        feat = np.where(is_leaf, 0, f["feature_idx"]).astype(np.intp)
        steps = int(f["depth"][is_leaf].max()) if n_nodes else 0
        cached = (left, right, feat, f["num_threshold"], f["missing_go_to_left"].astype(bool), f["value"],
                  self.offsets[:-1].astype(np.int64), steps)
        self._walk_cache = cached
        return cached

    def raw_predict(self, X: np.ndarray) -> np.ndarray:
        """z(x) = baseline + sum_t f_t(x) for rows of finite ``X`` (n, d): ``(n,)`` float64,
        trees added one after another in fit order (as scikit-learn does).

        The walk moves every (tree, row) pair one level per step, ``depth`` steps in all (a pair
        at a leaf stays there: leaves are their own children), so a small batch, such as a
        policy's 12 candidate rows, costs a few array operations per level and no Python loop
        over trees. The sum is one reduction down the (1 + T, n) stack of the baseline and the
        trees' leaf values, which adds them in that order, as the sequential loop does."""
        n = X.shape[0]
        if self.n_trees == 0 or n == 0:
            return np.full(n, self.baseline, dtype=np.float64)
        left, right, feat, thr, go_left_nan, value, starts, steps = self._walk()
        out = np.empty(n, dtype=np.float64)
        for lo in range(0, n, _PREDICT_CHUNK):
            Xc = X[lo:lo + _PREDICT_CHUNK]
            c = Xc.shape[0]
            flat = Xc.reshape(-1)
            row_base = (np.arange(c, dtype=np.intp) * Xc.shape[1])[None, :]  # (1, c) offset of each row
            node = np.repeat(starts[:, None], c, axis=1)  # (T, c) current node per tree/row
            nan = bool(np.isnan(flat).any())
            for _ in range(steps):
                x = flat[row_base + feat[node]]
                go_left = x <= thr[node]
                if nan:
                    go_left = np.where(np.isnan(x), go_left_nan[node], go_left)
                node = np.where(go_left, left[node], right[node])
            stack = np.empty((self.n_trees + 1, c), dtype=np.float64)
            stack[0] = self.baseline
            stack[1:] = value[node]
            out[lo:lo + c] = np.add.reduce(stack, axis=0)
        return out

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        arrays = {f"{prefix}nodes.{name}": a for name, a in self.fields.items()}
        arrays[f"{prefix}tree_offsets"] = self.offsets
        return arrays

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str, baseline: float) -> TreeEnsemble:
        fields = {name: arrays[f"{prefix}nodes.{name}"] for name, _ in NODE_LAYOUT if f"{prefix}nodes.{name}" in arrays}
        offsets = arrays.get(f"{prefix}tree_offsets")
        if offsets is None:
            raise InvalidInputError(f"array {prefix}tree_offsets is missing")
        return cls(fields, offsets, baseline)


_MAX_ROLLOUTS = 32
_MAX_EXPANDED_ROWS = 2_000_000


def _common_denominator(y: np.ndarray) -> int | None:
    """The smallest R <= 32 with every y * R an integer (the rates are means of R rollouts),
    or None."""
    for R in range(1, _MAX_ROLLOUTS + 1):
        k = y * R
        if np.all(np.abs(k - np.rint(k)) < 1e-9):
            return R
    return None


def _positive_and_negative(y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The classifier's rows for rate targets: (row index (r,), label (r,), weight (r,) or None).

    When every rate is k/R for a common R <= 32 (and n R rows stay below 2e6), each row appears
    R times, k labelled 1 and R - k labelled 0, unweighted: the rollout rows themselves.
    Otherwise each row appears twice, labelled 1 with weight y and 0 with weight 1 - y (zero
    weights dropped). Both minimise the rate-target cross-entropy; the first avoids
    scikit-learn's weighted binning, a weighted percentile per feature and bin (orders of
    magnitude slower on a few thousand rows of a few hundred features)."""
    n = y.shape[0]
    R = _common_denominator(y)
    if R is not None and n * R <= _MAX_EXPANDED_ROWS:
        k = np.rint(y * R).astype(np.int64)
        rows = np.repeat(np.arange(n), R)
        labels = (np.tile(np.arange(R), n) < np.repeat(k, R)).astype(np.int64)
        return rows, labels, None
    rows = np.concatenate([np.arange(n), np.arange(n)])
    labels = np.concatenate([np.ones(n, dtype=np.int64), np.zeros(n, dtype=np.int64)])
    weights = np.concatenate([y, 1.0 - y])
    keep = weights > 0
    return rows[keep], labels[keep], weights[keep]


def _key(m: Measurement) -> tuple[str, str, tuple[float, float]]:
    return (m.name, m.kind, m.resolved_bounds)


class GradientBoostingAffordancePredictor(ScoreByKind, BaseEstimator):
    """Histogram gradient boosting, one model per measurement, scikit-learn conventions.

    Args:
        measurements: the m measurements, in the order of Y's columns and of ``predict``'s output.
        learning_rate, max_iter, max_leaf_nodes, max_depth, min_samples_leaf,
        l2_regularization, max_features, max_bins, n_iter_no_change, tol: passed to every
            scikit-learn model (see ``HistGradientBoostingClassifier``).
        early_stopping: score a validation split after each iteration and stop after
            ``n_iter_no_change`` without improvement. Needs ``validation_fraction > 0``.
        validation_fraction: fraction of rows held out for early stopping (grouped when
            ``fit`` gets ``groups``); 0 uses every row for training (``early_stopping=False``).
        n_threads: OpenMP threads scikit-learn may use while fitting (None: its default, all
            cores; on a busy machine 1 can be much faster). Prediction is numpy, single-threaded.
        random_state: int seed for the validation split and each model's randomness (feature
            subsampling, binning subsample); None draws one (recorded in ``random_state_``).

    Fitted attributes: ``n_features_in_``, ``trees_`` (one :class:`TreeEnsemble` per
    measurement), ``n_iter_`` (m,) boosting iterations per measurement, ``random_state_``,
    ``fit_seconds_``.
    """

    def __init__(
        self,
        measurements: Sequence[Measurement],
        learning_rate: float = 0.1,
        max_iter: int = 100,
        max_leaf_nodes: int | None = 31,
        max_depth: int | None = None,
        min_samples_leaf: int = 20,
        l2_regularization: float = 0.0,
        max_features: float = 1.0,
        max_bins: int = 255,
        early_stopping: bool = True,
        validation_fraction: float = 0.1,
        n_iter_no_change: int = 10,
        tol: float = 1e-7,
        n_threads: int | None = None,
        random_state: int | None = None,
    ) -> None:
        self.measurements = measurements
        self.learning_rate = learning_rate
        self.max_iter = max_iter
        self.max_leaf_nodes = max_leaf_nodes
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.l2_regularization = l2_regularization
        self.max_features = max_features
        self.max_bins = max_bins
        self.early_stopping = early_stopping
        self.validation_fraction = validation_fraction
        self.n_iter_no_change = n_iter_no_change
        self.tol = tol
        self.n_threads = n_threads
        self.random_state = random_state

    # ------------------------------------------------------------------ validation
    def _validate_params(self) -> tuple[Measurement, ...]:
        ms = check_measurement_names(self.measurements)
        check_real(self.learning_rate, "learning_rate", low=0.0, low_open=True)
        check_int(self.max_iter, "max_iter", minimum=1)
        if self.max_leaf_nodes is not None:
            check_int(self.max_leaf_nodes, "max_leaf_nodes", minimum=2)
        if self.max_depth is not None:
            check_int(self.max_depth, "max_depth", minimum=1)
        check_int(self.min_samples_leaf, "min_samples_leaf", minimum=1)
        check_real(self.l2_regularization, "l2_regularization", low=0.0)
        check_real(self.max_features, "max_features", low=0.0, high=1.0, low_open=True)
        bins = check_int(self.max_bins, "max_bins", minimum=2)
        if bins > 255:
            raise InvalidInputError(f"max_bins must be an integer in [2, 255], got {self.max_bins!r}")
        if not isinstance(self.early_stopping, bool | np.bool_):
            raise InvalidInputError(f"early_stopping must be True or False, got {self.early_stopping!r}")
        check_real(self.validation_fraction, "validation_fraction", low=0.0, high=1.0, high_open=True)
        if self.early_stopping and self.validation_fraction == 0:
            raise InvalidInputError("early_stopping=True needs validation_fraction > 0")
        check_int(self.n_iter_no_change, "n_iter_no_change", minimum=1)
        check_real(self.tol, "tol", low=0.0)
        if self.n_threads is not None:
            check_int(self.n_threads, "n_threads", minimum=1)
        if self.random_state is not None:
            check_int(self.random_state, "random_state", minimum=0)
        if _sklearn_layout() != NODE_LAYOUT:
            raise IncompatibleLayoutError(
                f"this scikit-learn lays out tree nodes as {_sklearn_layout()}, not the layout "
                f"{LAYOUT_CHECKED_WITH} has and this library stores; install a compatible scikit-learn"
            )
        return ms

    def _sklearn_params(self) -> dict[str, Any]:
        return {
            "learning_rate": float(self.learning_rate), "max_iter": int(self.max_iter),
            "max_leaf_nodes": None if self.max_leaf_nodes is None else int(self.max_leaf_nodes),
            "max_depth": None if self.max_depth is None else int(self.max_depth),
            "min_samples_leaf": int(self.min_samples_leaf),
            "l2_regularization": float(self.l2_regularization), "max_features": float(self.max_features),
            "max_bins": int(self.max_bins), "early_stopping": bool(self.early_stopping),
            "n_iter_no_change": int(self.n_iter_no_change), "tol": float(self.tol),
            "categorical_features": None,
        }

    def _thread_limit(self) -> Any:
        from threadpoolctl import threadpool_limits

        return threadpool_limits(limits=None if self.n_threads is None else int(self.n_threads),
                                 user_api="openmp")

    # ------------------------------------------------------------------ fit / predict
    def fit(self, X: Any, Y: Any = None, groups: Any = None) -> GradientBoostingAffordancePredictor:
        """Fit on features ``X`` (n, d) and targets ``Y`` (n, m), or on an AffordanceDataset.

        ``groups`` (n,) makes the early-stopping validation split grouped. Returns ``self``.
        """
        from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor

        t0 = time.perf_counter()
        ms = self._validate_params()
        if isinstance(X, AffordanceDataset):
            if Y is not None:
                raise InvalidInputError("fit(dataset) takes Y from the dataset; do not pass Y as well")
            if [(m.name, m.kind, m.resolved_bounds) for m in X.measurements] != \
                    [(m.name, m.kind, m.resolved_bounds) for m in ms]:
                raise MeasurementMismatchError(
                    f"dataset measurements {X.measurement_names} differ from the predictor's "
                    f"{[m.name for m in ms]} (name, kind, bounds)"
                )
            groups = X.groups if groups is None else groups
            X, Y = X.X, X.Y
        Xa = check_features(X)
        n = Xa.shape[0]
        Ya = check_targets(Y, ms, n)
        g = None
        if groups is not None:
            g = np.asarray(groups)
            if g.shape != (n,):
                raise ShapeError(f"groups must have shape ({n},), got {g.shape}")
        seed = (int(np.random.SeedSequence().generate_state(1)[0]) if self.random_state is None
                else int(self.random_state))
        seq = np.random.SeedSequence(seed)
        split_rng = np.random.default_rng(seq.spawn(1)[0])
        model_seeds = [int(s) for s in seq.generate_state(len(ms))]
        if self.early_stopping:
            tr, va = split_validation(n, float(self.validation_fraction), g, split_rng)
        else:
            tr, va = np.arange(n), np.arange(0)
        if tr.shape[0] < 2:
            raise InvalidInputError(f"need at least 2 training rows after the validation split, got {tr.shape[0]}")
        trees: list[TreeEnsemble] = []
        n_iter: list[int] = []
        for j, m in enumerate(ms):
            y_tr, y_va = Ya[tr, j], Ya[va, j]
            params = dict(self._sklearn_params(), random_state=model_seeds[j])
            if m.is_probability:
                if y_tr.sum() == 0 or (1.0 - y_tr).sum() == 0:  # one class only: a constant model
                    trees.append(TreeEnsemble.from_arrays(
                        _empty_tree_arrays(), "", -math.inf if y_tr.sum() == 0 else math.inf))
                    n_iter.append(0)
                    continue
                rows, labels, weights = _positive_and_negative(y_tr)
                model = HistGradientBoostingClassifier(**params)
                fit_kw: dict[str, Any] = {}
                if self.early_stopping:
                    vrows, vlabels, vweights = _positive_and_negative(y_va)
                    fit_kw = {"X_val": Xa[va][vrows], "y_val": vlabels}
                    if vweights is not None or weights is not None:  # both weighted or neither
                        fit_kw["sample_weight_val"] = np.ones(vrows.shape[0]) if vweights is None else vweights
                with self._thread_limit():
                    model.fit(Xa[tr][rows], labels, sample_weight=weights, **fit_kw)
            else:
                model = HistGradientBoostingRegressor(**params)
                fit_kw = {"X_val": Xa[va], "y_val": y_va} if self.early_stopping else {}
                with self._thread_limit():
                    model.fit(Xa[tr], y_tr, **fit_kw)
            trees.append(TreeEnsemble.from_sklearn(model))
            n_iter.append(int(model.n_iter_))
        self.trees_ = trees
        self.measurements_ = ms
        self.n_iter_ = np.asarray(n_iter, dtype=np.int64)
        self.n_features_in_ = int(Xa.shape[1])
        self.random_state_ = seed
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "trees_")

    def _check_fitted(self) -> None:
        if not hasattr(self, "trees_"):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet; call fit(X, Y) before predict")

    def _fitted_measurements(self) -> tuple[Measurement, ...]:
        """The measurements, checked to be those fitted (name, kind, bounds); NotFittedError if
        a ``set_params`` changed them since (each model would be read under the wrong name)."""
        self._check_fitted()
        ms = check_measurement_names(self.measurements)
        fitted = self.measurements_
        if ms != fitted and [_key(m) for m in ms] != [_key(m) for m in fitted]:
            raise NotFittedError(
                f"this {type(self).__name__} was fitted for measurements {[_key(m) for m in fitted]} "
                f"but its measurements are now {[_key(m) for m in ms]} (changed by set_params?); call fit again"
            )
        return ms

    def predict(self, X: Any) -> np.ndarray:
        """Predicted consequences ``(n, m)`` float64: probabilities for probability measurements,
        values (clipped to the bounds) for value measurements."""
        ms = self._fitted_measurements()
        Xa = check_features(X, self.n_features_in_)
        out = np.empty((Xa.shape[0], len(ms)))
        for j, (m, trees) in enumerate(zip(ms, self.trees_, strict=True)):
            z = trees.raw_predict(Xa)
            if m.is_probability:
                out[:, j] = expit(z)
            else:
                lo, hi = m.resolved_bounds
                out[:, j] = np.clip(z, lo, hi)
        return out

    def truncated(self, n_iter: int) -> GradientBoostingAffordancePredictor:
        """A copy that uses only the first ``n_iter`` boosting iterations of every measurement:
        with ``early_stopping=False`` and ``max_features=1.0`` it predicts exactly as a fit with
        ``max_iter=n_iter`` (one fit serves a whole grid of lengths).

        Raises InvalidInputError when ``n_iter`` exceeds the iterations fitted (the longest
        measurement's ``n_iter_``): such a copy would not be the longer model it names."""
        self._check_fitted()
        n_iter = check_int(n_iter, "n_iter", minimum=1)
        fitted = int(self.n_iter_.max()) if self.n_iter_.size else 0
        if fitted and n_iter > fitted:
            raise InvalidInputError(
                f"truncated({n_iter}): the model has only {fitted} boosting iterations "
                f"(n_iter_ = {[int(i) for i in self.n_iter_]}); refit with max_iter >= {n_iter} for a longer one"
            )
        out = copy.copy(self)
        out.trees_ = [t.first(n_iter) for t in self.trees_]
        out.n_iter_ = np.minimum(self.n_iter_, n_iter)
        out.max_iter = min(int(self.max_iter), n_iter)
        return out

    # ------------------------------------------------------------------ persistence
    def _params_json(self) -> dict[str, Any]:
        params = {k: v.item() if isinstance(v, np.generic) else v for k, v in self.get_params(deep=False).items()}
        ms = self._fitted_measurements() if hasattr(self, "trees_") else check_measurement_names(self.measurements)
        params["measurements"] = measurements_to_json(ms)
        return params

    def _fitted_json(self) -> dict[str, Any]:
        return {"n_features_in": self.n_features_in_, "random_state_used": self.random_state_,
                "n_iter": [int(i) for i in self.n_iter_]}

    def _state_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        self._check_fitted()
        arrays: dict[str, np.ndarray] = {
            f"{prefix}baseline": np.array([t.baseline for t in self.trees_], dtype=np.float64)}
        for j, t in enumerate(self.trees_):
            arrays.update(t.to_arrays(f"{prefix}m{j}."))
        return arrays

    @staticmethod
    def _layout_json() -> dict[str, Any]:
        """The manifest entries that name the stored node layout (top level of an archive)."""
        return {"node_layout": [list(f) for f in NODE_LAYOUT], "layout_checked_with": LAYOUT_CHECKED_WITH}

    @staticmethod
    def _check_layout(manifest: dict[str, Any], where: str) -> None:
        layout = manifest.get("node_layout")
        if not isinstance(layout, list) or [tuple(f) if isinstance(f, list) else f for f in layout] != list(NODE_LAYOUT):
            raise IncompatibleLayoutError(
                f"{where} stores trees in node layout {layout!r} (written with "
                f"{manifest.get('layout_checked_with')!r}); this library reads {[list(f) for f in NODE_LAYOUT]} "
                f"({LAYOUT_CHECKED_WITH})"
            )
        if not isinstance(manifest.get("layout_checked_with"), str):
            raise DatasetIntegrityError(f"{where}: manifest entry 'layout_checked_with' must be a string")

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted predictor to one pickle-free archive at ``path`` (atomic)."""
        self._check_fitted()
        manifest = {
            "format": BOOSTING_FORMAT, "format_version": BOOSTING_FORMAT_VERSION,
            "class": type(self).__name__, "params": self._params_json(), **self._layout_json(),
            "fitted": self._fitted_json(),
        }
        return write_archive(path, manifest, self._state_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GradientBoostingAffordancePredictor:
        """Read a predictor written by :meth:`save`, verifying checksums, layout and trees.

        Raises:
            IncompatibleLayoutError: the archive stores trees in another node layout.
            DatasetIntegrityError: any damage or inconsistency.
        """
        manifest, arrays = read_archive(path, expected_format=BOOSTING_FORMAT,
                                        supported_versions=[BOOSTING_FORMAT_VERSION])
        where = repr(str(path))
        cls._check_layout(manifest, where)
        if manifest.get("class") != cls.__name__:
            raise DatasetIntegrityError(
                f"{where}: the manifest's class is {manifest.get('class')!r}, expected {cls.__name__!r} "
                f"(the class of format {BOOSTING_FORMAT!r})"
            )
        try:
            return cls._from_parts(manifest.get("params"), manifest.get("fitted"), arrays, "", where)
        except (KeyError, TypeError, InvalidInputError, MeasurementMismatchError) as exc:
            raise DatasetIntegrityError(f"{where}: contents are inconsistent: {exc}") from None

    @classmethod
    def _from_params_json(cls, params: Any) -> GradientBoostingAffordancePredictor:
        """An unfitted estimator from :meth:`_params_json`'s output (validated)."""
        p = dict(json_dict(params, "params"))
        if sorted(p) != sorted(cls._get_param_names()):
            raise InvalidInputError(f"params must name exactly {cls._get_param_names()}, got {sorted(p)}")
        p["measurements"] = list(measurements_from_json(p["measurements"]))
        for name in ("learning_rate", "l2_regularization", "max_features", "validation_fraction", "tol"):
            if isinstance(p[name], bool) or not isinstance(p[name], int | float):
                raise InvalidInputError(f"params.{name} must be a number, got {p[name]!r}")
        est = cls(**p)
        est._validate_params()
        return est

    @classmethod
    def _from_parts(cls, params: Any, fitted: Any, arrays: dict[str, np.ndarray], prefix: str,
                    where: str) -> GradientBoostingAffordancePredictor:
        """A fitted estimator from its manifest entries and the arrays under ``prefix``;
        InvalidInputError for anything malformed or inconsistent."""
        est = cls._from_params_json(params)
        ms = check_measurement_names(est.measurements)
        fitted = json_dict(fitted, "fitted")
        n_features = json_int(fitted.get("n_features_in"), "fitted.n_features_in", minimum=1)
        n_iter = [json_int(i, "fitted.n_iter[]", minimum=0) for i in json_list(fitted.get("n_iter"), "fitted.n_iter")]
        if len(n_iter) != len(ms):
            raise InvalidInputError(f"fitted.n_iter lists {len(n_iter)} measurements, the params {len(ms)}")
        own = {k.removeprefix(prefix): v for k, v in arrays.items() if k.startswith(prefix)}
        baseline = own.get("baseline")
        if baseline is None or baseline.dtype != np.float64 or baseline.shape != (len(ms),):
            raise InvalidInputError(f"{prefix}baseline must be float64 of shape ({len(ms)},)")
        known = {"baseline"} | {f"m{j}.{s}" for j in range(len(ms))
                                for s in ["tree_offsets", *(f"nodes.{f}" for f, _ in NODE_LAYOUT)]}
        stray = sorted(f"{prefix}{k}" for k in set(own) - known)
        if stray:
            raise InvalidInputError(f"unexpected arrays {stray}")
        trees = []
        for j, m in enumerate(ms):
            t = TreeEnsemble.from_arrays(own, f"m{j}.", float(baseline[j]))
            t.validate(n_features)
            if not math.isfinite(t.baseline) and not m.is_probability:
                raise InvalidInputError(f"value measurement {m.name!r} has an infinite baseline")
            if t.n_trees != n_iter[j]:
                raise InvalidInputError(f"measurement {m.name!r} has {t.n_trees} trees but fitted.n_iter "
                                        f"says {n_iter[j]}")
            if n_iter[j] > int(est.max_iter):
                raise InvalidInputError(f"measurement {m.name!r} has {n_iter[j]} iterations, more than "
                                        f"params.max_iter = {est.max_iter}")
            trees.append(t)
        est.trees_ = trees
        est.measurements_ = ms
        est.n_iter_ = np.asarray(n_iter, dtype=np.int64)
        est.n_features_in_ = n_features
        est.random_state_ = json_int(fitted.get("random_state_used"), "fitted.random_state_used", minimum=0)
        return est


def _empty_tree_arrays() -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {f"nodes.{name}": np.zeros(0, np.dtype(d)) for name, d in NODE_LAYOUT}
    arrays["tree_offsets"] = np.zeros(1, dtype=np.int64)
    return arrays

