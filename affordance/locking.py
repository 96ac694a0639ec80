"""A lock on a folder that one long job writes into (a run folder, an output folder).

    from affordance.locking import FolderLock

    with FolderLock("runs/default", purpose="gam run"):
        ...  # no other process holds this folder's lock meanwhile

A second process that asks for the lock of a folder in use is refused at once with
:class:`~affordance.errors.FolderLockedError`, one line naming the holder::

    runs/default is in use by process 4242 on host lab-3 since 2026-12-20 15:02:11 UTC (gam run);
    wait for it to end, or end it (kill 4242) if it hangs

How it works: ``fcntl.flock(LOCK_EX | LOCK_NB)`` on the file ``.lock`` inside the folder. The
kernel drops the lock when its holder's process ends in any way, ``kill -9`` included, so a
lock never outlives its process and nothing has to be cleaned up by hand. The file also records
the holder's pid, host, start time and purpose (JSON), for the message above; a clean release
empties it (and removes it, with the folder, when the lock made the folder and nothing else was
written there: a job that fails before it writes leaves nothing behind). A record found in a lock that is free was left by a holder that ended without
releasing (it was killed): the lock is taken over, with a notice naming that holder
(:class:`StaleLockWarning`, or the ``notice`` callable given).

In one process the lock is re-entrant for the thread that holds it (a command that takes it
may call library code that takes it again); another thread of the same process is refused.

Read-only folders: a folder that cannot be written (a read-only mount, no write permission)
cannot be written by this process either, so there is nothing to protect it from: when the
lock file cannot be created there, :class:`FolderLock` holds no lock and sets
``read_only = True`` (an existing lock file is opened read-only and locked as usual, since
``flock`` needs no write access). Reading a finished run from a read-only copy therefore works;
a job that then tries to write gets the operating system's error for that write.

Limits (``flock`` is advisory and local by design):

- only code that takes this lock is kept out; a plain ``rm -r`` is not;
- on local file systems (ext4, xfs, btrfs, tmpfs) it is exact;
- on NFS, Linux emulates ``flock`` with POSIX byte-range locks (since kernel 2.6.12), so it
  holds across clients where the NFS lock service runs; a client that crashes keeps its lock
  until the server reclaims it;
- on SMB/CIFS and many FUSE mounts a lock may be seen by the one machine only, so two hosts
  can both get it: give each host its own folder there;
- where the file system refuses locks (``ENOLCK``: NFS without its lock service;
  ``EOPNOTSUPP``), or ``fcntl`` does not exist (Windows), no lock is taken:
  ``FolderLock.enforced`` is False, with a notice when the file system refused.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import NamedTuple

from affordance.errors import FolderLockedError, InvalidInputError

try:  # POSIX only
    import fcntl as _fcntl
except ImportError:  # pragma: no cover - Windows
    _fcntl = None  # type: ignore[assignment]

__all__ = ["LOCK_NAME", "FolderLock", "LockHolder", "StaleLockWarning", "read_holder"]

LOCK_NAME = ".lock"
"""The lock file's name inside the locked folder."""

_ATTEMPTS = 10
_NO_LOCKS_ERRNOS = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS}
_READ_ONLY_ERRNOS = {errno.EROFS, errno.EACCES, errno.EPERM}


class StaleLockWarning(UserWarning):
    """A folder's lock was taken over from a holder that ended without releasing it."""


class LockHolder(NamedTuple):
    """Who holds (or last held) a folder's lock, as its lock file records it."""

    pid: int
    host: str
    started: float  # seconds since the epoch
    purpose: str

    def describe(self) -> str:
        when = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(self.started))
        return f"process {self.pid} on host {self.host} since {when}" + (f" ({self.purpose})" if self.purpose else "")


def _parse_holder(text: str) -> LockHolder | None:
    try:
        data = json.loads(text)
        return LockHolder(int(data["pid"]), str(data["host"]), float(data["started"]), str(data.get("purpose", "")))
    except (ValueError, TypeError, KeyError):
        return None


def read_holder(folder: str | os.PathLike[str]) -> LockHolder | None:
    """The holder recorded in ``folder``'s lock file, or None when there is none (never locked,
    released cleanly, or unreadable). It may be stale: only acquiring tells whether it is held."""
    try:
        return _parse_holder((Path(folder) / LOCK_NAME).read_text(encoding="utf-8", errors="replace"))
    except OSError:
        return None


def _command_line(limit: int = 80) -> str:
    """This process's command (``gam run --name x``, ``python train.py``), at most ``limit`` characters."""
    argv = list(sys.argv) or ["python"]
    text = " ".join([os.path.basename(argv[0]) or "python", *argv[1:]])
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Held:
    def __init__(self, fd: int | None, thread: int, created: list[Path]) -> None:
        self.fd, self.thread, self.created, self.count, self.pid = fd, thread, created, 1, os.getpid()


