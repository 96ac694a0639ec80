"""Choosing among candidates with a filter: first accepted, best ranked, Pareto front.

- :func:`first_accepted` is the paper's protocol: draw TAGs one after another and act on the
  first one the filter accepts; the discarded ones are counted (the "discarded grasps %" of
  the paper's tables is ``n_discarded / n_drawn`` summed over episodes).
- :func:`best_ranked` ranks a batch by the filter's score or by one predicted measurement.
- :func:`pareto_front` keeps the predictions no other prediction dominates.

These are the building blocks of the decision rules of :mod:`affordance.selection`, which use
the same first-accepted, ranking-key and dominance helpers below over many states at once.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from affordance.errors import InvalidInputError, ShapeError
from affordance.filters.base import Filter, validate_features
from affordance.filters.intent_filter import IntentFilter
from affordance.measurements import Measurement, measurement_index

__all__ = ["Selection", "Sense", "best_ranked", "first_accepted", "first_true", "measurement_key", "nondominated",
           "pareto_front"]

Sense = Literal["max", "min"]
_ARRAY_BATCH = 1024


@dataclass(frozen=True)
class Selection:
    """Outcome of :func:`first_accepted`.

    Attributes:
        index: position of the accepted candidate in the stream, or None if none was accepted.
        candidate: its feature row ``(d,)``, or None.
        n_drawn: candidates drawn up to and including the accepted one (all, if none was).
    """

    index: int | None
    candidate: np.ndarray | None
    n_drawn: int

    @property
    def accepted(self) -> bool:
        return self.index is not None

    @property
    def n_discarded(self) -> int:
        """Candidates drawn and rejected before the accepted one (or all drawn, if none was)."""
        return self.n_drawn - (1 if self.accepted else 0)


def _positive_int(name: str, value: int | None) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InvalidInputError(f"{name} must be a positive integer or None, got {value!r}")
    return int(value)


def first_true(mask: np.ndarray) -> np.ndarray:
    """Position of the first True along the last axis of ``mask`` (..., n), -1 where none is."""
    mask = np.asarray(mask, dtype=bool)
    if mask.shape[-1] == 0:
        return np.full(mask.shape[:-1], -1, dtype=np.int64)
    return np.where(mask.any(axis=-1), np.argmax(mask, axis=-1), -1).astype(np.int64)


def measurement_key(Y: np.ndarray, measurements: Sequence[Measurement], by: str, sense: Sense | None) -> np.ndarray:
    """``(n,)`` ranking key of predictions ``Y`` (n, m) by measurement ``by``: smaller is better
    (``-y`` for ``sense="max"``, ``y`` for ``"min"``)."""
    if sense not in ("max", "min"):
        raise InvalidInputError(f"ranking by {by!r} needs sense='max' or 'min', got {sense!r}")
    j = measurement_index(measurements, by)
    return -Y[:, j] if sense == "max" else Y[:, j]


def _mask(flt: Filter, X: np.ndarray) -> np.ndarray:
    mask = np.asarray(flt.accept(X))
    if mask.shape != (X.shape[0],) or mask.dtype != bool:
        raise ShapeError(
            f"{type(flt).__name__}.accept returned {mask.dtype} of shape {mask.shape}, "
            f"expected bool of shape ({X.shape[0]},)"
        )
    return mask


def first_accepted(
    flt: Filter,
    candidates: np.ndarray | Iterable[np.ndarray],
    *,
    max_draws: int | None = None,
    batch_size: int | None = None,
) -> Selection:
    """Rejection sampling: draw candidates in order until the filter accepts one.

    Args:
        flt: any :class:`~affordance.filters.base.Filter`.
        candidates: an ``(N, d)`` array (rows drawn in order) or an iterable yielding ``(d,)``
            rows (for example a generator that samples TAGs on demand).
        max_draws: stop after this many candidates (None: until the stream ends).
        batch_size: candidates evaluated per ``accept`` call. Defaults to 1 for an iterable
            (nothing is drawn past the accepted one) and 1024 for an array. With an iterable a
            larger batch may pull up to ``batch_size - 1`` candidates past the accepted one from
            the iterator; they are not counted in ``n_drawn``.

    Returns:
        A :class:`Selection`; ``accepted`` is False when no candidate passed.
    """
    if not isinstance(flt, Filter):
        raise InvalidInputError(f"expected a Filter with accept(X), got {type(flt).__name__}")
    limit = _positive_int("max_draws", max_draws)
    batch = _positive_int("batch_size", batch_size)
    if isinstance(candidates, np.ndarray):
        X = validate_features(candidates)
        if limit is not None:
            X = X[:limit]
        step = batch or _ARRAY_BATCH
        for start in range(0, X.shape[0], step):
            hit = int(first_true(_mask(flt, X[start : start + step])))
            if hit >= 0:
                i = start + hit
                return Selection(index=i, candidate=X[i].copy(), n_drawn=i + 1)
        return Selection(index=None, candidate=None, n_drawn=X.shape[0])
    step = batch or 1
    drawn = 0
    it = iter(candidates)
    while limit is None or drawn < limit:
        want = step if limit is None else min(step, limit - drawn)
        rows = []
        for row in it:
            rows.append(np.asarray(row, dtype=float))
            if len(rows) == want:
                break
        if not rows:
            break
        if any(r.ndim != 1 or r.shape != rows[0].shape for r in rows):
            raise ShapeError(
                f"candidates must be 1-D feature rows of equal length, got shapes {[r.shape for r in rows]}"
            )
        X = validate_features(np.stack(rows))
        j = int(first_true(_mask(flt, X)))
        if j >= 0:
            return Selection(index=drawn + j, candidate=X[j].copy(), n_drawn=drawn + j + 1)
        drawn += len(rows)
        if len(rows) < want:
            break
    return Selection(index=None, candidate=None, n_drawn=drawn)


def best_ranked(
    flt: IntentFilter,
    X: np.ndarray,
    *,
    by: str | None = None,
    sense: Sense | None = None,
    k: int = 1,
    accepted_only: bool = True,
) -> np.ndarray:
    """Indices of the ``k`` best rows of ``X`` (n, d), best first (ties: lower index first).

    Args:
        flt: the intent filter whose predictor and intent rank the rows.
        by: None ranks by the filter's distance ``scores`` (smallest first); a measurement name
            ranks by that predicted measurement, in direction ``sense`` (required then).
        sense: ``"max"`` or ``"min"``, only with ``by``.
        k: how many indices to return at most.
        accepted_only: rank only the rows the filter accepts (possibly returning fewer than k).

    Returns:
        ``(<= k,)`` int array of row indices into ``X``.
    """
    if not isinstance(flt, IntentFilter):
        raise InvalidInputError(f"best_ranked needs an IntentFilter, got {type(flt).__name__}")
    kk = _positive_int("k", k)
    assert kk is not None
    X = validate_features(X)
    if by is None:
        if sense is not None:
            raise InvalidInputError("sense only applies with by=<measurement name>; scores rank smallest first")
        scores = flt.scores(X)  # (n,)
        key = scores  # smaller is better
    else:
        if sense not in ("max", "min"):
            raise InvalidInputError(f"ranking by {by!r} needs sense='max' or 'min', got {sense!r}")
        measurement_index(flt.measurements, by)  # an unknown name fails before predicting
        Y = flt.predict(X)  # (n, m)
        key = measurement_key(Y, flt.measurements, by, sense)
        # reuse the point predictions for the accept mask unless the metric reads samples
        scores = (flt.scores(X) if flt.metric.uses_samples
                  else flt.metric.distance(flt.intent, Y, flt.measurements))
    candidates = np.flatnonzero(scores <= flt.epsilon) if accepted_only else np.arange(X.shape[0])
    order = candidates[np.argsort(key[candidates], kind="stable")]
    return order[:kk]


def pareto_front(
    Y: np.ndarray,
    senses: Sequence[Sense | None] | Mapping[str, Sense],
    measurements: Sequence[Measurement] | None = None,
) -> np.ndarray:
    """Mask of the non-dominated rows of predictions ``Y`` (n, m).

    Row i is dominated when some row j is at least as good in every ranked column and strictly
    better in one ("good" is larger for ``"max"``, smaller for ``"min"``). Identical rows do not
    dominate each other, so all copies of a non-dominated row are kept.

    Args:
        Y: predictions, one column per measurement.
        senses: per column ``"max"``, ``"min"`` or None (ignored); or a mapping from
            measurement name to sense (then ``measurements`` names the columns), e.g.
            ``{"success": "max", "ngom": "min"}``.
        measurements: the columns' measurements, needed with a mapping.

    Returns:
        ``(n,)`` bool, True for rows on the Pareto front.
    """
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2:
        raise ShapeError(f"expected predictions of shape (n, m), got shape {Y.shape}")
    validate_features(Y)
    if isinstance(senses, Mapping):
        if measurements is None:
            raise InvalidInputError("senses given by name need measurements=... naming the columns")
        cols = [measurement_index(measurements, name) for name in senses]
        dirs = list(senses.values())
    else:
        if len(senses) != Y.shape[1]:
            raise ShapeError(f"senses has {len(senses)} entries but Y has {Y.shape[1]} columns")
        cols = [j for j, s in enumerate(senses) if s is not None]
        dirs = [s for s in senses if s is not None]
    for s in dirs:
        if s not in ("max", "min"):
            raise InvalidInputError(f"sense must be 'max', 'min' or None, got {s!r}")
    if not cols:
        raise InvalidInputError("pareto_front needs at least one column with a sense")
    sign = np.array([-1.0 if s == "max" else 1.0 for s in dirs])
    Z = Y[:, cols] * sign  # (n, c), smaller is better everywhere
    return nondominated(Z[None])[0]


def nondominated(Z: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Pareto fronts of many candidate sets at once: ``Z`` (b, n, c), smaller is better in
    every column; ``valid`` (b, n) bool marks the candidates taking part (default all).

    Returns ``(b, n)`` bool: True for a valid row that no valid row of its set dominates (no
    worse in every column and strictly better in one). Identical rows do not dominate each other.
    """
    Z = np.asarray(Z, dtype=float)
    b, n, c = Z.shape
    ok = np.ones((b, n), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    front = ok.copy()
    rows = max(1, 2**20 // max(1, b * n * c))  # candidates i compared per step, bounding memory
    for start in range(0, n, rows):
        zi = Z[:, start : start + rows, None, :]  # (b, r, 1, c)
        no_worse = np.all(Z[:, None, :, :] <= zi, axis=3)  # (b, r, n): j no worse than i everywhere
        better = np.any(Z[:, None, :, :] < zi, axis=3)  # (b, r, n): j strictly better somewhere
        dominated = np.any(no_worse & better & ok[:, None, :], axis=2)  # (b, r)
        front[:, start : start + rows] &= ~dominated
    return front
