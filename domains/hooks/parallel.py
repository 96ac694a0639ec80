"""One executor for every parallel stage of the domain: a map over work items on a local
process pool or on Ray, with one result stream back to the parent.

A stage describes its work as a :class:`WorkerTask`, a small picklable object with two methods:

* ``setup() -> state``: run once per worker process (build the environment, open the dataset);
  the state lives in that worker for as long as the pool does;
* ``run(state, item) -> result``: compute one work item (a shard of scenes, a chunk of rows).

:class:`WorkerPool` runs items on ``workers`` workers and yields ``(index, result)`` in the
parent as each finishes (``index``: the item's position in the input). Items are handed out
lazily, in input order, one per idle worker, so a consumer that stops early (collection reached
its target) leaves at most ``workers - 1`` items computed in vain; nothing is prefetched. The
parent is the only writer of results: an item's result is yielded exactly once.

Backends (:class:`ExecutorOptions`):

* ``local`` (default): ``workers`` processes started with ``spawn`` (1: in this process, no
  subprocess), each limited to one BLAS/OpenMP thread (the thread variables are set for the
  children and ``threadpoolctl`` caps the libraries already loaded), so W workers on W cores do
  not oversubscribe them and every process sums in the same order whatever the count;
* ``ray``: one Ray actor per worker (``num_cpus=1`` each) on the cluster at ``address``, or on a
  local instance started here bound to 127.0.0.1 with ``num_cpus = workers``, no dashboard, and
  shut down when the pool closes. Ray is an optional extra: ``pip install 'gam[ray]'`` (from a
  checkout ``pip install -e '.[ray]'``); without it the local backend works and asking for Ray
  raises :class:`RayUnavailableError` saying so.

Results are the same whichever backend and worker count compute them, provided ``run`` derives
all randomness from its item (every stage here seeds from the item's ids).

Faults: a worker that dies while computing an item (killed, out of memory, a crashed native
library) is replaced and the item is given to a worker again, at most ``max_retries`` times
per item (then :class:`WorkerFailedError`); only the dead worker's item is recomputed. An
exception raised by ``run`` itself is deterministic, not retried, and re-raised in the parent
as it was raised.

Long-lived workers with state (e.g. an RL experience collector): keep one :class:`WorkerPool`
open and call :meth:`WorkerPool.imap` repeatedly; each worker's ``state`` persists between
calls, so ``setup`` builds the environment and the policy once and ``run(state, item)`` can load
the new policy weights carried by the item (``item = (weights_version, weights, n_steps,
seed)``), step the environment for ``n_steps`` and return the transitions; the learner in the
parent consumes them as they arrive. A worker that is replaced after a fault starts from
``setup`` again, so ``run`` must not rely on state a previous item left behind (carry the
episode seed and policy weights in the item) if results are to be reproducible.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Generic, Literal, Protocol, TypeVar

from domains.hooks.errors import HookDomainError, InvalidConfigError
from domains.hooks.threads import single_threaded_blas

__all__ = [
    "BACKENDS",
    "ExecutorOptions",
    "RayStartError",
    "RayUnavailableError",
    "WorkerFailedError",
    "WorkerPool",
    "WorkerTask",
    "add_executor_arguments",
    "executor_for",
    "executor_options",
    "imap",
    "start_ray",
]

BACKENDS = ("local", "ray")
RAY_INSTALL_HINT = "pip install 'gam[ray]' (from a source checkout: pip install -e '.[ray]')"

StateT = TypeVar("StateT")
ItemT = TypeVar("ItemT")
ResultT = TypeVar("ResultT")
ItemT_contra = TypeVar("ItemT_contra", contravariant=True)
ResultT_co = TypeVar("ResultT_co", covariant=True)


class RayUnavailableError(HookDomainError, ImportError):
    """The Ray backend was asked for but Ray is not installed (or cannot be imported)."""


class RayStartError(HookDomainError, RuntimeError):
    """Ray is installed but could not start a local instance or reach the cluster."""


class WorkerFailedError(HookDomainError, RuntimeError):
    """A work item's worker died more often than the retry limit allows."""


class WorkerTask(Protocol[ItemT_contra, ResultT_co]):
    """What a worker computes: ``setup()`` once per worker, ``run(state, item)`` per item.
    Must be picklable (a frozen dataclass of plain fields, defined at module level)."""

    def setup(self) -> Any: ...

    def run(self, state: Any, item: ItemT_contra) -> ResultT_co: ...


