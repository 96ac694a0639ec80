"""The folder lock (:mod:`affordance.locking`) between real processes: a second process is
refused at once naming the holder, a killed holder's lock is taken over with a notice."""

from __future__ import annotations

import errno
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from affordance.errors import AffordanceError, FolderLockedError, InvalidInputError
from affordance.locking import LOCK_NAME, FolderLock, StaleLockWarning, read_holder

_HOLDER = """
import sys
from affordance.locking import FolderLock
lock = FolderLock(sys.argv[1], purpose="test holder").acquire()
print("locked", flush=True)
sys.stdin.read()
lock.release()
print("released", flush=True)
"""


@pytest.fixture
def holder(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], Path]]:
    """Another process holding the lock of ``tmp_path / "run"`` until its stdin closes."""
    folder = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(folder)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "locked"
    yield proc, folder
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)


def test_a_second_process_is_refused_naming_the_holder(holder: tuple[subprocess.Popen[str], Path]) -> None:
    proc, folder = holder
    with pytest.raises(FolderLockedError) as info:
        FolderLock(folder).acquire()
    message = str(info.value)
    assert "\n" not in message
    assert f"process {proc.pid} on host {socket.gethostname()}" in message
    assert "test holder" in message and str(folder) in message
    assert isinstance(info.value, AffordanceError) and isinstance(info.value, RuntimeError)


def test_the_lock_is_free_once_the_holder_releases_it(holder: tuple[subprocess.Popen[str], Path]) -> None:
    proc, folder = holder
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.close()
    assert proc.stdout.readline().strip() == "released"
    assert proc.wait(timeout=30) == 0
    assert read_holder(folder) is None  # a clean release leaves no holder on record
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no stale-lock notice after a clean release
        with FolderLock(folder, purpose="second") as lock:
            assert lock.held
            rec = read_holder(folder)
            assert rec is not None and rec.pid == os.getpid() and rec.purpose == "second"
    assert not lock.held and read_holder(folder) is None


def test_a_killed_holder_is_taken_over_with_a_notice(holder: tuple[subprocess.Popen[str], Path]) -> None:
    proc, folder = holder
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    rec = read_holder(folder)
    assert rec is not None and rec.pid == proc.pid  # its record outlived it; its lock did not
    notices: list[str] = []
    with FolderLock(folder, notice=notices.append):
        pass
    assert len(notices) == 1 and f"process {proc.pid}" in notices[0] and "took over" in notices[0]
    rec = read_holder(folder)
    assert rec is None
    with pytest.warns(StaleLockWarning):  # the default notice is a warning
        folder.joinpath(LOCK_NAME).write_text(
            '{"pid": 1, "host": "elsewhere", "started": 0, "purpose": ""}')
        with FolderLock(folder):
            pass


def test_reentrant_in_its_thread_refused_in_another(tmp_path: Path) -> None:
    outer = FolderLock(tmp_path / "f")
    with outer:
        with FolderLock(tmp_path / "f") as inner:  # the same thread: re-entrant
            assert inner.held
        assert outer.held and read_holder(tmp_path / "f") is not None  # the inner release kept it
        errors: list[BaseException] = []

        def other() -> None:
            try:
                FolderLock(tmp_path / "f").acquire()
            except FolderLockedError as err:
                errors.append(err)

        t = threading.Thread(target=other)
        t.start()
        t.join()
        assert len(errors) == 1 and "another thread" in str(errors[0])
    assert read_holder(tmp_path / "f") is None


def test_a_lock_object_is_not_taken_twice_and_paths_are_checked(tmp_path: Path) -> None:
    lock = FolderLock(tmp_path).acquire()
    with pytest.raises(InvalidInputError, match="already held"):
        lock.acquire()
    lock.release()
    lock.release()  # a second release is a no-op
    with pytest.raises(InvalidInputError, match="folder path"):
        FolderLock(None)  # type: ignore[arg-type]
    (tmp_path / "file").write_text("")
    with pytest.raises(OSError):
        FolderLock(tmp_path / "file").acquire()
    with pytest.raises(FileNotFoundError):
        FolderLock(tmp_path / "missing", create=False).acquire()


def test_a_read_only_folder_is_opened_without_a_lock(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A read-only mount refuses to create the lock file (EROFS); reading it must still work.
    (Simulated: the tests may run as root, whom a chmod does not stop.)"""
    real_open = os.open

    def read_only_open(path: object, flags: int, *args: int) -> int:
        if flags & (os.O_RDWR | os.O_WRONLY | os.O_CREAT):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, flags, *args)  # type: ignore[arg-type]

    monkeypatch.setattr("affordance.locking.os.open", read_only_open)
    with FolderLock(tmp_path) as lock:  # no lock file: nothing to lock
        assert lock.read_only and lock.held
    (tmp_path / LOCK_NAME).write_text("")
    with FolderLock(tmp_path) as lock:  # an existing lock file is locked through a read-only descriptor
        assert lock.read_only
    assert (tmp_path / LOCK_NAME).read_text() == ""


def test_a_folder_the_lock_made_is_removed_when_nothing_was_written(tmp_path: Path) -> None:
    with FolderLock(tmp_path / "a" / "new"):
        assert (tmp_path / "a" / "new" / LOCK_NAME).exists()
    assert not (tmp_path / "a").exists()  # the folder and the parent made for it are gone
    (tmp_path / "a").mkdir()
    with FolderLock(tmp_path / "a" / "new"):
        pass
    assert list((tmp_path / "a").iterdir()) == []  # a parent that existed before stays
    with FolderLock(tmp_path / "kept"):
        (tmp_path / "kept" / "result.txt").write_text("1")
    assert sorted(p.name for p in (tmp_path / "kept").iterdir()) == [LOCK_NAME, "result.txt"]
    with FolderLock(tmp_path / "kept"):  # an existing folder is never removed
        (tmp_path / "kept" / "result.txt").unlink()
    assert (tmp_path / "kept").is_dir()


def test_a_file_system_without_locks_runs_unlocked_with_a_notice(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import fcntl

    def no_locks(fd: int, operation: int) -> None:
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    notices: list[str] = []
    with FolderLock(tmp_path, notice=notices.append) as lock:
        assert lock.held and not lock.enforced
    assert len(notices) == 1 and "offers no locks" in notices[0] and str(tmp_path) in notices[0]
