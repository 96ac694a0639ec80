"""The deployed rule's guarantee against the row-level one, by simulation (issue 22's 'Done when').

A synthetic decision problem with a known true success probability per candidate and a noisy
predictor. Each state s has a difficulty a_s ~ N(mu, sd_state); its k candidates have true
success p = sigmoid(a_s + N(0, 1)); the predictor sees p_hat = sigmoid(logit p + N(0, noise)) (the
candidate's only feature), so it ranks candidates well but is overconfident on hard states.

Each draw samples ``n_states`` validation states, rolls every candidate out once (a 0/1
outcome), and sets the threshold of two deployed rules, FirstAccepted (take the first
candidate with p_hat >= t) and BestOfK (take the candidate with the largest p_hat if it is
>= t), both abstaining when nothing passes, in two ways:

- ``calibrate`` (state level): the chosen action's success per state, fixed-sequence tested;
- ``choose_threshold`` (row level): success among all accepted candidate rows.

The row-level threshold does keep its own promise: the row "all accepted rows" is the mean true
success over every candidate it accepts (its coverage there is the fraction of rows accepted).

The realised success of a rule at threshold t, r(t) = E[p(chosen) | the rule accepts], is
computed from the true p on a fixed population of ``n_population`` states (the exact target
of the guarantee, up to the population's sampling error). A draw meets the target when
r(t) >= target. Reproduce the table in docs/concepts.md with

    python tests/benchmarks/rule_guarantees.py

(200 draws, about 10 s on one core).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from affordance import AffordanceDataset, Measurement
from affordance.calibration import calibrate, choose_threshold
from affordance.selection import BestOfK, DecisionRule, FirstAccepted

MEASUREMENTS = (Measurement("success", kind="probability"),)
STATE, ROW = "calibrate (state level)", "choose_threshold (row level)"


class NoisyPredictor:
    """The candidate's feature is the predictor's output: P(success) = X[:, 0]."""

    measurements = MEASUREMENTS

    def predict(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X)[:, :1]


@dataclass(frozen=True)
class Problem:
    k: int = 8
    mu: float = 0.5
    sd_state: float = 1.5
    noise: float = 1.0

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``p`` (n, k) true success and ``p_hat`` (n, k) predictions of n states' candidates."""
        z = rng.normal(self.mu, self.sd_state, (n, 1)) + rng.normal(0.0, 1.0, (n, self.k))
        p = 1.0 / (1.0 + np.exp(-z))
        p_hat = 1.0 / (1.0 + np.exp(-(z + rng.normal(0.0, self.noise, (n, self.k)))))
        return p, p_hat


@dataclass(frozen=True)
class Outcome:
    """Per rule and chooser: the fraction of draws whose realised success met the target, the
    mean realised success and the mean coverage (fraction of states where the rule accepts)."""

    rule: str
    chooser: str
    met: float
    mean_success: float
    mean_coverage: float
    no_threshold: int


def realised(rule: DecisionRule, T: np.ndarray, p: np.ndarray, threshold: float | None) -> tuple[float, float]:
    """(r(t), coverage) of ``rule`` at ``threshold`` on a population: tables ``T`` (n, k, 1), true ``p``."""
    if threshold is None:
        return float("nan"), 0.0
    index, accepted, _ = rule.decide(T, np.ones(p.shape, dtype=bool), threshold)
    if not accepted.any():
        return float("nan"), 0.0
    chosen = p[np.arange(p.shape[0]), np.maximum(index, 0)]
    return float(chosen[accepted].mean()), float(accepted.mean())


def simulate(n_draws: int = 200, *, n_states: int = 400, n_population: int = 20_000, target: float = 0.8,
             confidence: float = 0.9, problem: Problem = Problem(), seed: int = 0) -> list[Outcome]:
    """Run the simulation; one :class:`Outcome` per (rule, chooser)."""
    rng = np.random.default_rng(seed)
    pred = NoisyPredictor()
    rules: dict[str, DecisionRule] = {
        "FirstAccepted": FirstAccepted(pred, by="success", fallback="abstain"),
        "BestOfK": BestOfK(pred, by="success", fallback="abstain"),
    }
    p_pop, ph_pop = problem.sample(rng, n_population)
    T_pop = ph_pop[..., None]  # (n, k, 1): each rule's table is the predicted success
    groups = np.repeat(np.arange(n_states), problem.k)
    stats: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
    for _ in range(n_draws):
        p, ph = problem.sample(rng, n_states)
        y = (rng.random(p.shape) < p).astype(float)  # one fresh rollout of every candidate
        data = AffordanceDataset(ph.reshape(-1, 1), y.reshape(-1, 1), MEASUREMENTS, groups=groups)
        row = choose_threshold(ph.reshape(-1), y.reshape(-1), target, confidence=confidence)
        if row.threshold is None:
            stats.setdefault(("all accepted rows", ROW), []).append((float("nan"), 0.0, 1.0))
        else:  # what the row-level guarantee is about: every candidate row it accepts
            acc = ph_pop >= row.threshold
            stats.setdefault(("all accepted rows", ROW), []).append((float(p_pop[acc].mean()), float(acc.mean()), 0.0))
        for name, rule in rules.items():
            cal = calibrate(rule, data, target, confidence)
            for chooser, t in ((STATE, cal.guarantee.threshold), (ROW, row.threshold)):
                r, cov = realised(rule, T_pop, p_pop, t)
                stats.setdefault((name, chooser), []).append((r, cov, float(t is None)))
    out = []
    for (name, chooser), v in stats.items():
        a = np.array(v)  # (draws, 3)
        acting = ~np.isnan(a[:, 0])
        met = np.where(acting, a[:, 0] >= target, True)  # accepting nothing breaks no promise
        out.append(Outcome(name, chooser, float(met.mean()),
                           float(a[acting, 0].mean()) if acting.any() else float("nan"),
                           float(a[:, 1].mean()), int(a[:, 2].sum())))
    return out


def format_table(rows: list[Outcome], target: float = 0.8) -> str:
    head = "| rule | threshold chosen by | draws meeting the target | mean realised success | mean coverage | no threshold |"
    lines = [head, "|---|---|---|---|---|---|"]
    for o in rows:
        lines.append(f"| {o.rule} | {o.chooser} | {100 * o.met:.1f} % | {o.mean_success:.3f} | "
                     f"{o.mean_coverage:.3f} | {o.no_threshold} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    n_draws = int(args[0]) if args else 200
    print(format_table(simulate(n_draws)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