@dataclass(frozen=True)
class ExecutorOptions:
    """Where work runs: ``workers`` >= 1 workers on ``backend`` ("local" or "ray"; ``address``:
    a Ray cluster to connect to, e.g. "ray://head:10001" or "auto", else a local instance);
    ``max_retries``: times one item may be restarted after its worker died."""

    workers: int = 1
    backend: Literal["local", "ray"] = "local"
    address: str | None = None
    max_retries: int = 2

    def __post_init__(self) -> None:
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise InvalidConfigError(f"workers must be an integer >= 1, got {self.workers!r}")
        if self.backend not in BACKENDS:
            raise InvalidConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.address is not None and self.backend != "ray":
            raise InvalidConfigError(f"address {self.address!r} is for the ray backend; add --backend ray")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise InvalidConfigError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")


# -- the worker side -----------------------------------------------------------------------------
class _Remote(Exception):
    """An exception of ``run`` that could not be pickled, carried as its traceback text."""


def _portable(err: BaseException) -> BaseException:
    import pickle

    try:
        pickle.loads(pickle.dumps(err))
        return err
    except Exception:
        return _Remote(f"{type(err).__name__}: {err}\n{''.join(traceback.format_exception(err))}")


def _process_main(conn: Connection, task: Any) -> None:
    """A local worker process: ``setup`` on the first item, then answer items until told to stop."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    state: Any = None
    ready = False
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        index, item = msg
        try:
            if not ready:
                state, ready = task.setup(), True
            result = task.run(state, item)
        except Exception as err:
            conn.send((index, False, _portable(err)))
        else:
            conn.send((index, True, result))


class _RayWorker:
    """A Ray actor holding one worker's state (wrapped by ``ray.remote`` at run time)."""

    def __init__(self, task: Any) -> None:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
        self.task = task
        self.state: Any = None
        self.ready = False

    def run(self, item: Any) -> Any:
        if not self.ready:
            self.state, self.ready = self.task.setup(), True
        return self.task.run(self.state, item)


# -- backends: start workers, hand one item to an idle worker, collect events ---------------------
_Event = tuple[int, int, bool, Any]  # (slot, index, finished, result or exception); finished False = died


class _Backend(Protocol):
    slots: int

    def submit(self, slot: int, index: int, item: Any) -> None: ...

    def events(self) -> list[_Event]: ...

    def replace(self, slot: int) -> None: ...

    def close(self) -> None: ...


class _InProcess:
    """workers = 1 on the local backend: run items here (a kill of the worker is a kill of us)."""

    slots = 1

    def __init__(self, task: Any) -> None:
        self.task = task
        self.state: Any = None
        self.ready = False
        self.pending: tuple[int, Any] | None = None
        self.blas = contextlib.ExitStack()
        self.blas.enter_context(single_threaded_blas())  # sums in the same order as a worker's

    def submit(self, slot: int, index: int, item: Any) -> None:
        self.pending = (index, item)

    def events(self) -> list[_Event]:
        assert self.pending is not None
        index, item = self.pending
        self.pending = None
        if not self.ready:
            self.state, self.ready = self.task.setup(), True
        return [(0, index, True, self.task.run(self.state, item))]

    def replace(self, slot: int) -> None:  # pragma: no cover - nothing can die here
        raise AssertionError("the in-process worker cannot be replaced")

    def close(self) -> None:
        self.state = None
        self.blas.close()


