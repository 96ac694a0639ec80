"""What a backend reports to the pool (internal): one :class:`Event` per finished, failed,
lost or timed-out item."""

from __future__ import annotations

import pickle
import reprlib
import traceback
from dataclasses import dataclass
from typing import Any, Literal, Protocol

__all__ = ["Backend", "Event", "RemoteError", "portable", "short_repr"]

EventKind = Literal["done", "raised", "died", "timeout", "unstartable"]


@dataclass(frozen=True)
class Event:
    """``slot``'s item ``index``: ``done`` (payload: the result), ``raised`` (the exception
    ``run`` raised), ``died`` (the worker died mid-item; payload: what it left, a string),
    ``timeout`` (the item ran past its timeout and its worker was killed) or ``unstartable``
    (the worker failed before it could take an item; payload: its error)."""

    slot: int
    index: int
    kind: EventKind
    payload: Any = None


class Backend(Protocol):
    slots: int

    def submit(self, slot: int, index: int, item: Any, timeout: float | None) -> None: ...

    def events(self) -> list[Event]: ...

    def replace(self, slot: int) -> None: ...

    def close(self) -> None: ...


class RemoteError(Exception):
    """An exception of ``run`` that could not be pickled, carried as its traceback text."""


def portable(err: BaseException) -> BaseException:
    """``err`` if it survives pickling, else a :class:`RemoteError` with its traceback."""
    try:
        pickle.loads(pickle.dumps(err))
        return err
    except Exception:
        return RemoteError(f"{type(err).__name__}: {err}\n{''.join(traceback.format_exception(err))}")


_REPR = reprlib.Repr()
_REPR.maxstring = 60
_REPR.maxother = 60
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 4


def short_repr(obj: Any) -> str:
    """A one-line repr of at most about 80 characters (an item named in an error)."""
    text = " ".join(_REPR.repr(obj).split())
    return text if len(text) <= 80 else text[:77] + "..."
