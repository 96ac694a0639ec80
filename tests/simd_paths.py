"""The same arithmetic on every x86-64 test machine.

Several tests compare whole runs bit for bit (with each other, or with a recording): numpy,
OpenBLAS, torch and Mesa's llvmpipe pick wider SIMD kernels on a CPU with AVX-512 at run time,
and those sum in another order, so the last bit of a mean or a rendered pixel moves (measured:
6 failures on an AVX-512 machine, every one gone under these four settings but the MuJoCo
episodes of test_env_digests, which keeps one recording per platform). :data:`AVX2_PATHS`
selects the AVX2 paths, those of the machines the recordings were made on; on a CPU without
AVX-512 they change nothing. They act only when set before numpy loads: ``tests/conftest.py``
sets them for every test process, and the digest recorder re-executes itself with them.
"""

from __future__ import annotations

import os
import platform
from collections.abc import MutableMapping
from pathlib import Path

# numpy 2 names the AVX-512 dispatch targets X86_V4, AVX512_ICL and AVX512_SPR; numpy 1.26 (the
# floors of .ci/run) AVX512F ... AVX512_SPR; each ignores the names it does not know.
AVX2_PATHS = {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL "
                                          "AVX512_SPR",
              "OPENBLAS_CORETYPE": "Haswell", "ATEN_CPU_CAPABILITY": "avx2", "LP_NATIVE_VECTOR_WIDTH": "256"}


def is_x86_64() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64")


def has_avx512() -> bool:
    """Whether this x86-64 CPU has AVX-512F (False where /proc/cpuinfo cannot be read)."""
    try:
        return "avx512f" in Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False


def pin_avx2_paths(environ: MutableMapping[str, str] = os.environ) -> None:
    """Set :data:`AVX2_PATHS` in ``environ`` on x86-64, each where it is not set already (a
    user's own setting wins)."""
    if is_x86_64():
        for variable, value in AVX2_PATHS.items():
            environ.setdefault(variable, value)
