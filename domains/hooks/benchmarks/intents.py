"""``gam bench intents``: cost of intent satisfaction and filtering, as ratios within one run.

Measured on synthetic predictions (seeded), best of ``--repeats``:

1. the paper's strategy IV through ``IntentFilter.accept`` (validation of X and of the
   predictions, set distance, comparison) against the bare numpy rule
   ``(y1 >= t1) & (y3 <= t3)`` on the same predictions: the library's overhead factor;
2. the vectorised ``intent.distance`` against a Python loop over rows (on a subset, scaled):
   why the API is batch-first;
3. rows/s of each metric: SetDistance, ViolationProbability (k samples, and Bernoulli),
   TotalVariation and Wasserstein1 against a target of T support points.

Prints figures; asserts nothing about timing.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Callable

import numpy as np

from affordance.filters import IntentFilter, strategy_IV
from affordance.intents import (
    Intent,
    MatchesDistribution,
    Metric,
    SetDistance,
    TotalVariation,
    ViolationProbability,
    Wasserstein1,
)
from affordance.measurements import Measurement

MS = (
    Measurement(name="success", kind="probability"),
    Measurement(name="drop", kind="probability"),
    Measurement(name="ngom", kind="value", unit="m"),
)


class _Identity:
    """Predicts the first three features (so the predictor costs nothing)."""

    measurements = MS

    def predict(self, X: np.ndarray) -> np.ndarray:
        return X[:, :3]


def _best(fn: Callable[[], object], repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def summary(smoke: bool) -> list[object]:
    """The suite's figure: strategy IV through ``IntentFilter.accept`` over the bare numpy rule."""
    from domains.hooks.benchmarks import info

    n = 2_000 if smoke else 200_000
    X = np.random.default_rng(0).uniform(0, 1, size=(n, 3))
    flt = IntentFilter(_Identity(), strategy_IV(0.8, 0.2))
    t_filter = _best(lambda: flt.accept(X), 1 if smoke else 5)
    t_numpy = _best(lambda: (X[:, 0] >= 0.8) & (X[:, 2] <= 0.2), 1 if smoke else 5)
    return [info("intents", f"IntentFilter.accept / bare numpy rule, {n} rows", t_filter / t_numpy, "x",
                 note="the library's validation and set-distance overhead")]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench intents", description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=200_000, help="predictions per batch")
    parser.add_argument("--samples", type=int, default=16, help="k, samples per prediction")
    parser.add_argument("--target", type=int, default=32, help="T, support points of the target")
    parser.add_argument("--loop-rows", type=int, default=2_000, help="rows for the Python-loop baseline")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true", help="a tiny run (2000 rows, 1 repeat)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.rows, args.loop_rows, args.repeats = 2_000, 50, 1

    rng = np.random.default_rng(args.seed)
    n, k = args.rows, args.samples
    X = np.column_stack([rng.uniform(size=n), rng.uniform(0, 0.3, size=n), rng.uniform(0, 0.6, size=n)])
    S = np.clip(X[None] + rng.normal(0, 0.05, size=(k, n, 3)), 0.0, 1.0)  # (k, n, 3)
    intent = strategy_IV(0.8, 0.2)
    flt = IntentFilter(_Identity(), intent)

    t_filter = _best(lambda: flt.accept(X), args.repeats)
    t_numpy = _best(lambda: (X[:, 0] >= 0.8) & (X[:, 2] <= 0.2), args.repeats)
    assert np.array_equal(flt.accept(X), (X[:, 0] >= 0.8) & (X[:, 2] <= 0.2))

    m = min(args.loop_rows, n)
    t_vec_small = _best(lambda: intent.distance(X[:m], MS), args.repeats)
    t_loop = _best(lambda: [intent.distance(X[i : i + 1], MS) for i in range(m)], 1)

    print(f"seed={args.seed} rows={n} k={k} T={args.target} repeats={args.repeats}")
    print(f"strategy IV via IntentFilter.accept: {n / t_filter:,.0f} rows/s; bare numpy rule: {n / t_numpy:,.0f} rows/s; "
          f"overhead x{t_filter / t_numpy:.1f}")
    print(f"vectorised distance vs Python loop over {m} rows: x{t_loop / t_vec_small:.0f} faster")

    target = MatchesDistribution("ngom", samples=rng.uniform(0, 0.6, size=args.target))
    cases: list[tuple[str, Intent, Metric, np.ndarray]] = [
        ("SetDistance (n, 3)", intent, SetDistance(), X),
        ("SetDistance euclidean", intent, SetDistance(norm="euclidean"), X),
        (f"ViolationProbability (k={k})", intent, ViolationProbability(), S),
        (f"ViolationProbability bernoulli (k={k})", intent, ViolationProbability(bernoulli=True), S),
        (f"TotalVariation (k={k}, T={args.target})", target, TotalVariation(), S),
        (f"Wasserstein1 (k={k}, T={args.target})", target, Wasserstein1(), S),
    ]
    print(f"{'metric':45s} {'rows/s':>14s}")
    for name, it, metric, Y in cases:
        t = _best(functools.partial(it.distance, Y, MS, metric), args.repeats)
        print(f"{name:45s} {n / t:14,.0f}")
    return 0
