"""Worker-side fault injection for the domain's executor tests (importable by spawned workers: this folder is on the
test path, which spawn hands to the children)."""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from domains.hooks.experiments.labels import RolloutTask, rollout_chunk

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


# -- a Ray node lost mid-item --------------------------------------------------------------------
NODE_LOSS_VAR = "GAM_TEST_NODE_LOSS"
"""Set in the environment of the Ray nodes that may be lost (not the head): a folder whose file
``phase`` names the current trial; the first worker to reach its trigger in that trial writes
its node id to ``<phase>.node`` there, for the test to kill that node."""


def lose_this_node_once() -> None:
    """On a Ray worker of a node that may be lost: the first caller of the trial (an exclusive
    create of ``<phase>.claim``) writes its node id to ``<phase>.node`` and waits, mid-item,
    for the test to kill its node; every other caller returns at once."""
    folder = os.environ.get(NODE_LOSS_VAR)
    if not folder or not (Path(folder) / "phase").exists():
        return
    phase = (Path(folder) / "phase").read_text().strip()
    try:
        fd = os.open(Path(folder) / f"{phase}.claim", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    os.close(fd)
    import ray

    tmp = Path(folder) / f"{phase}.node.tmp"
    tmp.write_text(ray.get_runtime_context().get_node_id())
    os.replace(tmp, Path(folder) / f"{phase}.node")
    time.sleep(600)  # the node goes down under us


@dataclass(frozen=True)
class Sleeper:
    """Item i -> (pid, i), except that items in ``hang`` never return."""

    hang: tuple[int, ...] = ()

    def setup(self) -> None:
        return None

    def run(self, state: None, item: int) -> tuple[int, int]:
        if item in self.hang:
            time.sleep(3600)
        return os.getpid(), item


def node_losing_generator():  # type: ignore[no-untyped-def]
    """The default antipodal generator, losing its Ray node once (:func:`lose_this_node_once`)
    at its first scene: a node lost mid-shard."""
    from domains.hooks.grasping.antipodal import AntipodalGenerator

    class NodeLosing(AntipodalGenerator):
        def generate(self, *args, **kwargs):  # type: ignore[no-untyped-def]
            lose_this_node_once()
            return super().generate(*args, **kwargs)

    return NodeLosing()


@dataclass(frozen=True)
class NodeLosingRolloutTask(RolloutTask):
    """The labelling's :class:`~domains.hooks.experiments.labels.RolloutTask`, except that its
    chunks lose their Ray node once (:func:`lose_this_node_once`) before rolling out: a node
    lost mid-chunk."""

    def run(self, state: Any, item: Any) -> Any:
        lose_this_node_once()
        job, rows = item
        return rollout_chunk(job, rows, state)
