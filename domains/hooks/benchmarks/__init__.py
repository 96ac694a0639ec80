"""The benchmark suite behind ``gam bench``: each benchmark measures ratios within one run
(never absolute timings alone: the machine's load hits both sides of a ratio alike) and prints
them; none asserts anything about speed.

Registration point: :data:`BENCHMARKS` maps a name to the module implementing it. A module
exposes

* ``summary(smoke: bool) -> list[Figure]``: its headline figures for the suite table
  (``smoke``: a tiny run that only checks the benchmark still works);
* ``main(argv: list[str]) -> int``: ``gam bench NAME [ARGS]``, its detailed report (every
  ``main`` accepts ``--smoke``).

``gam bench`` (no name) runs every ``summary`` in registry order and prints one table with the
machine described (:func:`machine`). Modules are imported only when run, so ``gam --help`` stays
fast. To add one (e.g. the RL agent's training throughput): write the module, add its name here.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from domains.hooks.errors import InvalidConfigError

__all__ = ["BENCHMARKS", "Figure", "at_least", "at_most", "discrete_actions", "format_table", "info", "load", "machine",
           "run_suite"]

BENCHMARKS: dict[str, str] = {
    "sim": "domains.hooks.benchmarks.sim",
    "collect": "domains.hooks.benchmarks.collect",
    "scale": "domains.hooks.benchmarks.scale",
    "map": "domains.hooks.benchmarks.map",
    "intents": "domains.hooks.benchmarks.intents",
    "tangles": "domains.hooks.benchmarks.tangles",
    "rl": "domains.hooks.benchmarks.rl",
    "end_to_end": "domains.hooks.benchmarks.end_to_end",
    "affpolicy": "domains.hooks.benchmarks.affordance_policy",
}


@dataclass(frozen=True)
class Figure:
    """One row of the suite table: ``value`` (None: not measured) against ``target``
    (``"" `` for a figure reported without one); ``met`` is None without a target."""

    bench: str
    name: str
    value: float | None
    unit: str = ""
    target: str = ""
    met: bool | None = None
    note: str = ""


def at_least(bench: str, name: str, value: float, limit: float, unit: str = "x", note: str = "") -> Figure:
    return Figure(bench, name, value, unit, f">= {limit:g}", value >= limit, note)


def at_most(bench: str, name: str, value: float, limit: float, unit: str = "", note: str = "") -> Figure:
    return Figure(bench, name, value, unit, f"< {limit:g}", value < limit, note)


def info(bench: str, name: str, value: float | None, unit: str = "", note: str = "") -> Figure:
    return Figure(bench, name, value, unit, "", None, note)


def discrete_actions(env: Any) -> int:
    """The number of actions of ``env``'s action space, which must be a
    ``gymnasium.spaces.Discrete`` (every benchmark here draws random discrete actions)."""
    import gymnasium

    space = env.action_space
    if not isinstance(space, gymnasium.spaces.Discrete):
        raise InvalidConfigError(f"a benchmark env needs a Discrete action space, got {space!r}")
    return int(space.n)


def load(name: str) -> ModuleType:
    """The module of benchmark ``name``; KeyError names the registered ones."""
    if name not in BENCHMARKS:
        raise KeyError(f"unknown benchmark {name!r}; available: {', '.join(BENCHMARKS)}")
    return importlib.import_module(BENCHMARKS[name])


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    """CPU model, usable cores, and the versions the figures depend on (one line each)."""
    import mujoco
    import numpy
    import torch

    try:
        import ray

        ray_version = ray.__version__
    except ImportError:
        ray_version = "not installed"
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return "\n".join([
        f"cpu: {_cpu_model()}; {usable} usable of {os.cpu_count()} logical cores; "
        f"load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}",
        f"python {platform.python_version()}, numpy {numpy.__version__}, mujoco {mujoco.__version__}, "
        f"torch {torch.__version__} ({torch.get_num_threads()} threads), ray {ray_version}; "
        f"{platform.system()} {platform.release()}",
    ])


def _fmt(v: float | None) -> str:
    if v is None:
        return "-"
    if v == 0 or 0.01 <= abs(v) < 1e5:
        return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
    return f"{v:.3g}"


def format_table(figures: Sequence[Figure]) -> str:
    """A plain-text table: benchmark, figure, value, target, met."""
    rows = [("bench", "figure", "value", "target", "met", "note")]
    for f in figures:
        met = "" if f.met is None else ("yes" if f.met else "NO")
        rows.append((f.bench, f.name, f"{_fmt(f.value)} {f.unit}".strip(), f.target, met, f.note))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = []
    for k, r in enumerate(rows):
        lines.append("  ".join(c.ljust(w) for c, w in zip(r[:5], widths, strict=True)) + ("  " + r[5] if r[5] else ""))
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def run_suite(names: Iterable[str] | None = None, smoke: bool = False,
              log: Callable[[str], None] = print, keep_going: bool = False) -> list[Figure]:
    """Run ``summary(smoke)`` of each benchmark (default: all) and return every figure; what a
    benchmark prints on the way goes to standard error, beside ``log``'s progress lines.
    ``keep_going``: a benchmark that raises gives one row marked ``FAILED`` (``met`` False)
    and the others still run; otherwise the error propagates."""
    figures: list[Figure] = []
    for name in names if names is not None else BENCHMARKS:
        t0 = time.perf_counter()
        log(f"[{name}] running")
        try:
            with contextlib.redirect_stdout(sys.stderr):
                got = list(load(name).summary(smoke))
        except Exception as err:
            if not keep_going:
                raise
            log(f"[{name}] failed: {type(err).__name__}: {err}")
            got = [Figure(name, "FAILED", None, target="runs", met=False, note=f"{type(err).__name__}: {err}"[:120])]
        figures += got
        log(f"[{name}] {len(got)} figures in {time.perf_counter() - t0:.1f} s")
    return figures
