"""affordance.atomic: all-or-nothing writes, typed errors naming the path."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from affordance.atomic import write_bytes_atomic, write_json_atomic, write_text_atomic
from affordance.errors import AffordanceError, InvalidInputError, PersistenceError


def test_writes_create_parents_and_replace(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "out.bin"
    write_bytes_atomic(target, b"first")
    assert target.read_bytes() == b"first"
    write_bytes_atomic(str(target), bytearray(b"second"))  # str paths and bytes-likes work too
    assert target.read_bytes() == b"second"
    write_text_atomic(tmp_path / "t.txt", "grüße\n")
    assert (tmp_path / "t.txt").read_bytes() == "grüße\n".encode()
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.bin"]  # no temp file left


def test_json_layout(tmp_path: Path) -> None:
    write_json_atomic(tmp_path / "x.json", {"b": [1, 2.5], "a": {"z": None, "y": True}})
    text = (tmp_path / "x.json").read_text()
    assert text == '{\n  "a": {\n    "y": true,\n    "z": null\n  },\n  "b": [\n    1,\n    2.5\n  ]\n}\n'
    assert json.loads(text) == {"a": {"y": True, "z": None}, "b": [1, 2.5]}


@pytest.mark.parametrize("bad", [{"x": float("nan")}, {"x": float("inf")}, {"x": object()}])
def test_json_refuses_what_json_cannot_hold_and_writes_nothing(tmp_path: Path, bad: object) -> None:
    with pytest.raises(InvalidInputError, match=r"x\.json"):
        write_json_atomic(tmp_path / "x.json", bad)
    assert list(tmp_path.iterdir()) == []


def test_wrong_payload_types(tmp_path: Path) -> None:
    with pytest.raises(InvalidInputError, match="data must be bytes, got str"):
        write_bytes_atomic(tmp_path / "x", "text")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="text must be a str, got bytes"):
        write_text_atomic(tmp_path / "x", b"raw")  # type: ignore[arg-type]


def test_unwritable_paths_raise_persistence_error_naming_the_path(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("I am a file")
    with pytest.raises(PersistenceError, match=r"cannot write '.*file/child/out\.json'") as info:
        write_json_atomic(blocker / "child" / "out.json", {})
    assert isinstance(info.value, OSError) and isinstance(info.value, AffordanceError)
    with pytest.raises(PersistenceError, match="it is a directory"):
        write_bytes_atomic(tmp_path, b"x")
    assert blocker.read_text() == "I am a file"


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root ignores permission bits")
def test_permission_denied_is_a_persistence_error(tmp_path: Path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(PersistenceError, match="locked"):
            write_text_atomic(locked / "x.txt", "no")
    finally:
        locked.chmod(0o700)


def test_failure_before_the_rename_keeps_the_old_file_and_no_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "keep.txt"
    write_text_atomic(target, "old")

    def full_disk(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(PersistenceError, match=r"keep\.txt.*No space left"):
        write_text_atomic(target, "new")
    monkeypatch.undo()
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_an_interrupt_propagates_unchanged_and_cleans_up(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "keep.txt"
    write_text_atomic(target, "old")

    def interrupted(src: str, dst: str) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_text_atomic(target, "new")
    monkeypatch.undo()
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_temp_file_lives_beside_the_target(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The rename stays on one file system: the temporary file is ``.<name>.<random>.tmp`` in the folder."""
    seen: list[str] = []
    real_replace = os.replace

    def spy(src: str, dst: str) -> None:
        seen.append(src)
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    write_bytes_atomic(tmp_path / "out.bin", b"x")
    (src,) = seen
    assert Path(src).parent == tmp_path and Path(src).name.startswith(".out.bin.") and src.endswith(".tmp")


def test_permissions_are_those_open_would_give(tmp_path: Path) -> None:
    """A new file gets 0o666 less the umask (not mkstemp's owner-only 0o600); a replaced file
    keeps the permissions it had."""
    if not hasattr(os, "fchmod"):
        pytest.skip("no POSIX permission bits here")
    old = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "new.txt", "x")
        assert (tmp_path / "new.txt").stat().st_mode & 0o777 == 0o644
        os.umask(0o077)
        write_text_atomic(tmp_path / "private.txt", "x")
        assert (tmp_path / "private.txt").stat().st_mode & 0o777 == 0o600
        os.chmod(tmp_path / "new.txt", 0o640)
        write_text_atomic(tmp_path / "new.txt", "y")
        assert (tmp_path / "new.txt").stat().st_mode & 0o777 == 0o640
        assert (tmp_path / "new.txt").read_text() == "y"
    finally:
        os.umask(old)


def test_writes_never_touch_the_process_umask(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The umask is process-wide: setting it to read it would race with other threads'
    file creation. New files get their mode from the kernel, as with ``open``."""
    def no_umask(mask: int) -> int:
        raise AssertionError("os.umask was called")

    monkeypatch.setattr(os, "umask", no_umask)
    write_text_atomic(tmp_path / "a.txt", "x")
    write_text_atomic(tmp_path / "a.txt", "y")  # and when replacing
    assert (tmp_path / "a.txt").read_text() == "y"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]  # no temporary file is left


def test_a_taken_temporary_name_is_skipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Temporary names are created exclusively: one that exists already is never reused."""
    import secrets

    names = iter(["aaaa", "aaaa", "bbbb"])
    monkeypatch.setattr(secrets, "token_hex", lambda n: next(names))
    (tmp_path / ".out.txt.aaaa.tmp").write_text("someone else's")
    write_text_atomic(tmp_path / "out.txt", "mine")
    assert (tmp_path / "out.txt").read_text() == "mine"
    assert (tmp_path / ".out.txt.aaaa.tmp").read_text() == "someone else's"


def test_replace_folder_swaps_a_finished_folder_in_and_keeps_a_linked_target(tmp_path):
    from affordance.atomic import replace_folder

    final, work = tmp_path / "agent", tmp_path / ".staging-agent"
    final.mkdir()
    (final / "old.txt").write_text("old")
    work.mkdir()
    (work / "new.txt").write_text("new")
    assert replace_folder(work, final) == final
    assert sorted(p.name for p in final.iterdir()) == ["new.txt"] and not work.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["agent"]  # nothing left aside
    elsewhere = tmp_path / "elsewhere"  # a final that is a link: the link goes, its target stays
    elsewhere.mkdir()
    (elsewhere / "kept.txt").write_text("kept")
    final2, work2 = tmp_path / "linked", tmp_path / "work2"
    final2.symlink_to(elsewhere, target_is_directory=True)
    work2.mkdir()
    replace_folder(work2, final2)
    assert not final2.is_symlink() and (elsewhere / "kept.txt").read_text() == "kept"
    with pytest.raises(PersistenceError, match="cannot move"):
        replace_folder(tmp_path / "missing", tmp_path / "anywhere")
