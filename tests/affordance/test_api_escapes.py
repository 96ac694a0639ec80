"""Issue 21 item 8: the API's last escapes, each a typed error with a one-line message.

A wrong-typed path, measurements changed by ``set_params`` after a fit, complex features, a
negative row index, a truncation longer than the model, and a malformed Measurement each used
to escape as a raw ``TypeError``, an ``IndexError``, silently mislabelled columns, a numpy
cast warning, a silent success or pydantic's multi-line report.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from affordance import AffordanceDataset, Measurement, load_predictor
from affordance.errors import (
    AffordanceError,
    InvalidInputError,
    InvalidMeasurementError,
    InvalidTypeError,
    NotFittedError,
)

MS = [Measurement("success", kind="probability"), Measurement("ngom", kind="value", unit="m", bounds=(0.0, 5.0))]
_RNG = np.random.default_rng(3)
X = _RNG.normal(size=(80, 3))
Y = np.column_stack([_RNG.random(80) < 0.5, 5 * _RNG.random(80)])


def _mlp() -> Any:
    from affordance import MLPAffordancePredictor

    return MLPAffordancePredictor(MS, hidden_sizes=(4,), max_steps=4, batch_size=16, n_threads=1, random_state=0)


def _boosting() -> Any:
    from affordance import GradientBoostingAffordancePredictor

    return GradientBoostingAffordancePredictor(MS, max_iter=5, min_samples_leaf=5, early_stopping=False,
                                               n_threads=1, random_state=0)


def _ensemble() -> Any:
    from affordance import EnsembleAffordancePredictor

    return EnsembleAffordancePredictor(_mlp(), n_members=2, random_state=0)


FACTORIES = {"mlp": _mlp, "boosting": _boosting, "ensemble": _ensemble}


@pytest.mark.parametrize("bad", [None, 5, 2.5, b"file.npz", ""])
def test_a_path_that_is_not_a_path(bad: Any, tmp_path: Path) -> None:
    ds = AffordanceDataset(X, Y, MS)
    for call in (lambda: load_predictor(bad), lambda: AffordanceDataset.load(bad), lambda: ds.save(bad),
                 lambda: _mlp().fit(X, Y).save(bad)):
        with pytest.raises(InvalidTypeError, match=r"path must be a file path .* got \w+: ") as info:
            call()
        assert isinstance(info.value, TypeError) and isinstance(info.value, AffordanceError)
        assert "\n" not in str(info.value)


@pytest.mark.parametrize("kind", list(FACTORIES))
@pytest.mark.parametrize("change", ["fewer", "reordered", "renamed"])
def test_set_params_of_measurements_after_fit_asks_for_a_new_fit(kind: str, change: str, tmp_path: Path) -> None:
    """scikit-learn's convention: a parameter set after fit takes effect at the next fit; until
    then the heads must not be read under the new names (an IndexError for fewer, silently
    swapped columns for reordered, before)."""
    est = FACTORIES[kind]().fit(X, Y)
    ref = est.predict(X)
    new = {"fewer": MS[:1], "reordered": MS[::-1],
           "renamed": [Measurement("p", kind="probability"), MS[1]]}[change]
    if kind == "ensemble":
        est.set_params(base__measurements=new)
    else:
        est.set_params(measurements=new)
    with pytest.raises(NotFittedError, match="call fit again"):
        est.predict(X)
    with pytest.raises(NotFittedError, match="call fit again"):
        est.save(tmp_path / "p")
    est.set_params(**({"base__measurements": MS} if kind == "ensemble" else {"measurements": MS}))
    np.testing.assert_array_equal(est.predict(X), ref)  # back to what was fitted: predicts again
    described = [Measurement("success", kind="probability", description="P(lift)"), MS[1]]
    est.set_params(**({"base__measurements": described} if kind == "ensemble" else {"measurements": described}))
    np.testing.assert_array_equal(est.predict(X), ref)  # a new description changes no head
    est.set_params(**({"base__measurements": new} if kind == "ensemble" else {"measurements": new}))
    assert est.fit(X, Y[:, :1] if change == "fewer" else (Y[:, ::-1] if change == "reordered" else Y)).predict(
        X).shape == (80, len(new))


@pytest.mark.parametrize("kind", list(FACTORIES))
def test_complex_features_are_refused(kind: str) -> None:
    Xc = X + 1j * X
    with pytest.raises(InvalidInputError, match="X must be real, got complex values"):
        FACTORIES[kind]().fit(Xc, Y)
    est = FACTORIES[kind]().fit(X, Y)
    with pytest.raises(InvalidInputError, match="X must be real, got complex values"):
        est.predict(Xc[:3])
    with pytest.raises(InvalidInputError, match="must be real, got complex values"):
        AffordanceDataset(Xc, Y, MS)


@pytest.mark.parametrize("idx", [[-1], [0, -80], [80], np.array([3, 100])])
def test_subset_refuses_indices_outside_the_rows(idx: Any) -> None:
    ds = AffordanceDataset(X, Y, MS)
    with pytest.raises(InvalidInputError, match=r"subset indices out of range: they must be in \[0, 80\)"):
        ds.subset(idx)
    assert len(ds.subset([0, 79])) == 2


def test_truncated_longer_than_the_model_raises() -> None:
    est = _boosting().fit(X, Y)
    assert list(est.n_iter_) == [5, 5]
    with pytest.raises(InvalidInputError, match=r"truncated\(1000\): the model has only 5 boosting iterations"):
        est.truncated(1000)
    assert list(est.truncated(5).n_iter_) == [5, 5] and list(est.truncated(2).n_iter_) == [2, 2]


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"name": "x", "kind": "prob"}, "invalid Measurement 'x': kind = 'prob': Input should be 'probability' or 'value'"),
    ({"name": "a b"}, "invalid Measurement 'a b': name 'a b' must start with a letter"),
    ({"name": "x", "bounds": (1, 0)}, "invalid Measurement 'x': bounds (1.0, 0.0) must satisfy low < high"),
    ({"name": 3}, "invalid Measurement {'name': 3}: name = 3: Input should be a valid string"),
    ({"name": "x", "colour": 1}, "invalid Measurement 'x': colour = 1: Extra inputs are not permitted"),
    ({"name": "x", "unit": 3, "bounds": "ab"}, "invalid Measurement 'x': bounds = 'ab': Input should be a valid "
                                                "tuple; unit = 3: Input should be a valid string"),
])
def test_measurement_errors_are_one_line(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(InvalidMeasurementError) as info:
        Measurement(**kwargs)
    text = str(info.value)
    assert text == message or text.startswith(message), text
    assert "\n" not in text and "pydantic" not in text and "http" not in text
    assert isinstance(info.value, ValueError)


def test_the_package_lists_and_imports_its_lazy_names() -> None:
    import affordance

    for name in ("MLPAffordancePredictor", "ConvAffordancePredictor", "EnsembleAffordancePredictor",
                 "GradientBoostingAffordancePredictor", "IntentFilter"):
        assert name in dir(affordance) and name in affordance.__all__
    assert set(affordance.__all__) <= set(dir(affordance))
    from affordance import IntentFilter
    from affordance.filters import IntentFilter as Direct

    assert IntentFilter is Direct
