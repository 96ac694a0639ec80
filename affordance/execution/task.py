"""What a worker computes: the :class:`WorkerTask` protocol."""

from __future__ import annotations

from typing import Any, Protocol, TypeVar

__all__ = ["WorkerTask"]

ItemT_contra = TypeVar("ItemT_contra", contravariant=True)
ResultT_co = TypeVar("ResultT_co", covariant=True)


class WorkerTask(Protocol[ItemT_contra, ResultT_co]):
    """``setup()`` once per worker (build the environment, open the data), ``run(state, item)``
    per item. Must be picklable (e.g. a frozen dataclass of plain fields defined at module
    level, in a module the workers can import).

    A task may also declare ``item_timeout``: seconds one item may legitimately take, or None
    when items run for hours (training an agent); it applies when the caller leaves
    :attr:`~affordance.execution.ExecutorOptions.item_timeout` at ``"auto"``."""

    def setup(self) -> Any: ...

    def run(self, state: Any, item: ItemT_contra) -> ResultT_co: ...
