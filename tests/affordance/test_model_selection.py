"""Learner selection on grouped validation (affordance.model_selection)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.base import BaseEstimator

from affordance import AffordanceDataset, GradientBoostingAffordancePredictor, Measurement
from affordance.errors import InvalidInputError, MeasurementMismatchError, NonFiniteError
from affordance.model_selection import (
    Candidate,
    KindLoss,
    Selected,
    binary_cross_entropy,
    default_candidates,
    fit_candidate,
    lowest_loss,
    select_learner,
)
from affordance.splits import group_split

MS = [Measurement("success", kind="probability"), Measurement("cost", kind="value", bounds=(0.0, 10.0))]


def problem(n: int = 300, seed: int = 0) -> AffordanceDataset:
    """A step in x0 decides success, cost grows with |x1|; 40 episodes as groups."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3))
    success = (rng.random((n, 4)) < np.where(X[:, :1] > 0, 0.9, 0.1)).mean(axis=1)
    cost = np.clip(2.0 * np.abs(X[:, 1]) + 0.1 * rng.normal(size=n), 0.0, 10.0)
    return AffordanceDataset(X, np.column_stack([success, cost]), MS, groups=rng.integers(0, 40, size=n))


class Constant(BaseEstimator):
    """Predicts ``level`` for every probability and ``value`` for every value measurement, in
    the order of its own ``measurements``; records the groups it was fitted with."""

    def __init__(self, measurements=tuple(MS), level: float = 0.5, value: float = 1.0):
        self.measurements = measurements
        self.level = level
        self.value = value

    def fit(self, X, Y, groups=None):
        self.groups_ = groups
        return self

    def predict(self, X):
        return np.column_stack([np.full(len(X), self.level if m.is_probability else self.value)
                                for m in self.measurements])


# ------------------------------------------------------------------ the loss
def test_kind_loss_is_bce_plus_scaled_mae_read_by_name() -> None:
    train, val = problem(seed=1), problem(n=50, seed=2)
    loss = KindLoss.fitted_to(train)
    Y_hat = np.column_stack([np.full(50, 0.3), np.full(50, 1.5)])
    y, c = val.column("success"), val.column("cost")
    bce = -np.mean(y * np.log(0.3) + (1 - y) * np.log(0.7))
    mae = np.mean(np.abs(c - 1.5)) / np.std(train.column("cost"))
    assert loss.terms(val, Y_hat) == pytest.approx({"success": bce, "cost": mae}, rel=1e-12)
    assert loss(val, Y_hat) == pytest.approx(bce + mae, rel=1e-12)
    # the same rows with the measurements in the other order: the same loss
    swapped = AffordanceDataset(val.X, val.Y[:, ::-1], MS[::-1], groups=val.groups)
    assert loss(swapped, Y_hat[:, ::-1]) == pytest.approx(loss(val, Y_hat), rel=1e-15)
    assert KindLoss.fitted_to(train, names=["cost"])(val, Y_hat) == pytest.approx(mae, rel=1e-12)


def test_kind_loss_clips_certain_mistakes_and_scales_a_constant_column_by_one() -> None:
    assert binary_cross_entropy([1.0, 0.0], [0.0, 1.0]) == pytest.approx(-math.log(1e-6))
    flat = AffordanceDataset(np.zeros((3, 1)), np.column_stack([[0, 1, 1], [2.0, 2.0, 2.0]]), MS)
    assert KindLoss.fitted_to(flat).value_scales == {"cost": 1.0}
    with pytest.raises(InvalidInputError, match=r"no scale for value measurement 'cost'; it has \[\]"):
        KindLoss()(flat, np.zeros((3, 2)))
    with pytest.raises(MeasurementMismatchError, match="reads measurement 'drop'"):
        KindLoss(names=("drop",))(flat, np.zeros((3, 2)))


# ------------------------------------------------------------------ selection
@pytest.mark.slow
def test_select_learner_default_candidates_pick_the_lower_validation_loss() -> None:
    train, val, test = group_split(problem(), fractions=(0.6, 0.2, 0.2), seed=0)
    chosen = select_learner(train, val, seed=3)
    assert isinstance(chosen, Selected) and list(chosen.scores) == ["mlp", "gb"]
    assert chosen.name == min(chosen.scores, key=chosen.scores.__getitem__)
    assert chosen.loss == chosen.scores[chosen.name] == chosen.fits[chosen.name].loss
    for name, fit in chosen.fits.items():  # each candidate's best setting is its lowest loss
        assert fit.loss == min(fit.losses) and fit.params == fit.grid[fit.losses.index(fit.loss)], name
    # the chosen predictor learned the step: better than the constant on unseen episodes
    loss = KindLoss.fitted_to(train)
    const = np.tile([train.column("success").mean(), np.median(train.column("cost"))], (len(test), 1))
    assert loss(test, chosen.predictor.predict(test.X)) < 0.8 * loss(test, const)
    again = fit_candidate(default_candidates(MS, len(train), seed=3)[1], train, val)  # seeded: the same fit
    np.testing.assert_array_equal(again.predictor.predict(test.X), chosen.fits["gb"].predictor.predict(test.X))


