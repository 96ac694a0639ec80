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

# One thread per test process. pytest-xdist already runs one worker per core; a worker whose
# torch, scikit-learn (OpenMP) or BLAS pool also spans every core oversubscribes them, and the
# pools' busy-waiting makes small fits many times slower (the model-selection test took 85 s
# with the default pools and 13 s with one thread, on this 2-core machine under the same load).
# Set before any test module imports numpy, torch or scikit-learn; subprocesses inherit it. A
# user's own setting wins.
for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

from hypothesis import settings  # noqa: E402 (after the environment above)

settings.register_profile("ci", derandomize=True, database=None, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")
