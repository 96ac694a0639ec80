"""Distance metrics d for intent satisfaction, ``d(Y+, y_hat) <= epsilon`` (paper, Definition 2).

Four metrics, each a frozen pydantic model (so it can be written in an experiment's config):

- :class:`SetDistance` (default): distance from the point prediction to the desired set Y+.
  With epsilon = 0 it accepts exactly the predictions inside Y+, i.e. the paper's strategies.
- :class:`ViolationProbability`: the probability that the consequence falls outside Y+, from a
  predictor's samples (and optionally treating probability measurements as Bernoulli outcomes).
- :class:`TotalVariation` and :class:`Wasserstein1`: distances between the predicted
  distribution of a measurement and a target distribution
  (:class:`~affordance.intents.distribution.MatchesDistribution`), or, for a set intent
  (any AllOf/AnyOf tree of set leaves), the exact distance from the predicted joint
  distribution P to the closest distribution Q supported inside Y+:

      TV(P, Y+) = min_{Q(Y+) = 1} TV(P, Q) = P(Y not in Y+)
      W1(P, Y+) = min_{Q(Y+) = 1} W1(P, Q) = E_P[ d(Y, Y+) ]

  (any Q on Y+ must receive the mass P puts outside Y+, and every coupling moves y at least
  d(y, Y+); moving each sample to its nearest point of Y+ attains both). With samples, P is
  the empirical distribution: TV is the fraction of samples outside the joint set, W1 the mean
  distance of the samples to the set, d being :class:`SetDistance`'s (``norm="max"``: the
  largest per-measurement shortfall; ``"euclidean"``), in the measurements' units.

``metric.distance(intent, Y, measurements)`` returns ``(n,)`` floats >= 0. A metric whose
``uses_samples`` is True wants the ``(k, n, m)`` output of ``predict_samples`` (an ``(n, m)``
array is read as k = 1); the others want ``(n, m)`` point predictions.
"""

from __future__ import annotations

import itertools
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from affordance.errors import InvalidIntentError, NonFiniteError, ShapeError
from affordance.intents.base import (
    Box,
    Intent,
    boxes_contain,
    init_checked,
    set_default_metric,
    validate_points,
)
from affordance.intents.compose import AllOf, AnyOf
from affordance.intents.distribution import MatchesDistribution
from affordance.measurements import Measurement, measurement_index

__all__ = [
    "MAX_BERNOULLI_MEASUREMENTS",
    "Metric",
    "SetDistance",
    "TotalVariation",
    "ViolationProbability",
    "Wasserstein1",
    "validate_points",
    "validate_samples",
]

MAX_BERNOULLI_MEASUREMENTS = 12
"""ViolationProbability(bernoulli=True) enumerates 2^q outcomes of q probability measurements."""


def validate_samples(Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
    """``Y`` as a finite ``(k, n, m)`` array; an ``(n, m)`` array becomes ``(1, n, m)``."""
    arr = np.asarray(Y, dtype=float)
    m = len(measurements)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[2] != m or arr.shape[0] < 1:
        raise ShapeError(
            f"expected samples of shape (k, n, {m}) (k >= 1) or predictions (n, {m}) for "
            f"measurements {[x.name for x in measurements]}, got shape {np.shape(Y)}"
        )
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"samples hold {int(np.sum(~np.isfinite(arr)))} NaN/inf values")
    return arr


