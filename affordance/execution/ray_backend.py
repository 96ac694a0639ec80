"""The Ray backend: one actor per worker, on a cluster or on a local instance started here.

Ray is an optional extra, imported only when this backend is used. Actors are owned by the
driver (never detached): Ray ends them when the driver exits or dies. An item that runs past
its timeout, or whose actor died (its node lost, its process killed), has its actor killed
(``ray.kill``, which ends the actor's process) and replaced.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import Any

from affordance.errors import RayStartError, RayUnavailableError
from affordance.execution._events import Event
from affordance.execution.options import RAY_INSTALL_HINT, WORKER_START_TIMEOUT
from affordance.execution.threads import THREAD_VARIABLES

__all__ = ["RayActors", "start_ray"]


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as err:
        raise RayUnavailableError(
            f"the ray backend needs Ray, which is not installed ({err}); install it with "
            f"{RAY_INSTALL_HINT}, or use the local backend"
        ) from err
    return ray


def _code_paths() -> list[str]:
    """The folders on this process's ``sys.path`` outside the Python installation (the user's
    code, a checkout, a test folder): what spawned local workers would see, handed to local
    Ray workers through ``PYTHONPATH``."""
    install = {os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}
    out: list[str] = []
    for entry in sys.path:
        path = os.path.realpath(entry or os.curdir)
        if not os.path.isdir(path) or any(path == i or path.startswith(i + os.sep) for i in install):
            continue
        if path not in out:
            out.append(path)
    return out


def start_ray(num_cpus: int, address: str | None = None) -> Any:
    """Connect to the Ray cluster at ``address``, or start a local instance bound to 127.0.0.1
    with ``num_cpus`` CPUs and no dashboard (its processes end with this one: Ray ties them
    to the driver that started them). Workers get one BLAS thread and, locally, this
    process's code folders on their path. Returns the ``ray`` module;
    :class:`~affordance.errors.RayUnavailableError` without Ray,
    :class:`~affordance.errors.RayStartError` when it cannot start or connect."""
    ray = _import_ray()
    threads = {k: "1" for k in THREAD_VARIABLES}
    try:
        if address is None:
            path = os.pathsep.join([*_code_paths(), *filter(None, [os.environ.get("PYTHONPATH")])])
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
                            "retry on a less loaded machine, check the address, or use the local backend") from err
    return ray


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

    def pid(self) -> int:
        return os.getpid()


def _first_line(err: BaseException, limit: int = 400) -> str:
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class RayActors:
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
        self.refs: dict[Any, tuple[int, int, float | None]] = {}  # object ref -> (slot, index, deadline)
        self.timeouts: dict[int, float | None] = {}  # slot -> its busy item's timeout
        self.probes: dict[Any, int] = {}  # a fresh actor's first call (its pid) -> slot
        self.actors: list[Any] = [self._new_actor(slot) for slot in range(workers)]

    def _new_actor(self, slot: int) -> Any:
        # owned by this driver (not detached): Ray ends it when the driver goes
        actor = self.actor_class.options(lifetime="non_detached").remote(self.task_ref)
        self.probes[actor.pid.remote()] = slot  # done once the actor has started
        return actor

    def _started(self, slot: int) -> bool:
        return slot not in self.probes.values()

    def submit(self, slot: int, index: int, item: Any, timeout: float | None) -> None:
        self.timeouts[slot] = timeout
        if timeout is not None and not self._started(slot):  # its clock starts once the actor has
            timeout += WORKER_START_TIMEOUT
        deadline = None if timeout is None else time.monotonic() + timeout
        self.refs[self.actors[slot].run.remote(item)] = (slot, index, deadline)

    def _on_started(self, probe: Any) -> None:
        slot = self.probes.pop(probe)
        timeout = self.timeouts.get(slot)
        for ref, (s, index, _) in list(self.refs.items()):
            if s == slot and timeout is not None:
                self.refs[ref] = (s, index, time.monotonic() + timeout)

    def events(self) -> list[Event]:
        ray = self.ray
        out: list[Event] = []
        while not out:
            deadlines = [d for _, _, d in self.refs.values() if d is not None]
            wait_s = None if not deadlines else max(0.0, min(deadlines) - time.monotonic())
            busy = {s for s, _, _ in self.refs.values()}
            probes = [p for p, s in self.probes.items() if s in busy]
            done, _ = ray.wait([*self.refs, *probes], num_returns=1, timeout=wait_s)
            for ref in done:
                if ref in self.probes:
                    self._on_started(ref)  # a died actor's probe fails too; its item reports it
                    continue
                slot, index, _ = self.refs.pop(ref)
                try:
                    out.append(Event(slot, index, "done", ray.get(ref)))
                except ray.exceptions.RayActorError as err:
                    out.append(Event(slot, index, "died", _first_line(err)))
                except ray.exceptions.RayTaskError as err:
                    cause = err.cause if isinstance(getattr(err, "cause", None), BaseException) else err
                    out.append(Event(slot, index, "raised", cause))
            now = time.monotonic()
            for ref, (slot, index, deadline) in list(self.refs.items()):
                if deadline is not None and now >= deadline:
                    del self.refs[ref]
                    self._kill(slot)  # ends the actor's process, and the item with it
                    out.append(Event(slot, index, "timeout"))
        return out

    def _kill(self, slot: int) -> None:
        with contextlib.suppress(Exception):
            self.ray.kill(self.actors[slot], no_restart=True)

    def replace(self, slot: int) -> None:
        self._kill(slot)
        self.probes = {p: s for p, s in self.probes.items() if s != slot}
        self.actors[slot] = self._new_actor(slot)

    @property
    def pids(self) -> list[int]:
        return [int(p) for p in self.ray.get([a.pid.remote() for a in self.actors])]

    def close(self) -> None:
        for slot in range(len(self.actors)):
            self._kill(slot)
        self.refs.clear()
        self.probes.clear()
        if self.owned:
            self.ray.shutdown()
