"""Worker-side fault injection for the domain's executor tests (importable by spawned workers: this folder is on the
test path, which spawn hands to the children)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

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
