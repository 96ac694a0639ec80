"""Command-line flags read from the pydantic configs: the default, the type, the choices and
the help text of a flag come from the model field it sets, so no default is restated here.

Also the value types every command's flags share (argparse ``type=`` callables: a bad value is
a one-line usage error before anything is imported or run): :func:`finite_float`,
:func:`positive_int`, :func:`comma_list`, :func:`setting` (``--set SECTION.FIELD=VALUE``, added by
:func:`add_set_flag`); and :func:`hold_run_folder`, the run-folder lock a command takes before
it writes.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import typing
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

__all__ = ["add_field_flag", "add_set_flag", "comma_list", "field_default", "finite_float", "hold_run_folder",
           "nonnegative_int", "positive_int", "setting"]


def finite_float(text: str) -> float:
    """A float flag's value: a finite number (``nan``, ``inf`` refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An int flag's value that must be >= 1 (a count)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    """An int flag's value that must be >= 0 (a seed, a count that may be zero)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def comma_list(kind: Callable[[str], Any] = str, *, minimum: float | None = None,
               what: str = "") -> Callable[[str], list[Any]]:
    """An argparse type: a non-empty comma-separated list of ``kind`` values (each >= ``minimum``
    when given; ``float`` items must be finite), e.g. ``--seeds 0,1,2``."""
    noun = what or {int: "integers", float: "numbers"}.get(kind, "names")  # type: ignore[call-overload]

    def parse(text: str) -> list[Any]:
        items = [t.strip() for t in text.split(",")]
        if not text.strip() or any(not t for t in items):
            raise argparse.ArgumentTypeError(f"expected comma-separated {noun}, got {text!r}")
        try:
            values = [kind(t) for t in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {noun}, got {text!r}") from None
        if kind is float and not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"expected comma-separated finite {noun}, got {text!r}")
        if minimum is not None and any(v < minimum for v in values):
            raise argparse.ArgumentTypeError(f"expected comma-separated {noun} >= {minimum:g}, got {text!r}")
        return values

    parse.__name__ = f"comma-separated {noun}"
    return parse


def setting(text: str) -> str:
    """A ``--set`` value: ``SECTION.FIELD=VALUE`` with a non-empty dotted path of names (the
    path and the value are checked against the configuration when it is built:
    :func:`domains.hooks.experiments.config.apply_settings`)."""
    path, sep, _value = text.partition("=")
    parts = path.strip().split(".")
    if not sep or any(not p.strip() or not p.strip().replace("_", "").replace("+", "").isalnum() for p in parts):
        raise argparse.ArgumentTypeError(f"expected SECTION.FIELD=VALUE (e.g. train.steps=20000), got {text!r}")
    return text


def add_set_flag(parser: argparse.ArgumentParser, what: str = "RunConfig") -> None:
    """Add ``--set SECTION.FIELD=VALUE`` (repeatable, into ``args.settings``): generic overrides of
    any field of the ``what`` configuration, applied after the other flags and before validation."""
    parser.add_argument("--set", dest="settings", action="append", default=[], type=setting,
                        metavar="SECTION.FIELD=VALUE",
                        help=f"set any {what} field, e.g. --set train.dqn.learning_rate=3e-4 --set "
                             "map.mlp.hidden_sizes=[128,128] (repeatable; the value is JSON when it parses, else "
                             "text; applied last, before validation)")


def hold_run_folder(path: str | os.PathLike[str], command: str) -> Any:
    """The lock of the folder ``path`` a command writes into (:class:`affordance.locking.FolderLock`;
    created if missing), as a context manager; a stale lock's notice goes to stderr."""
    from affordance.locking import FolderLock

    return FolderLock(path, purpose=f"gam {command}",
                      notice=lambda line: print(f"gam {command}: {line}", file=sys.stderr))


def field_default(model: type[BaseModel], name: str) -> Any:
    """The default of ``model``'s field ``name`` (its factory called if it has one)."""
    info = model.model_fields[name]
    return info.get_default(call_default_factory=True)


def add_field_flag(parser: argparse.ArgumentParser, model: type[BaseModel], name: str, *,
                   flag: str | None = None, dest: str | None = None, keep_default: bool = True,
                   help_prefix: str = "", **kwargs: Any) -> None:
    """Add ``--name`` (underscores as dashes) for ``model.name``: its type (int, float, str or a
    ``Literal``'s choices), its description as the help and its default shown in it.

    ``keep_default=False`` leaves the parsed value None when the flag is absent (the caller then
    keeps what a config file said), still showing the model's default in the help.
    """
    info = model.model_fields[name]
    annotation = info.annotation
    if typing.get_origin(annotation) is typing.Literal:
        kwargs.setdefault("choices", typing.get_args(annotation))
    elif annotation is float:
        kwargs.setdefault("type", finite_float)
    elif annotation in (int, str):
        kwargs.setdefault("type", annotation)
    default = field_default(model, name) if not info.is_required() else None
    shown = f" (default {default})" if not info.is_required() else ""
    text = f"{help_prefix}{info.description or name.replace('_', ' ')}{shown}"
    parser.add_argument(flag or "--" + name.replace("_", "-"), dest=dest or name,
                        default=default if keep_default else None, required=info.is_required()
                        and keep_default and "default" not in kwargs, help=text, **kwargs)
