"""MAP training: fit the affordance predictor on train scenes, choose its length on validation
scenes, and score it on held-out test scenes, with and without the latent feature.

For each labelled policy and each learner of ``MapSection.learners`` (``mlp``: the paper's
network, :class:`affordance.MLPAffordancePredictor`; ``gb``: gradient boosting,
:class:`affordance.GradientBoostingAffordancePredictor`) two models are fitted on the
TRAIN-split rows only:

* ``pose+latent``: X = [camera-frame position (3), rotation (9), latent (256)], the paper's input;
* ``pose``: X = the first 12 columns, to show what the latent feature adds.

The run's MAP (``<policy>.npz``, the one the filters use) is the pose+latent model of the
learner with the lower validation loss (below); ``metrics.json`` names it (``"deployed"``).

Training length and learner: the core's learner selection
(:func:`affordance.model_selection.select_learner`, one :class:`~affordance.model_selection.Candidate`
per learner, :func:`map_candidates`) fits each ``steps`` in ``map.mlp.steps_grid`` (MLP) or
``map.gb.iter_grid`` (boosting; one fit, truncated) with no internal early stopping (the core's fit
would hold out a random part of its *own* rows) and keeps the one with the lowest loss on the
VALIDATION-split scenes, the core's :class:`~affordance.model_selection.KindLoss`

    L_val = BCE(success) + BCE(drop) + MAE(ngom) / sd_train(ngom),

with BCE(y, p) = -mean(y log p + (1 - y) log(1 - p)) on the label rates. Held-out metrics on
the TEST-split scenes: success and drop BCE, success AUC against the binarised label
(rate >= 0.5), NGOM mean absolute error (m); and, as a floor, the same scores of the constant
prediction (train mean rates, train median NGOM). The same scores on the validation scenes are
kept too (``"validation"``): they are also unseen in training, but chose the training length.

Outputs in ``maps/`` (all pickle-free): ``<policy>.npz`` (the deployed MAP, read with
:func:`affordance.load_predictor`), ``<policy>.<learner>.npz`` and ``<policy>.<learner>.pose.npz``
(every fitted variant), ``<policy>.train.npz`` (the exact rows it was trained on, an AffordanceDataset, so anyone can
check that no test scene was used) and ``metrics.json``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordance import AffordanceDataset, Measurement
from affordance.model_selection import (
    Candidate,
    CandidateFit,
    Selected,
    binary_cross_entropy,
    lowest_loss,
    select_learner,
)
from domains.hooks.experiments.config import MapSection, RunError
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from domains.hooks.experiments.results import HeldoutScores
from domains.hooks.grasping.protocol import POSE_DIM
from domains.hooks.grasping.split import SPLITS

__all__ = ["deployed_variant", "fit_map", "fit_variants", "heldout_metrics", "map_candidates", "split_labels",
           "train_maps", "variant_columns"]

Selection = dict[str, Any]
"""How a variant was chosen, as metrics.json records it: {"steps", "val_loss": {steps: loss}, "learner"}."""


def _auc(y: np.ndarray, p: np.ndarray) -> float | None:
    from sklearn.metrics import roc_auc_score

    positive = np.asarray(y) >= 0.5
    if positive.all() or not positive.any():
        return None
    return float(roc_auc_score(positive, p))


def split_labels(labels: AffordanceDataset, split: str) -> AffordanceDataset:
    """The rows of ``labels`` whose scene is in ``split`` (``extras["split"]``)."""
    return labels.subset(labels.extras["split"] == SPLITS.index(split))


def _pose_only(ds: AffordanceDataset) -> AffordanceDataset:
    """``ds`` with the pose columns of X alone (the first 12)."""
    return AffordanceDataset(ds.X[:, :POSE_DIM], ds.Y, ds.measurements, groups=ds.groups)


def map_candidates(section: MapSection, measurements: Sequence[Measurement], seed: int,
                   learners: Sequence[str] | None = None) -> list[Candidate]:
    """The MAP learners of ``section`` (``section.learners`` unless ``learners``) as the core's
    candidates, in that order: ``mlp`` at each of ``section.mlp.steps_grid``, ``gb`` at each of
    ``section.gb.iter_grid`` (one fit of the longest, truncated), seeded by ``seed``."""
    from affordance import GradientBoostingAffordancePredictor, MLPAffordancePredictor

    out = []
    for learner in section.learners if learners is None else learners:
        if learner == "mlp":
            m = section.mlp
            mlp = MLPAffordancePredictor(
                measurements=measurements, hidden_sizes=tuple(m.hidden_sizes),
                learning_rate=m.learning_rate, batch_size=m.batch_size,
                weight_decay=m.weight_decay, validation_fraction=0.0, early_stopping=False,
                n_threads=section.n_threads, random_state=seed)
            grid = tuple({"max_steps": int(s), "eval_every": max(1, int(s))} for s in m.steps_grid)
            out.append(Candidate("mlp", mlp, grid))
        else:
            g = section.gb
            gb = GradientBoostingAffordancePredictor(
                measurements=measurements, learning_rate=g.learning_rate,
                max_leaf_nodes=g.max_leaf_nodes, min_samples_leaf=g.min_samples_leaf,
                early_stopping=False, n_threads=section.n_threads, random_state=seed)
            out.append(Candidate("gb", gb, tuple({"max_iter": int(i)} for i in g.iter_grid),
                                 truncate="max_iter"))
    return out


def _selection(fit: CandidateFit, learner: str) -> Selection:
    """A candidate's fit in metrics.json's selection format."""
    key = "max_steps" if learner == "mlp" else "max_iter"
    losses = {int(setting[key]): loss for setting, loss in zip(fit.grid, fit.losses, strict=True)}
    return {"steps": int(fit.params[key]), "val_loss": losses, "learner": learner}


def _select(train: AffordanceDataset, validation: AffordanceDataset, section: MapSection, seed: int,
            learners: Sequence[str] | None = None) -> Selected:
    return select_learner(train, validation, map_candidates(section, train.measurements, seed, learners))


def fit_map(train: AffordanceDataset, validation: AffordanceDataset, section: MapSection, seed: int,
            pose_only: bool = False, learner: str = "mlp") -> tuple[Any, Selection]:
    """Fit one MAP per length in the grid (``section.mlp.steps_grid`` for the MLP,
    ``section.gb.iter_grid`` for gradient boosting) on ``train``; keep the best on ``validation``.

    Returns (predictor, {"steps": chosen, "val_loss": {steps: loss}, "learner": learner})."""
    if pose_only:
        train, validation = _pose_only(train), _pose_only(validation)
    fit = _select(train, validation, section, seed, (learner,)).fits[learner]
    return fit.predictor, _selection(fit, learner)


def fit_variants(train: AffordanceDataset, validation: AffordanceDataset, section: MapSection, seed: int,
                 with_pose_only: bool = True) -> dict[str, tuple[Any, Selection]]:
    """Every MAP variant of the map stage: name -> (predictor, selection) for each learner of
    ``section.learners`` ("pose+latent", "gb:pose+latent", ...) and, with ``with_pose_only``,
    its pose-only twin ("pose", "gb:pose"), in that order; each learner's length chosen on
    ``validation`` by the core's learner selection."""
    columns = {"pose+latent": (train, validation)}
    if with_pose_only:
        columns["pose"] = (_pose_only(train), _pose_only(validation))
    chosen = {variant: _select(tr, va, section, seed) for variant, (tr, va) in columns.items()}
    fits: dict[str, tuple[Any, Selection]] = {}
    for learner in section.learners:
        tag = "" if learner == "mlp" else f"{learner}:"
        for variant, selected in chosen.items():
            fit = selected.fits[learner]
            fits[tag + variant] = (fit.predictor, _selection(fit, learner))
    return fits