class _Processes:
    """The local pool: ``workers`` spawned processes, one pipe each."""

    def __init__(self, task: Any, workers: int) -> None:
        self.task = task
        self.slots = workers
        self.ctx = multiprocessing.get_context("spawn")
        self.procs: list[Any] = [None] * workers
        self.conns: list[Connection | None] = [None] * workers
        self.busy: dict[int, int] = {}  # slot -> index
        self.blas = contextlib.ExitStack()
        self.blas.enter_context(single_threaded_blas())  # children read the thread variables at start
        for slot in range(workers):
            self._start(slot)

    def _start(self, slot: int) -> None:
        parent, child = self.ctx.Pipe(duplex=True)
        proc = self.ctx.Process(target=_process_main, args=(child, self.task), daemon=True,
                                name=f"gam-worker-{slot}")
        proc.start()
        child.close()
        self.procs[slot], self.conns[slot] = proc, parent

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs if p is not None]

    def submit(self, slot: int, index: int, item: Any) -> None:
        conn = self.conns[slot]
        assert conn is not None
        self.busy[slot] = index
        try:
            conn.send((index, item))
        except (BrokenPipeError, ConnectionResetError, EOFError):
            pass  # the worker is already dead; its sentinel reports it in events()

    def events(self) -> list[_Event]:
        from multiprocessing.connection import wait

        watch: dict[Any, int] = {}
        for slot in self.busy:
            watch[self.conns[slot]] = slot
            watch[self.procs[slot].sentinel] = slot
        ready = wait(list(watch))
        out: list[_Event] = []
        seen: set[int] = set()
        for obj in ready:
            slot = watch[obj]
            if slot in seen:
                continue
            seen.add(slot)
            conn = self.conns[slot]
            assert conn is not None
            index = self.busy[slot]
            try:
                if conn.poll():
                    got, ok, payload = conn.recv()
                    del self.busy[slot]
                    out.append((slot, got, True, payload if ok else _Failure(payload)))
                    continue
            except (EOFError, ConnectionResetError, OSError):
                pass
            if not self.procs[slot].is_alive():
                del self.busy[slot]
                out.append((slot, index, False, None))
        return out

    def replace(self, slot: int) -> None:
        old, conn = self.procs[slot], self.conns[slot]
        if conn is not None:
            conn.close()
        if old is not None:
            old.join(timeout=5)
        self._start(slot)

    def close(self) -> None:
        for slot in list(self.busy):  # an item still running is not wanted any more
            self.procs[slot].kill()
        self.busy.clear()
        for conn in self.conns:
            if conn is not None:
                with contextlib.suppress(OSError):
                    conn.send(None)
        for proc in self.procs:
            if proc is not None:
                proc.join(timeout=5)
                if proc.is_alive():
                    proc.kill()
                    proc.join(timeout=5)
        for conn in self.conns:
            if conn is not None:
                conn.close()
        self.blas.close()


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as err:
        raise RayUnavailableError(
            f"the ray backend needs Ray, which is not installed ({err}); install it with "
            f"{RAY_INSTALL_HINT}, or use --backend local"
        ) from err
    return ray


def _package_root() -> str:
    """The folder holding the ``domains`` package, so that Ray workers import this code."""
    import domains

    return str(Path(next(iter(domains.__path__))).resolve().parent)


def start_ray(num_cpus: int, address: str | None = None) -> Any:
    """Connect to the Ray cluster at ``address``, or start a local instance bound to 127.0.0.1
    with ``num_cpus`` CPUs and no dashboard; workers get one BLAS thread and (locally) import
    this checkout of ``domains``. Returns the ``ray`` module. :class:`RayUnavailableError`
    without Ray."""
    ray = _import_ray()
    threads = {k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    try:
        if address is None:
            path = os.pathsep.join(p for p in (_package_root(), os.environ.get("PYTHONPATH")) if p)
            ray.init(_node_ip_address="127.0.0.1", include_dashboard=False, num_cpus=num_cpus,
                     log_to_driver=False, configure_logging=False,
                     runtime_env={"env_vars": {**threads, "PYTHONPATH": path}})
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False,
                     runtime_env={"env_vars": threads})
    except Exception as err:  # Ray raises bare Exception / ConnectionError on a failed start
        with contextlib.suppress(Exception):
            ray.shutdown()
        where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
        raise RayStartError(f"could not start or reach {where}: {err}; "
                            "retry on a less loaded machine, check the address, or use --backend local") from err
    return ray


class _Ray:
    """One Ray actor per worker on the cluster at ``address`` or on a local instance (started
    here and shut down at close, unless Ray was initialised already)."""

    def __init__(self, task: Any, workers: int, address: str | None) -> None:
        ray = self.ray = _import_ray()
        self.owned = not ray.is_initialized()
        if self.owned:
            start_ray(workers, address)
        self.actor_class = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_RayWorker)
        self.task_ref = ray.put(task)
        self.slots = workers
        self.actors: list[Any] = [self.actor_class.remote(self.task_ref) for _ in range(workers)]
        self.refs: dict[Any, tuple[int, int]] = {}  # object ref -> (slot, index)

    def submit(self, slot: int, index: int, item: Any) -> None:
        self.refs[self.actors[slot].run.remote(item)] = (slot, index)

    def events(self) -> list[_Event]:
        ray = self.ray
        done, _ = ray.wait(list(self.refs), num_returns=1)
        out: list[_Event] = []
        for ref in done:
            slot, index = self.refs.pop(ref)
            try:
                out.append((slot, index, True, ray.get(ref)))
            except ray.exceptions.RayActorError:
                out.append((slot, index, False, None))
            except ray.exceptions.RayTaskError as err:
                cause = err.cause if isinstance(getattr(err, "cause", None), BaseException) else err
                out.append((slot, index, True, _Failure(cause)))
        return out

    def replace(self, slot: int) -> None:
        with contextlib.suppress(Exception):
            self.ray.kill(self.actors[slot])
        self.actors[slot] = self.actor_class.remote(self.task_ref)

    @property
    def pids(self) -> list[int]:
        return [int(p) for p in self.ray.get([a.__ray_call__.remote(lambda self: os.getpid())
                                              for a in self.actors])]

    def close(self) -> None:
        for actor in self.actors:
            with contextlib.suppress(Exception):
                self.ray.kill(actor)
        if self.owned:
            self.ray.shutdown()


