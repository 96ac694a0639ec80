"""Intents: construction, validation, equality/hash, JSON round trips, desired sets, binding."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from intent_fakes import PAPER_MS, IdentityPredictor, ShiftedSamplesPredictor
from pydantic import ValidationError

from affordance import Measurement
from affordance.checks import check_filter, check_intent
from affordance.errors import (
    InvalidInputError,
    InvalidIntentError,
    MeasurementMismatchError,
    ShapeError,
    UnknownMeasurementError,
)
from affordance.filters import IntentFilter
from affordance.intents import (
    AllOf,
    AnyOf,
    AtLeast,
    AtMost,
    Intent,
    MatchesDistribution,
    NearBest,
    SetDistance,
    TopK,
    TotalVariation,
    ViolationProbability,
    Wasserstein1,
    Within,
    intent_from_dict,
    intent_from_json,
)

ALL_KINDS = [
    AtLeast("success", 0.8),
    AtMost("ngom", 0.2),
    Within("drop", 0.1, 0.3),
    MatchesDistribution("ngom", samples=[0.1, 0.2, 0.25], weights=[1, 2, 1]),
    MatchesDistribution("success", bernoulli=0.9),
    AllOf([AtLeast("success", 0.8), AtMost("ngom", 0.2)]),
    AnyOf([AllOf([AtLeast("success", 0.9), AtMost("drop", 0.1)]), Within("ngom", 0.0, 0.05)]),
]


def test_design_section_3_runs_exactly() -> None:
    pred = IdentityPredictor(PAPER_MS)
    X = np.array([[0.9, 0.0, 0.1], [0.7, 0.0, 0.1], [0.9, 0.0, 0.3], [0.8, 0.5, 0.2]])
    intent = AllOf([AtLeast("success", 0.8), AtMost("ngom", 0.2)])  # strategy IV
    mask = IntentFilter(pred, intent).accept(X)
    assert mask.dtype == bool and mask.shape == (4,)
    assert mask.tolist() == [True, False, False, True]


def test_positional_and_keyword_construction_agree() -> None:
    assert AtLeast("success", 0.8) == AtLeast(measurement="success", threshold=0.8)
    assert AtMost("ngom", 1) == AtMost(measurement="ngom", threshold=1.0)
    assert Within("x", 0, 1) == Within(measurement="x", low=0.0, high=1.0)
    a = [AtLeast("a", 1.0)]
    assert AllOf(a) == AllOf(intents=a) == AllOf(tuple(a))
    assert AtLeast("s", np.float32(0.5)).threshold == 0.5


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: AtLeast("s", math.nan), r"threshold must be a finite number, got nan"),
        (lambda: AtMost("s", math.inf), r"threshold must be a finite number, got inf"),
        (lambda: Within("s", 0.5, 0.4), r"low must be <= high, got low=0.5 > high=0.4"),
        (lambda: Within("s", -math.inf, 0.4), r"low must be a finite number"),
        (lambda: AllOf([]), r"AllOf needs at least one intent"),
        (lambda: AnyOf([]), r"AnyOf needs at least one intent"),
        (lambda: AllOf([AtLeast("x", 0.8), AtMost("x", 0.2)]), r"the desired set is empty"),
        (lambda: AtLeast("s", True), r"threshold: expected a real number, got bool True"),
        (lambda: AtLeast("s", "0.5"), r"threshold: expected a real number, got str '0.5'"),
        (lambda: AtLeast("", 0.5), r"measurement name must be a non-empty string"),
        (lambda: AtLeast("s", 0.5, color="red"), r"color: Extra inputs are not permitted"),
        (lambda: AtLeast("s"), r"threshold: Field required"),
        (lambda: AllOf(AtLeast("s", 0.5)), r"AllOf takes a list of intents, got a single AtLeast"),
        (lambda: MatchesDistribution("s"), r"give exactly one of samples=... or bernoulli=..."),
        (lambda: MatchesDistribution("s", samples=[1.0], bernoulli=0.5), r"give exactly one of"),
        (lambda: MatchesDistribution("s", bernoulli=1.5), r"bernoulli must be a probability in \[0, 1\], got 1.5"),
        (lambda: MatchesDistribution("s", samples=[]), r"samples must hold at least one value"),
        (lambda: MatchesDistribution("s", samples=[0.0, math.nan]), r"samples must be finite"),
        (lambda: MatchesDistribution("s", samples=[0.0, 1.0], weights=[1.0]), r"weights has 1 entries but samples has 2"),
        (lambda: MatchesDistribution("s", samples=[0.0, 1.0], weights=[0.0, 0.0]), r"not all zero"),
    ],
)
def test_invalid_intents_raise_readable_errors(make, match) -> None:
    with pytest.raises(InvalidIntentError, match=match):
        make()


def test_invalid_intent_error_is_a_value_error_naming_the_class() -> None:
    with pytest.raises(ValueError, match=r"^invalid AtLeast\(measurement='s', threshold=nan\)"):
        AtLeast("s", math.nan)


def test_intents_are_frozen() -> None:
    intent = AtLeast("s", 0.5)
    with pytest.raises(ValidationError, match="frozen"):
        intent.threshold = 0.6  # type: ignore[misc]


def test_equality_and_hash() -> None:
    assert AtLeast("s", 0.5) != AtMost("s", 0.5)
    assert AtLeast("s", 0.5) != AtLeast("s", 0.6)
    nested_a = AnyOf([AllOf([AtLeast("s", 0.5), AtMost("n", 0.2)]), Within("d", 0, 1)])
    nested_b = AnyOf([AllOf([AtLeast("s", 0.5), AtMost("n", 0.2)]), Within("d", 0, 1)])
    assert nested_a == nested_b and hash(nested_a) == hash(nested_b)
    assert len({nested_a, nested_b, AtLeast("s", 0.5), AtLeast("s", 0.5)}) == 2
    assert AllOf([AtLeast("s", 0.5), AtMost("n", 0.2)]) != AllOf([AtMost("n", 0.2), AtLeast("s", 0.5)])


@pytest.mark.parametrize("intent", ALL_KINDS, ids=lambda i: type(i).__name__)
def test_json_round_trip_restores_the_subclass(intent: Intent) -> None:
    text = intent.model_dump_json()
    for back in (intent_from_json(text), Intent.model_validate_json(text), type(intent).model_validate_json(text),
                 intent_from_dict(intent.model_dump())):
        assert type(back) is type(intent)
        assert back == intent
        assert hash(back) == hash(intent)


def test_nested_json_keeps_every_level_typed() -> None:
    intent = AnyOf([AllOf([AtLeast("success", 0.9), AnyOf([AtMost("drop", 0.1), Within("ngom", 0, 0.1)])])])
    back = intent_from_json(intent.model_dump_json())
    assert isinstance(back, AnyOf)
    inner = back.intents[0]
    assert isinstance(inner, AllOf)
    assert isinstance(inner.intents[0], AtLeast) and isinstance(inner.intents[1], AnyOf)
    assert isinstance(inner.intents[1].intents[1], Within)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('{"type": "at_leest", "measurement": "s", "threshold": 0.5}', r"unknown intent type .at_leest.; known types"),
        ('{"type": "at_least", "measurement": "s", "threshold": null}', r"threshold"),
        ('{"type": "at_least", "measurement": "s"}', r"threshold: Field required"),
        ('{"type": "all_of", "intents": [{"type": "at_least", "measurement": "s", "threshold": 2e400}]}', r"finite"),
        ("not json", r"invalid intent JSON"),
    ],
)
def test_bad_json_raises_invalid_intent(text: str, match: str) -> None:
    with pytest.raises(InvalidIntentError, match=match):
        intent_from_json(text)


def test_subclass_model_validate_json_wraps_errors() -> None:
    with pytest.raises(InvalidIntentError, match=r"^invalid AtLeast\(measurement='s', threshold='high'\): threshold: expected a real number, got str 'high'"):
        AtLeast.model_validate_json('{"measurement": "s", "threshold": "high"}')


def test_measurement_names_in_first_use_order_without_repeats() -> None:
    intent = AllOf([AtLeast("b", 0.1), AnyOf([AtMost("a", 0.5), AtLeast("b", 0.2)]), Within("c", 0, 1)])
    assert intent.measurement_names == ("b", "a", "c")
    assert MatchesDistribution("x", bernoulli=0.3).measurement_names == ("x",)


def test_boxes_intersect_and_unite() -> None:
    assert AtLeast("s", 0.8).boxes() == ({"s": (0.8, math.inf)},)
    assert AllOf([AtLeast("s", 0.2), AtMost("s", 0.6), AtMost("n", 1.0)]).boxes() == (
        {"s": (0.2, 0.6), "n": (-math.inf, 1.0)},
    )
    union = AnyOf([AtMost("s", 0.1), AtLeast("s", 0.9)]).boxes()
    assert union == ({"s": (-math.inf, 0.1)}, {"s": (0.9, math.inf)})
    # AllOf of AnyOf multiplies out and drops the empty intersection
    prod = AllOf([AnyOf([AtMost("s", 0.1), AtLeast("s", 0.9)]), Within("s", 0.0, 0.5)]).boxes()
    assert prod == ({"s": (0.0, 0.1)},)
    assert Within("s", 0.3, 0.3).interval == (0.3, 0.3)


def test_distribution_intent_has_no_set() -> None:
    with pytest.raises(InvalidIntentError, match=r"names a target distribution, not a desired set"):
        MatchesDistribution("ngom", samples=[0.1]).boxes()


def test_target_distribution_normalised() -> None:
    values, probs = MatchesDistribution("x", samples=[1.0, 2.0], weights=[1, 3]).target()
    assert values.tolist() == [1.0, 2.0] and probs.tolist() == [0.25, 0.75]
    values, probs = MatchesDistribution("x", bernoulli=0.3).target()
    assert values.tolist() == [0.0, 1.0] and np.allclose(probs, [0.7, 0.3])
    assert MatchesDistribution("x", samples=np.array([1.0, 2.0])).samples == (1.0, 2.0)


def test_unknown_measurement_lists_the_known_names() -> None:
    with pytest.raises(UnknownMeasurementError, match=r"unknown measurement 'sucess'; known measurements: \['success', 'drop', 'ngom'\]"):
        AllOf([AtLeast("sucess", 0.8)]).check_measurements(PAPER_MS)


@pytest.mark.parametrize(
    ("intent", "match"),
    [
        (AtLeast("success", 1.2), r"threshold 1.2 is outside \[0, 1\] but 'success' is a probability measurement"),
        (AtMost("drop", -0.1), r"threshold -0.1 is outside \[0, 1\]"),
        (Within("drop", 0.5, 1.5), r"high 1.5 is outside \[0, 1\]"),
        (AllOf([AtMost("ngom", 3.0), AtLeast("success", 2.0)]), r"threshold 2.0 is outside"),
        (MatchesDistribution("ngom", bernoulli=0.5), r"a Bernoulli target needs a probability measurement, but 'ngom' has kind 'value'"),
        (MatchesDistribution("success", samples=[0.5, 1.5]), r"target samples span \[0.5, 1.5\] but 'success' takes values in \[0.0, 1.0\]"),
    ],
)
def test_binding_validates_against_measurement_kind(intent: Intent, match: str) -> None:
    with pytest.raises(InvalidIntentError, match=match):
        intent.check_measurements(PAPER_MS)


def test_value_thresholds_may_lie_anywhere() -> None:
    assert AtMost("ngom", 42.0).check_measurements(PAPER_MS) == PAPER_MS
    assert AtLeast("ngom", -3.0).check_measurements(list(PAPER_MS)) == PAPER_MS


def test_binding_rejects_bad_measurement_lists() -> None:
    with pytest.raises(MeasurementMismatchError, match=r"repeated: \['success'\]"):
        AtLeast("success", 0.5).check_measurements([PAPER_MS[0], PAPER_MS[0]])


def test_contains_is_closed() -> None:
    Y = np.array([[0.8, 0.0, 0.2], [0.79, 0.0, 0.2], [0.8, 0.0, 0.21]])
    intent = AllOf([AtLeast("success", 0.8), AtMost("ngom", 0.2)])
    assert intent.contains(Y, PAPER_MS).tolist() == [True, False, False]


def test_measurement_used_as_first_positional_argument() -> None:
    ms = [Measurement("cost", kind="value", unit="s")]
    assert AtMost("cost", 5.0).check_measurements(ms)[0].name == "cost"


def test_base_model_validate_restores_the_subclass() -> None:
    intent = AllOf([AtLeast("s", 0.5), AnyOf([AtMost("n", 0.2)])])
    back = Intent.model_validate(intent.model_dump())
    assert type(back) is AllOf and back == intent
    with pytest.raises(InvalidIntentError, match=r"^invalid AtLeast\(measurement='s'\): threshold: Field required"):
        AtLeast.model_validate({"measurement": "s"})
    with pytest.raises(InvalidIntentError, match=r"^invalid AtLeast JSON: Invalid JSON"):
        AtLeast.model_validate_json("nope")


# -- user-defined intents: registered by their own ``type`` tag ---------------------------------


def test_user_defined_intent_nests_and_round_trips() -> None:

    from pydantic import Field

    from affordance.intents import AllOf, AnyOf, AtLeast, Intent, intent_from_json
    from affordance.intents.sets import SingleMeasurementIntent

    class NearTarget(SingleMeasurementIntent):
        """|y - target| <= tolerance: a user's own intent."""

        type: Literal["test_near_target"] = Field("test_near_target", repr=False)
        target: float
        tolerance: float

        def boxes(self):  # type: ignore[no-untyped-def]
            return ({self.measurement: (self.target - self.tolerance, self.target + self.tolerance)},)

    inner = NearTarget(measurement="ngom", target=0.05, tolerance=0.01)
    intent = AllOf([AtLeast("success", 0.8), AnyOf([inner, AtLeast("success", 0.99)])])
    text = intent.model_dump_json()
    assert '"test_near_target"' in text and '"tolerance":0.01' in text
    back = intent_from_json(text)
    assert back == intent and hash(back) == hash(intent)
    assert isinstance(back.intents[1].intents[0], NearTarget)
    assert Intent.model_validate_json(inner.model_dump_json()) == inner