def deployed_variant(fits: dict[str, tuple[Any, Selection]]) -> tuple[str, float]:
    """The deployable (pose + latent) variant of ``fits`` with the lowest validation loss (the
    first in learner order on a tie; the core's rule), and that loss."""
    losses = {name: sel["val_loss"][sel["steps"]] for name, (_, sel) in fits.items() if name.endswith("pose+latent")}
    name = lowest_loss(losses)
    return name, losses[name]


def variant_columns(name: str, X: Any) -> np.ndarray:
    """The input columns variant ``name`` reads from MAP input rows ``X``: (n, 12) for a pose-only
    variant, all of them otherwise (a writable copy for torch)."""
    return np.array(X[:, :POSE_DIM] if name.endswith(":pose") or name == "pose" else X)


def heldout_metrics(Y: np.ndarray, Y_hat: np.ndarray) -> HeldoutScores:
    """Scores of predictions ``Y_hat`` (n, 3) against label rates ``Y`` (n, 3) (``to_json()``:
    what ``maps/metrics.json`` holds)."""
    s, d, g = (MEASUREMENT_INDEX[m] for m in ("success", "drop", "ngom"))
    return HeldoutScores(success_bce=binary_cross_entropy(Y[:, s], Y_hat[:, s]),
                         success_auc=_auc(Y[:, s], Y_hat[:, s]), drop_bce=binary_cross_entropy(Y[:, d], Y_hat[:, d]),
                         ngom_mae=float(np.mean(np.abs(Y[:, g] - Y_hat[:, g]))))


