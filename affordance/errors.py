"""Errors raised by the core library.

Every error the library raises on bad input is an :class:`AffordanceError`. Each subclass also
derives from the built-in exception a Python user would expect (``ValueError``, ``KeyError``,
``OSError``), so ``except ValueError`` keeps working in code that does not know this library.
Messages name the offending value and what was expected.
"""

from __future__ import annotations

from sklearn.exceptions import NotFittedError as _SklearnNotFittedError

__all__ = [
    "AffordanceError",
    "CheckFailedError",
    "DatasetError",
    "DatasetIntegrityError",
    "IncompatibleLayoutError",
    "InvalidInputError",
    "InvalidIntentError",
    "InvalidMeasurementError",
    "MeasurementMismatchError",
    "NonFiniteError",
    "NotFittedError",
    "PersistenceError",
    "ShapeError",
    "UnknownMeasurementError",
]


class AffordanceError(Exception):
    """Base class of every error raised by :mod:`affordance`."""


class InvalidInputError(AffordanceError, ValueError):
    """An argument has the wrong value, type or shape."""


class ShapeError(InvalidInputError):
    """An array has the wrong number of dimensions or the wrong size along one."""


class NonFiniteError(InvalidInputError):
    """An array holds NaN or infinity where finite numbers are required."""


class InvalidMeasurementError(InvalidInputError):
    """A :class:`~affordance.Measurement` was declared with inconsistent fields."""


class InvalidIntentError(InvalidInputError):
    """An intent was declared with an invalid threshold, set or metric."""


class UnknownMeasurementError(AffordanceError, KeyError):
    """A measurement name was used that the predictor, dataset or intent does not know."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly instead
        return str(self.args[0]) if self.args else ""


class MeasurementMismatchError(AffordanceError, ValueError):
    """Two objects that must agree on their measurements do not."""


class NotFittedError(AffordanceError, _SklearnNotFittedError):
    """A predictor was used before ``fit``. Also a scikit-learn ``NotFittedError``."""


class PersistenceError(AffordanceError, OSError):
    """A file could not be written or read (a parent that is a file, no permission, a full disk).

    Raised by :mod:`affordance.atomic`; the message names the path.
    """


class DatasetError(PersistenceError):
    """A dataset or a saved predictor could not be written or read."""


class DatasetIntegrityError(DatasetError):
    """A dataset on disk is truncated, tampered with, or does not match its manifest."""


class IncompatibleLayoutError(DatasetIntegrityError):
    """A saved model stores its arrays in a layout this library (or the installed
    scikit-learn) does not read, e.g. trees written with another scikit-learn version."""


class CheckFailedError(AffordanceError, AssertionError):
    """A conformance check in :mod:`affordance.checks` found a violation."""