def test_a_second_class_cannot_take_a_used_tag() -> None:

    from pydantic import Field

    from affordance.intents.sets import AtLeast

    with pytest.raises(InvalidIntentError, match=r"type tag 'at_most' of .*Clash is already used by .*AtMost"):

        class Clash(AtLeast):
            type: Literal["at_most"] = Field("at_most", repr=False)  # type: ignore[assignment]


def test_euclidean_set_distance_of_a_tiny_violation_is_positive() -> None:
    from affordance.intents import AtLeast, SetDistance

    ms = [Measurement(name="p", kind="probability")]
    d = AtLeast("p", 1e-222).distance(np.zeros((1, 1)), ms, metric=SetDistance(norm="euclidean"))
    assert d[0] > 0  # squaring 1e-222 underflows; the scaled norm must not


# -- the documented recipe: a direct subclass of Intent with a type tag and boxes() -----------


class Band(Intent):
    """low <= y <= high on one measurement and y_other <= cap: a user's set intent, written
    as docs/concepts.md says (a tag and boxes(), nothing else)."""

    type: Literal["g_band"] = "g_band"
    name: str
    low: float
    high: float
    other: str
    cap: float

    def boxes(self) -> tuple[dict[str, tuple[float, float]], ...]:
        return ({self.name: (self.low, self.high), self.other: (-math.inf, self.cap)},)


