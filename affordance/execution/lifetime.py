"""No worker outlives its parent: the child side of a local pool's lifetime guarantee.

A worker calls :func:`tie_to_parent` first thing. Two mechanisms, either one enough:

* on Linux, ``PR_SET_PDEATHSIG`` (``prctl(2)``): the kernel sends the worker SIGKILL when the
  thread that started it ends, the parent killed by SIGKILL included. The signal follows the
  *thread*, so it is armed only when the pool was started on the parent's main thread (a pool
  opened in a short-lived thread would otherwise lose its workers with that thread;
  docs/reference.md, *The executor*);
* everywhere, a watchdog thread in the worker that wakes on end-of-file of a "lifeline" pipe
  (the parent holds the only write end; the operating system closes it when the parent dies,
  however it dies) or on a change of ``os.getppid()``, and ends the worker with ``os._exit``,
  even while its main thread is busy in an item.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
from multiprocessing.connection import Connection

__all__ = ["ORPHAN_EXIT_CODE", "tie_to_parent"]

ORPHAN_EXIT_CODE = 70
"""The exit status of a worker that ended itself because its parent was gone."""

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_WATCH_INTERVAL = 0.25  # seconds between os.getppid() checks (the pipe wakes the watchdog at once)


def _arm_parent_death_signal() -> bool:
    """Ask Linux to SIGKILL this process when its parent thread ends; False where unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(lifeline: Connection, parent_pid: int) -> None:
    while True:
        try:
            if lifeline.poll(_WATCH_INTERVAL):  # readable: end of file, the parent is gone
                break
        except (OSError, EOFError):
            break
        if os.getppid() != parent_pid:
            break
    os._exit(ORPHAN_EXIT_CODE)


def tie_to_parent(lifeline: Connection, parent_pid: int, *, death_signal: bool) -> None:
    """End this process when the parent ``parent_pid`` dies (module docstring). ``lifeline``:
    the read end of a pipe whose write end only the parent holds; ``death_signal``: arm
    ``PR_SET_PDEATHSIG`` too (the pool was started on the parent's main thread)."""
    if death_signal:
        _arm_parent_death_signal()
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(ORPHAN_EXIT_CODE)
    threading.Thread(target=_watch, args=(lifeline, parent_pid), name="parent-watchdog", daemon=True).start()
