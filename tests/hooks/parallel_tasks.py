"""Worker tasks for the executor tests (importable by spawned workers: this folder is on the
test path, which spawn hands to the children)."""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class SeededSums:
    """Item i -> (pid, sum of 1000 draws of default_rng([seed, i])); ``kill_marker``: the first
    worker to reach item ``kill_item`` creates the marker file and kills itself mid-item;
    ``always_kill``: every attempt at ``kill_item`` dies."""

    seed: int = 0
    kill_item: int = -1
    kill_marker: str = ""
    always_kill: bool = False

    def setup(self) -> dict[str, int]:
        return {"pid": os.getpid(), "items": 0}

    def run(self, state: dict[str, int], item: int) -> tuple[int, float]:
        state["items"] += 1
        if item == self.kill_item:
            marker = Path(self.kill_marker)
            if self.always_kill or not marker.exists():
                marker.touch()
                os.kill(os.getpid(), signal.SIGKILL)
        if item < 0:
            raise ValueError(f"negative item {item}")
        return state["pid"], float(np.random.default_rng([self.seed, item]).random(1000).sum())


KILL_MARKER_VAR = "GAM_TEST_KILL_MARKER"
KILL_AT_CALL = 1


def killing_generator():  # type: ignore[no-untyped-def]
    """The default antipodal generator, except that the first worker process to reach its
    second scene (``KILL_AT_CALL``: calls counted per process) creates the file named by the environment
    variable ``GAM_TEST_KILL_MARKER`` and kills itself: a worker lost mid-shard."""
    from domains.hooks.grasping.antipodal import AntipodalGenerator

    class Killing(AntipodalGenerator):
        calls = 0

        def generate(self, *args, **kwargs):  # type: ignore[no-untyped-def]
            marker = Path(os.environ[KILL_MARKER_VAR])
            if Killing.calls == KILL_AT_CALL and not marker.exists():
                marker.touch()
                os.kill(os.getpid(), signal.SIGKILL)
            Killing.calls += 1
            return super().generate(*args, **kwargs)

    return Killing()