class Budget(Intent):
    """sum_j w_j y_j <= budget: a linear constraint on expected values, not a union of boxes."""

    type: Literal["g_budget"] = "g_budget"
    weights: dict[str, float]
    budget: float

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return tuple(self.weights)

    def distance(self, Y: Any, measurements: Any, metric: Any = None) -> np.ndarray:
        y = self.columns(Y, measurements)
        return np.maximum(sum(w * y[name] for name, w in self.weights.items()) - self.budget, 0.0)

    def __hash__(self) -> int:
        return hash((self.type, tuple(sorted(self.weights.items())), self.budget))


COST_MS = (
    Measurement("success", kind="probability"),
    Measurement("drop", kind="probability"),
    Measurement("steps", kind="value", bounds=(0.0, 200.0)),
)


def test_a_direct_subclass_with_a_tag_and_boxes_works_everywhere() -> None:
    band = Band(name="steps", low=5.0, high=12.0, other="drop", cap=0.1)
    assert band.measurement_names == ("steps", "drop")  # derived from the boxes
    assert band.has_boxes and not band.own_distance and not band.relative
    Y = np.array([[0.9, 0.05, 6.0], [0.9, 0.2, 6.0], [0.9, 0.05, 13.0]])
    assert band.contains(Y, COST_MS).tolist() == [True, False, False]
    assert IntentFilter(IdentityPredictor(COST_MS), band).scores(Y).tolist() == [0.0, pytest.approx(0.1), 1.0]
    ran = check_intent(band, COST_MS, metrics=[SetDistance(), ViolationProbability(), TotalVariation(), Wasserstein1()])
    assert "desired_set_nonempty" in ran and "zero_inside" in ran
    # its JSON names its module, and it nests and round-trips like a built-in intent
    assert json.loads(band.model_dump_json())["module"] == type(band).__module__
    nested = AllOf([AtLeast("success", 0.5), AnyOf([band, AtMost("steps", 1.0)])])
    assert intent_from_json(nested.model_dump_json()) == nested
    # a mixed tree with a target distribution: the distribution metrics measure the band too
    mixed = AllOf([band, MatchesDistribution("success", bernoulli=0.9)])
    d = mixed.distance(Y[None], COST_MS, TotalVariation())
    assert d.tolist() == [pytest.approx(0.0), pytest.approx(1.0), pytest.approx(1.0)]


