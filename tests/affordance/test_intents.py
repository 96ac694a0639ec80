"""Intents: construction, validation, equality/hash, JSON round trips, desired sets, binding."""

from __future__ import annotations

import math

import numpy as np
import pytest
from intent_fakes import PAPER_MS, IdentityPredictor
from pydantic import ValidationError

from affordance import Measurement
from affordance.errors import InvalidIntentError, MeasurementMismatchError, UnknownMeasurementError
from affordance.filters import IntentFilter
from affordance.intents import (
    AllOf,
    AnyOf,
    AtLeast,
    AtMost,
    Intent,
    MatchesDistribution,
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
    from typing import Literal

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
    from typing import Literal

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
