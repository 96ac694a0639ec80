"""Two ``gam run`` on one run folder: the second is refused at once with one line naming the
first's process; the first finishes with the same outputs as a run alone (issue 21, item 2)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from affordance.locking import read_holder
from tests.hooks.tiny_run import tiny_config, tiny_run

ROOT = Path(__file__).resolve().parents[3]


def _gam(*args: str) -> list[str]:
    found = shutil.which("gam")
    head = [found] if found else [sys.executable, "-c", "import sys; from domains.hooks.cli import main; sys.exit(main())"]
    return [*head, *args]


@pytest.mark.slow
def test_a_second_run_on_a_folder_in_use_is_refused_and_the_first_is_unharmed(tmp_path: Path) -> None:
    config = tmp_path / "tiny.json"
    config.write_text(tiny_config().model_dump_json())
    args = ("run", "--config", str(config), "--runs-dir", "runs", "--workers", "1", "--no-progress")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    first = subprocess.Popen(_gam(*args), cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    folder = tmp_path / "runs" / "tiny"
    try:
        deadline = time.monotonic() + 120
        while (holder := read_holder(folder)) is None or holder.pid != first.pid:
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first run never took the folder's lock"
            time.sleep(0.05)
        second = subprocess.run(_gam(*args), cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
                                check=False)
        assert first.poll() is None, "the first run ended before the second was refused: the test proves nothing"
    finally:
        _, err = first.communicate(timeout=900)
    lines = second.stderr.strip().splitlines()
    assert second.returncode == 2 and len(lines) == 1, second.stderr
    assert f"process {first.pid} on host {socket.gethostname()}" in lines[0] and "in use" in lines[0]
    assert "Traceback" not in second.stderr and second.stdout == ""
    assert first.returncode == 0, err[-3000:]

    alone, _ = tiny_run()  # the same configuration run alone, in this process
    alone_folder = alone / "tiny"
    for inst in tiny_config().instances():
        a = AffordanceDataset.load(folder / "labels" / f"{inst.name}.npz")
        b = AffordanceDataset.load(alone_folder / "labels" / f"{inst.name}.npz")
        assert np.array_equal(a.X, b.X) and np.array_equal(a.Y, b.Y), inst.name
    for rel in ("maps/metrics.json", "evaluation/results.json"):
        assert json.loads((folder / rel).read_text()) == json.loads((alone_folder / rel).read_text()), rel
    assert (folder / "report" / "table.md").read_text() == (alone_folder / "report" / "table.md").read_text()
    assert read_holder(folder) is None  # released cleanly


def _read_only_mount(src: Path, mnt: Path, *command: str) -> list[str]:
    """``command`` run with ``src`` bind-mounted read-only at ``mnt`` (a private mount namespace
    of an unprivileged user namespace: ``unshare -rm``)."""
    script = 'mount --bind -o ro "$0" "$1" && shift && exec "$@"'
    return ["unshare", "-rm", "sh", "-c", script, str(src), str(mnt), *command]


def _can_mount_read_only(tmp_path: Path) -> bool:
    (tmp_path / "probe-src").mkdir()
    (tmp_path / "probe-mnt").mkdir()
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(_read_only_mount(tmp_path / "probe-src", tmp_path / "probe-mnt", "sh", "-c",
                                            "touch \"$0\"/x 2>/dev/null && exit 3 || exit 0", str(tmp_path / "probe-mnt")),
                           capture_output=True, timeout=60, check=False)
    return probe.returncode == 0


@pytest.mark.slow
def test_a_finished_run_reopens_from_a_read_only_mount(tmp_path: Path) -> None:
    if not _can_mount_read_only(tmp_path):
        pytest.skip("no read-only bind mount here (unshare -rm and mount --bind -o ro)")
    alone, _ = tiny_run()
    src, mnt = tmp_path / "src", tmp_path / "mnt"
    shutil.copytree(alone, src)
    mnt.mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    reopen = ("run", "--config", str(src / "tiny" / "config.json"), "--runs-dir", str(mnt), "--no-progress")
    done = subprocess.run(_read_only_mount(src, mnt, *_gam(*reopen)), env=env, capture_output=True, text=True,
                          timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("done earlier and valid: skipped") == 6, done.stdout
    changed = subprocess.run(_read_only_mount(src, mnt, *_gam(*reopen, "--grasps", "12", "--force")), env=env,
                             capture_output=True, text=True, timeout=600, check=False)
    lines = changed.stderr.strip().splitlines()
    assert changed.returncode == 2 and len(lines) == 1 and "Read-only file system" in lines[0], changed.stderr


def test_config_json_is_written_only_when_the_configuration_changes(tmp_path: Path) -> None:
    from domains.hooks.experiments.pipeline import RunFolder, _prepare

    folder = RunFolder(tmp_path / "tiny")
    _prepare(folder, tiny_config(), force=False)
    first = folder.config.stat()
    _prepare(folder, tiny_config(), force=False)  # the same configuration: the file is left alone
    again = folder.config.stat()
    assert (again.st_ino, again.st_mtime_ns) == (first.st_ino, first.st_mtime_ns)
    _prepare(folder, tiny_config(grasps=12), force=True)  # a changed one is written (atomically: a new file)
    assert json.loads(folder.config.read_text())["grasps"] == 12 and folder.config.stat().st_ino != first.st_ino