def test_default_candidates_are_sized_by_the_data() -> None:
    mlp, gb = default_candidates(MS, n_rows=5_000, seed=7)
    assert [g["max_epochs"] for g in mlp.grid] == [10, 30, 100]  # 190, 570, 1900 steps of 256 rows
    assert mlp.estimator.random_state == 7 and mlp.estimator.batch_size == 256
    assert mlp.estimator.max_steps == 10_000 and not mlp.estimator.early_stopping
    assert gb.truncate == "max_iter" and [g["max_iter"] for g in gb.grid] == [25, 50, 100, 200]
    assert gb.estimator.random_state == 7 and gb.estimator.min_samples_leaf == 20
    small, small_gb = default_candidates(MS, n_rows=40)
    assert small.estimator.batch_size == 16 and small_gb.estimator.min_samples_leaf == 4
    huge, _ = default_candidates(MS, n_rows=2_000_000)  # every epoch count hits the step cap: one fit
    assert [g["max_epochs"] for g in huge.grid] == [10]


def test_predictions_are_read_by_name_and_groups_reach_the_fit() -> None:
    train, val, _ = group_split(problem(), seed=1)
    plain = Constant(level=0.5, value=2.0)
    flipped = Constant(measurements=tuple(MS[::-1]), level=0.5, value=2.0)  # predicts (cost, success)
    chosen = select_learner(train, val, [Candidate("plain", plain), Candidate("flipped", flipped)])
    assert chosen.scores["plain"] == chosen.scores["flipped"]
    assert chosen.name == "plain"  # a tie goes to the first
    np.testing.assert_array_equal(chosen.fits["flipped"].predictor.groups_, train.groups)
    assert plain.__dict__.get("groups_") is None  # the candidate itself is never fitted


def test_a_grid_point_with_a_non_finite_loss_never_wins() -> None:
    train, val, _ = group_split(problem(), seed=2)
    cand = Candidate("c", Constant(), grid=({"value": float("nan")}, {"value": 1.0}, {"value": 50.0}))
    fit = fit_candidate(cand, train, val)
    assert fit.params == {"value": 1.0} and math.isnan(fit.losses[0]) and fit.losses[2] > fit.losses[1]
    with pytest.raises(NonFiniteError, match="candidate 'nan': no setting scored a finite validation loss"):
        fit_candidate(Candidate("nan", Constant(value=float("nan"))), train, val)
    assert lowest_loss({"a": float("nan"), "b": 2.0, "c": 2.0}) == "b"


def test_a_custom_metric_decides() -> None:
    train, val, _ = group_split(problem(), seed=3)
    cands = [Candidate("low", Constant(level=0.1)), Candidate("high", Constant(level=0.9))]

    def success_rate_gap(validation: AffordanceDataset, Y_hat: np.ndarray) -> float:
        j = validation.measurement_names.index("success")
        return abs(float(Y_hat[:, j].mean() - validation.column("success").mean()))

    chosen = select_learner(train, val, cands, metric=success_rate_gap)
    rate = val.column("success").mean()
    assert chosen.name == ("low" if abs(0.1 - rate) < abs(0.9 - rate) else "high")
    assert chosen.scores["high"] == pytest.approx(abs(0.9 - rate))


def test_truncated_boosting_equals_a_fit_of_each_length() -> None:
    train, val, _ = group_split(problem(), seed=4)
    gb = GradientBoostingAffordancePredictor(MS, early_stopping=False, random_state=0, min_samples_leaf=5)
    lengths = ({"max_iter": 4}, {"max_iter": 12})
    staged = fit_candidate(Candidate("gb", gb, lengths, truncate="max_iter"), train, val)
    separate = fit_candidate(Candidate("gb", gb, lengths), train, val)
    assert staged.losses == pytest.approx(separate.losses, rel=1e-12)
    np.testing.assert_allclose(staged.predictor.predict(val.X), separate.predictor.predict(val.X), rtol=1e-12)


def test_candidates_and_inputs_are_checked() -> None:
    est = Constant()
    with pytest.raises(InvalidInputError, match=r"grid sets unknown parameters \['max_steps'\]"):
        Candidate("c", est, grid=({"max_steps": 3},))
    with pytest.raises(InvalidInputError, match=r"truncate='level' needs an estimator with a truncated\(n\)"):
        Candidate("c", est, grid=({"level": 3},), truncate="level")
    gb = GradientBoostingAffordancePredictor(MS)
    with pytest.raises(InvalidInputError, match="every grid setting must set 'max_iter' alone"):
        Candidate("gb", gb, grid=({"max_iter": 3, "learning_rate": 0.2},), truncate="max_iter")
    with pytest.raises(InvalidInputError, match=r"object lacks fit\(\), predict\(\), get_params\(\), set_params\(\)"):
        Candidate("c", object())
    with pytest.raises(InvalidInputError, match="non-empty name"):
        Candidate("", est)
    train, val, _ = group_split(problem(), seed=5)
    with pytest.raises(InvalidInputError, match=r"candidate names must be distinct, got \['a', 'a'\]"):
        select_learner(train, val, [Candidate("a", est), Candidate("a", est)])
    other = AffordanceDataset(val.X, val.Y[:, :1], MS[:1])
    with pytest.raises(MeasurementMismatchError, match="validation has"):
        select_learner(train, other, [Candidate("a", est)])
    narrow = Constant(measurements=tuple(MS[:1]))
    with pytest.raises(MeasurementMismatchError, match=r"candidate 'n' predicts \['success'\], not \['cost'\]"):
        select_learner(train, val, [Candidate("n", narrow)])
    with pytest.raises(InvalidInputError, match="the validation rows are empty"):
        select_learner(train, val.subset(np.zeros(0, dtype=int)), [Candidate("a", est)])


def test_the_package_exports_the_workflow_names() -> None:
    import affordance
    from affordance.splits import group_split as direct_split

    assert affordance.select_learner is select_learner and affordance.group_split is direct_split
    assert {"select_learner", "group_split"} <= set(affordance.__all__) & set(dir(affordance))
