"""GradientBoostingAffordancePredictor: learning, rate targets, exact trees, persistence, errors."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.special import expit
from sklearn.base import clone
from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor
from sklearn.metrics import roc_auc_score
from threadpoolctl import threadpool_limits

from affordance import GradientBoostingAffordancePredictor
from affordance.archive import manifest_digest
from affordance.boosting import IncompatibleLayoutError, TreeEnsemble
from affordance.checks import check_predictor
from affordance.data import AffordanceDataset
from affordance.errors import (
    DatasetIntegrityError,
    InvalidInputError,
    MeasurementMismatchError,
    NonFiniteError,
    NotFittedError,
    ShapeError,
)
from affordance.measurements import Measurement

MS = [Measurement("success", kind="probability"), Measurement("ngom", kind="value", unit="m", bounds=(0.0, 5.0))]
FAST = dict(max_iter=40, n_threads=1)


def synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X (n, 4); true P(success) = sigmoid(3 x0 - 2 x1); ngom = 0.3 + 0.2 x2^2 + noise."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 4))
    p = expit(3 * X[:, 0] - 2 * X[:, 1])
    ngom = np.clip(0.3 + 0.2 * X[:, 2] ** 2 + 0.01 * rng.normal(size=n), 0.0, 5.0)
    return X, np.stack([(rng.random(n) < p).astype(float), ngom], axis=1), p


@pytest.fixture(scope="module")
def fitted() -> tuple[GradientBoostingAffordancePredictor, np.ndarray]:
    X, Y, _ = synthetic(1500, 0)
    return GradientBoostingAffordancePredictor(MS, random_state=0, **FAST).fit(X, Y), X


def test_beats_a_constant_on_held_out_data(fitted: tuple[GradientBoostingAffordancePredictor, np.ndarray]) -> None:
    est, _ = fitted
    Xt, Yt, pt = synthetic(2000, 1)
    P = est.predict(Xt)
    auc = roc_auc_score(Yt[:, 0], P[:, 0])
    oracle = roc_auc_score(Yt[:, 0], pt)  # the true probability: the best any model can rank
    assert auc > oracle - 0.05 and auc > 0.8  # a constant has AUC 0.5
    mae = np.mean(np.abs(P[:, 1] - Yt[:, 1]))
    assert mae < 0.3 * np.mean(np.abs(Yt[:, 1] - np.median(Yt[:, 1])))


def test_rate_targets_equal_weighted_binary_rollouts() -> None:
    """A rate k/R is fitted as if each of the R rollouts were a binary row of weight 1/R.

    200 states (fewer distinct feature values than max_bins, so both fits bin alike),
    min_samples_leaf=1 (the weighted fit has at most 2 rows per state, the expanded one R).
    scikit-learn sums gradients in float32, so the two agree to float32 rounding: the first
    tree exactly in structure, later trees up to splits that rounding flips.
    """
    rng = np.random.default_rng(2)
    n, R = 200, 5
    X = rng.normal(size=(n, 2))
    k = rng.binomial(R, expit(2 * X[:, 0]))
    ms = [Measurement("success", kind="probability")]
    labels = np.concatenate([(np.arange(R) < kk).astype(int) for kk in k])  # kk ones, R - kk zeros
    Xt = rng.normal(size=(500, 2))
    for n_iter, rtol, mean_tol in ((1, 1e-6, 1e-7), (15, 0.1, 2e-3)):
        ours = GradientBoostingAffordancePredictor(
            ms, max_iter=n_iter, min_samples_leaf=1, early_stopping=False, validation_fraction=0.0,
            random_state=0, n_threads=1).fit(X, k / R)
        with threadpool_limits(1):
            expanded = HistGradientBoostingClassifier(
                max_iter=n_iter, min_samples_leaf=1, early_stopping=False, categorical_features=None,
                random_state=0).fit(np.repeat(X, R, axis=0), labels, sample_weight=np.full(n * R, 1.0 / R))
        a, b = ours.predict(Xt)[:, 0], expanded.predict_proba(Xt)[:, 1]
        np.testing.assert_allclose(a, b, rtol=rtol)
        assert np.mean(np.abs(a - b)) < mean_tol
    # the construction matters: the rates thresholded at 1/2 give a different model
    hard = GradientBoostingAffordancePredictor(
        ms, max_iter=15, min_samples_leaf=1, early_stopping=False, validation_fraction=0.0,
        random_state=0, n_threads=1).fit(X, (k / R >= 0.5).astype(float))
    assert np.mean(np.abs(hard.predict(Xt)[:, 0] - b)) > 10 * 2e-3


def test_binary_targets_give_the_plain_classifier() -> None:
    X, Y, _ = synthetic(600, 3)
    ms = [Measurement("success", kind="probability")]
    ours = GradientBoostingAffordancePredictor(ms, max_iter=20, early_stopping=False, validation_fraction=0.0,
                                               random_state=0, n_threads=1).fit(X, Y[:, 0])
    seed = int(np.random.SeedSequence(0).generate_state(1)[0])  # the per-measurement seed it derives
    with threadpool_limits(1):
        plain = HistGradientBoostingClassifier(max_iter=20, early_stopping=False, categorical_features=None,
                                               random_state=seed).fit(X, Y[:, 0].astype(int))
    np.testing.assert_array_equal(ours.predict(X)[:, 0], plain.predict_proba(X)[:, 1])


def test_numpy_tree_walk_equals_scikit_learn_bit_for_bit() -> None:
    rng = np.random.default_rng(4)
    X = rng.normal(size=(800, 5))
    y_bin = (X[:, 0] + 0.5 * rng.normal(size=800) > 0).astype(int)
    y_val = X[:, 1] ** 2 + X[:, 2]
    with threadpool_limits(1):
        clf = HistGradientBoostingClassifier(max_iter=30, early_stopping=False, random_state=0).fit(X, y_bin)
        reg = HistGradientBoostingRegressor(max_iter=30, early_stopping=False, random_state=0).fit(X, y_val)
    probe = rng.normal(size=(300, 5))
    # rows exactly on split thresholds, where "<=" versus "<" would differ
    trees = TreeEnsemble.from_sklearn(clf)
    inner = ~trees.fields["is_leaf"].astype(bool)
    on_edge = probe[:50].copy()
    for i in range(50):
        node = np.flatnonzero(inner)[i % inner.sum()]
        on_edge[i, trees.fields["feature_idx"][node]] = trees.fields["num_threshold"][node]
    probe = np.concatenate([probe, on_edge])
    z = trees.raw_predict(probe)
    np.testing.assert_array_equal(z, clf._raw_predict(probe)[:, 0])
    np.testing.assert_array_equal(expit(z), clf.predict_proba(probe)[:, 1])
    np.testing.assert_array_equal(TreeEnsemble.from_sklearn(reg).raw_predict(probe), reg.predict(probe))


def test_save_load_is_bit_identical_and_pickle_free(
    tmp_path: Path, fitted: tuple[GradientBoostingAffordancePredictor, np.ndarray]
) -> None:
    est, X = fitted
    path = est.save(tmp_path / "gb.gam")
    back = GradientBoostingAffordancePredictor.load(path)
    np.testing.assert_array_equal(back.predict(X), est.predict(X))
    assert back.get_params() == est.get_params() and back.random_state_ == est.random_state_
    np.testing.assert_array_equal(back.n_iter_, est.n_iter_)
    with np.load(path, allow_pickle=False) as npz:
        assert "m0.nodes.num_threshold" in npz.files and npz["baseline"].shape == (2,)


def test_archive_of_another_layout_is_refused(
    tmp_path: Path, fitted: tuple[GradientBoostingAffordancePredictor, np.ndarray]
) -> None:
    est, _ = fitted
    path = est.save(tmp_path / "gb")
    with zipfile.ZipFile(path) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    manifest = json.loads(entries["manifest.json"])
    manifest["node_layout"][2] = ["feature_idx", "<i4"]
    manifest["layout_checked_with"] = "scikit-learn 9.9"
    manifest["manifest_sha256"] = manifest_digest(manifest)  # as that other version would write it
    entries["manifest.json"] = json.dumps(manifest).encode()
    with zipfile.ZipFile(path, "w") as zf:
        for n, b in entries.items():
            zf.writestr(n, b)
    with pytest.raises(IncompatibleLayoutError, match=r"node layout .*scikit-learn 9\.9.*scikit-learn 1\.9\.1"):
        GradientBoostingAffordancePredictor.load(path)


def test_fit_refuses_a_scikit_learn_with_another_layout(monkeypatch: pytest.MonkeyPatch) -> None:
    import affordance.boosting as boosting

    monkeypatch.setattr(boosting, "NODE_LAYOUT", boosting.NODE_LAYOUT[:-1])
    X, Y, _ = synthetic(50, 0)
    with pytest.raises(IncompatibleLayoutError, match="lays out tree nodes"):
        GradientBoostingAffordancePredictor(MS, **FAST).fit(X, Y)


def test_damaged_tree_arrays_are_refused(tmp_path: Path, fitted: tuple[GradientBoostingAffordancePredictor, np.ndarray]) -> None:
    """A tampered archive with consistent checksums but a split pointing backwards (a cycle)."""
    import io

    from affordance._persist import sha256_hex

    est, _ = fitted
    path = est.save(tmp_path / "gb")
    with zipfile.ZipFile(path) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    left = np.load(io.BytesIO(entries["m0.nodes.left.npy"]))
    left[0] = 0  # the root's left child is the root
    buf = io.BytesIO()
    np.save(buf, left)
    entries["m0.nodes.left.npy"] = buf.getvalue()
    manifest = json.loads(entries["manifest.json"])
    manifest["arrays"]["m0.nodes.left"]["sha256"] = sha256_hex(buf.getvalue())
    manifest["manifest_sha256"] = manifest_digest(manifest)
    entries["manifest.json"] = json.dumps(manifest).encode()
    with zipfile.ZipFile(path, "w") as zf:
        for n, b in entries.items():
            zf.writestr(n, b)
    with pytest.raises(DatasetIntegrityError, match="children must come after"):
        GradientBoostingAffordancePredictor.load(path)


def test_sklearn_conventions_and_conformance() -> None:
    est = GradientBoostingAffordancePredictor(MS, max_iter=7, random_state=3)
    params = est.get_params()
    assert params["max_iter"] == 7 and params["random_state"] == 3 and params["learning_rate"] == 0.1
    twin = clone(est).set_params(learning_rate=0.05)
    assert twin.learning_rate == 0.05 and est.learning_rate == 0.1 and not hasattr(twin, "trees_")
    X, Y, _ = synthetic(200, 6)
    ran = check_predictor(GradientBoostingAffordancePredictor(MS, random_state=0, max_iter=10, n_threads=1), X, Y)
    assert {"save_load_round_trip", "fit_deterministic", "rejects_nan", "get_params_clone"} <= set(ran)


def test_seeds_and_groups() -> None:
    X, Y, _ = synthetic(400, 7)
    kw = dict(FAST, max_features=0.5)  # feature subsampling makes the seed matter
    a = GradientBoostingAffordancePredictor(MS, random_state=1, **kw).fit(X, Y).predict(X)
    b = GradientBoostingAffordancePredictor(MS, random_state=1, **kw).fit(X, Y).predict(X)
    c = GradientBoostingAffordancePredictor(MS, random_state=2, **kw).fit(X, Y).predict(X)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    groups = np.repeat(np.arange(40), 10)
    ds = AffordanceDataset(X, Y, MS, groups=groups)
    d = GradientBoostingAffordancePredictor(MS, random_state=1, **FAST).fit(ds).predict(X)
    e = GradientBoostingAffordancePredictor(MS, random_state=1, **FAST).fit(X, Y, groups=groups).predict(X)
    np.testing.assert_array_equal(d, e)
    other = [Measurement("success", kind="probability"), Measurement("drop", kind="probability")]
    with pytest.raises(MeasurementMismatchError, match="differ"):
        GradientBoostingAffordancePredictor(other, **FAST).fit(ds)


def test_one_class_targets_give_a_constant() -> None:
    X, Y, _ = synthetic(100, 8)
    Y[:, 0] = 0.0
    P = GradientBoostingAffordancePredictor(MS, random_state=0, **FAST).fit(X, Y).predict(X)
    assert np.all(P[:, 0] == 0.0)  # the event never happened in training
    Y[:, 0] = 1.0
    P = GradientBoostingAffordancePredictor(MS, random_state=0, **FAST).fit(X, Y).predict(X)
    assert np.all(P[:, 0] == 1.0)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"max_bins": 300}, r"max_bins must be an integer in \[2, 255\]"),
        ({"learning_rate": "0.1"}, "learning_rate must be a finite number"),
        ({"learning_rate": 0.0}, "learning_rate"),
        ({"max_iter": 2.5}, "max_iter must be an integer"),
        ({"early_stopping": "yes"}, "early_stopping must be True or False"),
        ({"validation_fraction": 0.0}, "needs validation_fraction > 0"),
        ({"max_features": 1.5}, "max_features"),
        ({"random_state": -1}, "random_state"),
        ({"n_threads": 0}, "n_threads"),
    ],
)
def test_bad_parameters_are_typed_errors(params: dict[str, object], message: str) -> None:
    X, Y, _ = synthetic(40, 0)
    est = GradientBoostingAffordancePredictor(MS, **params)  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match=message):
        est.fit(X, Y)


def test_bad_data_are_typed_errors(fitted: tuple[GradientBoostingAffordancePredictor, np.ndarray]) -> None:
    est, X = fitted
    with pytest.raises(NotFittedError):
        GradientBoostingAffordancePredictor(MS).predict(X)
    with pytest.raises(ShapeError, match="fitted with 4"):
        est.predict(X[:, :3])
    with pytest.raises(NonFiniteError):
        est.predict(np.full((2, 4), np.nan))
    new = GradientBoostingAffordancePredictor(MS, **FAST)
    with pytest.raises(InvalidInputError, match="'success'"):
        new.fit(X[:10], np.tile([1.5, 0.0], (10, 1)))
    with pytest.raises(ShapeError, match=r"\(10, 2\)"):
        new.fit(X[:10], np.zeros((10, 3)))
    with pytest.raises(ShapeError, match="groups"):
        new.fit(X[:10], np.zeros((10, 2)), groups=np.zeros(3))


def test_truncated_equals_a_shorter_fit_and_rollout_rates_skip_weights() -> None:
    rng = np.random.default_rng(7)
    n, R = 300, 3
    X = rng.normal(size=(n, 4))
    k = rng.binomial(R, expit(X[:, 0] - X[:, 1]))
    Y = np.column_stack([k / R, 0.3 + 0.1 * X[:, 2] ** 2])
    ms = [Measurement("success", kind="probability"), Measurement("ngom", kind="value", unit="m")]
    kw = dict(early_stopping=False, validation_fraction=0.0, random_state=0, n_threads=1, min_samples_leaf=5)
    full = GradientBoostingAffordancePredictor(ms, max_iter=40, **kw).fit(X, Y)
    for it in (1, 10, 40):
        short = GradientBoostingAffordancePredictor(ms, max_iter=it, **kw).fit(X, Y)
        cut = full.truncated(it)
        np.testing.assert_array_equal(cut.predict(X), short.predict(X))
        assert list(cut.n_iter_) == list(short.n_iter_)
    with pytest.raises(InvalidInputError, match=r"truncated\(1000\): the model has only 40 boosting iterations"):
        full.truncated(1000)  # a 1000-iteration model it is not
    # rates k/3 are fitted on the rollout rows themselves: the plain classifier on the
    # expanded data, no sample weights
    from affordance.boosting import _positive_and_negative

    rows, labels, weights = _positive_and_negative(k / R)
    assert weights is None and rows.shape == (n * R,) and int(labels.sum()) == int(k.sum())
    assert _positive_and_negative(np.array([0.3, 1 / np.pi]))[2] is not None  # no common R: weighted
