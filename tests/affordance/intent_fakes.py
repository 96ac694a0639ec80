"""Small hand-written predictors for the intent, filter and check tests (no torch).

``IdentityPredictor`` predicts the first m features as the measurements, so a test controls
the predictions exactly. ``ShiftedSamplesPredictor`` is a deterministic DistributionalPredictor.
``RidgePredictor`` is a scikit-learn style estimator (fit returns self, NotFittedError, input
validation, save/load as JSON) used to exercise ``check_predictor``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from affordance import Measurement
from affordance.errors import NonFiniteError, NotFittedError, ShapeError

PAPER_MS = (
    Measurement(name="success", kind="probability"),
    Measurement(name="drop", kind="probability"),
    Measurement(name="ngom", kind="value", unit="m"),
)


def validated(X: Any, d: int | None = None) -> np.ndarray:
    arr = np.asarray(X, dtype=float)
    if arr.ndim != 2 or (d is not None and arr.shape[1] != d):
        raise ShapeError(f"expected X of shape (n, {d}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError("X holds NaN/inf")
    return arr


class IdentityPredictor:
    """Predicts ``X[:, :m]``: the features are the predicted measurements."""

    def __init__(self, measurements: Sequence[Measurement] = PAPER_MS) -> None:
        self._ms = tuple(measurements)

    @property
    def measurements(self) -> Sequence[Measurement]:
        return self._ms

    def predict(self, X: np.ndarray) -> np.ndarray:
        X = validated(X)
        if X.shape[1] < len(self._ms):
            raise ShapeError(f"need at least {len(self._ms)} features, got {X.shape[1]}")
        return X[:, : len(self._ms)].copy()


class ShiftedSamplesPredictor(IdentityPredictor):
    """Samples ``X[:, :m] + offsets[i]`` for fixed offsets (k, m), probabilities clipped to [0, 1]."""

    def __init__(self, offsets: np.ndarray, measurements: Sequence[Measurement] = PAPER_MS) -> None:
        super().__init__(measurements)
        self.offsets = np.asarray(offsets, dtype=float)  # (k, m)

    def predict_samples(self, X: np.ndarray) -> np.ndarray:
        base = super().predict(X)  # (n, m)
        S = base[None] + self.offsets[:, None, :]  # (k, n, m)
        for j, m in enumerate(self._ms):
            if m.kind == "probability":
                S[:, :, j] = np.clip(S[:, :, j], 0.0, 1.0)
        return S

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.predict_samples(X).mean(axis=0)


class RidgePredictor(BaseEstimator):
    """Ridge regression per measurement, probabilities squashed by a sigmoid; sklearn conventions."""

    def __init__(self, measurements: Sequence[Measurement] = PAPER_MS, alpha: float = 1.0,
                 random_state: int | None = None) -> None:
        self.measurements = measurements
        self.alpha = alpha
        self.random_state = random_state

    def _design(self, X: np.ndarray) -> np.ndarray:
        return np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)

    def fit(self, X: Any, Y: Any) -> RidgePredictor:
        X = validated(X)
        Y = np.asarray(Y, dtype=float)
        rng = np.random.default_rng(self.random_state)
        jitter = rng.normal(0.0, 1e-3, size=X.shape[1] + 1)  # a seeded random choice, as MLPs have
        A = self._design(X)
        self.coef_ = np.linalg.solve(A.T @ A + self.alpha * np.eye(A.shape[1]), A.T @ Y) + jitter[:, None]
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X: Any) -> np.ndarray:
        if not hasattr(self, "coef_"):
            raise NotFittedError("RidgePredictor is not fitted; call fit(X, Y) first")
        X = validated(X, self.n_features_in_)
        out = self._design(X) @ self.coef_
        for j, m in enumerate(self.measurements):
            if m.kind == "probability":
                out[:, j] = 1.0 / (1.0 + np.exp(-out[:, j]))
        return out

    def save(self, path: str | os.PathLike[str]) -> Path:
        target = Path(path).with_suffix(".json")
        payload = {"measurements": [m.model_dump() for m in self.measurements], "alpha": self.alpha,
                   "random_state": self.random_state, "coef": self.coef_.tolist()}
        tmp = target.with_suffix(".tmp")
        tmp.write_text(json.dumps(payload))
        os.replace(tmp, target)
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RidgePredictor:
        payload = json.loads(Path(path).read_text())
        est = cls([Measurement(**m) for m in payload["measurements"]], payload["alpha"], payload["random_state"])
        est.coef_ = np.asarray(payload["coef"])
        est.n_features_in_ = est.coef_.shape[0] - 1
        return est


def regression_data(n: int = 40, d: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Features (n, d) and targets (n, 3) for PAPER_MS: two Bernoulli outcomes and a value."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    Y = np.stack([
        (X[:, 0] + 0.3 * rng.normal(size=n) > 0).astype(float),
        (X[:, 1] + 0.3 * rng.normal(size=n) > 1).astype(float),
        np.abs(X[:, 2]) * 0.1,
    ], axis=1)
    return X, Y
