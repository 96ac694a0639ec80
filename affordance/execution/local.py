"""The local backends: items run in this process (one worker) or on spawned worker processes.

A worker process (:func:`_worker_main`) first ties its life to the parent's
(:func:`~affordance.execution.lifetime.tie_to_parent`), then unpickles the task and says it is
ready, then answers items until told to stop. Its standard error goes through a pipe that the
parent forwards to its own standard error and keeps the end of, so that a worker that dies
(a crash, or a script without a main guard that the spawned child cannot import) is reported
with the error it printed.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import signal
import threading
import time
from multiprocessing.connection import Connection, wait
from typing import Any

from affordance.errors import InvalidInputError
from affordance.execution._events import Event, portable
from affordance.execution.lifetime import ORPHAN_EXIT_CODE, tie_to_parent
from affordance.execution.options import WORKER_START_TIMEOUT
from affordance.execution.threads import single_threaded_blas

__all__ = ["InProcess", "Processes"]

_READY = "ready"
_CANNOT_START = "cannot-start"
_RESULT = "result"
_JOIN_S = 5.0  # seconds a stopped or killed worker is given to exit before it is killed (again)


# -- the worker side -----------------------------------------------------------------------------
def _worker_main(conn: Connection, lifeline: Connection, parent_pid: int, death_signal: bool,
                 task_bytes: bytes) -> None:
    """A local worker process: ``setup`` on the first item, then answer items until told to stop."""
    tie_to_parent(lifeline, parent_pid, death_signal=death_signal)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    try:
        task = pickle.loads(task_bytes)
    except Exception as err:
        conn.send((_CANNOT_START, f"the task could not be unpickled in the worker: {type(err).__name__}: {err}"))
        return
    conn.send((_READY,))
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
            conn.send((_RESULT, index, False, portable(err)))
        else:
            conn.send((_RESULT, index, True, result))


# -- a worker's standard error -------------------------------------------------------------------
_STDERR_LOCK = threading.Lock()  # fd 2 is swapped while a worker starts; one start at a time
_TAIL_BYTES = 4096


class _StderrTail:
    """Reads a worker's standard error from ``fd``, writes it through to ``forward`` (a
    descriptor this object owns and closes) and keeps its last bytes."""

    def __init__(self, fd: int, forward: int | None) -> None:
        self._fd, self._forward = fd, forward
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._pump, name="worker-stderr", daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        try:
            while chunk := os.read(self._fd, 65536):
                if self._forward is not None:
                    view = memoryview(chunk)
                    with contextlib.suppress(OSError):
                        while view:
                            view = view[os.write(self._forward, view):]
                with self._lock:
                    self._buf += chunk
                    del self._buf[:-_TAIL_BYTES]
        except OSError:
            pass
        finally:
            os.close(self._fd)
            if self._forward is not None:
                os.close(self._forward)

    def text(self, wait_s: float = 1.0) -> str:
        """The end of what the worker wrote (waiting up to ``wait_s`` for its pipe to close)."""
        self._thread.join(wait_s)
        with self._lock:
            return self._buf.decode("utf-8", errors="replace").strip()


def _start_with_stderr_pipe(proc: Any) -> _StderrTail | None:
    """``proc.start()`` with the child's standard error on a pipe (POSIX; elsewhere the child
    shares ours and None is returned)."""
    if os.name != "posix":
        proc.start()
        return None
    with _STDERR_LOCK:
        read_fd, write_fd = os.pipe()
        saved = os.dup(2)
        try:
            os.dup2(write_fd, 2)  # the child inherits fd 2 when it is spawned
            proc.start()
        finally:
            os.dup2(saved, 2)
            os.close(write_fd)
        return _StderrTail(read_fd, saved)


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-code).name}"
        return f"killed by signal {-code}"
    if code == ORPHAN_EXIT_CODE:
        return f"exit status {code} (it saw its parent gone)"
    return f"exit status {code}"


# -- the backends ------------------------------------------------------------------------------
class _ItemTimedOut(BaseException):
    """Raised by SIGALRM inside an in-process item (a BaseException: ``except Exception`` in
    the task does not swallow it)."""


class InProcess:
    """One worker, in this process. The item timeout is a SIGALRM timer, used on the main
    thread of a POSIX process when no other timer is armed: it interrupts Python code (a call
    stuck in native code is interrupted when it returns to Python); elsewhere items run
    without a limit. After a timeout the worker's state is dropped and ``setup`` runs again."""

    slots = 1

    def __init__(self, task: Any) -> None:
        self.task = task
        self.state: Any = None
        self.ready = False
        self.pending: tuple[int, Any, float | None] | None = None
        self.blas = contextlib.ExitStack()
        self.blas.enter_context(single_threaded_blas())  # sums in the same order as a worker's

    def submit(self, slot: int, index: int, item: Any, timeout: float | None) -> None:
        self.pending = (index, item, timeout)

    @staticmethod
    def _can_time() -> bool:
        return (hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
                and signal.getitimer(signal.ITIMER_REAL)[0] == 0.0)

    def events(self) -> list[Event]:
        assert self.pending is not None
        index, item, timeout = self.pending
        self.pending = None
        timed = timeout is not None and self._can_time()
        previous: Any = None
        if timed:
            def on_alarm(signum: int, frame: Any) -> None:
                raise _ItemTimedOut

            previous = signal.signal(signal.SIGALRM, on_alarm)
            signal.setitimer(signal.ITIMER_REAL, timeout)  # type: ignore[arg-type]
        try:
            if not self.ready:
                self.state, self.ready = self.task.setup(), True
            result = self.task.run(self.state, item)
        except _ItemTimedOut:
            self.state, self.ready = None, False  # the item was interrupted anywhere: start afresh
            return [Event(0, index, "timeout")]
        finally:
            if timed:
                signal.setitimer(signal.ITIMER_REAL, 0)
                signal.signal(signal.SIGALRM, previous)
        return [Event(0, index, "done", result)]

    def replace(self, slot: int) -> None:
        self.state, self.ready = None, False

    def close(self) -> None:
        self.state = None
        self.blas.close()