def train_maps(labels: dict[str, AffordanceDataset], out: Path, section: MapSection, seed: int) -> dict[str, Any]:
    """Fit and save both MAPs of every policy; return the metrics (also in ``metrics.json``)."""
    out.mkdir(parents=True, exist_ok=True)
    metrics: dict[str, Any] = {}
    for policy, ds in labels.items():
        train, val, test = (split_labels(ds, s) for s in SPLITS)
        for name, part in (("train", train), ("validation", val), ("test", test)):
            if len(part) < 2:
                raise RunError(f"policy {policy!r}: the {name} split has {len(part)} labelled TAGs; "
                               "collect more grasps or change the split fractions")
        if set(np.unique(np.asarray(train.groups))) & set(np.unique(np.asarray(test.groups))):  # the split is by scene
            raise RunError(f"policy {policy!r}: a scene is in both the train and the test split")
        train.save(out / f"{policy}.train.npz")
        Y_te = np.asarray(test.Y)
        constant = np.empty(len(MEASUREMENT_INDEX))  # the train mean rates and median NGOM
        for m, value in (("success", train.column("success").mean()), ("drop", train.column("drop").mean()),
                         ("ngom", np.median(train.column("ngom")))):
            constant[MEASUREMENT_INDEX[m]] = value
        prior = np.tile(constant, (len(test), 1))
        entry: dict[str, Any] = {
            "n_train": len(train), "n_validation": len(val), "n_test": len(test),
            "train_scenes": int(np.unique(np.asarray(train.groups)).size),
            "test_scenes": int(np.unique(np.asarray(test.groups)).size),
            "constant": {**heldout_metrics(Y_te, prior).to_json(),
                         "validation": heldout_metrics(np.asarray(val.Y),
                                                       prior[:1].repeat(len(val), axis=0)).to_json()},
        }
        fits = fit_variants(train, val, section, seed)
        for name, (pred, selection) in fits.items():
            learner = "mlp" if ":" not in name else name.split(":")[0]
            file = f"{policy}.{learner}.npz" if name.endswith("pose+latent") else f"{policy}.{learner}.pose.npz"
            pred.save(out / file)
            entry[name] = {**heldout_metrics(Y_te, pred.predict(variant_columns(name, test.X))).to_json(),
                           "validation": heldout_metrics(np.asarray(val.Y),
                                                         pred.predict(variant_columns(name, val.X))).to_json(),
                           "selection": selection, "file": file, "learner": learner,
                           "n_features": int(pred.n_features_in_)}
        chosen, loss = deployed_variant(fits)
        fits[chosen][0].save(out / f"{policy}.npz")  # the run's MAP: the deployable variant best on validation scenes
        entry["deployed"] = {"variant": chosen, "learner": entry[chosen]["learner"], "file": f"{policy}.npz",
                             "validation_loss": loss,
                             "candidates": {name: round(sel["val_loss"][sel["steps"]], 6)
                                            for name, (_, sel) in fits.items() if name.endswith("pose+latent")}}
        metrics[policy] = entry
    return metrics
