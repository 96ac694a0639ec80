"""Test-wide settings.

Under CI (``CI`` set, as ``.ci/run`` is run) hypothesis draws its examples deterministically
and keeps no example database, so a green run on a commit stays green; locally it explores
freely and remembers failures in ``.hypothesis/``.
"""

from __future__ import annotations

import os

# Headless rendering for every test, whichever module imports MuJoCo first (a test process
# that imported MuJoCo under GLFW without a display aborts when a test renders; under
# pytest-xdist the order of imports differs per worker). A user's own MUJOCO_GL wins.
os.environ.setdefault("MUJOCO_GL", "egl")

from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")
