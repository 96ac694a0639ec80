"""The executor's command-line options: ``--workers``, ``--backend`` and ``--address``.

The executor itself (work items on a local process pool or on Ray, timeouts, retries, process
lifetimes) is the core's :mod:`affordance.execution`; this module only turns a command's flags
into its :class:`~affordance.execution.ExecutorOptions`.
"""

from __future__ import annotations

import argparse
import os

from affordance.execution import BACKENDS, RAY_INSTALL_HINT, ExecutorOptions

__all__ = ["add_executor_arguments", "executor_options"]


def add_executor_arguments(parser: argparse.ArgumentParser, *, workers_default: int | None = 1) -> None:
    """Add ``--workers``, ``--backend`` and ``--address`` to a command's parser; read them back
    with :func:`executor_options`. ``workers_default=None``: the usable CPUs."""
    default = "the usable CPUs" if workers_default is None else str(workers_default)
    parser.add_argument("--workers", type=int, default=workers_default,
                        help=f"worker processes or Ray actors (default {default}; results do not depend on it)")
    parser.add_argument("--backend", default="local", choices=BACKENDS,
                        help="local process pool (default) or ray (needs the ray extra: "
                             f"{RAY_INSTALL_HINT})")
    parser.add_argument("--address", default=None,
                        help="with --backend ray: the cluster to join (e.g. auto or ray://HOST:10001); "
                             "default: a local Ray instance bound to 127.0.0.1")


def executor_options(args: argparse.Namespace) -> ExecutorOptions:
    """The :class:`~affordance.execution.ExecutorOptions` of flags added by
    :func:`add_executor_arguments`."""
    workers = args.workers if args.workers is not None else len(os.sched_getaffinity(0))
    return ExecutorOptions(workers=workers, backend=args.backend, address=args.address)
