"""The core predictors' scikit-learn ``score`` (affordance.model_selection.kind_score): what
``cross_val_score``, ``GridSearchCV`` and ``permutation_importance`` maximise with no ``scoring``."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.inspection import permutation_importance
from sklearn.model_selection import GridSearchCV, GroupKFold, cross_val_score

from affordance import (
    AffordanceDataset,
    EnsembleAffordancePredictor,
    GradientBoostingAffordancePredictor,
    Measurement,
    MLPAffordancePredictor,
)
from affordance.errors import (
    InvalidInputError,
    MeasurementMismatchError,
    NotFittedError,
    ShapeError,
)
from affordance.model_selection import KindLoss, kind_score

MS = [Measurement("success", kind="probability"), Measurement("cost", kind="value", bounds=(0.0, 10.0))]


def problem(n: int = 360, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x0 decides success, |x1| the cost; x2-x4 are noise; 36 groups of 10 rows."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 5))
    success = (rng.random(n) < np.where(X[:, 0] > 0, 0.9, 0.1)).astype(float)
    cost = np.clip(2.0 * np.abs(X[:, 1]) + 0.1 * rng.normal(size=n), 0.0, 10.0)
    return X, np.column_stack([success, cost]), np.repeat(np.arange(n // 10), 10)


def boosting(**kw: object) -> GradientBoostingAffordancePredictor:
    return GradientBoostingAffordancePredictor(measurements=MS, random_state=0, **kw)


def test_score_is_minus_the_kind_loss_on_the_rows_scored() -> None:
    X, Y, _ = problem()
    p = boosting(max_iter=40).fit(X[:240], Y[:240])
    rows = AffordanceDataset(X[240:], Y[240:], MS)
    expected = -KindLoss.fitted_to(rows)(rows, p.predict(X[240:]))
    assert p.score(X[240:], Y[240:]) == expected
    assert p.score(rows) == expected
    # by hand: BCE of success plus the cost's MAE over its standard deviation on these rows
    Y_hat = p.predict(X[240:])
    q = np.clip(Y_hat[:, 0], 1e-6, 1 - 1e-6)
    bce = -np.mean(Y[240:, 0] * np.log(q) + (1 - Y[240:, 0]) * np.log(1 - q))
    mae = np.mean(np.abs(Y[240:, 1] - Y_hat[:, 1])) / np.std(Y[240:, 1])
    assert p.score(X[240:], Y[240:]) == pytest.approx(-(bce + mae), rel=1e-12)


def test_integer_weights_equal_repeated_rows() -> None:
    X, Y, _ = problem()
    p = boosting(max_iter=20).fit(X[:240], Y[:240])
    w = np.random.default_rng(1).integers(0, 4, size=120)
    Xt, Yt = X[240:], Y[240:]
    repeated = p.score(np.repeat(Xt, w, axis=0), np.repeat(Yt, w, axis=0))
    assert p.score(Xt, Yt, sample_weight=w) == pytest.approx(repeated, rel=1e-10)
    assert p.score(Xt, Yt, sample_weight=np.ones(120)) == pytest.approx(p.score(Xt, Yt), rel=1e-12)


def test_grid_search_and_cross_validation_use_it_with_no_scoring() -> None:
    X, Y, groups = problem()
    # an informative fit scores above a one-tree fit on held-out groups, so the search picks it
    search = GridSearchCV(boosting(), {"max_iter": [1, 40]}, cv=GroupKFold(3)).fit(X, Y, groups=groups)
    assert search.best_params_ == {"max_iter": 40}
    scores = search.cv_results_["mean_test_score"]
    assert scores[1] > scores[0]
    for p in (boosting(max_iter=20),
              MLPAffordancePredictor(measurements=MS, hidden_sizes=(16,), max_epochs=5, random_state=0),
              EnsembleAffordancePredictor(boosting(max_iter=10), n_members=2, random_state=0)):
        s = cross_val_score(clone(p), X, Y, cv=3)
        assert s.shape == (3,) and np.isfinite(s).all()


def test_permutation_importance_finds_the_features_that_matter() -> None:
    X, Y, _ = problem()
    p = boosting(max_iter=40).fit(X[:240], Y[:240])
    imp = permutation_importance(p, X[240:], Y[240:], n_repeats=5, random_state=0).importances_mean
    assert set(np.argsort(imp)[-2:]) == {0, 1}  # success's x0 and the cost's x1; x2-x4 are noise
    assert imp[0] > 0.1 and imp[1] > 0.1 and np.abs(imp[2:]).max() < 0.05


def test_bad_input_is_named() -> None:
    X, Y, _ = problem()
    p = boosting(max_iter=5).fit(X, Y)
    with pytest.raises(ShapeError, match="Y must have shape"):
        p.score(X, Y[:, :1])
    with pytest.raises(InvalidInputError, match="do not pass Y"):
        p.score(AffordanceDataset(X, Y, MS), Y)
    with pytest.raises(MeasurementMismatchError, match="differ"):
        p.score(AffordanceDataset(X, Y[:, ::-1], MS[::-1]))
    with pytest.raises(InvalidInputError, match="shape"):
        p.score(X, Y, sample_weight=np.ones(3))
    with pytest.raises(InvalidInputError, match="non-negative"):
        p.score(X, Y, sample_weight=-np.ones(len(X)))
    with pytest.raises(InvalidInputError, match="positive sum"):
        p.score(X, Y, sample_weight=np.zeros(len(X)))
    with pytest.raises(NotFittedError):
        kind_score(boosting(), X, Y)
