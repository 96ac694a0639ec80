"""Command-line flags read from the pydantic configs: the default, the type, the choices and
the help text of a flag come from the model field it sets, so no default is restated here."""

from __future__ import annotations

import argparse
import typing
from typing import Any

from pydantic import BaseModel

__all__ = ["add_field_flag", "field_default"]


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
    elif annotation in (int, float, str):
        kwargs.setdefault("type", annotation)
    default = field_default(model, name) if not info.is_required() else None
    shown = f" (default {default})" if not info.is_required() else ""
    text = f"{help_prefix}{info.description or name.replace('_', ' ')}{shown}"
    parser.add_argument(flag or "--" + name.replace("_", "-"), dest=dest or name,
                        default=default if keep_default else None, required=info.is_required()
                        and keep_default and "default" not in kwargs, help=text, **kwargs)
