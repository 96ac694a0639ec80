"""``gam bench affpolicy``: the affordance policy's per-step decision over the 12 CM actions.

One decision is :meth:`~domains.hooks.rl.affordance_policy.AffordancePolicy.act`: the 12
candidate rows built from the observation, one batched ``predict`` of the MAP, the core's
decision rule. Measured on a policy of the training default's MAP size (64-64 ReLU) fitted for
a few epochs on seeded synthetic rows of the task's egocentric observation size (the weights'
values do not change the cost), against the bare ``predict`` of the same 12 rows: the time per
decision (target: under 1 ms, issue 24) and what the policy adds to the forward pass
(``--learner gb``: a gradient-boosting MAP of 100 iterations instead). Best of
``--repeats`` batches of ``--decisions`` decisions each, per rule. Prints figures; asserts
nothing about timing.

The same figures for AffSeq (:class:`~domains.hooks.rl.sequence_affordance.SequenceAffordancePolicy`):
its decision at an episode's first step over the 12 constant sequences, with its default
gradient-boosting MAP fitted on seeded synthetic rows of the task's ``egocentric-sweep`` size
(280 TAGs x 12 sequences, the larger ``sweep+obs`` rows), on distinct observations (the sweep itself is the observation's
cost, not the decision's).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["main", "measure", "measure_sequence", "summary"]

TARGET_MS = 1.0


def _policy(task: str, rule: str, learner: str = "mlp", rows: int = 600) -> tuple[Any, np.ndarray]:
    import gymnasium

    from domains.hooks.benchmarks import discrete_actions
    from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
    from domains.hooks.rl.affordance_policy import (
        AffordancePolicy,
        AffordanceTrainingConfig,
        StepData,
        fit_step_model,
    )
    from domains.hooks.rl.env import HookDisentangleEnv

    env = HookDisentangleEnv(task=task, action_space="CM", observation="egocentric")
    d = int(gymnasium.spaces.flatdim(env.observation_space))
    n_actions = discrete_actions(env)
    env.close()
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(rows, d)).astype(np.float32)
    a = rng.integers(n_actions, size=rows)
    Y = np.column_stack([rng.random(rows) < 0.5, rng.random(rows) < 0.1, rng.random(rows) * 0.05])
    data = StepData(obs, a.astype(np.int64), Y.astype(float), np.arange(rows) // 3, rows, rows)
    config = AffordanceTrainingConfig(max_epochs=2, rule=rule, learner=learner, gb_max_iter=100)
    pred, shift, scale = fit_step_model(data, config, n_actions, seed=0, measurements=HOOK_MEASUREMENTS)
    return AffordancePolicy(pred, shift, scale, n_actions=n_actions, rule=rule), obs


def _sequence_policy(task: str, tags: int = 280) -> tuple[Any, np.ndarray]:
    from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
    from domains.hooks.rl.env import HookDisentangleEnv
    from domains.hooks.rl.sequence_affordance import SequenceAffordanceConfig, fit_sequence_model

    env = HookDisentangleEnv(task=task, action_space="CM", observation="egocentric-sweep")
    base, d = int(env._observe.base_size), int(env.observation_space.shape[0])  # type: ignore[attr-defined,index]
    env.close()
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(tags, d))
    Y = np.stack([rng.random((tags, 12)) < 0.6, rng.random((tags, 12)) < 0.05, rng.random((tags, 12)) * 0.05],
                 axis=2).astype(float)
    policy = fit_sequence_model(obs, Y, SequenceAffordanceConfig(features="sweep+obs"), base_size=base,
                                measurements=HOOK_MEASUREMENTS)
    return policy, obs.astype(np.float32)


def measure_sequence(task: str = "2C", decisions: int = 500, repeats: int = 5) -> dict[str, float]:
    """AffSeq's ``decision_ms`` (one first-step decision, distinct observations),
    ``forward_ms`` (the MAP's full ``predict`` of the 12 rows) and their ratio."""
    policy, obs = _sequence_policy(task)
    n = min(decisions, len(obs))
    X = [policy.features(o) for o in obs[:n]]
    t_act = _best_per_call(lambda i: policy.choose(obs[i % n]), n, repeats)
    t_fwd = _best_per_call(lambda i: policy.predictor.predict(X[i % n]), n, repeats)
    return {"decision_ms": t_act * 1e3, "forward_ms": t_fwd * 1e3, "ratio": t_act / t_fwd}


def _best_per_call(fn: Callable[[int], object], calls: int, repeats: int) -> float:
    """The best over ``repeats`` of the mean time of ``fn(0) .. fn(calls - 1)`` (s per call)."""
    fn(0)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for i in range(calls):
            fn(i)
        best = min(best, (time.perf_counter() - t) / calls)
    return best


def measure(task: str = "2C", decisions: int = 500, repeats: int = 5, learner: str = "mlp") -> dict[str, dict[str, float]]:
    """Per rule: ``decision_ms`` (one ``act``), ``forward_ms`` (the bare ``predict`` of the 12
    rows) and their ratio."""
    return {rule: _measure_rule(task, rule, decisions, repeats, learner) for rule in ("success", "iv")}


def _measure_rule(task: str, rule: str, decisions: int, repeats: int, learner: str) -> dict[str, float]:
    policy, obs = _policy(task, rule, learner)
    rng = np.random.default_rng(1)
    n = min(decisions, len(obs))
    X = [policy.features(o) for o in obs[:n]]
    t_act = _best_per_call(lambda i: policy.act(obs[i % n], rng), n, repeats)
    t_fwd = _best_per_call(lambda i: policy.predictor.predict(X[i % n]), n, repeats)
    return {"decision_ms": t_act * 1e3, "forward_ms": t_fwd * 1e3, "ratio": t_act / t_fwd}


def summary(smoke: bool) -> list[object]:
    """The suite's figure: one decision of the success rule, in ms, against the 1 ms target."""
    from domains.hooks.benchmarks import at_most

    m = measure("2C", decisions=20 if smoke else 500, repeats=1 if smoke else 5)["success"]
    return [at_most("affpolicy", "decision over 12 CM actions (success rule)", m["decision_ms"], TARGET_MS, "ms",
                    note=f"{m['ratio']:.2f}x the bare MAP forward of the 12 rows")]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench affpolicy", description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="2C", help="the task whose observation size the MAP takes (default 2C)")
    parser.add_argument("--decisions", type=int, default=500, help="decisions per timed batch")
    parser.add_argument("--repeats", type=int, default=5, help="batches; the best is reported")
    parser.add_argument("--learner", choices=("mlp", "gb"), default="mlp",
                        help="the MAP: the network (default) or gradient boosting (100 iterations)")
    parser.add_argument("--smoke", action="store_true", help="a tiny run that only checks the benchmark works")
    args = parser.parse_args(argv)
    if args.decisions < 1 or args.repeats < 1:
        parser.error("--decisions and --repeats must be >= 1")
    if args.smoke:
        args.decisions, args.repeats = 20, 1
    res = measure(args.task, args.decisions, args.repeats, args.learner)
    print(f"affordance policy ({args.learner} MAP), task {args.task}: one decision over the 12 CM actions "
          f"(best of {args.repeats} x {args.decisions})")
    print(f"{'rule':<10}{'decision (ms)':>15}{'bare forward (ms)':>20}{'ratio':>8}{'< 1 ms':>8}")
    for rule, m in res.items():
        ok = "yes" if m["decision_ms"] < TARGET_MS else "no"
        print(f"{rule:<10}{m['decision_ms']:>15.3f}{m['forward_ms']:>20.3f}{m['ratio']:>8.2f}{ok:>8}")
    m = measure_sequence(args.task, args.decisions, args.repeats)
    ok = "yes" if m["decision_ms"] < TARGET_MS else "no"
    print("AffSeq (gb MAP, 100 iterations, first-step decision over the 12 constant sequences):")
    print(f"{'affseq':<10}{m['decision_ms']:>15.3f}{m['forward_ms']:>20.3f}{m['ratio']:>8.2f}{ok:>8}")
    return 0
