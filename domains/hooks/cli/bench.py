"""``gam bench [NAME] [ARGS]``: the benchmark suite (:mod:`domains.hooks.benchmarks`).

``gam bench`` runs every benchmark's headline figures and prints one table of ratios measured
in the same run, with the machine described; ``gam bench NAME [ARGS]`` runs one benchmark's
detailed report (``gam bench NAME --help`` lists its options). ``--smoke``: tiny runs that only
check the benchmarks still work. Benchmarks measure and print; they assert nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Iterator
from typing import NoReturn


def run(args: argparse.Namespace) -> int:
    from domains.hooks.benchmarks import BENCHMARKS, format_table, load, machine, run_suite

    if args.name is not None:
        if args.name not in BENCHMARKS:
            print(f"gam bench: unknown benchmark {args.name!r}; available: {', '.join(BENCHMARKS)}",
                  file=sys.stderr)
            return 2
        extra = list(args.bench_args) + (["--smoke"] if args.smoke else [])
        with _one_line_usage_errors(f"gam bench {args.name}"):
            return int(load(args.name).main(extra) or 0)
    if args.bench_args:
        print(f"gam bench: arguments {args.bench_args} need a benchmark name", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    figures = run_suite(smoke=args.smoke, log=lambda m: print(m, file=sys.stderr, flush=True), keep_going=True)
    print(machine())
    print(format_table(figures))
    failed = [f.bench for f in figures if f.name == "FAILED"]
    print(f"gam bench: {len(figures)} figures in {time.perf_counter() - t0:.0f} s"
          + (" (smoke run: sizes too small to mean anything)" if args.smoke else "")
          + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


@contextlib.contextmanager
def _one_line_usage_errors(prog: str) -> Iterator[None]:
    """While a benchmark parses its arguments with its own ``argparse`` parser, its usage errors
    are one line, as every other ``gam`` command's (:mod:`domains.hooks.cli`)."""
    original = argparse.ArgumentParser.error

    def error(self: argparse.ArgumentParser, message: str) -> NoReturn:
        self.exit(2, f"{prog}: error: {' '.join(message.split())} (see {prog} --help)\n")

    argparse.ArgumentParser.error = error  # type: ignore[method-assign]
    try:
        yield
    finally:
        argparse.ArgumentParser.error = original  # type: ignore[method-assign]


def register(sub: argparse._SubParsersAction) -> None:
    from domains.hooks.benchmarks import BENCHMARKS

    p = sub.add_parser("bench", help="run the benchmark suite (or one benchmark) and print its figures",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--smoke", action="store_true", help="tiny runs: check that every benchmark works")
    p.add_argument("name", nargs="?", default=None, help=f"one benchmark: {', '.join(BENCHMARKS)}")
    p.add_argument("bench_args", nargs=argparse.REMAINDER, help="arguments passed to that benchmark")
    p.set_defaults(func=run)
