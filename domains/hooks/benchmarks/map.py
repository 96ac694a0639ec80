"""``gam bench map``: MAP training throughput against this machine's fp32 matmul rate.

Measured in one run, on the CPU torch uses:

1. the fp32 matmul rate: ``torch.matmul`` of two N x N matrices, 2 N^3 flops per product,
   in GFLOP/s;
2. the training throughput of the default MAP network (268-d input, 512-512-256 ReLU, 3 heads:
   2 probability + 1 value) through ``MLPAffordancePredictor.fit`` at batch 1024, in samples/s,
   timed over the optimisation loop alone (``train_seconds_``);
3. the same network in a bare PyTorch loop (no minibatch indexing, no bookkeeping) as a
   reference for the estimator's overhead, with Adam's foreach and fused kernels.

Each figure is the best of ``--rounds`` interleaved rounds (matmul, estimator, bare loops in
turn), so that load from other processes on a shared machine biases none of them.

Forward + backward costs about 3 x 2 x (268*512 + 512*512 + 512*256 + 256*3) = 3.19 MFLOP
per sample (matmuls only), so achieved GFLOP/s = samples/s x 3.19e6 / 1e9. The issue asks for
a ratio >= 0.6 to the matmul rate. The projected wall time of the paper's schedule is
10_000 steps at batch 1024.

4. scoring: ``predict`` of a fitted default MAP on 65536 TAGs (1.06 MFLOP forward per TAG)
   against the matmul rate (target >= 0.8), and the latency of one filtering decision over 10
   TAGs (``IntentFilter.accept``, strategy IV; target < 0.2 ms) against the bare forward pass
   (four ``addmm`` on one thread; target: the decision within 1.3 x of it), timed alternately.

Prints figures; asserts nothing about timing.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

D_IN, HIDDEN, N_HEADS, BATCH, PAPER_STEPS = 268, (512, 512, 256), 3, 1024, 10_000
FLOP_FORWARD = 2 * (D_IN * HIDDEN[0] + HIDDEN[0] * HIDDEN[1] + HIDDEN[1] * HIDDEN[2] + HIDDEN[2] * N_HEADS)
FLOP_PER_SAMPLE = 3 * FLOP_FORWARD  # forward + backward: the paper's MAP is 1.06 MFLOP forward per TAG


def matmul_gflops(n: int, repeats: int) -> float:
    g = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=g)
    b = torch.randn(n, n, generator=g)
    torch.matmul(a, b)  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        torch.matmul(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def estimator_fit(rows: int) -> Callable[[int], Any]:
    """``fit(n_steps) -> fitted MLPAffordancePredictor`` on synthetic data of ``rows`` rows."""
    from affordance.measurements import Measurement
    from affordance.mlp import MLPAffordancePredictor

    rng = np.random.default_rng(0)
    X = rng.normal(size=(rows, D_IN)).astype(np.float32)
    Y = np.stack([rng.random(rows) < 0.6, rng.random(rows) < 0.1, rng.random(rows)], axis=1).astype(float)
    ms = [Measurement("success", kind="probability"), Measurement("drop", kind="probability"),
          Measurement("ngom", kind="value", unit="m")]

    def fit(n_steps: int) -> MLPAffordancePredictor:
        return MLPAffordancePredictor(ms, hidden_sizes=HIDDEN, batch_size=BATCH, max_steps=n_steps,
                                      early_stopping=False, validation_fraction=0.0,
                                      eval_every=n_steps, random_state=0).fit(X, Y)

    return fit


def throughput(steps: int, rounds: int, rows: int, matmul_size: int) -> tuple[float, dict[str, float]]:
    """(matmul GFLOP/s, samples/s per variant), each the best of ``rounds`` interleaved rounds.

    Variants: the estimator's fit loop and bare loops per Adam kernel. Every round measures the
    matmul rate and every variant, so load from other processes hits them alike.
    """
    from affordance.mlp import MAPNetwork

    def make(fused: bool) -> tuple[MAPNetwork, torch.optim.Optimizer]:
        g = torch.Generator().manual_seed(0)
        net = MAPNetwork(D_IN, HIDDEN, N_HEADS)
        net.reset_parameters(g)
        return net, torch.optim.Adam(net.parameters(), lr=1e-3, fused=fused or None,
                                     foreach=None if fused else True)

    g = torch.Generator().manual_seed(1)
    x = torch.randn(BATCH, D_IN, generator=g)
    y = torch.rand(BATCH, N_HEADS, generator=g)

    def bare(net: MAPNetwork, opt: torch.optim.Optimizer, n: int) -> float:
        t = time.perf_counter()
        for _ in range(n):
            z = net(x)
            loss = (torch.nn.functional.binary_cross_entropy_with_logits(z[:, :2], y[:, :2])
                    + torch.nn.functional.smooth_l1_loss(z[:, 2], y[:, 2]))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return n * BATCH / (time.perf_counter() - t)

    fit = estimator_fit(rows)
    variants = {}
    for name, fused in (("foreach", False), ("fused", True)):
        try:
            variants[f"bare loop, Adam {name}"] = make(fused)
        except RuntimeError as exc:  # no fused kernel for this build/device
            print(f"Adam {name}: not available ({exc})")
    fit(10)  # warm-up
    for net, opt in variants.values():
        bare(net, opt, 10)
    per_round = max(1, steps // rounds)
    best = dict.fromkeys(["MLPAffordancePredictor.fit", *variants], 0.0)
    peak = 0.0
    for _ in range(rounds):
        peak = max(peak, matmul_gflops(matmul_size, repeats=3))
        est = fit(per_round)
        best["MLPAffordancePredictor.fit"] = max(best["MLPAffordancePredictor.fit"],
                                                 per_round * BATCH / est.train_seconds_)
        for name, (net, opt) in variants.items():
            best[name] = max(best[name], bare(net, opt, per_round))
    return peak, best


def scoring(rows: int, repeats: int, matmul_size: int, decisions: int = 200) -> dict[str, float]:
    """MAP scoring (inference) of a fitted default MAP through ``MLPAffordancePredictor.predict``
    on ``rows`` TAGs, against the fp32 matmul rate measured in the same rounds; and one
    filtering decision over 10 TAGs (``IntentFilter.accept``, strategy IV) against the bare
    forward pass on the same 10 TAGs, timed alternately ``decisions`` times per round so that
    load from other processes hits both alike; each the best over all rounds. Returns GFLOP/s,
    the ratio and the decision's and the forward pass's seconds."""
    from affordance.filters import IntentFilter, strategy_IV

    fit = estimator_fit(2048)
    pred = fit(2)
    X = np.random.default_rng(2).normal(size=(rows, D_IN)).astype(np.float32)
    pred.predict(X[:BATCH])  # warm-up
    flt = IntentFilter(pred, strategy_IV(0.8, 0.2))
    ten = X[:10]
    flt.accept(ten)
    forward = bare_forward(pred, ten)
    best_predict = best_decision = floor = float("inf")
    peak = 0.0
    for _ in range(repeats):
        peak = max(peak, matmul_gflops(matmul_size, repeats=2))
        t = time.perf_counter()
        pred.predict(X)
        best_predict = min(best_predict, time.perf_counter() - t)
        for _ in range(decisions):
            t = time.perf_counter()
            flt.accept(ten)
            best_decision = min(best_decision, time.perf_counter() - t)
            floor = min(floor, forward())
    gflops = rows * FLOP_FORWARD / best_predict / 1e9
    return {"matmul_gflops": peak, "predict_gflops": gflops, "predict_over_matmul": gflops / peak,
            "decision_s": best_decision, "floor_s": floor, "rows": rows}


def bare_forward(pred: Any, X: np.ndarray) -> Callable[[], float]:
    """``time() -> seconds`` of the arithmetic floor of one decision: the network's four
    ``addmm`` calls on ``X`` (no checks, no BatchNorm or activation functions, no set
    distance) on one torch thread."""
    net = pred.model_
    layers = [(m.weight.T.contiguous(), m.bias) for m in [*net.trunk, net.heads] if isinstance(m, torch.nn.Linear)]
    x = torch.tensor(X, dtype=torch.float32)

    def time_once() -> float:
        old = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with torch.inference_mode():
                t = time.perf_counter()
                h = x
                for w, b in layers:
                    h = torch.addmm(b, h, w)
                return time.perf_counter() - t
        finally:
            torch.set_num_threads(old)

    return time_once


def bare_forward_seconds(pred: Any, X: np.ndarray, repeats: int) -> float:
    """The best of ``repeats`` bare forward passes (:func:`bare_forward`)."""
    once = bare_forward(pred, X)
    return min(once() for _ in range(repeats))


def summary(smoke: bool) -> list[Any]:
    """The suite's figures: MAP scoring and training against the fp32 matmul limit, one
    filtering decision over 10 TAGs."""
    from domains.hooks.benchmarks import at_least, at_most

    sc = scoring(2048 if smoke else 32_768, 1 if smoke else 2, 256 if smoke else 2048, 20 if smoke else 200)
    peak, rates = throughput(3 if smoke else 60, 1 if smoke else 2, 2048 if smoke else 8192,
                             256 if smoke else 2048)
    fit_gflops = rates["MLPAffordancePredictor.fit"] * FLOP_PER_SAMPLE / 1e9
    return [
        at_least("map", f"MAP scoring (predict, {sc['rows']} TAGs) / fp32 matmul", sc["predict_over_matmul"], 0.8,
                 note=f"{sc['predict_gflops']:.1f} of {sc['matmul_gflops']:.1f} GFLOP/s, "
                      f"{FLOP_FORWARD / 1e6:.2f} MFLOP/TAG"),
        at_most("map", "one filtering decision over 10 TAGs", 1e3 * sc["decision_s"], 0.2, "ms",
                note="IntentFilter.accept, strategy IV"),
        at_most("map", "the decision / bare forward pass (10 TAGs)", sc["decision_s"] / sc["floor_s"], 1.3, "x",
                note=f"forward {1e3 * sc['floor_s']:.3f} ms: 4 addmm, one thread, timed alternately"),
        at_least("map", "MAP training (fit, batch 1024) / fp32 matmul", fit_gflops / peak, 0.6,
                 note=f"{fit_gflops:.1f} of {peak:.1f} GFLOP/s"),
    ]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench map", description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=300, help="training steps timed per variant (default 300)")
    parser.add_argument("--rounds", type=int, default=3,
                        help="interleaved rounds; each variant runs steps/rounds steps per round (default 3)")
    parser.add_argument("--threads", type=int, default=None,
                        help=f"torch threads (default: torch's current setting; this machine has {os.cpu_count()} cores)")
    parser.add_argument("--matmul-size", type=int, default=2048, help="N of the N x N matmul (default 2048)")
    parser.add_argument("--rows", type=int, default=16_384, help="rows of synthetic training data")
    parser.add_argument("--smoke", action="store_true", help="a tiny run (3 steps, 256^2 matmul)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.steps, args.rounds, args.matmul_size, args.rows = 3, 1, 256, 2048
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} cores; "
          f"network {D_IN}-{'-'.join(map(str, HIDDEN))}-{N_HEADS}, batch {BATCH}, "
          f"{FLOP_PER_SAMPLE / 1e6:.3f} MFLOP/sample (fwd+bwd)")
    peak, rates = throughput(args.steps, args.rounds, args.rows, args.matmul_size)
    print(f"fp32 matmul {args.matmul_size}^2: {peak:8.1f} GFLOP/s")
    print(f"{'training':<32}{'samples/s':>12}{'GFLOP/s':>10}{'/matmul':>9}{'paper schedule':>16}")
    for name, sps in rates.items():
        gflops = sps * FLOP_PER_SAMPLE / 1e9
        projected = PAPER_STEPS * BATCH / sps
        print(f"{name:<32}{sps:12.0f}{gflops:10.1f}{gflops / peak:9.2f}{projected / 60:13.1f} min")
    print(f"(best of {args.rounds} interleaved rounds of {max(1, args.steps // args.rounds)} steps; "
          f"paper schedule = {PAPER_STEPS} steps x {BATCH})")
    sc = scoring(2048 if args.smoke else 65_536, args.rounds, args.matmul_size, 20 if args.smoke else 200)
    print(f"scoring (predict) {sc['rows']} TAGs: {sc['predict_gflops']:.1f} GFLOP/s, "
          f"{sc['predict_over_matmul']:.2f} of matmul (target >= 0.8); one filtering decision over 10 TAGs "
          f"{1e3 * sc['decision_s']:.3f} ms (target < 0.2 ms), the bare forward pass alone "
          f"{1e3 * sc['floor_s']:.3f} ms: {sc['decision_s'] / sc['floor_s']:.2f} x (target <= 1.3)")
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(main(sys.argv[1:]))
