"""The map stage on the core's learner selection: the same MAPs as before the move.

``RECORDED`` was written by ``train_maps`` as it was before learner selection moved to
``affordance.model_selection`` (commit d1398e0), on the synthetic labels below: the move must not
change which variant is deployed, the length each learner chose, or any loss.
"""

from __future__ import annotations

import numpy as np
import pytest

from affordance import AffordanceDataset, Measurement, load_predictor
from domains.hooks.experiments.config import MapSection
from domains.hooks.experiments.map_training import (
    deployed_variant,
    fit_map,
    fit_variants,
    train_maps,
)

SECTION = MapSection(hidden_sizes=(8,), steps_grid=(5, 30), gb_iter_grid=(3, 10, 60), batch_size=16,
                     gb_learning_rate=0.5, gb_min_samples_leaf=5)
SEED = 12

RECORDED = {  # variant -> (chosen length, {length: validation loss}, test success BCE, test NGOM MAE)
    "pose+latent": (30, {5: 2.167544567577039, 30: 2.1237522463014384}, 0.691963854344417, 0.05449461002704552),
    "pose": (30, {5: 2.061198534143407, 30: 2.0251810956807894}, 0.6896082396481599, 0.04908287511191378),
    "gb:pose+latent": (3, {3: 1.0876385541026687, 10: 1.3887066791853944, 60: 2.055371294805985},
                       0.5474571729018174, 0.009883798900031921),
    "gb:pose": (3, {3: 1.2082232839128615, 10: 1.5576264457532525, 60: 2.4094327261428568},
                0.5227521296908711, 0.009883798900031921),
}
RECORDED_DEPLOYED = ("gb:pose+latent", 1.0876385541026687, {"pose+latent": 2.123752, "gb:pose+latent": 1.087639})
TOL = 1e-9  # equal on the machine that recorded them; the tolerance only absorbs another CPU's rounding


def synthetic_labels() -> AffordanceDataset:
    """240 labelled TAGs of 30 scenes: 16 input columns (12 'pose' + 4), the hook measurements."""
    rng = np.random.default_rng(3)
    n = 240
    X = rng.normal(size=(n, 16))
    p = 1 / (1 + np.exp(-2 * X[:, 0] - X[:, 13]))
    ms = [Measurement("success", kind="probability"), Measurement("drop", kind="probability"),
          Measurement("ngom", kind="value", unit="m", bounds=(0.0, np.inf))]
    scenes = rng.integers(0, 30, size=n)
    split = (scenes % 5 >= 3).astype(np.int8) + (scenes % 5 == 4)
    Y = np.column_stack([rng.binomial(4, p) / 4, rng.binomial(4, 0.3 * (1 - p)) / 4, 0.1 * np.abs(X[:, 1])])
    return AffordanceDataset(X, Y, ms, groups=scenes, extras={"split": split})


def test_train_maps_equals_the_values_recorded_before_the_move(tmp_path) -> None:
    metrics = train_maps({"P": synthetic_labels()}, tmp_path, SECTION, SEED)["P"]
    for variant, (steps, losses, success_bce, ngom_mae) in RECORDED.items():
        sel = metrics[variant]["selection"]
        assert sel["steps"] == steps, variant
        assert list(sel["val_loss"]) == list(losses), variant
        for k, loss in losses.items():
            assert sel["val_loss"][k] == pytest.approx(loss, rel=TOL, abs=TOL), (variant, k)
        assert metrics[variant]["success_bce"] == pytest.approx(success_bce, rel=TOL, abs=TOL)
        assert metrics[variant]["ngom_mae"] == pytest.approx(ngom_mae, rel=TOL, abs=TOL)
    name, loss, candidates = RECORDED_DEPLOYED
    dep = metrics["deployed"]
    assert dep["variant"] == name and dep["learner"] == "gb" and list(dep["candidates"]) == list(candidates)
    assert dep["validation_loss"] == pytest.approx(loss, rel=TOL, abs=TOL)
    # the run's MAP is the deployed variant's fit: same predictions as its own file
    X = np.array(synthetic_labels().X)
    np.testing.assert_array_equal(load_predictor(tmp_path / "P.npz").predict(X),
                                  load_predictor(tmp_path / metrics[name]["file"]).predict(X))


def test_fit_map_and_fit_variants_agree_and_deploy_the_lowest_loss() -> None:
    labels = synthetic_labels()
    train, val = (labels.subset(labels.extras["split"] == s) for s in (0, 1))
    fits = fit_variants(train, val, SECTION, SEED, with_pose_only=False)
    assert list(fits) == ["pose+latent", "gb:pose+latent"]
    pred, sel = fit_map(train, val, SECTION, SEED, learner="gb")
    assert sel == fits["gb:pose+latent"][1]
    np.testing.assert_array_equal(pred.predict(np.array(val.X)), fits["gb:pose+latent"][0].predict(np.array(val.X)))
    name, loss = deployed_variant(fits)
    assert name == "gb:pose+latent" and loss == min(s["val_loss"][s["steps"]] for _, s in fits.values())
    pose_pred, pose_sel = fit_map(train, val, SECTION, SEED, pose_only=True)
    assert pose_pred.n_features_in_ == 12 and pose_sel["steps"] == RECORDED["pose"][0]
