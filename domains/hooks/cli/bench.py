"""``gam bench NAME``: run a benchmark from ``tests/benchmarks/bench_NAME.py`` and print it.

Benchmarks measure and print (ratios within one run); they never assert on timing. Each
``bench_NAME.py`` exposes ``main(argv: list[str]) -> int``.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parents[3] / "tests" / "benchmarks"


def available() -> list[str]:
    if not BENCH_DIR.is_dir():
        return []
    return sorted(p.stem.removeprefix("bench_") for p in BENCH_DIR.glob("bench_*.py"))


def run(args: argparse.Namespace) -> int:
    names = available()
    if not names:
        raise SystemExit(
            f"gam bench: no benchmarks found under {BENCH_DIR.name}/ next to the package; "
            "benchmarks ship with a source checkout (pip install -e .)"
        )
    if args.name not in names:
        raise SystemExit(f"gam bench: unknown benchmark {args.name!r}; available: {', '.join(names)}")
    path = BENCH_DIR / f"bench_{args.name}.py"
    spec = importlib.util.spec_from_file_location(f"gam_bench_{args.name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return int(module.main(list(args.bench_args)) or 0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print its figures",
                       description=f"Benchmarks: {', '.join(available()) or 'none found'}.")
    p.add_argument("name", help="benchmark name (e.g. sim, collect, map)")
    p.add_argument("bench_args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark")
    p.set_defaults(func=run)