def _missing_folders(folder: Path) -> list[Path]:
    """``folder`` and its ancestors that do not exist yet, innermost first."""
    missing = []
    for p in (folder, *folder.parents):
        if p.exists():
            break
        missing.append(p)
    return missing


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the file open as ``fd`` (a releasing holder may remove it)."""
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


_HELD: dict[tuple[int, int], _Held] = {}  # (st_dev, st_ino) of a folder -> this process's hold on it
_HELD_GUARD = threading.Lock()


class FolderLock:
    """An exclusive, non-blocking lock on ``folder`` (module docstring), as a context manager
    or with :meth:`acquire` / :meth:`release`.

    ``create``: make the folder (and its parents) if missing. ``purpose``: a few words shown to
    a refused process (default: this process's command line, shortened). ``notice``: called
    with one line when a stale lock is taken over (default: a :class:`StaleLockWarning`).
    """

    def __init__(self, folder: str | os.PathLike[str], *, purpose: str | None = None, create: bool = True,
                 notice: Callable[[str], None] | None = None) -> None:
        if not isinstance(folder, str | os.PathLike):
            raise InvalidInputError(f"FolderLock needs a folder path, got {type(folder).__name__} {folder!r}")
        self.folder = Path(folder)
        self.purpose = _command_line() if purpose is None else str(purpose)
        self.create = bool(create)
        self.notice = notice
        self.read_only = False
        self.enforced = _fcntl is not None
        self._key: tuple[int, int] | None = None

    @property
    def path(self) -> Path:
        """The lock file."""
        return self.folder / LOCK_NAME

    @property
    def held(self) -> bool:
        """Whether this object holds the lock now."""
        return self._key is not None

    def __repr__(self) -> str:
        return f"FolderLock({str(self.folder)!r}, held={self.held})"

    def acquire(self) -> FolderLock:
        """Take the lock, or raise :class:`~affordance.errors.FolderLockedError` at once."""
        if self._key is not None:
            raise InvalidInputError(f"{self!r} is already held by this object")
        created = _missing_folders(self.folder) if self.create else []
        if self.create:
            self.folder.mkdir(parents=True, exist_ok=True)
        st = self.folder.stat()
        if not self.folder.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "Not a directory", str(self.folder))
        key = (st.st_dev, st.st_ino)
        with _HELD_GUARD:
            held = _HELD.get(key)
            if held is not None and held.pid == os.getpid():
                if held.thread != threading.get_ident():
                    raise FolderLockedError(f"{self.folder} is in use by another thread of this process "
                                            f"(pid {os.getpid()})")
                held.count += 1
                self._key = key
                return self
            fd = self._lock_file()
            _HELD[key] = _Held(fd, threading.get_ident(), created)
            self._key = key
        return self

    def _lock_file(self) -> int | None:
        """Open and lock the lock file; None when no lock is taken (read-only folder, no fcntl)."""
        if _fcntl is None:  # pragma: no cover - Windows
            return None
        flags = getattr(os, "O_CLOEXEC", 0)
        for _ in range(_ATTEMPTS):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | flags, 0o644)
                writable = True
            except OSError as err:
                if err.errno not in _READ_ONLY_ERRNOS:
                    raise
                self.read_only = True
                try:
                    fd = os.open(self.path, os.O_RDONLY | flags)
                except FileNotFoundError:
                    return None  # a read-only folder without a lock file: nothing can be written here
                writable = False
            try:
                _fcntl.flock(fd, _fcntl.LOCK_EX | _fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno in _NO_LOCKS_ERRNOS:  # the file system offers no locks (NFS without lockd...)
                    self.enforced = False
                    self._tell(f"{self.folder}: this file system offers no locks ({os.strerror(err.errno)}); "
                               "working without the folder's lock: start no second process on it")
                    return None
                if err.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise
                holder = read_holder(self.folder)
                who = holder.describe() if holder is not None else "another process (it has not recorded itself)"
                how = f"kill {holder.pid}" if holder is not None else "end it"
                raise FolderLockedError(f"{self.folder} is in use by {who}; wait for it to end, or end it "
                                        f"({how}) if it hangs") from None
            if _same_file(fd, self.path):
                break
            os.close(fd)  # its holder removed the file (and the folder it made) as we opened it: again
        else:
            raise FolderLockedError(f"{self.folder}: its lock file kept being replaced ({_ATTEMPTS} tries)")
        try:
            stale = _parse_holder(os.pread(fd, 4096, 0).decode("utf-8", errors="replace"))
            if stale is not None:
                self._tell(f"{self.folder}: took over the lock of {stale.describe()}, "
                           "which ended without releasing it")
            if writable:
                record = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(),
                                     "purpose": self.purpose})
                os.ftruncate(fd, 0)
                os.pwrite(fd, record.encode("utf-8"), 0)
        except BaseException:
            os.close(fd)  # closing drops the lock
            raise
        return fd

    def _tell(self, line: str) -> None:
        """Say ``line`` through ``notice`` (default: a :class:`StaleLockWarning`)."""
        if self.notice is not None:
            self.notice(line)
        else:
            warnings.warn(line, StaleLockWarning, stacklevel=4)

    def release(self) -> None:
        """Give the lock back (a no-op when not held). The lock file stays, emptied; a folder
        this lock created (with the parents it created for it) is removed when the lock file is
        all it holds (a job that failed before writing leaves nothing behind)."""
        key, self._key = self._key, None
        if key is None:
            return
        with _HELD_GUARD:
            held = _HELD.get(key)
            if held is None or held.pid != os.getpid():
                return
            held.count -= 1
            if held.count > 0:
                return
            del _HELD[key]
            if held.fd is None:
                return
            try:
                if held.created and os.listdir(self.folder) == [LOCK_NAME]:
                    os.unlink(self.path)  # still locked: a newcomer that opened it retries (_same_file)
                    for made in held.created:  # the folder, then the parents made for it, while empty
                        os.rmdir(made)
                else:
                    os.ftruncate(held.fd, 0)  # a clean release leaves no holder on record
            except OSError:
                pass  # opened read-only (the record was never ours), or the folder filled meanwhile
            finally:
                os.close(held.fd)  # closing the descriptor drops the flock

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.release()