def test_a_class_that_defines_no_desired_set_is_refused_at_definition() -> None:
    with pytest.raises(InvalidIntentError, match=r"g_nothing.*must define boxes\(\) .* or distance\(\)"):

        class Nothing(Intent):
            type: Literal["g_nothing"] = "g_nothing"

    with pytest.raises(InvalidIntentError, match=r"defines distance\(\) but no boxes\(\), so it must also define the measurement_names"):

        class NoNames(Intent):
            type: Literal["g_no_names"] = "g_no_names"

            def distance(self, Y: Any, measurements: Any, metric: Any = None) -> np.ndarray:
                return np.zeros(len(Y))

    with pytest.raises(InvalidIntentError, match=r"field named 'module', which is reserved"):

        class Moduled(AtLeast):
            type: Literal["g_moduled"] = "g_moduled"  # type: ignore[assignment]
            module: str = "x"


# -- intents that are not boxes: their own distance is the one used ----------------------------


def test_a_user_distance_is_honoured_by_the_filter_and_in_composites() -> None:
    budget = Budget(weights={"drop": 100.0, "steps": 1.0}, budget=30.0)  # expected cost <= 30
    Y = np.array([[0.9, 0.1, 15.0], [0.9, 0.2, 15.0], [0.4, 0.0, 29.0], [0.9, 0.0, 31.0]])
    flt = IntentFilter(IdentityPredictor(COST_MS), budget)
    assert flt.scores(Y).tolist() == pytest.approx([0.0, 5.0, 0.0, 1.0])
    assert flt.accept(Y).tolist() == [True, False, True, False]
    assert np.array_equal(flt.score_predictions(flt.predict(Y)), flt.scores(Y))
    both = AllOf([AtLeast("success", 0.5), budget])  # max of the components' distances
    assert both.own_distance and not both.has_boxes
    assert IntentFilter(IdentityPredictor(COST_MS), both).scores(Y).tolist() == pytest.approx([0.0, 5.0, 0.1, 1.0])
    either = AnyOf([AtLeast("success", 0.95), budget])  # min
    assert IntentFilter(IdentityPredictor(COST_MS), either).scores(Y).tolist() == pytest.approx([0.0, 0.05, 0.0, 0.05])
    assert either.contains(Y, COST_MS).tolist() == [True, False, True, False]
    check_intent(budget, COST_MS)
    check_intent(both, COST_MS)
    assert intent_from_json(both.model_dump_json()) == both
    # a metric asked to measure it directly says what to call instead
    with pytest.raises(InvalidIntentError, match=r"Budget defines no boxes\(\).*intent.distance\(Y, measurements\)"):
        SetDistance().distance(budget, Y, COST_MS)


