"""The executor: a map over work items with per-worker setup, on a local process pool or on
Ray, with one result stream back to the parent.

Work is described as a :class:`WorkerTask`, a small picklable object with two methods:

* ``setup() -> state``: run once per worker (build the environment, open the dataset); the
  state lives in that worker for as long as the pool does;
* ``run(state, item) -> result``: compute one work item (a shard of scenes, a chunk of rows).

:class:`WorkerPool` runs items on ``workers`` workers and yields ``(index, result)`` in the
parent as each finishes (``index``: the item's position in the input); :func:`imap` is one map
on a pool of its own. Items are handed out lazily, in input order, one per idle worker, so a
consumer that stops early leaves at most ``workers - 1`` items computed in vain. The parent
is the only writer of results: an item's result is yielded exactly once.

Backends (:class:`ExecutorOptions`):

* ``local`` (default): ``workers`` processes started with ``spawn`` (1: in this process, no
  subprocess), each limited to one BLAS/OpenMP thread (:func:`single_threaded_blas`), so W
  workers on W cores do not oversubscribe them and every process sums in the same order;
* ``ray``: one Ray actor per worker (``num_cpus=1`` each) on the cluster at ``address``, or on
  a local instance bound to 127.0.0.1 (:func:`start_ray`) shut down when the pool closes. Ray
  is an optional extra (``pip install 'gam[ray]'``), imported only here; without it asking for
  Ray raises :class:`~affordance.errors.RayUnavailableError`.

What is guaranteed:

* **Determinism.** Results do not depend on the backend or the worker count, provided ``run``
  derives all its randomness from its item (e.g. a ``SeedSequence`` keyed by the item's ids)
  and not from state an earlier item left in the worker: a worker replaced after a fault
  starts again from ``setup``.
* **Lifetimes.** No worker outlives its parent. A local worker ends when the parent dies,
  even by SIGKILL: on Linux the kernel kills it (``PR_SET_PDEATHSIG``, armed when the pool is
  started on the main thread), and everywhere a watchdog thread in the worker ends it within
  a fraction of a second once the parent's pipe closes or its parent id changes
  (:mod:`affordance.execution.lifetime`). Local workers are daemonic, so they cannot start
  pools of their own; a task that starts other subprocesses must tie them to itself. Ray
  actors are owned by the driver (never detached), so Ray ends them with it; a local Ray
  instance started by :func:`start_ray` is tied to the driver by Ray itself (its GCS and
  raylet get a parent-death signal, its workers exit when the raylet goes), except Ray's
  dashboard agent, which first spends up to a minute trying to report the raylet's death to
  the GCS that is gone (``publish_error_to_driver`` with a 60 s timeout, called from
  ``ray/_private/process_watcher.py``; docs/reference.md, *The executor*) and then exits.
  Closing a pool, or any error in a map, stops its workers.
* **Timeouts.** An item may run for ``item_timeout`` seconds (:class:`ExecutorOptions`;
  default ``"auto"``: the task's own ``item_timeout`` attribute, else
  :data:`DEFAULT_ITEM_TIMEOUT`, one hour). Past it, the item's worker is killed (its process
  is gone before the map goes on) and the item is given to a fresh worker; when the retries
  are spent the map raises :class:`~affordance.errors.WorkerTimeoutError` naming the item. A
  task whose items run for hours (training an agent) declares ``item_timeout = None``. With one
  local worker the item runs in this process and the timeout is a SIGALRM timer (main thread,
  POSIX, no other timer armed): it interrupts Python code, and native code when it returns.
* **Retries.** A worker that dies while computing an item (killed, out of memory, a crashed
  native library, its Ray node lost) is replaced and only its item is computed again, at most
  ``max_retries`` times per item, then :class:`~affordance.errors.WorkerFailedError` names the
  item and what the worker left (its exit status and the end of its error output). A worker
  that cannot start (a script without a main guard, a task its workers cannot import) is not
  retried: the error carries the worker's own Python error. An exception raised by ``run``
  is deterministic, not retried, and re-raised in the parent as it was raised.

Long-lived workers with state (an RL experience collector): keep one :class:`WorkerPool` open
and call :meth:`WorkerPool.imap` repeatedly; ``setup`` builds the environment and the policy
once and each item carries what ``run`` needs (policy weights, step count, episode seed).
"""

from __future__ import annotations

from affordance.errors import (
    RayStartError,
    RayUnavailableError,
    WorkerFailedError,
    WorkerTimeoutError,
)
from affordance.execution.options import (
    BACKENDS,
    DEFAULT_ITEM_TIMEOUT,
    RAY_INSTALL_HINT,
    ExecutorOptions,
    executor_for,
    item_timeout_of,
)
from affordance.execution.pool import WorkerPool, imap
from affordance.execution.ray_backend import start_ray
from affordance.execution.task import WorkerTask
from affordance.execution.threads import single_threaded_blas

__all__ = [
    "BACKENDS",
    "DEFAULT_ITEM_TIMEOUT",
    "RAY_INSTALL_HINT",
    "ExecutorOptions",
    "RayStartError",
    "RayUnavailableError",
    "WorkerFailedError",
    "WorkerPool",
    "WorkerTask",
    "WorkerTimeoutError",
    "executor_for",
    "imap",
    "item_timeout_of",
    "single_threaded_blas",
    "start_ray",
]
