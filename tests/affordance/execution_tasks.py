"""Worker tasks for the executor tests (importable by spawned workers: this folder is on the
test path, which spawn hands to the children)."""

from __future__ import annotations

import os
import signal
import time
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


@dataclass(frozen=True)
class Hanging:
    """Item i: records this worker's pid in ``pid_folder`` (one empty file per pid), then returns
    i, except that items in ``hang`` never return (a Python loop, as a simulator that never
    ends its episode) and items in ``slow`` take ``slow_s`` seconds."""

    pid_folder: str
    hang: tuple[int, ...] = ()
    slow: tuple[int, ...] = ()
    slow_s: float = 0.0

    def setup(self) -> None:
        (Path(self.pid_folder) / str(os.getpid())).touch()

    def run(self, state: None, item: int) -> int:
        (Path(self.pid_folder) / str(os.getpid())).touch()
        if item in self.hang:
            while True:
                time.sleep(0.01)
        if item in self.slow:
            time.sleep(self.slow_s)
        return item


@dataclass(frozen=True)
class Unbounded(Hanging):
    """:class:`Hanging` whose items declare no time limit (as training an agent does)."""

    item_timeout = None


@dataclass(frozen=True)
class QuickItems(Hanging):
    """:class:`Hanging` whose items declare a limit of half a second."""

    item_timeout = 0.5
