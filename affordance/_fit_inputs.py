"""Checks and splits of the training inputs every predictor shares (torch-free).

``check_features`` validates X (n, d), ``check_targets`` validates Y (n, m) against the
measurements, and ``split_validation`` (:func:`affordance.splits.random_group_split`) draws the
(optionally grouped) early-stopping split that :class:`~affordance.MLPAffordancePredictor` and
:class:`~affordance.GradientBoostingAffordancePredictor` both use.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from affordance.data import validate_targets
from affordance.errors import InvalidInputError, NonFiniteError, ShapeError
from affordance.measurements import Measurement
from affordance.splits import random_group_split as split_validation

__all__ = ["check_features", "check_targets", "split_validation"]


def check_features(X: Any, n_features: int | None = None, what: str = "X", dtype: Any = np.float64) -> np.ndarray:
    """``X`` as a finite ``(n, d)`` array of ``dtype`` (float64, or float32 for a network's
    input); ``d`` must equal ``n_features`` when given. Complex input is refused, not cast."""
    if np.iscomplexobj(X):
        raise InvalidInputError(f"{what} must be real, got complex values (dtype {np.asarray(X).dtype}); "
                                "pass the real and imaginary parts as separate features")
    try:
        with np.errstate(over="ignore"):  # a value beyond a float32 range becomes inf: named below
            arr = np.asarray(X, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{what} must be a numeric array: {exc}") from None
    if arr.ndim != 2:
        raise ShapeError(f"{what} must be 2-D (n_samples, n_features), got shape {arr.shape}")
    if n_features is not None and arr.shape[1] != n_features:
        raise ShapeError(f"{what} has {arr.shape[1]} features, but the predictor was fitted with {n_features}")
    if not np.isfinite(arr).all():
        r = int(np.argwhere(~np.isfinite(arr))[0][0])
        if np.dtype(dtype) != np.float64 and np.isfinite(np.asarray(X, dtype=np.float64)[r]).all():
            raise NonFiniteError(f"{what} row {r} holds a value beyond the {np.dtype(dtype).name} range; "
                                 "features must be finite in it")
        raise NonFiniteError(f"{what} holds NaN or infinite values (first in row {r}); features must be finite")
    return arr


def check_targets(Y: Any, ms: Sequence[Measurement], n: int) -> np.ndarray:
    """``Y`` as a float64 ``(n, m)`` array valid for the measurements (a 1-D Y for m = 1)."""
    if Y is None:
        raise InvalidInputError("fit(X, Y) needs Y (n, m), or pass an AffordanceDataset as X")
    try:
        arr = np.asarray(Y, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"Y must be a numeric array: {exc}") from None
    if arr.ndim == 1 and len(ms) == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape != (n, len(ms)):
        raise ShapeError(
            f"Y must have shape ({n}, {len(ms)}) for measurements {[m.name for m in ms]}, got {arr.shape}"
        )
    validate_targets(arr, ms)
    return arr
