"""The ``Filter`` protocol: decide, per candidate (state, action) feature row, whether to act.

A filter maps features ``X`` (n, d) to an accept mask (n,). The paper's MAGF is an
:class:`~affordance.filters.intent_filter.IntentFilter`; any object with ``accept`` plugs into
the selection helpers in :mod:`affordance.filters.selection`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from affordance.errors import NonFiniteError, ShapeError

__all__ = ["Filter", "validate_features"]


@runtime_checkable
class Filter(Protocol):
    """Accepts or rejects candidates: ``accept(X)`` takes ``(n, d)`` features, returns ``(n,)`` bool."""

    def accept(self, X: np.ndarray) -> np.ndarray: ...


def validate_features(X: np.ndarray) -> np.ndarray:
    """``X`` as a finite float ``(n, d)`` array (n may be 0).

    Raises:
        ShapeError: ``X`` is not 2-D.
        NonFiniteError: ``X`` holds NaN or inf.
    """
    arr = np.asarray(X, dtype=float)
    if arr.ndim != 2:
        raise ShapeError(f"expected features of shape (n, d), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        raise NonFiniteError(
            f"features hold {bad.shape[0]} NaN/inf values (first at row {bad[0, 0]}, column {bad[0, 1]})"
        )
    return arr
