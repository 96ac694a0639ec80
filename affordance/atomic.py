"""Atomic file writes: a reader sees the old file or the complete new one, never a part.

Each writer creates the parent folders, writes to a temporary file in the destination folder
(``.<name>.<random>.tmp``, so the final rename stays on one file system), flushes and fsyncs
it, and moves it into place with ``os.replace``. The file gets the permissions a plain
``open(path, "w")`` would give it: those of the file it replaces, or ``0o666`` less the
process's umask for a new one (the temporary file is created with ``0o666`` and the kernel
applies the umask; ``mkstemp`` would leave every result readable by its owner only, and
reading the umask means setting it, a race with other threads). On any exception the temporary file is removed and the destination is left
untouched. A path that cannot be written (a parent that is
a file, a directory at the path, no permission, a full disk) raises
:class:`~affordance.errors.PersistenceError`, which is also an ``OSError``, naming the path.

This is the project's one writer: archives (:mod:`affordance._persist`), reports, configs and
figures all go through it.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

from affordance.errors import InvalidInputError, PersistenceError

__all__ = ["replace_folder", "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]


_TEMP_ATTEMPTS = 100
_TEMP_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)


def _create_temp(folder: Path, name: str) -> tuple[int, str]:
    """A new ``.<name>.<random>.tmp`` in ``folder``, open for writing: (fd, path).

    Created with mode ``0o666``, which the kernel reduces by the umask exactly as for
    ``open(path, "w")``: no need to read the umask (which only setting it can do, a race with
    other threads)."""
    for _ in range(_TEMP_ATTEMPTS):
        tmp = folder / f".{name}.{secrets.token_hex(8)}.tmp"
        try:
            return os.open(tmp, _TEMP_FLAGS, 0o666), str(tmp)
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name for {name!r} in {str(folder)!r} after {_TEMP_ATTEMPTS} tries")


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the folder, fsync, ``os.replace``).

    Raises:
        InvalidInputError: ``data`` is not bytes-like.
        PersistenceError: the path cannot be written; the message names it and the cause.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise InvalidInputError(f"data must be bytes, got {type(data).__name__}")
    target = Path(path)
    where = repr(str(target))
    if target.is_dir():
        raise PersistenceError(f"cannot write {where}: it is a directory")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = _create_temp(target.parent, target.name)
    except OSError as exc:
        raise PersistenceError(f"cannot write {where}: {exc}") from exc
    try:
        if hasattr(os, "fchmod"):  # POSIX; Windows has no permission bits to set
            try:
                mode = target.stat().st_mode & 0o7777  # replacing a file keeps its permissions
            except OSError:
                mode = None  # a new file keeps the mode it was created with
            if mode is not None:
                os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise PersistenceError(f"cannot write {where}: {exc}") from exc
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically; see :func:`write_bytes_atomic`."""
    if not isinstance(text, str):
        raise InvalidInputError(f"text must be a str, got {type(text).__name__}")
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as JSON (indent 2, sorted keys, trailing newline) to ``path`` atomically.

    NaN and infinity are refused (they are not JSON): :class:`InvalidInputError`, as is an
    object JSON cannot encode; nothing is written then.
    """
    try:
        text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"cannot write {str(path)!r} as JSON: {exc}") from None
    write_text_atomic(path, text)


def replace_folder(work: str | os.PathLike[str], final: str | os.PathLike[str]) -> Path:
    """Move the finished folder ``work`` to ``final`` by rename, replacing what ``final`` held.

    The earlier ``final`` (a folder, or a link to one elsewhere: only the link goes) is first
    renamed aside (``<work>.replaced``, in the same parent), so ``final`` is at every moment
    either the earlier folder or the new one, never a mixture; the aside is removed after.
    ``work`` and ``final`` must be on one file system (``os.replace``). Returns ``final``.

    Raises:
        PersistenceError: a rename fails; the message names both paths and the cause.
    """
    import shutil

    work, final = Path(work), Path(final)
    aside = work.with_name(work.name + ".replaced")
    try:
        if final.exists() or final.is_symlink():
            os.replace(final, aside)
        os.replace(work, final)
    except OSError as exc:
        raise PersistenceError(f"cannot move {str(work)!r} to {str(final)!r}: {exc}") from exc
    if aside.is_symlink():
        aside.unlink()
    else:
        shutil.rmtree(aside, ignore_errors=True)
    return final
