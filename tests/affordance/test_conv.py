"""ConvAffordancePredictor: a CNN encoder of the image columns, trained end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.metrics import roc_auc_score

from affordance import ConvAffordancePredictor, Measurement, MLPAffordancePredictor, load_predictor
from affordance.errors import InvalidInputError, ShapeError

MS = [Measurement(name="success", kind="probability"), Measurement(name="ngom", kind="value", unit="m")]
COMMON = {"hidden_sizes": (32,), "max_steps": 300, "batch_size": 64, "eval_every": 50, "early_stopping": False,
          "validation_fraction": 0.0, "n_threads": 1, "random_state": 0}


def blobs_or_lines(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows [3 noise columns, a 12 x 12 image]: success iff the image holds a 2 x 2 blob (else a
    4-pixel line), anywhere: a local pattern, the same wherever it lies. NGOM is column 0."""
    rng = np.random.default_rng(seed)
    img = rng.normal(0.0, 0.3, (n, 12, 12))
    y = rng.random(n) < 0.5
    for i in range(n):
        r, c = rng.integers(0, 9, 2)
        if y[i]:
            img[i, r:r + 2, c:c + 2] += 1.5
        else:
            img[i, r:r + 4, c] += 1.0
    v = rng.normal(size=(n, 3))
    X = np.concatenate([v, img.reshape(n, -1)], axis=1)
    return X, np.column_stack([y, 0.1 * np.abs(v[:, 0])])


@pytest.mark.slow
def test_the_encoder_finds_a_local_pattern_that_the_mlp_misses_at_the_same_budget() -> None:
    X, Y = blobs_or_lines(1400, 0)
    tr, te = slice(0, 1000), slice(1000, None)
    conv = ConvAffordancePredictor(MS, image_shape=(12, 12), channels=(8,), **COMMON).fit(X[tr], Y[tr])
    mlp = MLPAffordancePredictor(MS, **COMMON).fit(X[tr], Y[tr])
    auc_conv = roc_auc_score(Y[te, 0], conv.predict(X[te])[:, 0])
    auc_mlp = roc_auc_score(Y[te, 0], mlp.predict(X[te])[:, 0])
    assert auc_conv > 0.93 and auc_conv > auc_mlp + 0.1


@pytest.mark.slow
def test_the_vector_columns_reach_the_heads() -> None:
    X, Y = blobs_or_lines(1400, 4)
    Y[:, 0] = X[:, 0] > 0  # success now depends on the first vector column alone
    tr, te = slice(0, 1000), slice(1000, None)
    conv = ConvAffordancePredictor(MS, image_shape=(12, 12), channels=(8,), **COMMON).fit(X[tr], Y[tr])
    assert roc_auc_score(Y[te, 0], conv.predict(X[te])[:, 0]) > 0.9


def test_save_load_and_load_predictor_give_the_same_predictions(tmp_path: Path) -> None:
    X, Y = blobs_or_lines(200, 1)
    p = ConvAffordancePredictor(MS, image_shape=(12, 12), channels=(4, 8), **{**COMMON, "max_steps": 20}).fit(X, Y)
    path = p.save(tmp_path / "conv.npz")
    for q in (ConvAffordancePredictor.load(path), load_predictor(path)):
        assert isinstance(q, ConvAffordancePredictor) and q.channels == (4, 8) and q.image_shape == (12, 12)
        np.testing.assert_array_equal(q.predict(X[:9]), p.predict(X[:9]))
    assert clone(p).get_params()["channels"] == (4, 8)
    with pytest.raises(Exception, match="format"):
        MLPAffordancePredictor.load(path)  # another class's archive is refused, not misread


@pytest.mark.slow
def test_channels_are_separate_images_and_the_pattern_is_found_in_the_second(tmp_path: Path) -> None:
    """(C, H, W): two 12 x 12 channels; the blob-or-line pattern lies in channel 1, channel 0 is
    noise. The first layer sees both channels at every pixel; the shape must round-trip through
    save/load, and a shape whose channels need more columns than X has is refused."""
    X, Y = blobs_or_lines(1400, 5)
    noise = np.random.default_rng(9).normal(0.0, 0.3, (X.shape[0], 144))
    X2 = np.concatenate([X[:, :3], noise, X[:, 3:]], axis=1)  # [v, channel 0 = noise, channel 1 = pattern]
    tr, te = slice(0, 1000), slice(1000, None)
    conv = ConvAffordancePredictor(MS, image_shape=(2, 12, 12), channels=(8,), **COMMON).fit(X2[tr], Y[tr])
    assert conv.model_.image_norm.num_features == 2
    assert roc_auc_score(Y[te, 0], conv.predict(X2[te])[:, 0]) > 0.93
    back = load_predictor(conv.save(tmp_path / "conv2.npz"))
    assert back.image_shape == (2, 12, 12)
    np.testing.assert_array_equal(back.predict(X2[te][:20]), conv.predict(X2[te][:20]))
    with pytest.raises(ShapeError, match="3 x 12 x 12"):
        ConvAffordancePredictor(MS, image_shape=(3, 12, 12), channels=(8,), **COMMON).fit(X2[:50, :300], Y[:50])


@pytest.mark.parametrize("kwargs, match", [({"image_shape": (12,)}, "image_shape"),
                                           ({"image_shape": (1, 2, 3, 4)}, "image_shape"),
                                           ({"channels": ()}, "channels"),
                                           ({"kernel_size": 4}, "kernel_size")])
def test_bad_parameters_are_named(kwargs: dict, match: str) -> None:
    X, Y = blobs_or_lines(50, 2)
    with pytest.raises(InvalidInputError, match=match):
        ConvAffordancePredictor(MS, **{"image_shape": (12, 12), **kwargs}).fit(X, Y)


def test_fewer_columns_than_the_image_is_a_shape_error() -> None:
    X, Y = blobs_or_lines(50, 3)
    with pytest.raises(ShapeError, match="16 x 16"):
        ConvAffordancePredictor(MS, image_shape=(16, 16)).fit(X, Y)


def test_a_step_budget_alone_fits_as_before() -> None:
    """Given only ``max_steps`` the CNN keeps its earlier evaluation period (100 steps): the
    prediction below was recorded with d1398e0's code (bitwise here; the tolerance leaves room
    for another CPU's rounding, far below one Adam step's effect)."""
    ms = [Measurement("success", kind="probability"), Measurement("cost", kind="value", bounds=(0.0, 5.0))]
    rng = np.random.default_rng(7)
    X = rng.normal(size=(200, 6))
    Y = np.column_stack([rng.random(200) < 1 / (1 + np.exp(-X[:, 0])), np.clip(np.abs(X[:, 1]), 0, 5)])
    Xq = rng.normal(size=(3, 6))
    est = ConvAffordancePredictor(ms, image_shape=(2, 2), channels=(2,), hidden_sizes=(8,), batch_size=16,
                                  max_steps=250, patience=1, n_threads=1, random_state=5).fit(X, Y)
    assert est.history_["step"] == [100.0, 200.0, 250.0]
    np.testing.assert_allclose(est.predict(Xq), [[0.5420797527483837, 1.0426921107503668],
                                                 [0.38347655367174854, 1.1000604888975123],
                                                 [0.6011176908859821, 1.1173922252655673]], rtol=1e-6, atol=1e-7)
