"""Conformance checks: they pass on good objects and each one fails on a deliberately broken one."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import pytest
from intent_fakes import (
    PAPER_MS,
    IdentityPredictor,
    RidgePredictor,
    ShiftedSamplesPredictor,
    regression_data,
)
from pydantic import Field, model_validator

from affordance import Measurement
from affordance.checks import check_filter, check_intent, check_measurement, check_predictor
from affordance.errors import CheckFailedError, InvalidInputError, NotFittedError
from affordance.filters import PAPER_INTENTS, IntentFilter
from affordance.intents import (
    AllOf,
    AnyOf,
    AtLeast,
    AtMost,
    Intent,
    MatchesDistribution,
    Metric,
    NearBest,
    SetDistance,
    TopK,
    TotalVariation,
    ViolationProbability,
    Wasserstein1,
    Within,
)

ALL_METRICS = [SetDistance(), SetDistance(norm="euclidean"), ViolationProbability(), ViolationProbability(bernoulli=True),
               TotalVariation(), Wasserstein1()]


# ----------------------------------------------------------------------------- measurements


@pytest.mark.parametrize("m", [*PAPER_MS, Measurement("t", kind="value", bounds=(0, 5), unit="s")])
def test_check_measurement_passes(m: Measurement) -> None:
    assert check_measurement(m) == (
        "measurement_type", "measurement_valid", "measurement_bounds", "measurement_json_round_trip", "measurement_hash",
    )


class InvertedBounds(Measurement):
    @property
    def resolved_bounds(self) -> tuple[float, float]:
        return (1.0, 0.0)


class SkipsValidation(Measurement):
    @model_validator(mode="after")
    def _validate(self) -> SkipsValidation:
        return self


@pytest.mark.parametrize(
    ("m", "match"),
    [
        ("success", r"^measurement measurement_type: expected a Measurement, got str"),
        (Measurement.model_construct(name="p", kind="probability", bounds=(0.0, 2.0), unit="", description=""),
         r"(?s)^measurement measurement_valid: .* does not validate: .*probability measurement needs bounds within \[0, 1\]"),
        (Measurement.model_construct(name="bad name!", kind="value", bounds=None, unit="", description=""),
         r"(?s)^measurement measurement_valid: .*must start with a letter"),
        (InvertedBounds.model_construct(name="x", kind="value", bounds=None, unit="", description=""),
         r"(?s)^measurement measurement_valid: .*bounds None must satisfy low < high"),
        (SkipsValidation("p", kind="probability", bounds=(0.0, 2.0)),
         r"^measurement measurement_bounds: 'p': probability bounds \(0.0, 2.0\) leave \[0, 1\]"),
        (SkipsValidation("v", bounds=(3.0, 1.0)), r"^measurement measurement_bounds: 'v': bounds \(3.0, 1.0\) need low < high"),
    ],
)
def test_check_measurement_fails(m: Any, match: str) -> None:
    with pytest.raises(CheckFailedError, match=match):
        check_measurement(m)


# ----------------------------------------------------------------------------- intents


@pytest.mark.parametrize("case", list(PAPER_INTENTS))
def test_check_intent_passes_on_paper_intents(case: str) -> None:
    ran = check_intent(PAPER_INTENTS[case], PAPER_MS, metrics=ALL_METRICS)
    assert ran == ("intent_type", "measurement_names", "json_round_trip", "hash_stable", "binds_to_measurements",
                   "boxes_declared", "desired_set_nonempty", "distance_values", "zero_inside", "vectorised_equals_rows",
                   "satisfied_monotone_in_epsilon")


@pytest.mark.parametrize(
    "intent",
    [
        Within("ngom", 0.1, 0.2),
        AnyOf([AllOf([AtLeast("success", 0.9), AtMost("drop", 0.05)]), Within("ngom", 0.0, 0.01)]),
        AllOf([AnyOf([AtMost("success", 0.1), AtLeast("success", 0.9)]), AtMost("ngom", -0.5)]),
    ],
)
def test_check_intent_passes_on_composites(intent: Intent) -> None:
    check_intent(intent, PAPER_MS, metrics=ALL_METRICS)


def test_check_intent_on_distribution_intents() -> None:
    intent = AllOf([MatchesDistribution("ngom", samples=[0.1, 0.3]), MatchesDistribution("success", bernoulli=0.9)])
    check_intent(intent, PAPER_MS, metrics=[TotalVariation(), Wasserstein1(), Wasserstein1(samples=False)])
    # without metrics: the two a target distribution needs
    assert check_intent(intent, PAPER_MS) == ("intent_type", "measurement_names", "json_round_trip", "hash_stable",
                                              "binds_to_measurements", "distance_values", "vectorised_equals_rows",
                                              "satisfied_monotone_in_epsilon")


class UnregisteredIntent(AtLeast):
    """A user intent with its own tag: it registers itself, so intent_from_json restores it too."""

    type: Literal["unregistered"] = Field("unregistered", repr=False)  # type: ignore[assignment]


class ListThreshold(AtLeast):
    type: Literal["list_threshold"] = Field("list_threshold", repr=False)  # type: ignore[assignment]
    tags: list[str] = Field(default_factory=list)


class UnboundIntent(AtLeast):
    type: Literal["unbound"] = Field("unbound", repr=False)  # type: ignore[assignment]

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return ("success", "success")


class StrictSatisfied(AtLeast):
    """Broken: satisfied compares against half of epsilon (not d <= epsilon)."""

    type: Literal["strict"] = Field("strict", repr=False)  # type: ignore[assignment]

    def satisfied(self, Y: Any, measurements: Any, epsilon: float = 0.0, metric: Metric | None = None) -> np.ndarray:
        d = self.distance(Y, measurements, metric)
        return d <= epsilon / 2


class NonMonotone(AtLeast):
    """Broken: fewer points satisfied as epsilon grows (consistent with a distance that is not one)."""

    type: Literal["non_monotone"] = Field("non_monotone", repr=False)  # type: ignore[assignment]

    def satisfied(self, Y: Any, measurements: Any, epsilon: float = 0.0, metric: Metric | None = None) -> np.ndarray:
        d = self.distance(Y, measurements, metric)
        return d <= (1.0 if epsilon == 0 else epsilon)


class NegativeMetric(SetDistance):
    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Any) -> np.ndarray:
        return super()._distance(intent, Y, measurements) - 0.01


class OffsetMetric(SetDistance):
    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Any) -> np.ndarray:
        return super()._distance(intent, Y, measurements) + 0.01


class BatchMetric(SetDistance):
    """Broken: normalises by the batch (row-by-row results differ)."""

    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Any) -> np.ndarray:
        d = super()._distance(intent, Y, measurements)
        return d / (1.0 + d.sum())


class ShapeMetric(SetDistance):
    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Any) -> np.ndarray:
        return super()._distance(intent, Y, measurements)[:, None]


class NaNMetric(SetDistance):
    def _distance(self, intent: Intent, Y: np.ndarray, measurements: Any) -> np.ndarray:
        return super()._distance(intent, Y, measurements) * np.nan


def test_user_defined_intent_passes_top_level_checks() -> None:
    check_intent(UnregisteredIntent("success", 0.5), PAPER_MS)


@pytest.mark.parametrize(
    ("intent", "metrics", "match"),
    [
        ("success >= 0.8", None, r"^intent intent_type: expected an Intent, got str"),
        (UnboundIntent("success", 0.5), None, r"^intent measurement_names: names repeat"),
        (ListThreshold("success", 0.5), None, r"^intent hash_stable: .* is not hashable"),
        (AtLeast("success", 1.5), None, r"^intent binds_to_measurements: .*threshold 1.5 is outside \[0, 1\]"),
        (AtLeast("cost", 0.5), None, r"^intent binds_to_measurements: unknown measurement 'cost'"),
        (AtLeast("success", 0.5), [NegativeMetric()], r"^intent distance_nonnegative: NegativeMetric"),
        (AtLeast("success", 0.5), [OffsetMetric()], r"^intent zero_inside: OffsetMetric.* gives d = 0.01 at \["),
        (AtLeast("success", 0.5), [BatchMetric()], r"^intent vectorised_equals_rows: BatchMetric.*: row \d+ gives"),
        (AtLeast("success", 0.5), [ShapeMetric()], r"^intent distance_shape: ShapeMetric.* returned shape \(64, 1\), expected \(64,\)"),
        (AtLeast("success", 0.5), [NaNMetric()], r"^intent distance_finite: NaNMetric"),
        (StrictSatisfied("success", 0.5), None, r"^intent satisfied_matches_distance: .*satisfied\(epsilon=[0-9.]+\) differs from distance <= "),
        (NonMonotone("success", 0.5), None, r"^intent satisfied_matches_distance|^intent satisfied_monotone_in_epsilon"),
        (MatchesDistribution("success", bernoulli=0.5), [SetDistance()],
         r"^intent accepts_metric: InvalidIntentError: .*names a target distribution, which SetDistance.* cannot measure"),
    ],
)
def test_check_intent_fails(intent: Any, metrics: list[Metric] | None, match: str) -> None:
    with pytest.raises(CheckFailedError, match=match):
        check_intent(intent, PAPER_MS, metrics=metrics)


class RenamingIntent(AtLeast):
    """Broken: writes a ``type`` tag that the built-in loader reads as a different class."""

    def model_dump_json(self, **kwargs: Any) -> str:
        return super().model_dump_json(**kwargs).replace('"at_least"', '"at_most"')


def test_check_intent_json_round_trip_can_fail() -> None:
    with pytest.raises(CheckFailedError, match=r"^intent json_round_trip: "):
        check_intent(RenamingIntent("success", 0.5), PAPER_MS)


# ----------------------------------------------------------------------------- predictors


EXPECTED_ESTIMATOR_CHECKS = ("protocol", "get_params_clone", "not_fitted_error", "fit_returns_self", "predict_shape",
                             "probability_range", "predict_deterministic", "fit_deterministic", "rejects_nan",
                             "rejects_wrong_n_features", "save_load_round_trip")


def test_check_predictor_passes_on_an_estimator_and_a_factory() -> None:
    X, Y = regression_data()
    assert check_predictor(RidgePredictor(random_state=0), X, Y) == EXPECTED_ESTIMATOR_CHECKS
    assert check_predictor(lambda: RidgePredictor(alpha=0.5, random_state=3), X, Y) == EXPECTED_ESTIMATOR_CHECKS
    assert check_predictor(RidgePredictor(random_state=None), X, Y) == EXPECTED_ESTIMATOR_CHECKS


def test_check_predictor_on_fitted_protocol_objects() -> None:
    X = np.random.default_rng(0).uniform(size=(10, 3))
    ran = check_predictor(IdentityPredictor(), X, X, skip={"rejects_wrong_n_features"})  # it reads the first m columns
    assert ran == ("protocol", "predict_shape", "probability_range", "predict_deterministic", "rejects_nan")
    with pytest.raises(CheckFailedError, match=r"^predictor rejects_wrong_n_features: predict\(X with 4 features\) was accepted"):
        check_predictor(IdentityPredictor(), X, X)


def test_check_predictor_distributional() -> None:
    X = np.random.default_rng(0).uniform(size=(10, 3))
    pred = ShiftedSamplesPredictor(np.zeros((3, 3)))
    ran = check_predictor(pred, X, X, skip={"rejects_wrong_n_features"})
    assert "predict_samples_shape" in ran and "rejects_wrong_n_features" not in ran


def test_check_predictor_on_the_mlp() -> None:
    pytest.importorskip("torch")
    from affordance.predictors import MLPAffordancePredictor

    X, Y = regression_data(48, 4)
    make = lambda: MLPAffordancePredictor(PAPER_MS, hidden_sizes=(8,), max_steps=10, batch_size=16, eval_every=5,  # noqa: E731
                                          random_state=0, n_threads=1)
    assert check_predictor(make, X, Y) == EXPECTED_ESTIMATOR_CHECKS


class FitReturnsNone(RidgePredictor):
    def fit(self, X: Any, Y: Any) -> Any:  # type: ignore[override]
        super().fit(X, Y)
        return None


class PredictsBeforeFit(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        if not hasattr(self, "coef_"):
            return np.zeros((len(X), 3))
        return super().predict(X)


class WrongError(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        if not hasattr(self, "coef_"):
            raise AttributeError("coef_")
        return super().predict(X)


class RawProbabilities(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        out = super().predict(X)
        out[:, 0] = out[:, 0] * 4 - 2
        return out


class IntOutput(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        return np.round(super().predict(X)).astype(int)


class NaNOutput(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        out = super().predict(X)
        out[0, 2] = np.nan
        return out


class TransposedOutput(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        return super().predict(X).T


_COUNTER = {"fits": 0}


class IgnoresSeed(RidgePredictor):
    def fit(self, X: Any, Y: Any) -> IgnoresSeed:
        super().fit(X, Y)
        _COUNTER["fits"] += 1
        self.coef_ = self.coef_ + 0.01 * _COUNTER["fits"]
        return self


class NoisyPredict(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        _COUNTER["fits"] += 1
        return super().predict(X) * (1.0 - 1e-3 * (_COUNTER["fits"] % 2))


class AcceptsNaN(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        if not hasattr(self, "coef_"):
            raise NotFittedError("not fitted")
        return self._design(np.nan_to_num(np.asarray(X, dtype=float))) @ self.coef_ * 0 + 0.5


class FitAcceptsNaN(RidgePredictor):
    def fit(self, X: Any, Y: Any) -> FitAcceptsNaN:
        return super().fit(np.nan_to_num(np.asarray(X, dtype=float)), Y)


class IgnoresExtraFeatures(RidgePredictor):
    def predict(self, X: Any) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if hasattr(self, "n_features_in_") and X.ndim == 2:
            X = X[:, : self.n_features_in_]
        return super().predict(X)


class LossySave(RidgePredictor):
    @classmethod
    def load(cls, path: Any) -> LossySave:
        est = super().load(path)
        est.coef_ = est.coef_ * 0.5  # type: ignore[attr-defined]
        return est  # type: ignore[return-value]


class BadClone(RidgePredictor):
    def __init__(self, measurements: Any = PAPER_MS, alpha: float = 1.0, random_state: int | None = None) -> None:
        super().__init__(measurements, alpha * 2, random_state)


class WrongMeasurements(RidgePredictor):
    pass


@pytest.mark.parametrize(
    ("est", "match"),
    [
        (FitReturnsNone(random_state=0), r"^predictor fit_returns_self: fit returned None, expected the estimator itself"),
        (PredictsBeforeFit(random_state=0), r"^predictor not_fitted_error: predict before fit returned instead of raising"),
        (WrongError(random_state=0), r"^predictor not_fitted_error: predict before fit raised AttributeError"),
        (RawProbabilities(random_state=0), r"^predictor probability_range: 'success' predicted in \["),
        (IntOutput(random_state=0), r"^predictor predict_shape: predict returned dtype int64, expected floats"),
        (NaNOutput(random_state=0), r"^predictor predict_finite: predict returned NaN/inf"),
        (TransposedOutput(random_state=0), r"^predictor predict_shape: predict returned ndarray of shape \(3, 40\), expected \(40, 3\)"),
        (IgnoresSeed(random_state=0), r"^predictor fit_deterministic: two fits with the same random_state differ by up to"),
        (NoisyPredict(random_state=0), r"^predictor predict_deterministic: two predict calls on the same X differ"),
        (AcceptsNaN(random_state=0), r"^predictor rejects_nan: predict\(X with NaN\) was accepted, expected an InvalidInputError"),
        (FitAcceptsNaN(random_state=0), r"^predictor rejects_nan: fit\(X with NaN, Y\) was accepted"),
        (IgnoresExtraFeatures(random_state=0), r"^predictor rejects_wrong_n_features: predict\(X with 5 features\) was accepted"),
        (LossySave(random_state=0), r"^predictor save_load_round_trip: loaded predictions differ by up to"),
        (BadClone(random_state=0), r"^predictor get_params_clone: "),
        (WrongMeasurements(measurements=PAPER_MS[:2], random_state=0), r"^predictor protocol: 2 measurements but Y has 3 columns"),
        (RidgePredictor(measurements=[PAPER_MS[0], PAPER_MS[0], PAPER_MS[1]]), r"^predictor protocol: bad measurements: .*repeated"),
    ],
)
def test_check_predictor_fails(est: Any, match: str) -> None:
    X, Y = regression_data()
    with pytest.raises(CheckFailedError, match=match):
        check_predictor(est, X, Y)


def test_check_predictor_skip_and_input_validation() -> None:
    X, Y = regression_data()
    ran = check_predictor(AcceptsNaN(random_state=0), X, Y, skip={"rejects_nan", "probability_range", "rejects_wrong_n_features"})
    assert "rejects_nan" not in ran and "predict_shape" in ran
    with pytest.raises(InvalidInputError, match=r"needs X \(n, d\) and Y \(n, m\) with n >= 2"):
        check_predictor(RidgePredictor(), X[:5], Y)
    with pytest.raises(CheckFailedError, match=r"^predictor protocol: object lacks"):
        check_predictor(object(), X, Y)


# ----------------------------------------------------------------------------- filters


def test_check_filter_passes_on_intent_filters() -> None:
    X = np.random.default_rng(0).uniform(size=(30, 3))
    for case in ("I:0.8", "IV:0.9-0.1"):
        ran = check_filter(IntentFilter(IdentityPredictor(), PAPER_INTENTS[case]), X)
        assert ran == ("protocol", "accept_mask", "no_mutation", "deterministic", "row_independent", "rejects_nan",
                       "scores_consistent")
    sampled = IntentFilter(ShiftedSamplesPredictor(np.zeros((2, 3))), AtLeast("success", 0.5), ViolationProbability())
    check_filter(sampled, X)


class ListMask:
    def accept(self, X: np.ndarray) -> list[bool]:
        return [True] * len(X)


class IntMask:
    def accept(self, X: np.ndarray) -> np.ndarray:
        return np.ones(len(X), dtype=int)


class Mutates:
    def accept(self, X: np.ndarray) -> np.ndarray:
        X[:, 0] = 0.0
        return np.ones(len(X), dtype=bool)


class Flaky:
    calls = 0

    def accept(self, X: np.ndarray) -> np.ndarray:
        Flaky.calls += 1
        return np.full(len(X), Flaky.calls % 2 == 0)


class PositionDependent:
    def accept(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if not np.all(np.isfinite(X)):
            raise InvalidInputError("NaN")
        return np.arange(len(X)) % 2 == 0


class NoValidation:
    def accept(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X)[:, 0] > 0.5


class LyingScores(IntentFilter):
    def scores(self, X: np.ndarray) -> np.ndarray:
        return super().scores(X) - 1.0


@pytest.mark.parametrize(
    ("flt", "match"),
    [
        (object(), r"^filter protocol: object has no accept\(X\)"),
        (ListMask(), r"^filter accept_mask: accept returned list"),
        (IntMask(), r"^filter accept_mask: accept returned ndarray int64 of shape \(30,\), expected bool \(30,\)"),
        (Mutates(), r"^filter no_mutation: accept modified its input X"),
        (Flaky(), r"^filter deterministic: two accept calls on the same X differ"),
        (PositionDependent(), r"^filter row_independent: accept on permuted rows is not the permuted mask"),
        (NoValidation(), r"^filter rejects_nan: accept\(X with NaN\) was accepted"),
        (LyingScores(IdentityPredictor(), AtLeast("success", 0.5)), r"^filter scores_consistent"),
    ],
)
def test_check_filter_fails(flt: Any, match: str) -> None:
    X = np.random.default_rng(1).uniform(size=(30, 3))
    with pytest.raises(CheckFailedError, match=match):
        check_filter(flt, X)


def test_check_filter_validates_its_input() -> None:
    with pytest.raises(InvalidInputError, match=r"check_filter needs X of shape \(n, d\) with n >= 1, got \(0, 3\)"):
        check_filter(NoValidation(), np.zeros((0, 3)))
    assert "rejects_nan" not in check_filter(NoValidation(), np.ones((4, 3)), skip={"rejects_nan"})


def test_check_predictor_leaves_the_callers_estimator_unfitted() -> None:
    X, Y = regression_data()
    est = RidgePredictor(random_state=0)
    check_predictor(est, X, Y)
    assert not hasattr(est, "coef_")


# ----------------------------------------------------------------------------- user intents: only CheckFailedError


class UndeclaredBox(AtLeast):
    """Broken: a box on a measurement its names do not list (leaked KeyError from checks.py once)."""

    type: Literal["g_undeclared_box"] = Field("g_undeclared_box", repr=False)  # type: ignore[assignment]

    def boxes(self) -> tuple[dict[str, tuple[float, float]], ...]:
        return ({self.measurement: (self.threshold, np.inf), "ngom": (-np.inf, 0.2)},)


class Raising(Intent):
    """Broken: its own distance raises a KeyError."""

    type: Literal["g_raising"] = "g_raising"

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return ("success",)

    def distance(self, Y: Any, measurements: Any, metric: Any = None) -> np.ndarray:
        raise KeyError("oops")


class Unreachable(Intent):
    """y_success + y_drop >= limit: with limit 3 no probability pair reaches it."""

    type: Literal["g_unreachable"] = "g_unreachable"
    limit: float

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return ("success", "drop")

    def distance(self, Y: Any, measurements: Any, metric: Any = None) -> np.ndarray:
        y = self.columns(Y, measurements)
        return np.maximum(self.limit - y["success"] - y["drop"], 0.0)


class PeekingRelative(AtLeast):
    """Broken relative intent: a candidate's distance depends on its position, not on its state."""

    type: Literal["g_peeking"] = Field("g_peeking", repr=False)  # type: ignore[assignment]

    @property
    def relative(self) -> bool:
        return True

    def distance(self, Y: Any, measurements: Any, metric: Any = None, *, groups: Any = None) -> np.ndarray:
        d = super().distance(Y, measurements, metric)
        return d + (np.arange(d.size) == 0)


