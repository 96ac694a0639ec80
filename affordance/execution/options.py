"""Where and how long work runs: :class:`ExecutorOptions` and the item timeout's default."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from affordance.errors import InvalidInputError

__all__ = ["BACKENDS", "DEFAULT_ITEM_TIMEOUT", "RAY_INSTALL_HINT", "WORKER_START_TIMEOUT", "ExecutorOptions", "executor_for",
           "item_timeout_of"]

BACKENDS = ("local", "ray")
RAY_INSTALL_HINT = "pip install 'gam[ray]' (from a source checkout: pip install -e '.[ray]')"

DEFAULT_ITEM_TIMEOUT = 3600.0
"""Seconds one work item may run when neither the caller nor the task says otherwise. The
longest item of the hook pipeline at the paper's scale apart from training an agent, a label
chunk of 256 rows, takes about 40 s (docs/reference.md, *The executor*); an hour leaves two
orders of magnitude for slower or busier machines. Tasks whose items
legitimately run for hours declare ``item_timeout = None`` (:func:`item_timeout_of`)."""


WORKER_START_TIMEOUT = 60.0
"""Seconds a fresh worker may take to start (a process spawned and its imports done, or a Ray
actor created) before its first item's own timeout starts; a worker that has not started
by then counts as timed out."""


def _check_timeout(value: Any, what: str) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise InvalidInputError(f"{what} must be a positive number of seconds or None (no limit), got {value!r}")


@dataclass(frozen=True)
class ExecutorOptions:
    """Where work runs and how faults are handled.

    * ``workers`` >= 1: worker processes (local) or actors (Ray); results do not depend on it;
    * ``backend``: ``"local"`` (a process pool on this machine; 1 worker runs in this process)
      or ``"ray"``;
    * ``address``: with Ray, the cluster to join (``"auto"``, ``"ray://head:10001"``); None
      starts a local instance bound to 127.0.0.1;
    * ``max_retries``: how often one item may be given to a fresh worker after its worker died
      or timed out;
    * ``item_timeout``: seconds one item may run before its worker is killed (then the item is
      retried); None: no limit; ``"auto"`` (default): the task's own ``item_timeout``
      attribute if it has one, else :data:`DEFAULT_ITEM_TIMEOUT`.
    """

    workers: int = 1
    backend: Literal["local", "ray"] = "local"
    address: str | None = None
    max_retries: int = 2
    item_timeout: float | Literal["auto"] | None = "auto"

    def __post_init__(self) -> None:
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise InvalidInputError(f"workers must be an integer >= 1, got {self.workers!r}")
        if self.backend not in BACKENDS:
            raise InvalidInputError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.address is not None and self.backend != "ray":
            raise InvalidInputError(f"address {self.address!r} is only used by the ray backend, "
                                    f"got backend={self.backend!r}")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise InvalidInputError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")
        if self.item_timeout != "auto":
            _check_timeout(self.item_timeout, "item_timeout")


def item_timeout_of(options: ExecutorOptions, task: object) -> float | None:
    """The timeout that applies to one item of ``task`` under ``options``: the options' own
    value unless it is ``"auto"``, then the task's ``item_timeout`` attribute (a number of
    seconds or None for no limit), else :data:`DEFAULT_ITEM_TIMEOUT`."""
    if options.item_timeout != "auto":
        return None if options.item_timeout is None else float(options.item_timeout)
    if not hasattr(task, "item_timeout"):
        return DEFAULT_ITEM_TIMEOUT
    declared = task.item_timeout
    _check_timeout(declared, f"{type(task).__name__}.item_timeout")
    return None if declared is None else float(declared)


def executor_for(workers: int | ExecutorOptions) -> ExecutorOptions:
    """``workers`` as :class:`ExecutorOptions`: a count means that many local workers."""
    if isinstance(workers, ExecutorOptions):
        return workers
    return ExecutorOptions(workers=workers)
