"""Argument checks shared by the core: numbers (Python or numpy scalars) and numeric arrays.

A float argument accepts any real scalar (``0.5``, ``np.float32(0.5)``, ``np.int64(1)``), an
int argument any integral scalar (``3``, ``np.int64(3)``); bools, strings and other objects
raise :class:`~affordance.errors.InvalidInputError` naming the argument and the expectation.
Array arguments must have a numeric (or bool) dtype: numpy would silently parse ``"0.5"``.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

import numpy as np

from affordance.errors import InvalidInputError

__all__ = ["as_float_array", "check_int", "check_real", "is_integer", "is_real"]


def is_real(value: Any) -> bool:
    """A real scalar (Python or numpy int/float), not a bool."""
    return isinstance(value, Real) and not isinstance(value, bool | np.bool_)


def is_integer(value: Any) -> bool:
    """An integral scalar (Python or numpy int), not a bool."""
    return isinstance(value, Integral) and not isinstance(value, bool | np.bool_)


def check_real(
    value: Any, name: str, *, low: float = -math.inf, high: float = math.inf,
    low_open: bool = False, high_open: bool = False,
) -> float:
    """``value`` as a float if it is a finite real in the interval, else InvalidInputError.

    The interval is ``[low, high]``, with ``low_open`` / ``high_open`` excluding an end.
    """
    lo_ok = is_real(value) and math.isfinite(float(value)) and (
        float(value) > low if low_open else float(value) >= low)
    if not (lo_ok and (float(value) < high if high_open else float(value) <= high)):
        left = "(" if low_open else "["
        right = ")" if high_open else "]"
        raise InvalidInputError(f"{name} must be a finite number in {left}{low}, {high}{right}, got {value!r}")
    return float(value)


def check_int(value: Any, name: str, minimum: int | None = None) -> int:
    """``value`` as an int if it is integral and >= ``minimum``, else InvalidInputError."""
    if not is_integer(value) or (minimum is not None and int(value) < minimum):
        bound = "" if minimum is None else f" >= {minimum}"
        raise InvalidInputError(f"{name} must be an integer{bound}, got {value!r}")
    return int(value)


def as_float_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a float64 array if its dtype is numeric or bool, else InvalidInputError."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a numeric array: {exc}") from None
    if arr.dtype.kind not in "biuf":
        raise InvalidInputError(f"{name} must be a numeric array, got dtype {arr.dtype} ({np.ravel(arr)[:3].tolist()!r}...)")
    return arr.astype(np.float64)