def _interval_distance(y: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """dist(y, [lo, hi]) = max(lo - y, 0, y - hi), elementwise; lo/hi may be -inf/inf."""
    return np.maximum(np.maximum(lo - y, 0.0), y - hi)


class Metric(BaseModel, ABC):
    """A distance d between an intent's desired outcome and a predicted consequence."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sample_input: ClassVar[bool] = True
    """True if ``distance`` reads ``(k, n, m)`` samples (and ``(n, m)`` as k = 1)."""

    def __init__(self, **data: Any) -> None:
        init_checked(self, data)

    @property
    @abstractmethod
    def uses_samples(self) -> bool:
        """True if the metric wants ``predict_samples`` output ``(k, n, m)``."""

    def distance(
        self, intent: Intent, Y: np.ndarray, measurements: Sequence[Measurement]
    ) -> np.ndarray:
        """``d`` for each of the n predictions: ``(n,)`` floats >= 0.

        Raises:
            ShapeError, NonFiniteError: ``Y`` has the wrong shape or holds NaN/inf.
            UnknownMeasurementError, InvalidIntentError: the intent does not fit the measurements,
                or this metric cannot measure this kind of intent.
        """
        ms = intent._bind(measurements)
        arr = validate_samples(Y, ms) if self.sample_input else validate_points(Y, ms)
        return self._distance(intent, arr, ms)

    @abstractmethod
    def _distance(
        self, intent: Intent, Y: np.ndarray, measurements: Sequence[Measurement]
    ) -> np.ndarray: ...


class SetDistance(Metric):
    r"""Distance from the point prediction to the desired set (0 inside it).

    With Y+ a union of axis-aligned boxes B = prod_j [lo_j, hi_j],

        d(Y+, y) = min_B || ( dist(y_j, [lo_j, hi_j]) / s_j )_j ||,
        dist(y, [lo, hi]) = max(lo - y, 0, y - hi),

    where j runs over the measurements B constrains and s_j is ``scale[name_j]`` (default 1).
    ``norm="max"`` (default) takes the largest per-measurement shortfall: for ``AllOf`` this is the
    max over its components' distances, for ``AnyOf`` the min, and ``epsilon`` then reads "no
    measurement may miss its bound by more than epsilon (in its unit / scale)".
    ``norm="euclidean"`` is the Euclidean distance to Y+ (exact for boxes: the nearest point of a
    box is the per-axis clip). Both are exactly 0 on the closed set Y+, so with epsilon = 0 they
    accept the same points: the paper's strategies I-IV with their inclusive comparisons.
    """

    sample_input: ClassVar[bool] = False
    kind: Literal["set_distance"] = "set_distance"
    norm: Literal["max", "euclidean"] = "max"
    scale: dict[str, float] | None = None

    @model_validator(mode="after")
    def _check_scale(self) -> SetDistance:
        for name, s in (self.scale or {}).items():
            if not (math.isfinite(s) and s > 0.0):
                raise ValueError(f"scale[{name!r}] must be finite and > 0, got {s!r}")
        return self

    def __hash__(self) -> int:  # scale is a dict: hash its sorted items
        return hash((type(self), self.norm, tuple(sorted((self.scale or {}).items()))))

    @property
    def uses_samples(self) -> bool:
        return False

    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
        scale = dict(self.scale or {})
        for name in scale:
            measurement_index(measurements, name)
        best = np.full(Y.shape[0], np.inf)  # (n,)
        for box in intent.boxes():
            per_axis = [
                _interval_distance(Y[:, measurement_index(measurements, name)], lo, hi) / scale.get(name, 1.0)
                for name, (lo, hi) in box.items()
            ]
            if not per_axis:
                return np.zeros(Y.shape[0])
            stacked = np.stack(per_axis)  # (axes, n)
            d = stacked.max(axis=0)  # (n,)
            if self.norm == "euclidean":
                # scaled by the largest axis so tiny distances do not underflow to 0 when squared
                # (d = 0 must mean "inside Y+" exactly)
                safe = np.where(d > 0, d, 1.0)
                d = np.where(d > 0, safe * np.sqrt(np.sum((stacked / safe) ** 2, axis=0)), 0.0)
            best = np.minimum(best, d)
        return best


set_default_metric(SetDistance)


class CompiledSetDistance:
    """``SetDistance(norm="max")``'s distance to one intent's boxes, precompiled: the hot path
    of :class:`~affordance.filters.IntentFilter` (see :func:`compile_set_distance`).
    Calling it on checked ``(n, m)`` float64 points returns the same ``(n,)`` floats as
    ``metric.distance(intent, Y, measurements)``, bit for bit.

    Each box is a list of terms ``(column, low, high, scale)``, ``low`` None for ``-inf`` and
    ``high`` None for ``inf``, and a term's distance is the general path's
    ``max(max(low - y, 0), y - high) / scale`` with the operations that cannot change it left
    out: ``max(x, y - inf)`` is ``x``, ``max(max(-inf - y, 0), y - high)`` is ``max(y - high,
    0)``, ``x / 1.0`` is ``x``. Why bit for bit: with no bound equal to 0.0 or -0.0 (such intents
    are not compiled) no difference ``low - y`` or ``y - high`` of finite ``y`` is -0.0, so every
    term is a finite float >= +0.0 that is not -0.0, and the max over a box's terms and the min
    over boxes are exact whatever their order (with signed zeros they would not be:
    ``np.maximum(0.0, -0.0)`` is -0.0).
    """

    __slots__ = ("boxes",)

    def __init__(self, boxes: list[list[tuple[int, float | None, float | None, float | None]]]) -> None:
        self.boxes = boxes

    def __call__(self, Y: np.ndarray) -> np.ndarray:
        best: np.ndarray | None = None
        for terms in self.boxes:
            d: np.ndarray | None = None
            for j, lo, hi, s in terms:
                y = Y[:, j]  # (n,) a view
                if lo is not None:
                    t = lo - y
                    np.maximum(t, 0.0, out=t)
                    if hi is not None:
                        np.maximum(t, y - hi, out=t)
                else:
                    t = y - hi  # a term has at least one finite bound
                    np.maximum(t, 0.0, out=t)
                if s is not None:
                    t /= s
                d = t if d is None else np.maximum(d, t, out=d)  # the largest shortfall
            assert d is not None  # every compiled box constrains a measurement
            best = d if best is None else np.minimum(best, d, out=best)  # the nearest box
        assert best is not None
        return best


def compile_set_distance(
    intent: Intent, metric: Metric, measurements: Sequence[Measurement]
) -> CompiledSetDistance | None:
    """The precompiled distance of ``intent`` under ``metric`` (:class:`CompiledSetDistance`), or
    None where only the general path gives the answer: a metric other than the library's own
    ``SetDistance(norm="max")``, an intent that is not an AllOf/AnyOf tree of the library's
    AtLeast/AtMost/Within (a user's subclass may override anything), a bound of 0.0, an
    interval open on both sides, or any
    check of the general path failing (it then raises its error on every call, as before)."""
    from affordance.intents.sets import AtLeast, AtMost, Within

    def library_set(node: Intent) -> bool:
        if type(node) in (AllOf, AnyOf):
            return all(library_set(c) for c in node.intents)  # type: ignore[attr-defined]
        return type(node) in (AtLeast, AtMost, Within)

    if type(metric) is not SetDistance or metric.norm != "max" or not library_set(intent):
        return None
    try:
        ms = intent._bind(measurements)
        scale = dict(metric.scale or {})
        for name in scale:
            measurement_index(ms, name)
        boxes = intent.boxes()
    except Exception:  # the general path raises it, with its own message, on each call
        return None
    if not boxes or any(not box for box in boxes):
        return None
    if any(v == 0.0 or lo_hi == (-math.inf, math.inf) for box in boxes for lo_hi in box.values() for v in lo_hi):
        return None  # a zero bound can make a distance -0.0, whose sign depends on the reduction order
    compiled = []
    for box in boxes:
        terms: list[tuple[int, float | None, float | None, float | None]] = []
        for name, (lo, hi) in box.items():
            s = float(scale.get(name, 1.0))
            terms.append((measurement_index(ms, name), None if lo == -math.inf else lo,
                          None if hi == math.inf else hi, None if s == 1.0 else s))
        compiled.append(terms)
    return CompiledSetDistance(compiled)


class ViolationProbability(Metric):
    r"""Probability that the consequence lands outside Y+.

    From k samples y^(1..k) of the prediction (``predict_samples``),

        d(Y+, y) = 1 - (1/k) sum_i P(Z^(i) in Y+),

    where, with ``bernoulli=False``, Z^(i) = y^(i) (so P is 0 or 1: the fraction of samples
    outside Y+); with ``bernoulli=True`` every probability measurement j the intent names is an
    independent Bernoulli outcome Z_j ~ Bern(y_j^(i)) (value measurements stay y_j^(i)), and
    P(Z in Y+) = sum_{z in {0,1}^q} prod_j y_j^{z_j} (1 - y_j)^{1 - z_j} 1[z in Y+].
    Satisfied when P(violation) <= epsilon. With ``samples=False`` (filters call ``predict``)
    the point prediction is the single sample; e.g. ``AtLeast("success", t)`` with
    ``bernoulli=True`` gives d = 1 - p_success.
    """

    kind: Literal["violation_probability"] = "violation_probability"
    bernoulli: bool = False
    samples: bool = True

    @property
    def uses_samples(self) -> bool:
        return self.samples

    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
        k, n, m = Y.shape
        flat = Y.reshape(k * n, m)  # (k n, m)
        boxes: tuple[Box, ...] = intent.boxes()
        cols = (
            [measurement_index(measurements, nm) for nm in intent.measurement_names
             if measurements[measurement_index(measurements, nm)].kind == "probability"]
            if self.bernoulli
            else []
        )
        if len(cols) > MAX_BERNOULLI_MEASUREMENTS:
            raise InvalidIntentError(
                f"ViolationProbability(bernoulli=True) supports at most "
                f"{MAX_BERNOULLI_MEASUREMENTS} probability measurements, the intent names {len(cols)}"
            )
        if not cols:
            p_in = boxes_contain(boxes, flat, measurements).astype(float)  # (k n,)
        else:
            p = np.clip(flat[:, cols], 0.0, 1.0)  # (k n, q)
            p_in = np.zeros(k * n)
            for z in itertools.product((0.0, 1.0), repeat=len(cols)):
                zs = np.asarray(z)  # (q,)
                weight = np.prod(np.where(zs == 1.0, p, 1.0 - p), axis=1)  # (k n,)
                outcome = flat.copy()
                outcome[:, cols] = zs
                p_in += weight * boxes_contain(boxes, outcome, measurements)
        return np.clip(1.0 - p_in.reshape(k, n).mean(axis=0), 0.0, 1.0)


def _names_distribution(intent: Intent) -> bool:
    """Whether ``intent`` is, or has among its components, a ``MatchesDistribution``."""
    if isinstance(intent, MatchesDistribution):
        return True
    if isinstance(intent, AllOf | AnyOf):
        return any(_names_distribution(c) for c in intent.intents)
    return False


def _set_boxes(intent: Intent) -> tuple[Box, ...] | None:
    """Y+ as boxes for a set intent; None when the intent names a target distribution."""
    return None if _names_distribution(intent) else intent.boxes()


def _combine_leaves(intent: Intent, leaf: Callable[[Intent], np.ndarray]) -> np.ndarray:
    """Evaluate ``leaf`` on each component that is a target distribution or a set of boxes;
    AllOf -> max, AnyOf -> min."""
    if isinstance(intent, AllOf | AnyOf):
        parts = np.stack([_combine_leaves(c, leaf) for c in intent.intents])  # (r, n)
        return parts.max(axis=0) if isinstance(intent, AllOf) else parts.min(axis=0)
    if isinstance(intent, MatchesDistribution) or intent.has_boxes:
        return leaf(intent)
    raise InvalidIntentError(
        f"distribution metrics measure AllOf/AnyOf trees of target distributions and sets of "
        f"boxes, got {type(intent).__name__}"
    )


def _bernoulli_gap(col: np.ndarray, q: float) -> np.ndarray:
    """|p_bar - q| with p_bar the mean predicted probability over samples: TV = W1 for Bernoullis."""
    return np.abs(np.clip(col, 0.0, 1.0).mean(axis=0) - q)


class TotalVariation(Metric):
    r"""Total-variation distance of one measurement's predicted distribution to a target.

    Per ``MatchesDistribution`` leaf on measurement j, with the k samples of row n as the
    predicted empirical distribution P and the target Q:

    - Bernoulli target q: TV = |p_bar - q|, p_bar the mean predicted probability (the predicted
      outcome is Bern(p_bar), a mixture of Bernoullis being a Bernoulli);
    - discrete target: both are binned on shared edges, ``bins`` equal bins over the
      measurement's bounds when finite, else over the range of that row's samples and the
      target, and TV = 1/2 sum_b |P(b) - Q(b)|.

    For a set intent (AtLeast/AtMost/Within and any AllOf/AnyOf tree of them), TV to the
    closest distribution supported in Y+ is exactly the predicted mass outside the joint set:
    the fraction of the k samples outside Y+ (see the module docstring). A tree that mixes
    ``MatchesDistribution`` leaves with set leaves has no joint target; there ``AllOf`` takes
    the max over its components' distances and ``AnyOf`` the min (each component on its own
    measurement's marginal).
    """

    kind: Literal["total_variation"] = "total_variation"
    bins: int = Field(default=10, ge=1)
    samples: bool = True

    @property
    def uses_samples(self) -> bool:
        return self.samples

    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
        boxes = _set_boxes(intent)
        if boxes is not None:
            k, n, m = Y.shape
            inside = boxes_contain(boxes, Y.reshape(k * n, m), measurements).reshape(k, n)
            return (~inside).mean(axis=0)  # (n,) the mass outside Y+

        def leaf_tv(leaf: Intent) -> np.ndarray:
            if not isinstance(leaf, MatchesDistribution):  # a set: its mass outside
                k, n, m = Y.shape
                inside = boxes_contain(leaf.boxes(), Y.reshape(k * n, m), measurements)
                return (~inside.reshape(k, n)).mean(axis=0)
            j = measurement_index(measurements, leaf.measurement)
            col = Y[:, :, j]  # (k, n)
            if leaf.bernoulli is not None:
                return _bernoulli_gap(col, leaf.bernoulli)
            values, probs = leaf.target()
            return _binned_tv(col, values, probs, measurements[j].resolved_bounds, self.bins)

        return _combine_leaves(intent, leaf_tv)


def _binned_tv(
    col: np.ndarray, values: np.ndarray, probs: np.ndarray, bounds: tuple[float, float], bins: int
) -> np.ndarray:
    """TV between each row's empirical samples ``col`` (k, n) and a discrete target on shared bins."""
    k, n = col.shape
    if math.isfinite(bounds[0]) and math.isfinite(bounds[1]):
        lo = np.full(n, bounds[0])
        hi = np.full(n, bounds[1])
    else:
        lo = np.minimum(col.min(axis=0), values.min())  # (n,)
        hi = np.maximum(col.max(axis=0), values.max())  # (n,)
    width = hi - lo
    safe = np.where(width > 0.0, width, 1.0)

    def index(x: np.ndarray) -> np.ndarray:  # x (..., n) -> bin index in [0, bins)
        return np.clip(np.floor((x - lo) / safe * bins), 0, bins - 1).astype(int)

    rows = np.arange(n)
    pred = np.zeros((n, bins))
    np.add.at(pred, (np.broadcast_to(rows, (k, n)), index(col)), 1.0 / k)
    target = np.zeros((n, bins))
    tv_idx = index(np.broadcast_to(values[:, None], (values.size, n)))  # (T, n)
    np.add.at(target, (np.broadcast_to(rows, tv_idx.shape), tv_idx), np.broadcast_to(probs[:, None], tv_idx.shape))
    return 0.5 * np.abs(pred - target).sum(axis=1)


class Wasserstein1(Metric):
    r"""1-Wasserstein (earth mover's) distance of one measurement's prediction to a target.

    In one dimension W1(P, Q) = integral |F_P(x) - F_Q(x)| dx. With P the empirical distribution
    of row n's k samples and Q the discrete target (points x_t, probabilities w_t), both CDFs are
    step functions; sorting the merged support x_(1) <= ... <= x_(L),

        W1 = sum_i |F_P(x_(i)) - F_Q(x_(i))| (x_(i+1) - x_(i)),

    which is exact. A Bernoulli target q gives |p_bar - q| (as for TV).

    For a set intent (AtLeast/AtMost/Within and any AllOf/AnyOf tree of them), W1 to the
    closest distribution supported in Y+ is exactly the mean distance of the samples to the
    joint set, (1/k) sum_i d(y^(i), Y+), with d the :class:`SetDistance` of the same ``norm``
    (``"max"``: the largest per-measurement shortfall, i.e. the ground metric is L-infinity;
    ``"euclidean"``: L2), in the measurements' own units. For one interval this is
    (1/k) sum_i dist(y^(i), [lo, hi]) under either norm. A tree that mixes
    ``MatchesDistribution`` leaves with set leaves takes, for ``AllOf``, the max over its
    components' distances and, for ``AnyOf``, the min.
    """

    kind: Literal["wasserstein1"] = "wasserstein1"
    samples: bool = True
    norm: Literal["max", "euclidean"] = "max"

    @property
    def uses_samples(self) -> bool:
        return self.samples

    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Sequence[Measurement]) -> np.ndarray:
        if _set_boxes(intent) is not None:
            k, n, m = Y.shape
            d = SetDistance(norm=self.norm)._distance(intent, Y.reshape(k * n, m), measurements)
            return d.reshape(k, n).mean(axis=0)  # (n,) mean distance of the samples to Y+

        def leaf_w1(leaf: Intent) -> np.ndarray:
            if not isinstance(leaf, MatchesDistribution):  # a set: the samples' mean distance
                k, n, m = Y.shape
                d = SetDistance(norm=self.norm)._distance(leaf, Y.reshape(k * n, m), measurements)
                return d.reshape(k, n).mean(axis=0)
            col = Y[:, :, measurement_index(measurements, leaf.measurement)]  # (k, n)
            if leaf.bernoulli is not None:
                return _bernoulli_gap(col, leaf.bernoulli)
            values, probs = leaf.target()
            return empirical_w1(col, values, probs)

        return _combine_leaves(intent, leaf_w1)


def empirical_w1(col: np.ndarray, values: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """Exact W1 between each row's k samples ``col`` (k, n) and the target (values, probs) (T,)."""
    k, n = col.shape
    t = values.size
    x = np.concatenate([col.T, np.broadcast_to(values, (n, t))], axis=1)  # (n, k + T)
    mass_p = np.concatenate([np.full((n, k), 1.0 / k), np.zeros((n, t))], axis=1)
    mass_q = np.concatenate([np.zeros((n, k)), np.broadcast_to(probs, (n, t))], axis=1)
    order = np.argsort(x, axis=1, kind="stable")
    xs = np.take_along_axis(x, order, axis=1)
    gap = np.abs(
        np.cumsum(np.take_along_axis(mass_p, order, axis=1), axis=1)
        - np.cumsum(np.take_along_axis(mass_q, order, axis=1), axis=1)
    )  # (n, k + T)
    return np.sum(gap[:, :-1] * np.diff(xs, axis=1), axis=1)


def metric_from_dict(data: Mapping[str, object]) -> Metric:
    """Restore a metric from ``metric.model_dump()`` by its ``kind`` tag."""
    kinds: dict[str, type[Metric]] = {
        "set_distance": SetDistance,
        "violation_probability": ViolationProbability,
        "total_variation": TotalVariation,
        "wasserstein1": Wasserstein1,
    }
    kind = data.get("kind")
    if kind not in kinds:
        raise InvalidIntentError(f"unknown metric kind {kind!r}; known kinds: {sorted(kinds)}")
    return kinds[str(kind)](**{k: v for k, v in data.items() if k != "kind"})
