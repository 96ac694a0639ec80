"""The run's report: ``report/report.md`` (tables in the paper's layout), ``results.json`` and
figures (matplotlib, Agg backend): success vs discarded grasps per case (the paper's Fig. 7/8
analogue), risk-coverage curves (accepted fraction vs realised success, drop and NGOM when the
test TAGs are accepted best-predicted first), the reliability curve of each MAP's success head
on the test scenes, and the accepted and rejected TAGs of one test scene. ``results.json``
holds the curves' points and the test-scene calibration scores (ECE, Brier, AUC against the
realised outcomes), so the figures can be redrawn and the numbers recomputed from it and from
``evaluation/outcomes-<policy>.npz``.

The paper's figures for the same task (docs/reference.md, *Paper results*) are printed beside ours. They come
from the paper's double-DQN CM agent, 250k grasps and 45000 drawn TAGs per case, scored on the
grasps the MAP was trained on; ours from double-DQN agents trained for a laptop budget (a small
fraction of the paper's 2e6 steps) on a few thousand TAGs, scored on held-out scenes, so the two
are not comparable one to one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from affordance import AffordanceDataset
from affordance.atomic import write_json_atomic, write_text_atomic
from affordance.calibration import (
    brier_score,
    expected_calibration_error,
    reliability_curve,
    risk_coverage_curve,
)
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
from domains.hooks.experiments.results import (
    CaseResult,
    EvaluationResults,
    Guarantee,
    HeadCalibration,
    Interval,
    PaperFigures,
    PolicyMaps,
    ReportResults,
    RiskCoverage,
    TestCalibration,
    load_map_metrics,
)
from domains.hooks.figures import save_figure

if TYPE_CHECKING:
    from domains.hooks.experiments.run_folder import RunFolder

__all__ = ["PAPER_RESULTS", "beside_random_cm", "calibration_on_test", "format_table", "risk_coverage", "write_report"]

_TASKS = ("2C", "3C", "4C", "3C+", "3S")
_PAPER_ROWS = {  # case: (success %, dropped %, NGOM, discarded %) per task, docs/reference.md, *Paper results*
    "SLM": ((42.5, 63.8, 50.9, 29.3, 22.3), (0.0,) * 5, (.024, .022, .026, .031, .028), (0.0,) * 5),
    "HM": ((68.5, 65.6, 56.4, 32.6, 26.1), (13.6, 18.3, 19.6, 8.7, 8.2), (.617, .392, .427, .732, .467), (0.0,) * 5),
    "CM": ((65.5, 73.7, 61.1, 32.5, 34.4), (7.8, 6.3, 6.0, 7.8, 5.5), (.309, .191, .256, .343, .311), (0.0,) * 5),
    "CM-I:0.8": ((91.4, 93.4, 90.2, 87.3, 88.2), (2.6, 1.6, 1.8, 2.3, 1.8), (.278, .157, .217, .281, .262),
                 (36.8, 26.8, 42.7, 70.1, 68.2)),
    "CM-I:0.98": ((93.1, 94.5, 91.6, 88.6, 89.1), (2.4, 1.4, 1.7, 2.2, 1.8), (.264, .152, .207, .278, .258),
                  (43.7, 30.8, 51.6, 75.3, 74.4)),
    "CM-II:0.1": ((69.5, 78.0, 64.5, 34.7, 35.9), (3.6, 2.5, 2.6, 3.8, 2.8), (.313, .189, .256, .346, .313),
                  (8.3, 7.3, 7.6, 10.9, 7.4)),
    "CM-III:0.2": ((86.9, 90.6, 85.7, 74.0, 77.3), (7.5, 4.3, 5.9, 6.9, 9.2), (.135, .107, .148, .197, .159),
                   (75.9, 52.2, 71.6, 91.6, 96.5)),
    "CM-III:0.1": ((92.9, 97.7, 94.4, 80.2, 86.0), (5.0, 1.2, 3.2, 7.2, 7.8), (.091, .058, .097, .178, .082),
                   (93.3, 90.7, 94.3, 99.5, 99.6)),
    "CM-IV:0.8-0.2": ((97.0, 97.0, 95.2, 91.6, 92.7), (1.7, 0.9, 1.3, 1.6, 2.5), (.125, .100, .139, .186, .151),
                      (79.3, 56.4, 75.7, 93.7, 97.2)),
    "CM-IV:0.9-0.1": ((97.4, 98.9, 97.2, 90.7, 93.6), (1.5, 0.2, 0.9, 0.9, 1.9), (.088, .057, .096, .172, .079),
                      (93.8, 90.9, 94.5, 99.5, 99.6)),
}
PAPER_RESULTS: dict[str, dict[str, PaperFigures]] = {
    task: {case: PaperFigures(success_pct=r[0][t], dropped_pct=r[1][t], ngom=r[2][t], discarded_pct=r[3][t])
           for case, r in _PAPER_ROWS.items()}
    for t, task in enumerate(_TASKS)
}
"""The paper's Fig. 7/8 numbers: task -> case -> figures (double-DQN agents; NGOM = m + quaternion)."""


