"""Errors raised by the core library.

Every error the library raises on bad input is an :class:`AffordanceError`. Each subclass also
derives from the built-in exception a Python user would expect (``ValueError``, ``KeyError``,
``OSError``), so ``except ValueError`` keeps working in code that does not know this library.
Messages name the offending value and what was expected.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

__all__ = [
    "AffordanceError",
    "CheckFailedError",
    "DatasetError",
    "DatasetIntegrityError",
    "FolderLockedError",
    "IncompatibleLayoutError",
    "InvalidInputError",
    "InvalidIntentError",
    "InvalidMeasurementError",
    "InvalidTypeError",
    "LegacyArchiveWarning",
    "MeasurementMismatchError",
    "NonFiniteError",
    "NotFittedError",
    "PersistenceError",
    "RayStartError",
    "RayUnavailableError",
    "ShapeError",
    "UnknownMeasurementError",
    "WorkerFailedError",
    "WorkerTimeoutError",
]


class AffordanceError(Exception):
    """Base class of every error raised by :mod:`affordance`."""


class InvalidInputError(AffordanceError, ValueError):
    """An argument has the wrong value, type or shape."""


class InvalidTypeError(InvalidInputError, TypeError):
    """An argument has the wrong type (a path that is ``None`` or a number, ...). Both a
    ``TypeError``, as Python reports a wrong type, and, as every bad argument here, a
    ``ValueError``."""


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


_NOT_FITTED_DOC = """A predictor was used before ``fit``. Also a scikit-learn ``NotFittedError``
(so ``except sklearn.exceptions.NotFittedError`` and ``except ValueError`` catch it).

The class is made on first access of ``affordance.errors.NotFittedError``, so that
``import affordance`` does not import scikit-learn (about a second on a busy machine)."""

if TYPE_CHECKING:
    from sklearn.exceptions import NotFittedError as _SklearnNotFittedError

    class NotFittedError(AffordanceError, _SklearnNotFittedError):
        """A predictor was used before ``fit``. Also a scikit-learn ``NotFittedError``."""

_LAZY_LOCK = threading.Lock()


def __getattr__(name: str) -> Any:
    # PEP 562: ``NotFittedError`` derives from scikit-learn's, whose import is deferred to here
    if name != "NotFittedError":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    with _LAZY_LOCK:
        made = globals().get("NotFittedError")
        if made is None:
            from sklearn.exceptions import NotFittedError as sklearn_not_fitted

            made = type(
                "NotFittedError",
                (AffordanceError, sklearn_not_fitted),
                {"__doc__": _NOT_FITTED_DOC, "__module__": __name__, "__qualname__": "NotFittedError"},
            )
            globals()["NotFittedError"] = made
    return made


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


class FolderLockedError(AffordanceError, RuntimeError):
    """A folder is in use by another process (:class:`affordance.locking.FolderLock`); the
    message names the holder's pid and host."""


class CheckFailedError(AffordanceError, AssertionError):
    """A conformance check in :mod:`affordance.checks` found a violation."""


class WorkerFailedError(AffordanceError, RuntimeError):
    """A work item of :mod:`affordance.execution` lost its worker more often than the retry
    limit allows (the worker was killed, ran out of memory, crashed in native code, or could
    not start); the message names the item and what the last worker left (exit code, the end
    of its error output)."""


class WorkerTimeoutError(WorkerFailedError, TimeoutError):
    """A work item of :mod:`affordance.execution` ran past its timeout on every attempt; each
    time its worker was killed. Also a ``TimeoutError``."""


class RayUnavailableError(AffordanceError, ImportError):
    """The Ray backend was asked for but Ray is not installed (or cannot be imported)."""


class RayStartError(AffordanceError, RuntimeError):
    """Ray is installed but could not start a local instance or reach the cluster."""


class LegacyArchiveWarning(FutureWarning):
    """An archive written by an earlier version of the library (archive version 1, whose
    manifest has no digest) was read: its arrays were verified, its manifest only for
    consistency with them. Loading and saving it again writes the current version."""