class _Worker:
    """One worker process of :class:`Processes` and the parent's ends of its pipes."""

    def __init__(self, ctx: Any, task_bytes: bytes, slot: int) -> None:
        self.conn, child_conn = ctx.Pipe(duplex=True)
        lifeline_r, self.lifeline = ctx.Pipe(duplex=False)  # the parent never writes; EOF = parent gone
        death_signal = threading.current_thread() is threading.main_thread()
        self.proc = ctx.Process(target=_worker_main, name=f"affordance-worker-{slot}", daemon=True,
                                args=(child_conn, lifeline_r, os.getpid(), death_signal, task_bytes))
        try:
            self.stderr = _start_with_stderr_pipe(self.proc)
        finally:
            child_conn.close()
            lifeline_r.close()
        self.ready = False
        self.item: tuple[int, float | None] | None = None  # (index, deadline) while busy
        self.timeout: float | None = None  # the busy item's timeout

    def stderr_text(self) -> str:
        return "" if self.stderr is None else self.stderr.text()

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(_JOIN_S)

    def release(self) -> None:
        for conn in (self.conn, self.lifeline):
            with contextlib.suppress(OSError):
                conn.close()


class Processes:
    """``workers`` spawned processes, one pipe each; items are handed out one per idle worker."""

    def __init__(self, task: Any, workers: int) -> None:
        self.slots = workers
        self.ctx = multiprocessing.get_context("spawn")
        try:
            self.task_bytes = pickle.dumps(task)
        except Exception as err:
            raise InvalidInputError(
                f"a worker task must be picklable (a dataclass of plain fields defined at module level), "
                f"got {type(task).__name__}: {type(err).__name__}: {err}") from err
        self.blas = contextlib.ExitStack()
        self.blas.enter_context(single_threaded_blas())  # children read the thread variables at start
        self.workers: list[_Worker] = []
        try:
            for slot in range(workers):
                self.workers.append(_Worker(self.ctx, self.task_bytes, slot))
        except BaseException:
            self.close()
            raise

    @property
    def pids(self) -> list[int]:
        return [int(w.proc.pid) for w in self.workers]

    def submit(self, slot: int, index: int, item: Any, timeout: float | None) -> None:
        worker = self.workers[slot]
        worker.timeout = timeout
        if timeout is not None and not worker.ready:  # its clock starts once the worker has started
            timeout += WORKER_START_TIMEOUT
        worker.item = (index, None if timeout is None else time.monotonic() + timeout)
        try:
            worker.conn.send((index, item))
        except (BrokenPipeError, ConnectionResetError, EOFError, OSError):
            pass  # the worker is already dead; its sentinel reports it in events()

    def _died(self, slot: int, worker: _Worker, index: int) -> Event:
        worker.proc.join(_JOIN_S)
        what = _describe_exit(worker.proc.exitcode)
        tail = worker.stderr_text()
        if not worker.ready and worker.proc.exitcode is not None and worker.proc.exitcode > 0:
            return Event(slot, index, "unstartable", f"{what}; its error output:\n{tail}" if tail else what)
        return Event(slot, index, "died", f"{what}; its last error output:\n{tail}" if tail else what)

    def _read(self, slot: int, worker: _Worker, index: int) -> Event | None:
        """The busy worker's next event from its pipe, or None when it has none (yet)."""
        try:
            while worker.conn.poll():
                msg = worker.conn.recv()
                if msg[0] == _READY:
                    worker.ready = True
                    if worker.timeout is not None:
                        worker.item = (index, time.monotonic() + worker.timeout)
                elif msg[0] == _CANNOT_START:
                    worker.kill()
                    return Event(slot, index, "unstartable", msg[1])
                else:
                    _, got, ok, payload = msg
                    return Event(slot, got, "done" if ok else "raised", payload)
        except (EOFError, ConnectionResetError, OSError):
            worker.proc.join(_JOIN_S)  # its pipe closed: it is exiting
        if not worker.proc.is_alive():
            return self._died(slot, worker, index)
        return None

    def events(self) -> list[Event]:
        busy = {slot: w for slot, w in enumerate(self.workers) if w.item is not None}
        watch: dict[Any, int] = {}
        for slot, w in busy.items():
            watch[w.conn] = slot
            watch[w.proc.sentinel] = slot
        out: list[Event] = []
        while not out:
            deadlines = [w.item[1] for w in busy.values() if w.item is not None and w.item[1] is not None]
            wait_s = None if not deadlines else max(0.0, min(deadlines) - time.monotonic())
            ready = wait(list(watch), timeout=wait_s)
            for slot in dict.fromkeys(watch[obj] for obj in ready):
                worker = busy[slot]
                assert worker.item is not None
                event = self._read(slot, worker, worker.item[0])
                if event is not None:
                    out.append(event)
            now = time.monotonic()
            reported = {e.slot for e in out}
            for slot, worker in busy.items():
                if slot in reported or worker.item is None:
                    continue
                index, deadline = worker.item
                if deadline is not None and now >= deadline:
                    worker.kill()  # the item's worker ends with it: nothing of it keeps running
                    out.append(Event(slot, index, "timeout", None if worker.ready else "its worker never started"))
        for event in out:
            self.workers[event.slot].item = None
        return out

    def replace(self, slot: int) -> None:
        old = self.workers[slot]
        old.kill()
        old.release()
        self.workers[slot] = _Worker(self.ctx, self.task_bytes, slot)

    def close(self) -> None:
        for w in self.workers:
            if w.item is not None:  # an item still running is not wanted any more
                w.proc.kill()
                w.item = None
        for w in self.workers:
            with contextlib.suppress(OSError):
                w.conn.send(None)
        deadline = time.monotonic() + _JOIN_S
        for w in self.workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(_JOIN_S)
            w.release()
        self.workers = []
        self.blas.close()

