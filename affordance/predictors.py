"""Affordance predictors: learned estimates of the consequences y^pi_hat(s, a).

``AffordancePredictor`` is the protocol the rest of the library (filters, calibration, checks)
relies on. Any object with these members plugs in: a scikit-learn pipeline wrapped to name its
measurements, an ensemble, a lookup table.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from affordance.measurements import Measurement

if TYPE_CHECKING:
    from affordance.boosting import GradientBoostingAffordancePredictor
    from affordance.conv import ConvAffordancePredictor
    from affordance.ensemble import EnsembleAffordancePredictor
    from affordance.mlp import MLPAffordancePredictor

__all__ = [
    "AffordancePredictor",
    "ConvAffordancePredictor",
    "DistributionalPredictor",
    "EnsembleAffordancePredictor",
    "GradientBoostingAffordancePredictor",
    "MLPAffordancePredictor",
    "load_predictor",
]


@runtime_checkable
class AffordancePredictor(Protocol):
    """Predicts the expected measurement values of (state, action) features.

    ``measurements`` names the columns of ``predict``'s output, in order.
    ``predict(X)`` takes features ``(n, d)`` and returns ``(n, len(measurements))`` floats:
    for a probability measurement the predicted probability, for a value measurement its
    predicted mean.
    """

    @property
    def measurements(self) -> Sequence[Measurement]: ...

    def predict(self, X: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class DistributionalPredictor(AffordancePredictor, Protocol):
    """A predictor that also returns samples of its uncertainty about the consequence.

    ``predict_samples(X)`` returns ``(k, n, len(measurements))``: k draws of the predicted
    consequence per row (an ensemble's members, MC-dropout passes, posterior samples).
    Distance metrics such as the violation probability use them.
    """

    def predict_samples(self, X: np.ndarray) -> np.ndarray: ...


# The concrete predictors need torch; load them on first use so that importing the protocols
# (as filters and checks do) stays light.
_LAZY = {
    "MLPAffordancePredictor": "affordance.mlp",
    "ConvAffordancePredictor": "affordance.conv",
    "EnsembleAffordancePredictor": "affordance.ensemble",
    "GradientBoostingAffordancePredictor": "affordance.boosting",
}


_FORMATS = {  # archive format -> the predictor class that reads it
    "gam.mlp_affordance_predictor": "MLPAffordancePredictor",
    "gam.conv_affordance_predictor": "ConvAffordancePredictor",
    "gam.gradient_boosting_affordance_predictor": "GradientBoostingAffordancePredictor",
    "gam.ensemble_affordance_predictor": "EnsembleAffordancePredictor",
}


def load_predictor(path: str | os.PathLike[str]) -> AffordancePredictor:
    """Load any predictor this library saved, whichever class wrote it: the archive's manifest
    names its format, and that class's ``load`` reads and verifies it.

    Raises:
        DatasetError: no such file, or a format no predictor here reads.
        DatasetIntegrityError: a damaged archive.
    """
    from affordance._persist import archive_format
    from affordance.errors import DatasetError

    fmt = archive_format(path)
    if fmt not in _FORMATS:
        raise DatasetError(f"{str(path)!r} holds format {fmt!r}, which is no predictor's; "
                           f"predictor formats: {sorted(_FORMATS)}")
    cls = __getattr__(_FORMATS[fmt])
    return cls.load(path)  # type: ignore[attr-defined]


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
