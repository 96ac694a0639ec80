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

ROOT = Path(__file__).resolve().parents[2]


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
