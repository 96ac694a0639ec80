"""The ``gam`` command.

Each subcommand lives in its own module of this package and exposes
``register(subparsers) -> None``, which adds its parser and sets ``func`` (a callable taking the
parsed namespace and returning an exit code). Modules keep heavy imports inside ``func`` so
``gam --help`` stays fast.

Errors: :func:`main` is the one wrapper of every command. A mistake on the command line (an
unknown flag, a value of the wrong type), a library error
(:class:`~affordance.errors.AffordanceError`, :class:`~domains.hooks.errors.HookDomainError`) or
an operating-system error (a path that cannot be read, written or created) ends the command
with one line ``gam COMMAND: message`` on stderr and exit status 2; anything else is a bug and
keeps its traceback. ``tests/hooks/cli/test_cli_mistakes.py`` holds the table of mistakes this
promise is checked on.

A command that writes into a run folder holds the folder's lock
(:class:`affordance.locking.FolderLock`) from before it deletes or writes anything until it
ends: a second command on the same folder is refused at once, naming the first one's process.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from typing import NoReturn

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse's parser with its usage errors on one line (``gam run: error: ...``) instead of
    the usage text followed by the error; the subcommands' parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gam",
        description="General affordance-based manipulation: the hook-disentangling pipeline.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 0
    from affordance.errors import AffordanceError
    from domains.hooks.errors import HookDomainError

    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (AffordanceError, HookDomainError) as err:
        print(f"gam {args.command}: {_one_line(str(err))}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"gam {args.command}: {_describe_os_error(err)}", file=sys.stderr)
        return 2


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _describe_os_error(err: OSError) -> str:
    """``cannot use PATH: reason`` for an error with a path, else the error's own text."""
    if err.filename is not None:
        reason = err.strerror or type(err).__name__
        return _one_line(f"cannot use {str(err.filename)!r}: {reason}")
    return _one_line(str(err) or type(err).__name__)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