@dataclass(frozen=True)
class _Failure:
    """An exception raised by ``run`` on a Ray worker (re-raised in the parent)."""

    error: BaseException


# -- the pool ---------------------------------------------------------------------------------------
class WorkerPool(Generic[ItemT, ResultT]):
    """``workers`` long-lived workers running ``task`` (module docstring). Use as a context
    manager; :meth:`imap` may be called any number of times (one at a time)."""

    def __init__(self, task: WorkerTask[ItemT, ResultT], options: ExecutorOptions | None = None) -> None:
        self.task = task
        self.options = options or ExecutorOptions()
        self._backend: _Backend | None = None

    def __enter__(self) -> WorkerPool[ItemT, ResultT]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _started(self) -> _Backend:
        if self._backend is None:
            o = self.options
            if o.backend == "ray":
                self._backend = _Ray(self.task, o.workers, o.address)
            elif o.workers == 1:
                self._backend = _InProcess(self.task)
            else:
                self._backend = _Processes(self.task, o.workers)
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
    ) -> Iterator[tuple[int, ResultT]]:
        """Yield ``(index, run(state, items[index]))`` as items finish (not in input order).

        ``items`` is read lazily, one item per idle worker. With ``progress``, one tqdm bar
        advances by ``weight(item)`` (default 1) per finished item; its total is the summed
        weight when ``items`` has a length. Closing the iterator early stops handing out
        items; results of items still running are discarded when the pool next runs."""
        backend = self._started()
        source = iter(enumerate(items))
        retry: deque[tuple[int, ItemT, int]] = deque()  # (index, item, deaths so far)
        held: dict[int, tuple[ItemT, int]] = {}
        idle = deque(range(backend.slots))
        bar = None
        if progress:
            from tqdm.auto import tqdm

            total = None
            if hasattr(items, "__len__"):
                total = sum(weight(it) if weight else 1 for it in items)  # type: ignore[attr-defined]
            bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True)
        exhausted = False
        try:
            while True:
                while idle and (retry or not exhausted):
                    if retry:
                        index, item, deaths = retry.popleft()
                    else:
                        nxt = next(source, None)
                        if nxt is None:
                            exhausted = True
                            break
                        (index, item), deaths = nxt, 0
                    slot = idle.popleft()
                    held[index] = (item, deaths)
                    backend.submit(slot, index, item)
                if not held:
                    return
                for slot, index, finished, payload in backend.events():
                    item, deaths = held.pop(index)
                    if not finished:  # the worker died: replace it, give the item out again
                        deaths += 1
                        if deaths > self.options.max_retries:
                            raise WorkerFailedError(
                                f"work item {index} lost its worker {deaths} times (retry limit "
                                f"{self.options.max_retries}); the last worker died without an error "
                                "message (killed, out of memory, or a crash in native code)")
                        backend.replace(slot)
                        retry.append((index, item, deaths))
                        idle.append(slot)
                        continue
                    idle.append(slot)
                    if isinstance(payload, _Failure):
                        raise payload.error
                    if bar is not None:
                        bar.update(weight(item) if weight else 1.0)
                    yield index, payload
        finally:
            if bar is not None:
                bar.close()
            if held:  # stopped early or failed: drop the workers still busy, keep the idle ones
                self.close()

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
) -> Iterator[tuple[int, ResultT]]:
    """:meth:`WorkerPool.imap` on a pool opened for this map alone and closed after it."""
    with WorkerPool(task, options) as pool:
        yield from pool.imap(items, weight=weight, progress=progress, desc=desc, unit=unit)


def executor_for(workers: int | ExecutorOptions) -> ExecutorOptions:
    """``workers`` as :class:`ExecutorOptions`: a count means that many local workers."""
    if isinstance(workers, ExecutorOptions):
        return workers
    return ExecutorOptions(workers=workers)


# -- the command-line options ---------------------------------------------------------------------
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
    """The :class:`ExecutorOptions` of flags added by :func:`add_executor_arguments`."""
    workers = args.workers if args.workers is not None else len(os.sched_getaffinity(0))
    return ExecutorOptions(workers=workers, backend=args.backend, address=args.address)