# -- relative intents ---------------------------------------------------------------------------


def test_near_best_and_top_k_compare_the_candidates_of_each_state() -> None:
    ms = COST_MS
    Y = np.array([[0.90, 0, 3.0], [0.86, 0, 1.0], [0.50, 0, 2.0], [0.70, 0, 9.0], [0.72, 0, 8.0]])
    states = np.array(["a", "a", "a", "b", "b"])
    near = NearBest("success", 0.05)
    assert near.distance(Y, ms, groups=states).tolist() == pytest.approx([0, 0, 0.35, 0, 0])
    assert near.distance(Y, ms).tolist() == pytest.approx([0, 0, 0.35, 0.15, 0.13])  # one state of 5
    assert TopK("success", 1).distance(Y, ms, groups=states).tolist() == pytest.approx([0, 0.04, 0.4, 0.02, 0])
    assert TopK("steps", 2, sense="min").distance(Y, ms, groups=states).tolist() == pytest.approx([1, 0, 0, 0, 0])
    assert TopK("success", 9).distance(Y, ms, groups=states).tolist() == [0.0] * 5  # k >= the state's size
    ties = np.array([[0.5, 0, 0], [0.5, 0, 0], [0.4, 0, 0]])
    assert TopK("success", 1).satisfied(ties, ms).tolist() == [True, True, False]  # ties with the k-th enter
    assert NearBest("steps", 1.0, sense="min").distance(Y, ms, SetDistance(scale={"steps": 2.0}), groups=states).tolist() \
        == pytest.approx([0.5, 0, 0, 0, 0])
    # the filter: per state without groups, or a batch of states with them
    flt = IntentFilter(IdentityPredictor(ms), AllOf([AtLeast("success", 0.6), near]))
    assert flt.relative
    assert flt.accept(Y, groups=states).tolist() == [True, True, False, True, True]
    assert flt.accept(Y[:3]).tolist() == [True, True, False]
    assert flt.accept(Y).tolist() == [True, True, False, False, False]
    for intent in (near, TopK("steps", 2, sense="min"), AllOf([AtLeast("success", 0.6), near])):
        assert intent_from_json(intent.model_dump_json()) == intent
        assert "states_independent" in check_intent(intent, ms)
    assert "states_independent" in check_filter(flt, np.random.default_rng(0).uniform(0, 1, (12, 3)))