def _f(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _ci(c: Interval) -> str:
    return "" if c.lo is None or c.hi is None else f" [{c.lo:.0f}, {c.hi:.0f}]"


def _mean_pm(mean: float | None, half: float | None) -> str:
    """``mean +- half``, 3 decimals; "-" where the mean is None (results from before the figure
    existed, or no episode)."""
    return _f(mean, 3) + ("" if mean is None or half is None else f" +- {half:.3f}")


def beside_random_cm(cases: Sequence[CaseResult]) -> list[CaseResult]:
    """``cases`` with FixedCM's moved to follow RandomCM's, so the two reference rows (random
    CM actions, the best constant sequence of them) stand together; the rest keep their order."""
    fixed = [c for c in cases if c.policy == "FixedCM"]
    rest = [c for c in cases if c.policy != "FixedCM"]
    after = [i for i, c in enumerate(rest) if c.policy == "RandomCM"]
    if not fixed or not after:
        return list(cases)
    return [*rest[:after[-1] + 1], *fixed, *rest[after[-1] + 1:]]


def format_table(cases: Sequence[CaseResult]) -> str:
    """The evaluation table (markdown) in the paper's layout, with intervals at the
    evaluation's ``confidence``; FixedCM's rows follow RandomCM's (:func:`beside_random_cm`)."""
    cases = beside_random_cm(cases)
    lines = ["| case | success % [CI] | success, scene bootstrap CI | dropped % [CI] | NGOM (m) | "
             "NGOM rotation (rad) | discarded % | executed / drawn |", "|---|---|---|---|---|---|---|---|"]
    for c in cases:
        f = c.figures
        name = (f"{c.agent} (seed {c.train_seed}): " if c.agent is not None else "") + c.name + (
            "" if c.paper_threshold else " (not a paper threshold)")
        ngom, rot = _mean_pm(f.ngom_mean, f.ngom_ci_half), _mean_pm(f.ngom_rotation_mean, f.ngom_rotation_ci_half)
        scenes = _ci(c.success_ci_scenes).strip() or "-"
        lines.append(f"| {name} | {_f(f.success_pct)}{_ci(f.success_ci)} | {scenes} | {_f(f.dropped_pct)}"
                     f"{_ci(f.dropped_ci)} | {ngom} | {rot} | {_f(f.discarded_pct)} | "
                     f"{f.executed} / {f.drawn} |")
    return "\n".join(lines) + "\n"


def _thresholds(g: Guarantee) -> str:
    if isinstance(g.threshold, tuple):  # pooled over agent seeds: each agent's own threshold
        return ", ".join("none passed" if t is None else f"{t:.3g}" for t in g.threshold)
    return "none passed" if g.threshold is None else f"{g.threshold:.3g}"


def _drop_guarantee_table(cases: Sequence[CaseResult]) -> str:
    """The drop-guarantee cases (``<policy>-GD:<t>``) beside their policy's unfiltered drops."""
    rows = [c for c in cases if c.guarantee is not None and c.guarantee.measurement == "drop"]
    plain = {(c.policy, c.agent): c for c in cases if c.intent is None}
    lines = ["| case | target | confidence | threshold on P(drop) | validation: kept / episodes, drops %, upper "
             "bound | test: dropped % [CI] | unfiltered dropped % [CI] | kept - unfiltered (points) [scene "
             "bootstrap] | success % [CI] | discarded % | met on test |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in rows:
        g, f = c.guarantee, c.figures
        assert g is not None
        base = plain.get((c.policy, c.agent))
        met = {True: "yes", False: "NO", None: "(nothing kept)"}[g.met_on_test]
        conf = f"{g.confidence:g}" + ("" if g.joint_confidence is None else f" each, {g.joint_confidence:g} jointly")
        rate = None if g.validation_rate is None else 100.0 * g.validation_rate
        ci = g.test_difference_ci_scenes
        diff = "-" if g.test_difference_pct is None else (
            f"{g.test_difference_pct:+.1f}" + ("" if ci is None or ci.lo is None else f" [{ci.lo:+.1f}, {ci.hi:+.1f}]"))
        unf = "-" if base is None else f"{_f(base.figures.dropped_pct)}{_ci(base.figures.dropped_ci)}"
        lines.append(f"| {c.name} | {g.target:g} | {conf} | {_thresholds(g)} | {g.validation_accepted} / "
                     f"{g.validation_episodes}, {_f(rate)}, {_f(g.validation_upper_bound, 3)} | "
                     f"{_f(f.dropped_pct)}{_ci(f.dropped_ci)} | {unf} | {diff} | {_f(f.success_pct)}"
                     f"{_ci(f.success_ci)} | {_f(f.discarded_pct)} | {met} |")
    return "\n".join(lines) + "\n"


def _guarantee_table(cases: Sequence[CaseResult]) -> str:
    rows = [c for c in cases if c.guarantee is not None and c.guarantee.measurement == "success"]
    if not rows:
        return "(no guarantee case)\n"
    lines = ["| case | target | confidence | threshold on P(success) | validation: accepted / episodes, "
             "lower bound | test: success % [CI] | discarded % | met on test |", "|---|---|---|---|---|---|---|---|"]
    for c in rows:
        g, f = c.guarantee, c.figures
        assert g is not None
        if isinstance(g.threshold, tuple):  # pooled over agent seeds: each agent's own threshold
            thr = ", ".join("none passed" if t is None else f"{t:.3f}" for t in g.threshold)
        else:
            thr = "none passed" if g.threshold is None else f"{g.threshold:.3f}"
        met = {True: "yes", False: "NO", None: "(nothing accepted)"}[g.met_on_test]
        conf = f"{g.confidence:g}"
        if g.joint_confidence is not None:  # pooled: the smallest agent bound holds jointly
            conf += f" each, {g.joint_confidence:g} jointly"
        lines.append(f"| {c.name} | {g.target:g} | {conf} | {thr} | {g.validation_accepted} / "
                     f"{g.validation_episodes}, {_f(g.validation_lower_bound, 3)} | {_f(f.success_pct)}"
                     f"{_ci(f.success_ci)} | {_f(f.discarded_pct)} | {met} |")
    return "\n".join(lines) + "\n"


def _map_table(metrics: Mapping[str, PolicyMaps]) -> str:
    lines = ["| policy | model | test: success BCE | success AUC | NGOM MAE (m) | validation: success BCE | "
             "success AUC | NGOM MAE (m) | steps |", "|---|---|---|---|---|---|---|---|---|"]
    for policy, m in metrics.items():
        for variant, vm in (*m.variants.items(), ("constant", m.constant)):
            v, w = vm.test, vm.validation
            steps = (vm.selection or {}).get("steps", "-")
            name = ("mlp:" + variant if ":" not in variant and variant != "constant" else variant)
            name += " (deployed)" if variant == m.deployed.variant else ""
            lines.append(f"| {policy} | {name} | {v.success_bce:.3f} | {_f(v.success_auc, 3)} | "
                         f"{v.ngom_mae:.4f} | {w.success_bce:.3f} | {_f(w.success_auc, 3)} | "
                         f"{w.ngom_mae:.4f} | {steps} |")
    counts = "; ".join(f"{p}: {m.n_train} train TAGs ({m.train_scenes} scenes), {m.n_validation} "
                       f"validation, {m.n_test} test ({m.test_scenes} scenes)" for p, m in metrics.items())
    return "\n".join(lines) + f"\n\n{counts}.\n"


_AUTHORS_LABELS = {  # docs/reference.md, *The authors' label statistics*: their seed-22 CM agent's labels, 250k grasps per task
    "2C": (65.7, 7.1, 0.303), "3C": (73.5, 6.5, 0.190), "4C": (61.2, 6.4, 0.252),
    "3C+": (32.0, 8.2, 0.335), "3S": (34.5, 5.3, 0.314),
}


def _labels_table(folder: RunFolder, config: RunConfig) -> str:
    lines = ["| labels | TAGs | rollouts / TAG | success % | dropped % | mean NGOM (m) | unstable % | left workspace % |",
             "|---|---|---|---|---|---|---|---|"]
    for p in (inst.name for inst in config.instances()):
        ds = AffordanceDataset.load(folder.label_file(p))
        success, drop, ngom = (float(ds.column(m).mean()) for m in ("success", "drop", "ngom"))
        lines.append(f"| {p} (ours) | {len(ds)} | {ds.metadata['n_rollouts']} | {100 * success:.1f} | "
                     f"{100 * drop:.1f} | {ngom:.3f} | {100 * float(ds.extras['rate_unstable'].mean()):.1f} | "
                     f"{100 * float(ds.extras['rate_out_of_workspace'].mean()):.1f} |")
    if config.task in _AUTHORS_LABELS:
        a = _AUTHORS_LABELS[config.task]
        lines.append(f"| the authors' CM agent (docs/reference.md) | 250000 | 1 | {a[0]:.1f} | {a[1]:.1f} | "
                     f"{a[2]:.3f} (m + quaternion) | - | - |")
    return "\n".join(lines) + "\n"


def _agents_table(folder: RunFolder, config: RunConfig) -> str:
    """One row per trained agent: steps (vs the paper's 2e6), its last validation evaluation."""
    import csv

    lines = ["| agent | steps (paper: 2e6) | validation episodes | success % | dropped % | left workspace % | "
             "NGOM (m) | greedy return | learning curve |", "|---|---|---|---|---|---|---|---|---|"]
    for a, seed in ((a, seed) for a in config.train.agents if a != "FixedCM" for seed in config.agent_seeds):
        d = folder.agent(a, seed)
        rows = list(csv.DictReader((d / "curve.csv").open())) if (d / "curve.csv").exists() else []
        last = rows[-1] if rows else {}

        def pct(k: str, last: dict[str, str] = last) -> str:
            return f"{100 * float(last[k]):.1f}" if k in last else "-"

        rel = f"../agents/{d.name}/curve.png"
        lines.append(f"| {a} (seed {seed}) | {config.train.steps} ({config.train.steps / 2e6:.1%}) | "
                     f"{config.train.dqn_config(seed).eval_episodes} | {pct('success')} | {pct('drop')} | "
                     f"{pct('out_of_workspace')} | {float(last.get('ngom', 'nan')):.3f} | "
                     f"{float(last.get('return', 'nan')):.2f} | [{rel}]({rel}) |")
    return "\n".join(lines) + "\n"


def _fixed_table(folder: RunFolder, config: RunConfig) -> str:
    """One row per FixedCM search (:mod:`.fixed_search`): the sequence chosen on the train TAGs,
    what the search spent, and its labels' success on each split (every TAG, one episode each)."""
    import json

    lines = ["| FixedCM | sequence | search: TAGs (screen + confirm) / episodes / s | search success % | "
             "train success % | validation success % | test success % |", "|---|---|---|---|---|---|---|"]
    names = [i.name for i in config.instances("FixedCM")]
    for name, seed in zip(names, config.agent_seeds, strict=True):
        s = json.loads((folder.agent("FixedCM", seed) / "search.json").read_text())
        ds = AffordanceDataset.load(folder.label_file(name)) if folder.label_file(name).exists() else None
        by_split = []
        for code in range(3):  # train, validation, test
            rows = np.flatnonzero(np.asarray(ds.extras["split"]) == code) if ds is not None else np.zeros(0, int)
            by_split.append(f"{100 * float(ds.Y[rows, MEASUREMENT_INDEX['success']].mean()):.1f} ({rows.size})"
                            if ds is not None and rows.size else "-")
        lines.append(f"| seed {seed} | {'/'.join(s['names'])} | {s['screen_tags']} + {s['confirm_tags']} / "
                     f"{s['episodes']} / {s.get('seconds', float('nan')):.0f} | {100 * s['success']:.1f} | "
                     + " | ".join(by_split) + " |")
    return "\n".join(lines) + "\n"


def _paper_table(task: str) -> str:
    rows = PAPER_RESULTS.get(task)
    if rows is None:
        return f"(the paper reports no figures for task {task})\n"
    lines = [f"| paper case (task {task}) | success % | dropped % | NGOM (m + quaternion) | discarded % |",
             "|---|---|---|---|---|"]
    for case, r in rows.items():
        lines.append(f"| {case} | {r.success_pct:.1f} | {r.dropped_pct:.1f} | {r.ngom:.3f} | {r.discarded_pct:.1f} |")
    return "\n".join(lines) + "\n"


def success_reliability(ds: AffordanceDataset, n_bins: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reliability points of the MAP's success head on realised outcomes ``ds``
    (``evaluation/outcomes-<p>.npz``): mean predicted, observed rate and count of each
    non-empty bin."""
    success = MEASUREMENT_INDEX["success"]
    curve = reliability_curve(ds.column("success"), np.clip(np.asarray(ds.extras["predicted"][:, success]), 0.0, 1.0),
                              n_bins=n_bins)
    ok = curve.counts > 0
    return curve.mean_predicted[ok], curve.observed_rate[ok], curve.counts[ok]


def _figures(folder: RunFolder, results: EvaluationResults, outcomes: dict[str, AffordanceDataset]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    policies = results.policies  # (pooled over agent seeds)
    out = folder.report
    names = []
    fig, axes = plt.subplots(1, len(policies), figsize=(5.2 * len(policies), 4.6), dpi=110, squeeze=False)
    for ax, policy in zip(axes[0], policies, strict=True):
        points: dict[tuple[float, float], list[str]] = {}
        for c in results.cases:
            f = c.figures
            if c.policy != policy or f.success_pct is None or f.discarded_pct is None:
                continue
            lo, hi = f.success_ci.lo or 0.0, f.success_ci.hi or 0.0
            x, y = f.discarded_pct, f.success_pct
            ax.errorbar(x, y, yerr=[[y - lo], [hi - y]], fmt="o" if c.intent else "s", capsize=3,
                        color="black" if c.intent is None else None)
            points.setdefault((round(x, 6), round(y, 6)), []).append(
                f"{c.intent or 'unfiltered'} (n={f.executed})")
        for k, ((x, y), labels) in enumerate(sorted(points.items())):
            ax.annotate(" = ".join(labels), (x, y), textcoords="offset points",
                        xytext=(6, 10 if k % 2 == 0 else -14), fontsize=7)
        ax.set_xlabel("discarded TAGs (% of drawn)")
        ax.set_ylabel(f"success (% of executed), {100 * results.confidence:.0f} % CI")
        ax.set_xlim(-5, 112)
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
        ax.set_title(f"{policy}: success vs discarded, test scenes")
    fig.suptitle("cf. the paper's Fig. 7/8 (cases with no executed TAG are not drawn)", fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "success_vs_discarded.png")
    plt.close(fig)
    names.append("success_vs_discarded.png")

    instances = tuple(outcomes)  # every policy instance (each agent seed: its own MAP)
    fig, axes = plt.subplots(1, len(instances), figsize=(4.2 * len(instances), 4.0), dpi=110, squeeze=False)
    for ax, policy in zip(axes[0], instances, strict=True):
        ds = outcomes[policy]
        xs, ys, ns = success_reliability(ds)
        ax.plot([0, 1], [0, 1], color="grey", lw=1, ls="--", label="perfect")
        ax.plot(xs, ys, "o-", label="MAP success head")
        for x, yy, n in zip(xs, ys, ns, strict=True):
            ax.annotate(str(int(n)), (x, yy), textcoords="offset points", xytext=(4, -10), fontsize=7)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("predicted P(success)")
        ax.set_ylabel("realised success rate (fresh rollouts)")
        ax.set_title(f"{policy}: test scenes, {len(ds)} episodes")
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out / "reliability.png")
    plt.close(fig)
    names.append("reliability.png")
    return names


def risk_coverage(outcomes: dict[str, AffordanceDataset]) -> dict[str, RiskCoverage]:
    """Per policy, the risk-coverage curve of its test episodes ranked by the MAP's predicted
    P(success) (:func:`affordance.calibration.risk_coverage_curve`): coverage, threshold and
    realised success %, dropped % and mean NGOM (m) among the accepted."""
    out: dict[str, RiskCoverage] = {}
    for policy, ds in outcomes.items():
        c = risk_coverage_curve(np.asarray(ds.extras["predicted"][:, MEASUREMENT_INDEX["success"]]), np.asarray(ds.Y))
        out[policy] = RiskCoverage(
            ranked_by="predicted P(success)", episodes=len(ds), threshold=tuple(np.round(c.thresholds, 6).tolist()),
            coverage=tuple(np.round(c.coverage, 6).tolist()),
            success_pct=tuple(np.round(100 * c.mean_outcome[:, MEASUREMENT_INDEX["success"]], 4).tolist()),
            dropped_pct=tuple(np.round(100 * c.mean_outcome[:, MEASUREMENT_INDEX["drop"]], 4).tolist()),
            ngom_mean=tuple(np.round(c.mean_outcome[:, MEASUREMENT_INDEX["ngom"]], 6).tolist()))
    return out


def calibration_on_test(outcomes: dict[str, AffordanceDataset], n_bins: int = 10) -> dict[str, TestCalibration]:
    """Per policy and probability head (success, drop): ECE (``n_bins`` equal bins), Brier and
    AUC of the MAP's prediction against the realised outcomes of the test episodes."""
    from sklearn.metrics import roc_auc_score

    out: dict[str, TestCalibration] = {}
    for policy, ds in outcomes.items():
        P, Y = np.clip(np.asarray(ds.extras["predicted"]), 0.0, 1.0), np.asarray(ds.Y)
        heads = {}
        for head in ("success", "drop"):
            j = MEASUREMENT_INDEX[head]
            y = Y[:, j] >= 0.5
            heads[head] = HeadCalibration(ece=expected_calibration_error(y, P[:, j], n_bins),
                                          brier=brier_score(y, P[:, j]),
                                          auc=float(roc_auc_score(y, P[:, j])) if 0 < y.sum() < y.size else None,
                                          mean_predicted=float(P[:, j].mean()), realised=float(y.mean()))
        out[policy] = TestCalibration(episodes=len(ds), heads=heads)
    return out


def _calibration_table(cal: Mapping[str, TestCalibration]) -> str:
    lines = ["| policy | episodes | success: predicted / realised | ECE | Brier | AUC | "
             "drop: predicted / realised | ECE | Brier | AUC |", "|---|---|---|---|---|---|---|---|---|---|"]
    for policy, e in cal.items():
        cells = [policy, str(e.episodes)]
        for head in ("success", "drop"):
            h = e.heads[head]
            cells += [f"{h.mean_predicted:.3f} / {h.realised:.3f}", f"{h.ece:.3f}", f"{h.brier:.3f}", _f(h.auc, 3)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot_risk_coverage(curves: Mapping[str, RiskCoverage], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14.0, 4.2), dpi=110)
    for policy, c in curves.items():
        for ax, key in zip(axes, ("success_pct", "dropped_pct", "ngom_mean"), strict=True):
            ax.plot(100 * np.asarray(c.coverage), getattr(c, key), "-", lw=1.4, label=f"{policy} (n={c.episodes})",
                    marker="o" if len(c.coverage) < 30 else None, ms=3)
    for ax, lab in zip(axes, ("success (% of accepted)", "dropped (% of accepted)", "NGOM among accepted (m)"),
                       strict=True):
        ax.set_xlabel("accepted (% of test episodes), best predicted P(success) first")
        ax.set_ylabel(lab)
        ax.set_xlim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _filtered_scene(folder: RunFolder, config: RunConfig, results: EvaluationResults,
                    outcomes: dict[str, AffordanceDataset]) -> tuple[str, str] | None:
    """Draw the test scene with the most TAGs among those where the deployed filter of the first
    filtered policy (CM if it has intents) accepts some TAGs and rejects others (else the scene
    with the most TAGs), each TAG green if the filter accepts it, red if not, noted with its realised
    outcome on the first evaluation seed; return (file name, caption) or None."""
    from affordance import load_predictor
    from affordance.filters import IntentFilter
    from domains.hooks.experiments.labels import load_tags
    from domains.hooks.grasping.pictures import plot_recorded_scene

    intents = config.evaluate.intents
    filtered = [p for p in config.label.policies if intents.get(p)]
    if not filtered:
        return None
    policy = "CM" if "CM" in filtered else filtered[0]
    cases = config.evaluate.cases(policy)  # case name -> intent
    label = "IV:0.8-0.2" if "IV:0.8-0.2" in cases else next(iter(cases))
    table = load_tags(folder.tags)
    test = table.rows_of("test")
    accept_all = IntentFilter(load_predictor(folder.maps / f"{policy}.npz"),
                              cases[label]).accept(table.inputs[test])  # (t,)
    scenes, counts = np.unique(table.scene_ids[test], return_counts=True)
    order = scenes[np.argsort(-counts, kind="stable")]  # most TAGs first
    # the first scene where the filter both accepts and rejects (chosen from predictions alone)
    mixed = [s for s in order if 0 < accept_all[table.scene_ids[test] == s].sum() < (table.scene_ids[test] == s).sum()]
    scene = int(mixed[0] if mixed else order[0])
    in_scene = table.scene_ids[test] == scene
    rows, accept = test[in_scene], accept_all[in_scene]
    ds = outcomes[policy]
    first = np.asarray(ds.extras["seed_index"]) == 0
    realised = {int(r): y for r, y in zip(np.asarray(ds.extras["row"])[first], np.asarray(ds.Y)[first], strict=True)}
    s, d = MEASUREMENT_INDEX["success"], MEASUREMENT_INDEX["drop"]
    notes = {int(r): ("S" if realised[int(r)][s] >= 0.5 else "F") + ("D" if realised[int(r)][d] >= 0.5 else "")
             for r in rows}
    name = "filtered_scene.png"
    caption = (f"Test scene {scene} of task {config.task} (the one with the most TAGs where the filter both accepts "
               f"and rejects, chosen from the predictions alone): its {rows.size} TAGs, green where {policy}-{label} "
               f"accepts ({int(accept.sum())}), red where it rejects; each marked with the realised outcome of "
               f"{policy} from it (S success, F failure, D dropped; evaluation seed {results.seeds[0]}).")
    plot_recorded_scene(folder.tags, scene, {int(r): bool(a) for r, a in zip(rows, accept, strict=True)},
                        folder.report / name, notes=notes,
                        title=f"{config.task}, test scene {scene}: {policy}-{label}, green accepted / red rejected",
                        top_title="top view: S/F realised success, D dropped")
    return name, caption


def write_report(folder: RunFolder, config: RunConfig) -> Path:
    """Write ``report/`` from the evaluation and MAP outputs; return report.md's path."""
    results = EvaluationResults.load(folder.evaluation / "results.json")
    metrics = load_map_metrics(folder.maps / "metrics.json")
    status = folder.read_status()
    out: Path = folder.report
    out.mkdir(parents=True, exist_ok=True)
    table = format_table(results.cases)
    outcomes = {i.name: AffordanceDataset.load(folder.evaluation / f"outcomes-{i.name}.npz")
                for i in config.instances()}
    figures = _figures(folder, results, outcomes)
    curves = risk_coverage(outcomes)
    _plot_risk_coverage(curves, out / "risk_coverage.png",
                        f"task {config.task}, held-out test scenes: accepting the test TAGs best-predicted first "
                        "(each policy ranked by its own MAP)")
    figures.append("risk_coverage.png")
    calibration = calibration_on_test(outcomes)
    scene = _filtered_scene(folder, config, results, outcomes)
    if scene is not None:
        figures.append(scene[0])
    seeds = config.resolved_seeds
    n_tags = sum(m.n_train + m.n_validation + m.n_test for m in list(metrics.values())[:1])
    checks = "".join(f"- {k}: {v:.3f}\n" for k, v in results.checks.items())
    md = [
        f"# gam run `{config.name}`: task {config.task}\n",
        f"{results.n_test_tags} test TAGs from {results.n_test_scenes} held-out test scenes "
        f"(never seen by the MAP); {len(results.seeds)} evaluation seeds {list(results.seeds)}, "
        f"{'every test TAG' if results.draws is None else results.draws} drawn per seed. "
        f"Label rollouts per TAG: {dict(config.label.rollouts)}; SLM lift {config.label.slm_lift_height} m; "
        f"seeds: collect {seeds.collect}, split {seeds.split}, train {list(config.agent_seeds)}, labels {seeds.labels}, "
        f"map {seeds.map}.\n",
        "## Evaluation (ours)\n",
        "Success and dropped are % of executed TAGs with two-sided "
        f"{100 * results.confidence:.0f} % Clopper-Pearson intervals, pooled over seeds (a deterministic "
        "policy, SLM or a greedy agent, repeats its episodes on every seed: each distinct TAG counts once); NGOM is the "
        "mean translation of the other hooks over the episode (m, with a "
        f"{100 * results.confidence:.0f} % normal interval); "
        "discarded is % of drawn TAGs the filter rejected. CM and HM are the double-DQN agents of this run "
        f"({config.train.steps} environment steps each, {config.train.steps / 2e6:.1%} of the paper's 2e6), "
        "greedy; RandomCM (uniform random CM actions) is a reference row, not in the paper"
        + ("; so is FixedCM beside it, the best constant sequence of CM actions searched on the train scenes' TAGs "
           "(below), which an agent must beat to have learned anything worth filtering.\n"
           if "FixedCM" in config.label.policies else ".\n"),
        *([] if results.agent_cases is None else [
            f"Each agent was trained with {len(results.agent_seeds or ())} seeds {list(results.agent_seeds or ())}, "
            "as in the "
            "paper. Each seed's agent labelled every TAG and got its own MAP. An agent case pools the episodes of "
            "every seed's agent, each filtered by its own MAP. The agents share the test TAGs, so the binomial "
            "interval is somewhat optimistic; the scene-bootstrap interval keeps every episode of a scene "
            "together. The next table gives each agent alone.\n"]),
        table,
        *([] if results.agent_cases is None else [
            "\n**Each training seed's agent alone:**\n\n", format_table(results.agent_cases)]),
        "\n![success vs discarded](success_vs_discarded.png)\n",
        "## Risk-coverage on test scenes\n",
        "Every test episode of a policy ranked by its MAP's predicted P(success), highest first; a point is "
        "what accepting the top fraction would have realised (strategy I at every threshold at once).\n",
        "\n![risk-coverage](risk_coverage.png)\n",
        *([] if scene is None else ["## Accepted and rejected TAGs on one test scene\n", scene[1] + "\n",
                                    f"\n![filtered scene]({scene[0]})\n"]),
        "## Guarantee mode: success >= target with confidence, chosen on validation scenes\n",
        "Each case accepts the TAGs whose predicted P(success) clears a threshold chosen on the validation "
        "scenes' labels by fixed-sequence Clopper-Pearson testing (affordance.calibration.choose_threshold); "
        "the test scenes then show whether the realised success met the target.\n",
        _guarantee_table(results.cases),
        *([] if not any(c.guarantee is not None and c.guarantee.measurement == "drop" for c in results.cases) else [
            "## Drop-guarantee mode: strategy II with drops <= target with confidence, chosen on validation scenes\n",
            "Each case keeps the TAGs whose predicted P(drop) is at most a threshold chosen on the validation scenes' "
            "labels by fixed-sequence Clopper-Pearson testing (affordance.calibration.choose_threshold, "
            "direction at_most), and discards the rest; the test scenes then show the realised drop rate of the "
            "kept, and its difference from the unfiltered policy's on the same episodes, with a percentile "
            "interval from resampling whole test scenes (both rates on each resample).\n",
            _drop_guarantee_table(results.cases)]),
        "## Agents (double DQN, train scenes; the last greedy evaluation on validation scenes)\n",
        _agents_table(folder, config) if [a for a in config.train.agents if a != "FixedCM"] else "(no agent trained)\n",
        *([] if "FixedCM" not in config.train.agents else [
            "## FixedCM: the best constant CM sequence, searched on the train scenes' TAGs\n",
            "A reference row: the sequence the search chose (12 repeated sequences, then coordinate-wise "
            "improvement, then the finalists on further train TAGs; domains.hooks.rl.fixed_sequence), what it "
            "spent, and its label success per split (TAGs in brackets). An agent that does not beat it has "
            "learned nothing worth filtering.\n", _fixed_table(folder, config)]),
        "## Labels (every TAG, all splits)\n",
        _labels_table(folder, config),
        "## MAP on held-out test scenes: learners, pose alone vs pose + latent\n",
        "Scores against the label rates of the held-out TAGs (AUC against rate >= 0.5): test scenes, "
        "and validation scenes (unseen in training too, but they chose the training length); "
        "mlp is the paper's network, gb gradient boosting; 'constant' predicts the train mean rates "
        "and median NGOM. Lower BCE / MAE and higher AUC are better; the latent feature carries "
        "information where pose+latent beats pose. The deployed MAP (the filters') is the pose+latent "
        "model with the lower validation loss.\n",
        _map_table(metrics),
        "\n![reliability](reliability.png)\n",
        "\nCalibration against the realised outcomes of the test episodes (fresh rollouts, binary; ECE over 10 "
        "equal bins):\n\n",
        _calibration_table(calibration),
        "## The paper's figures (not comparable one to one)\n",
        "From the paper's Fig. 7/8 (docs/reference.md, *Paper results*): its CM/HM rows are a trained double-DQN "
        "agent on 250k grasps per task and 45000 drawn TAGs per case, the MAP scored on the grasps it "
        "was trained on, and NGOM in metres plus quaternion components. Ours: agents of "
        f"{config.train.steps} steps, {n_tags} TAGs, {results.n_test_tags} of them on held-out test scenes, NGOM in metres.\n",
        _paper_table(config.task),
        "\n## Checks and timings\n",
        checks or "- (none)\n",
        "".join(f"- stage {s}: {v.get('seconds', 0):.1f} s\n" for s, v in status.items()),
    ]
    write_text_atomic(out / "table.md", table)
    write_text_atomic(out / "report.md", "\n".join(md))
    write_json_atomic(out / "results.json", ReportResults(
        config=config.model_dump(mode="json"), evaluation=results, map=metrics, paper=PAPER_RESULTS.get(config.task),
        figures=tuple(figures), risk_coverage=curves, test_calibration=calibration,
        stage_seconds={s: v.get("seconds") for s, v in status.items()}).to_json())
    return out / "report.md"
