"""The pool: :class:`WorkerPool` and :func:`imap`, a map over work items with one result
stream back to the parent (the guarantees are in :mod:`affordance.execution`)."""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Generator, Iterable
from typing import Any, Generic, TypeVar

from affordance.errors import WorkerFailedError, WorkerTimeoutError
from affordance.execution._events import Backend, Event, short_repr
from affordance.execution.options import ExecutorOptions, item_timeout_of
from affordance.execution.task import WorkerTask

__all__ = ["WorkerPool", "imap"]

ItemT = TypeVar("ItemT")
ResultT = TypeVar("ResultT")

_MAIN_GUARD_SIGNS = ("bootstrapping phase", "freeze_support()")


def _lost(index: int, item: Any, event: Event, attempts: int, options: ExecutorOptions,
          timeout: float | None) -> WorkerFailedError:
    """The error of an item given up on after ``attempts`` lost workers."""
    what = f"work item {index} ({short_repr(item)})"
    if event.kind == "timeout":
        return WorkerTimeoutError(
            f"work item {index} ran past its timeout of {timeout:g} s on {attempts} attempt(s) (retry limit "
            f"{options.max_retries}){f' ({event.payload})' if event.payload else ''}; each time its worker was "
            f"killed. The item: {short_repr(item)}. If items of "
            "this task legitimately take longer, raise ExecutorOptions(item_timeout=...) (None: no limit) "
            "or give the task an item_timeout attribute")
    if event.kind == "unstartable":
        text = str(event.payload)
        hint = ""
        if any(sign in text for sign in _MAIN_GUARD_SIGNS):
            hint = ("\nThe script that starts the pool has no main guard: spawned workers import it "
                    "again, so put its top-level work under `if __name__ == \"__main__\":`.")
        return WorkerFailedError(f"a worker process could not start, so {what} was not computed: {text}{hint}")
    return WorkerFailedError(
        f"work item {index} lost its worker {attempts} times (retry limit {options.max_retries}); the item: "
        f"{short_repr(item)}; the last worker died without a Python error (killed, out of memory, or a crash "
        f"in native code): {event.payload}")


class WorkerPool(Generic[ItemT, ResultT]):
    """``options.workers`` long-lived workers running ``task`` (see :mod:`affordance.execution`).
    Use as a context manager; :meth:`imap` may be called any number of times (one at a time),
    and each worker's ``setup`` state persists between calls."""

    def __init__(self, task: WorkerTask[ItemT, ResultT], options: ExecutorOptions | None = None) -> None:
        self.task = task
        self.options = options or ExecutorOptions()
        self.item_timeout = item_timeout_of(self.options, task)
        self._backend: Backend | None = None

    def __enter__(self) -> WorkerPool[ItemT, ResultT]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _started(self) -> Backend:
        if self._backend is None:
            o = self.options
            if o.backend == "ray":
                from affordance.execution.ray_backend import RayActors

                self._backend = RayActors(self.task, o.workers, o.address)
            elif o.workers == 1:
                from affordance.execution.local import InProcess

                self._backend = InProcess(self.task)
            else:
                from affordance.execution.local import Processes

                self._backend = Processes(self.task, o.workers)
        return self._backend

    @property
    def pids(self) -> list[int]:
        """Process ids of the workers (starting them if needed); this process for 1 local."""
        backend = self._started()
        return list(getattr(backend, "pids", [os.getpid()]))

    def imap(
        self,
        items: Iterable[ItemT],
        *,
        weight: Callable[[ItemT], float] | None = None,
        progress: bool = False,
        desc: str = "work",
        unit: str = "item",
    ) -> Generator[tuple[int, ResultT], None, None]:
        """Yield ``(index, run(state, items[index]))`` as items finish (not in input order).

        ``items`` is read lazily, one item per idle worker. With ``progress``, one tqdm bar
        advances by ``weight(item)`` (default 1) per finished item; its total is the summed
        weight when ``items`` has a length. Closing the iterator early stops handing out
        items and stops the workers still busy; any error stops all of them."""
        backend = self._started()
        source = iter(enumerate(items))
        retry: deque[tuple[int, ItemT, int]] = deque()  # (index, item, workers lost so far)
        held: dict[int, tuple[ItemT, int]] = {}
        idle = deque(range(backend.slots))
        bar = None
        if progress:
            from tqdm.auto import tqdm

            total = None
            if hasattr(items, "__len__"):
                total = sum(weight(it) if weight else 1 for it in items)
            bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True)
        exhausted = False
        try:
            while True:
                while idle and (retry or not exhausted):
                    if retry:
                        index, item, lost = retry.popleft()
                    else:
                        nxt = next(source, None)
                        if nxt is None:
                            exhausted = True
                            break
                        (index, item), lost = nxt, 0
                    slot = idle.popleft()
                    held[index] = (item, lost)
                    backend.submit(slot, index, item, self.item_timeout)
                if not held:
                    return
                for event in backend.events():
                    item, lost = held.pop(event.index)
                    if event.kind in ("died", "timeout", "unstartable"):
                        lost += 1
                        if event.kind == "unstartable" or lost > self.options.max_retries:
                            raise _lost(event.index, item, event, lost, self.options, self.item_timeout)
                        backend.replace(event.slot)  # a fresh worker; the item goes out again
                        retry.append((event.index, item, lost))
                        idle.append(event.slot)
                        continue
                    idle.append(event.slot)
                    if event.kind == "raised":
                        raise event.payload
                    if bar is not None:
                        bar.update(weight(item) if weight else 1.0)
                    yield event.index, event.payload
        except GeneratorExit:
            if held:  # stopped early: drop the workers still busy
                self.close()
            raise
        except BaseException:
            self.close()  # a failed map leaves nothing running
            raise
        finally:
            if bar is not None:
                bar.close()

    def close(self) -> None:
        """Stop the workers (a later :meth:`imap` starts fresh ones)."""
        if self._backend is not None:
            backend, self._backend = self._backend, None
            backend.close()


def imap(
    task: WorkerTask[ItemT, ResultT],
    items: Iterable[ItemT],
    options: ExecutorOptions | None = None,
    *,
    weight: Callable[[ItemT], float] | None = None,
    progress: bool = False,
    desc: str = "work",
    unit: str = "item",
) -> Generator[tuple[int, ResultT], None, None]:
    """:meth:`WorkerPool.imap` on a pool opened for this map alone and closed after it."""
    with WorkerPool(task, options) as pool:
        yield from pool.imap(items, weight=weight, progress=progress, desc=desc, unit=unit)