ILLEGAL_MS = (Measurement("illegal", kind="value", bounds=(0.0, 30.0)),)


@pytest.mark.parametrize(
    ("intent", "ms", "kw", "match"),
    [
        (UndeclaredBox("success", 0.5), PAPER_MS, {},
         r"^intent boxes_declared: a box constrains \['ngom'\], which measurement_names \('success',\) do not list"),
        (AtMost("illegal", -5), ILLEGAL_MS, {},
         r"^intent desired_set_nonempty: the desired set of .* is empty within the measurements' bounds: it needs "
         r"illegal <= -5.0 but 'illegal' takes values in \[0.0, 30.0\]"),
        (AllOf([AtLeast("illegal", 10), AtMost("ngom", 1)]), (*ILLEGAL_MS, PAPER_MS[2]), {"n": 8}, None),
        (AnyOf([AtMost("illegal", -1), AtLeast("illegal", 40)]), ILLEGAL_MS, {}, r"^intent desired_set_nonempty: "),
        (Raising(), PAPER_MS, {}, r"^intent distance_computes: SetDistance.* raised KeyError: 'oops'"),
        (Unreachable(limit=3.0), PAPER_MS, {},
         r"^intent desired_set_nonempty: no probe point .* has distance 0 .*pass points of it as inside="),
        (Unreachable(limit=1.5), PAPER_MS, {"inside": [[0.5, 0.5, 0.0]]},
         r"^intent zero_inside: SetDistance.* gives d = 0.5 at \[0.5, 0.5, 0.0\], a point passed as inside="),
        (PeekingRelative("success", 0.5), PAPER_MS, {}, r"^intent states_independent: "),
        (NearBest("success", 0.1), PAPER_MS, {"metrics": [ViolationProbability()]},
         r"^intent accepts_metric: InvalidIntentError: .*measure it with SetDistance"),
        (AtLeast("success", 0.5), [PAPER_MS[0], PAPER_MS[0]], {}, r"^intent measurements: .*repeated"),
    ],
)
def test_check_intent_raises_only_check_failed_errors(intent: Intent, ms: Any, kw: dict[str, Any], match: str | None) -> None:
    if match is None:  # the control case: a reachable set on a bounded measurement passes
        assert "desired_set_nonempty" in check_intent(intent, ms, **kw)
        return
    with pytest.raises(CheckFailedError, match=match):
        check_intent(intent, ms, **kw)


