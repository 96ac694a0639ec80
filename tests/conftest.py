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

# numpy, OpenBLAS, torch and llvmpipe on their AVX2 paths, so that bitwise tests hold on AVX-512 CPUs
# too (tests/simd_paths.py); before any test module imports numpy.
from tests.simd_paths import pin_avx2_paths  # noqa: E402

pin_avx2_paths()

from hypothesis import settings  # noqa: E402 (after the environment above)

settings.register_profile("ci", derandomize=True, database=None, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")


def _file_costs() -> dict[str, float]:
    """Measured seconds per test file (tests/file_costs.json; its "about" says how it was made)."""
    import json
    from pathlib import Path

    path = Path(__file__).with_name("file_costs.json")
    try:
        return {str(k): float(v) for k, v in json.loads(path.read_text())["seconds"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):  # no table: markers alone
        return {}


def pytest_collection_modifyitems(config, items):
    """Run the costliest test files first, so that pytest-xdist (``--dist loadfile``, one file
    per work unit) does not end on a long file while the other workers idle. A file's cost is
    its measured seconds (tests/file_costs.json), else estimated from its markers: 5 s per
    ``slow`` test, 0.1 s per other. (xdist's own reordering, by the number of tests, puts a file
    of one long test last; pyproject turns it off.) The order within a file is kept and the
    sort is stable, so every worker collects the same order."""
    del config
    measured = _file_costs()
    estimate: dict[str, float] = {}
    for item in items:
        file = item.nodeid.split("::", 1)[0]
        estimate[file] = estimate.get(file, 0.0) + (5.0 if item.get_closest_marker("slow") else 0.1)
    cost = {file: measured.get(file, guess) for file, guess in estimate.items()}
    items.sort(key=lambda item: -cost[item.nodeid.split("::", 1)[0]])