@pytest.mark.parametrize(
    ("make", "error", "match"),
    [
        (lambda: NearBest("success", -0.1), InvalidIntentError, r"delta must be finite and >= 0"),
        (lambda: TopK("success", 0), InvalidIntentError, r"k: Input should be greater than or equal to 1"),
        (lambda: IntentFilter(ShiftedSamplesPredictor(np.zeros((2, 3))), NearBest("success", 0.1), ViolationProbability()),
         InvalidIntentError, r"compares point predictions within a state; measure it with SetDistance\(\)"),
        (lambda: IntentFilter(IdentityPredictor(), TopK("success", 2)).accept(np.zeros((3, 3)), groups=[0, 1]),
         ShapeError, r"groups must hold one state label per row, shape \(3,\), got shape \(2,\)"),
        (lambda: IntentFilter(IdentityPredictor(), AtLeast("success", 0.2)).accept(np.zeros((3, 3)), groups=[[0, 1, 2]]),
         ShapeError, r"groups must hold one state label per row"),
    ],
)
def test_relative_intent_mistakes_are_named(make: Any, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        make()


# -- a desired set no value can reach -----------------------------------------------------------


def test_an_empty_desired_set_within_the_bounds_is_rejected_where_it_is_bound() -> None:
    ms = [Measurement("illegal", kind="value", bounds=(0.0, 30.0))]
    with pytest.raises(InvalidIntentError, match=r"desired set of AtMost\(measurement='illegal', threshold=-5.0\) is empty "
                                                 r"within the measurements' bounds: it needs illegal <= -5.0 but 'illegal' takes values in \[0.0, 30.0\]"):
        IntentFilter(IdentityPredictor(ms), AtMost("illegal", -5))
    with pytest.raises(InvalidIntentError, match=r"AtLeast\(measurement='illegal', threshold=31.0\) is empty"):
        IntentFilter(IdentityPredictor(ms), AnyOf([AtMost("illegal", 3), AtLeast("illegal", 31)]))  # a dead branch
    assert IntentFilter(IdentityPredictor(ms), Within("illegal", 30, 40)).accept(np.array([[30.0]])).tolist() == [True]


# -- a user intent's JSON in a fresh process ------------------------------------------------------

USER_MODULE = '''
from typing import Literal
import numpy as np
from affordance.intents import Intent

class Cap(Intent):
    type: Literal["fresh_cap"] = "fresh_cap"
    name: str
    cap: float

    def boxes(self):
        return ({self.name: (-np.inf, self.cap)},)
'''

LOADER = '''
import sys
from affordance.intents import AllOf, AtLeast, intent_from_json
text = sys.argv[1]
how = sys.argv[2]
try:
    if how == "import_first":
        import g_user_intents
        intent = intent_from_json(text)
    elif how == "allow":
        intent = intent_from_json(text, allow_import={"g_user_intents"})
    elif how == "allow_other":
        intent = intent_from_json(text, allow_import={"elsewhere"})
    else:
        intent = intent_from_json(text)
    print("LOADED", type(intent.intents[1]).__module__, intent.model_dump_json() == text)
except Exception as exc:
    print("ERROR", type(exc).__name__, exc)
'''


@pytest.mark.parametrize(
    ("how", "expected"),
    [
        ("plain", r"^ERROR InvalidIntentError .*unknown intent type 'fresh_cap': it is defined in module 'g_user_intents'; "
                  r"run `import g_user_intents` before loading, or pass allow_import=\{'g_user_intents'\}"),
        ("allow_other", r"^ERROR InvalidIntentError .*unknown intent type 'fresh_cap': it is defined in module 'g_user_intents'"),
        ("import_first", r"^LOADED g_user_intents True$"),
        ("allow", r"^LOADED g_user_intents True$"),
    ],
)
def test_a_user_intents_json_loads_in_a_fresh_process_only_as_allowed(tmp_path: Path, how: str, expected: str) -> None:
    (tmp_path / "g_user_intents.py").write_text(USER_MODULE)
    text = json.dumps({"intents": [{"measurement": "success", "type": "at_least", "threshold": 0.5},
                                   {"type": "fresh_cap", "module": "g_user_intents", "name": "steps", "cap": 4.0}],
                       "type": "all_of"}, separators=(",", ":"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", LOADER, text, how], capture_output=True, text=True, env=env,
                         timeout=120, check=True)
    assert re.search(expected, out.stdout.strip()), out.stdout + out.stderr


@pytest.mark.parametrize(
    ("data", "allow", "error", "match"),
    [
        ({"type": "g_nowhere", "module": "__main__"}, True, InvalidIntentError, r"defined in a script's __main__"),
        ({"type": "g_nowhere", "module": "g_no_such_module_here"}, True, InvalidIntentError,
         r"importing its module 'g_no_such_module_here' failed: ModuleNotFoundError"),
        ({"type": "g_nowhere", "module": "json"}, True, InvalidIntentError,
         r"module 'json' was imported but defines no intent with that type tag"),
        ({"type": "g_nowhere"}, False, InvalidIntentError, r"unknown intent type 'g_nowhere'; known types: .*import the module"),
        ({"type": "g_nowhere", "module": "json"}, "json", InvalidInputError, r"write allow_import=\{'json'\}"),
        ({"type": "at_least", "module": 3, "measurement": "s", "threshold": 1}, False, InvalidIntentError,
         r"'module' must name a module, got 3"),
    ],
)
def test_loading_names_the_module_or_why_it_failed(data: dict[str, Any], allow: Any, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        intent_from_dict(data, allow_import=allow)


def test_built_in_intents_write_no_module_key() -> None:
    assert "module" not in AllOf([AtLeast("s", 0.5), NearBest("s", 0.1)]).model_dump_json()


def test_a_user_subclass_reports_bad_arguments_as_invalid_intent_errors() -> None:
    with pytest.raises(InvalidIntentError, match=r"^invalid Band\(name='steps', low='x'\): low: Input should be a valid number"):
        Band(name="steps", low="x")
    with pytest.raises(InvalidIntentError, match=r"Intent is the base class: instantiate a subclass"):
        Intent()


# -- relative intents against their definitions, on random states --------------------------------

_VALUES = st.lists(st.integers(0, 20).map(lambda i: i / 20), min_size=1, max_size=12)  # ties are common


@settings(max_examples=80, deadline=None)
@given(values=_VALUES, labels=st.lists(st.integers(0, 3), min_size=12, max_size=12),
       k=st.integers(1, 5), delta=st.integers(0, 10).map(lambda i: i / 20), sense=st.sampled_from(["max", "min"]))
def test_relative_intents_match_their_definitions(values: list[float], labels: list[int], k: int, delta: float,
                                                  sense: str) -> None:
    y = np.asarray(values)
    groups = np.asarray(labels[: y.size])
    Y = np.stack([y, np.zeros_like(y), np.zeros_like(y)], axis=1)
    near = NearBest("success", delta, sense=sense).distance(Y, COST_MS, groups=groups)
    top = TopK("success", k, sense=sense).distance(Y, COST_MS, groups=groups)
    sign = 1.0 if sense == "max" else -1.0
    for i in range(y.size):
        mine = sign * y[groups == groups[i]]  # this state's candidates, larger is better
        best, me = mine.max(), sign * y[i]
        assert near[i] == pytest.approx(max(best - delta - me, 0.0), abs=1e-12)
        kth = np.sort(mine)[::-1][min(k, mine.size) - 1]
        assert top[i] == pytest.approx(max(kth - me, 0.0), abs=1e-12)
        assert (top[i] == 0.0) == (np.sum(mine > me) < k)  # in the top k: fewer than k are better
    for g in np.unique(groups):  # every state keeps its best candidate
        assert np.any(near[groups == g] == 0.0) and np.any(top[groups == g] == 0.0)