def test_check_intent_on_intents_that_are_not_boxes() -> None:
    ran = check_intent(Unreachable(limit=1.5), PAPER_MS)  # reachable: success + drop >= 1.5
    assert ran == ("intent_type", "measurement_names", "json_round_trip", "hash_stable", "binds_to_measurements",
                   "desired_set_nonempty", "distance_values", "vectorised_equals_rows", "satisfied_monotone_in_epsilon")
    ran = check_intent(Unreachable(limit=1.99), PAPER_MS, inside=[[1.0, 1.0, 0.0]])  # too small for the probes
    assert "zero_inside" in ran and "desired_set_nonempty" in ran
    with pytest.raises(CheckFailedError, match=r"^intent desired_set_nonempty"):
        check_intent(Unreachable(limit=1.99), PAPER_MS, n=8)
    ran = check_intent(AllOf([AtLeast("success", 0.6), NearBest("success", 0.05)]), PAPER_MS)
    assert ran[-3:] == ("states_independent", "permutation_equivariant", "satisfied_monotone_in_epsilon")
    with pytest.raises(InvalidInputError, match=r"is relative: .*inside= does not apply"):
        check_intent(NearBest("success", 0.05), PAPER_MS, inside=[[1.0, 0.0, 0.0]])


def test_check_filter_on_a_relative_filter_can_fail() -> None:
    X = np.random.default_rng(1).uniform(0, 1, (10, 3))
    good = IntentFilter(IdentityPredictor(), TopK("success", 2))
    assert check_filter(good, X)[4] == "states_independent"

    class IgnoresGroups(IntentFilter):
        def accept(self, X: np.ndarray, groups: Any = None) -> np.ndarray:
            return super().accept(X)  # scores the whole batch as one state

    with pytest.raises(CheckFailedError, match=r"^filter states_independent: state \d accepted alone differs"):
        check_filter(IgnoresGroups(IdentityPredictor(), TopK("success", 2)), X)
