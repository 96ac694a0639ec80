"""Learner selection on grouped validation: fit candidate learners, keep the best on held-out groups.

:func:`select_learner` fits each :class:`Candidate` (an unfitted predictor and the settings to
try, e.g. its training length) on the training rows, scores every fit on the validation rows
and returns the lowest-loss fit as :class:`Selected`. Split the rows by group first
(:func:`affordance.splits.group_split`), so that the validation rows are states no fit has seen
and the choice is not rewarded for memorising them.

The default loss (:class:`KindLoss`) reads each measurement by name and scores it by kind:

    L = sum over probability measurements j of BCE(y_j, p_j)
      + sum over value measurements j of MAE(y_j, y_hat_j) / sd_train(y_j)

with BCE(y, p) = -mean(y log p + (1 - y) log(1 - p)) on the rates y (p clipped to
[1e-6, 1 - 1e-6]) and sd_train the population standard deviation of the training column (1 when
it is 0), so a value measurement counts in units of its own spread. Lower is better; a fit whose
loss is not finite never wins; ties go to the first (candidate order, then grid order).

A candidate's ``grid`` lists the parameter settings tried (``set_params`` on a clone). With
``truncate="max_iter"`` (boosting) the candidate is fitted once at the largest value and each
setting is read from it with ``truncated(value)``, which equals a fit of that length for
:class:`~affordance.GradientBoostingAffordancePredictor` without early stopping and with
``max_features=1.0``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from affordance._validation import check_int
from affordance.data import AffordanceDataset
from affordance.errors import InvalidInputError, MeasurementMismatchError, NonFiniteError
from affordance.losses import (
    KindLoss,
    ScoreByKind,
    _aligned_predictions,
    binary_cross_entropy,
    kind_score,
)
from affordance.measurements import Measurement

__all__ = [
    "Candidate",
    "CandidateFit",
    "KindLoss",
    "ScoreByKind",
    "Selected",
    "binary_cross_entropy",
    "default_candidates",
    "fit_candidate",
    "kind_score",
    "lowest_loss",
    "select_learner",
]

Metric = Callable[[AffordanceDataset, np.ndarray], float]
"""``metric(validation, Y_hat) -> loss``: ``Y_hat`` (n, m) in the column order of
``validation.measurements``; lower is better."""




@dataclass(frozen=True)
class Candidate:
    """A learner to try: a name, an unfitted predictor, and the settings of its ``grid``.

    Args:
        name: how the learner is reported (``"mlp"``).
        estimator: an unfitted predictor following scikit-learn's conventions
            (``get_params``/``set_params``, so it can be cloned); it is never fitted itself.
        grid: parameter settings tried in turn, e.g. ``({"max_steps": 500}, {"max_steps": 2000})``;
            the default tries the estimator as it is.
        truncate: a parameter that every setting of the grid sets alone (``"max_iter"``): fit
            once at its largest value and read each setting with ``truncated(value)``.
    """

    name: str
    estimator: Any
    grid: tuple[Mapping[str, Any], ...] = ({},)
    truncate: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InvalidInputError(f"Candidate needs a non-empty name, got {self.name!r}")
        missing = [f"{a}()" for a in ("fit", "predict", "get_params", "set_params")
                   if not callable(getattr(self.estimator, a, None))]
        if missing:
            raise InvalidInputError(f"candidate {self.name!r}: the estimator needs fit, predict, get_params and "
                                    f"set_params (scikit-learn's conventions); {type(self.estimator).__name__} "
                                    f"lacks {', '.join(missing)}")
        grid = tuple(self.grid)
        if not grid or not all(isinstance(g, Mapping) for g in grid):
            raise InvalidInputError(f"candidate {self.name!r}: grid must be a non-empty sequence of "
                                    f"parameter dicts, got {self.grid!r}")
        known = set(self.estimator.get_params(deep=False))
        for g in grid:
            unknown = sorted(set(g) - known)
            if unknown:
                raise InvalidInputError(f"candidate {self.name!r}: grid sets unknown parameters {unknown}; "
                                        f"{type(self.estimator).__name__} has {sorted(known)}")
        if self.truncate is not None:
            if not callable(getattr(self.estimator, "truncated", None)):
                raise InvalidInputError(f"candidate {self.name!r}: truncate={self.truncate!r} needs an "
                                        "estimator with a truncated(n) method")
            if any(set(g) != {self.truncate} for g in grid):
                raise InvalidInputError(f"candidate {self.name!r}: with truncate={self.truncate!r} every "
                                        f"grid setting must set {self.truncate!r} alone, got {list(grid)}")
            for g in grid:
                check_int(g[self.truncate], f"candidate {self.name!r}: {self.truncate}", minimum=1)
        object.__setattr__(self, "grid", grid)


class CandidateFit(NamedTuple):
    """A candidate's best fit: the fitted predictor, its grid setting and validation loss; and
    every setting tried (``grid``) with its loss (``losses``, in grid order)."""

    predictor: Any
    params: Mapping[str, Any]
    loss: float
    grid: tuple[Mapping[str, Any], ...]
    losses: tuple[float, ...]


def lowest_loss(scores: Mapping[str, float]) -> str:
    """The name of the lowest finite loss in ``scores`` (the first on a tie; NaN never wins)."""
    finite = {name: float(v) for name, v in scores.items() if math.isfinite(float(v))}
    if not finite:
        raise NonFiniteError(f"no finite loss to choose from: {dict(scores)}")
    return min(finite, key=finite.__getitem__)


@dataclass(frozen=True)
class Selected:
    """The chosen learner: ``predictor`` (fitted), its candidate ``name`` and validation
    ``loss``; ``scores`` each candidate's best loss and ``fits`` each candidate's best fit, in
    candidate order."""

    predictor: Any
    name: str
    loss: float
    scores: dict[str, float]
    fits: dict[str, CandidateFit]

    @classmethod
    def best_of(cls, fits: Mapping[str, CandidateFit]) -> Selected:
        """The lowest-loss fit of ``fits`` (the first on a tie)."""
        if not fits:
            raise InvalidInputError("nothing to select from: no candidate fits")
        scores = {name: f.loss for name, f in fits.items()}
        name = lowest_loss(scores)
        return cls(fits[name].predictor, name, scores[name], scores, dict(fits))


def fit_candidate(candidate: Candidate, train: AffordanceDataset, validation: AffordanceDataset,
                  metric: Metric | None = None) -> CandidateFit:
    """Fit ``candidate`` at every setting of its grid on ``train`` (with its groups), score each
    on ``validation`` and return the best (the first on a tie)."""
    from sklearn.base import clone

    _check_pair(train, validation)
    loss_of = KindLoss.fitted_to(train) if metric is None else metric
    X_tr, X_va = np.array(train.X), np.array(validation.X)  # writable copies (torch wants them)
    key, full = candidate.truncate, None
    if key is not None:  # one fit at the longest length serves the whole grid
        full = clone(candidate.estimator).set_params(**{key: max(int(g[key]) for g in candidate.grid)})
        full.fit(X_tr, train.Y, groups=train.groups)
    best: tuple[float, int, Any] = (math.inf, -1, None)
    losses: list[float] = []
    for k, setting in enumerate(candidate.grid):
        if key is not None and full is not None:
            pred = full.truncated(int(setting[key]))
        else:
            pred = clone(candidate.estimator).set_params(**setting)
            pred.fit(X_tr, train.Y, groups=train.groups)
        loss = float(loss_of(validation, _aligned_predictions(pred, X_va, validation, candidate.name)))
        losses.append(loss)
        if loss < best[0]:  # NaN never wins
            best = (loss, k, pred)
    if best[2] is None:
        raise NonFiniteError(f"candidate {candidate.name!r}: no setting scored a finite validation loss "
                             f"(losses {losses} for grid {list(candidate.grid)})")
    return CandidateFit(best[2], dict(candidate.grid[best[1]]), best[0], candidate.grid, tuple(losses))


def _check_pair(train: AffordanceDataset, validation: AffordanceDataset) -> None:
    for what, ds in (("train", train), ("validation", validation)):
        if not isinstance(ds, AffordanceDataset):
            raise InvalidInputError(f"{what} must be an AffordanceDataset, got {type(ds).__name__}")
        if len(ds) == 0:
            raise InvalidInputError(f"the {what} rows are empty; a learner needs rows to fit and to score")
    if train.measurement_names != validation.measurement_names:
        raise MeasurementMismatchError(f"train has measurements {train.measurement_names}, validation has "
                                       f"{validation.measurement_names}")
    if train.n_features != validation.n_features:
        raise InvalidInputError(f"train has {train.n_features} features, validation has {validation.n_features}")


def default_candidates(measurements: Sequence[Measurement], n_rows: int, seed: int = 0) -> list[Candidate]:
    """The MLP and gradient boosting, sized for ``n_rows`` training rows, seeded by ``seed``.

    * ``"mlp"``: :class:`~affordance.MLPAffordancePredictor` with two ReLU layers of 64, batch
      ``n_rows / 10`` within [16, 256], weight decay 1e-4, trained 10, 30 and 100 epochs (at most
      10,000 steps; settings the cap makes equal are tried once), no internal hold-out (the
      validation rows choose the length);
    * ``"gb"``: :class:`~affordance.GradientBoostingAffordancePredictor`, learning rate 0.1,
      25, 50, 100 and 200 iterations read from one fit of 200, no early stopping, leaves of at
      least ``min(20, n_rows / 10)`` rows.
    """
    from affordance.boosting import GradientBoostingAffordancePredictor
    from affordance.mlp import MLPAffordancePredictor

    n_rows = check_int(n_rows, "n_rows", minimum=2)
    seed = check_int(seed, "seed", minimum=0)
    batch, max_steps = min(256, max(16, n_rows // 10)), 10_000
    per_epoch = max(1, n_rows // min(batch, n_rows))  # the MLP drops each epoch's short tail
    epochs: dict[int, int] = {}  # steps -> the fewest epochs that train that many
    for e in (10, 30, 100):
        epochs.setdefault(min(max_steps, e * per_epoch), e)
    mlp = MLPAffordancePredictor(measurements=measurements, hidden_sizes=(64, 64), batch_size=batch,
                                 max_steps=max_steps, weight_decay=1e-4, validation_fraction=0.0,
                                 early_stopping=False, random_state=seed)
    gb = GradientBoostingAffordancePredictor(measurements=measurements, learning_rate=0.1, max_iter=200,
                                             min_samples_leaf=min(20, max(1, n_rows // 10)),
                                             early_stopping=False, random_state=seed)
    return [
        Candidate("mlp", mlp, tuple({"max_epochs": e} for e in epochs.values())),
        Candidate("gb", gb, tuple({"max_iter": i} for i in (25, 50, 100, 200)), truncate="max_iter"),
    ]


def select_learner(train: AffordanceDataset, validation: AffordanceDataset,
                   candidates: Sequence[Candidate] | None = None, *, metric: Metric | None = None,
                   seed: int = 0) -> Selected:
    """Fit every candidate on ``train``, score it on ``validation``, return the best.

    Args:
        train, validation: rows of the same measurements and features, split by group
            (:func:`affordance.splits.group_split`); ``train``'s groups reach each fit, so a
            candidate's own early stopping is grouped too.
        candidates: the learners; by default :func:`default_candidates` for ``train``.
        metric: ``metric(validation, Y_hat) -> loss`` (lower is better); by default
            :class:`KindLoss` scaled on ``train``.
        seed: the default candidates' ``random_state`` (a candidate you pass keeps its own).

    Returns:
        :class:`Selected`: the fitted predictor of the lowest validation loss, its name, loss,
        and every candidate's best loss and fit.

    Example (``data`` an :class:`~affordance.data.AffordanceDataset` grouped by episode)::

        train, val, test = group_split(data, by="episode", fractions=(0.6, 0.2, 0.2))
        chosen = select_learner(train, val)
        chosen.name, chosen.scores   # e.g. ('gb', {'mlp': 0.71, 'gb': 0.64})
    """
    _check_pair(train, validation)
    if candidates is None:
        candidates = default_candidates(train.measurements, len(train), seed)
    cands = list(candidates)
    if not cands or not all(isinstance(c, Candidate) for c in cands):
        raise InvalidInputError(f"candidates must be a non-empty sequence of Candidate, got {candidates!r}")
    names = [c.name for c in cands]
    if len(set(names)) != len(names):
        raise InvalidInputError(f"candidate names must be distinct, got {names}")
    loss_of = KindLoss.fitted_to(train) if metric is None else metric
    return Selected.best_of({c.name: fit_candidate(c, train, validation, loss_of) for c in cands})
