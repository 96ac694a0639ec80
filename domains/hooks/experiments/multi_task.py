"""``gam run --task all`` (or a list): the pipeline once per task, and one table across tasks.

Each task runs the whole pipeline (:func:`~domains.hooks.experiments.pipeline.run_pipeline`)
into its own run folder ``RUNS_DIR/<NAME>-<TASK>/`` (``3C+`` is spelled ``3Cplus`` in folder
names), with the same configuration but for the task, so every stage of every task resumes and
is skipped when done, as for one task. Afterwards ``RUNS_DIR/<NAME>/`` holds

* ``summary.md``: the paper's Fig. 8 layout, tasks x cases, success / dropped / NGOM /
  discarded with their 95 % intervals and episode counts, the paper's numbers beside ours
  (marked in-sample: the authors scored their MAP on the grasps it was trained on);
* ``summary.json``: the same numbers, and each task's run folder and configuration fingerprint,
  read from the task folders' ``report/results.json`` (so an independent script can recompute
  the table from those files);
* figures: ``bars.png`` (success, dropped, NGOM and discarded per task for the headline cases,
  with intervals and the paper's numbers as markers), ``risk_coverage.png`` (per task, realised
  success vs accepted fraction), ``reliability.png`` (per task, the success head of each MAP
  against the realised test outcomes) and ``filtered_scene_<TASK>.png`` (copied from each task's
  report: the accepted and rejected TAGs of one test scene);
* ``cross_task.json`` and a section of ``summary.md``: one MAP trained on the ``cross_sources``
  tasks (default 2C + 3C) scored on every task beside the task's own
  (:mod:`~domains.hooks.experiments.cross_task`), when the run holds those tasks and another.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from affordance.atomic import write_json_atomic, write_text_atomic
from affordance.execution import ExecutorOptions
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.pipeline import RunSummary, run_pipeline
from domains.hooks.experiments.report import beside_random_cm
from domains.hooks.experiments.results import CaseResult, Interval, ReportResults
from domains.hooks.figures import save_figure
from domains.hooks.sim.geometry import TASKS

if TYPE_CHECKING:
    from domains.hooks.experiments.cross_task import CrossTaskResults

__all__ = ["TaskSummary", "folder_name", "parse_tasks", "run_tasks", "write_task_summary"]


def parse_tasks(spec: str) -> list[str]:
    """``"all"`` -> every task in the paper's order; ``"2C,3C"`` -> those (each checked)."""
    if spec.strip().lower() == "all":
        return list(TASKS)
    tasks = [t.strip() for t in spec.split(",") if t.strip()]
    bad = [t for t in tasks if t not in TASKS]
    if bad or not tasks or len(set(tasks)) != len(tasks):
        raise InvalidConfigError(f"tasks must be 'all' or distinct names among {', '.join(TASKS)}; got {spec!r}")
    return tasks


def folder_name(name: str, task: str) -> str:
    """The run folder of ``task`` in a multi-task run ``name`` (``+`` is not a folder character)."""
    return f"{name}-{task.replace('+', 'plus')}"


def run_tasks(config: RunConfig, tasks: Sequence[str], runs_dir: str | Path = "runs", *,
              stages: Sequence[str] | None = None, workers: int | ExecutorOptions = 1, force: bool = False,
              progress: bool = True, log: Callable[[str], None] = print,
              redo: Sequence[str] = (), cross_sources: Sequence[str] = ("2C", "3C")) -> dict[str, RunSummary]:
    """Run the pipeline for every task of ``tasks`` (``config`` with its task and name
    replaced), then write the summary across tasks into ``runs_dir/config.name`` (with the
    cross-task MAP when ``tasks`` holds every task of ``cross_sources`` and at least one more)."""
    summaries: dict[str, RunSummary] = {}
    base = config.model_dump(mode="json")  # the same (resolved) seeds for every task
    for task in tasks:
        log(f"== task {task}")
        cfg = RunConfig(**{**base, "task": task, "name": folder_name(config.name, task)})
        summaries[task] = run_pipeline(cfg, runs_dir=runs_dir, stages=stages, workers=workers, force=force,
                                       progress=progress, log=log, redo=redo)
    if all((s.folder.report / "results.json").exists() for s in summaries.values()):
        folders = {t: s.folder.root for t, s in summaries.items()}
        out = Path(runs_dir) / config.name
        cross = None
        if cross_sources and set(cross_sources) <= set(tasks) and len(set(tasks)) > len(set(cross_sources)):
            from domains.hooks.experiments.cross_task import cross_task_maps

            log(f"== cross-task MAP: {' + '.join(cross_sources)} -> every task")
            policies = [p for p in ("SLM", "CM") if p in config.label.policies]
            cross = cross_task_maps(folders, cross_sources, out, policies=policies)
        write_task_summary(out, folders, cross=cross)
    return summaries


Table = dict[str, dict[str, CaseResult | None]]
"""task -> case name -> the task's case (None where its run has no such case)."""


def _metric(c: CaseResult | None, key: str) -> float | None:
    """A figure of a case by its field name (``success_pct``, ``ngom_mean`` ...; None where the
    case is missing, or the figure is: results from before it existed)."""
    return None if c is None else getattr(c.figures, key)


def _interval(c: CaseResult, ci: str) -> Interval:
    """A case's interval by name: ``success_ci_scenes`` or a figure's (``success_ci`` ...)."""
    iv = c.success_ci_scenes if ci == "success_ci_scenes" else getattr(c.figures, ci)
    assert isinstance(iv, Interval)
    return iv


def _cell(c: CaseResult | None, key: str, ci: str | None) -> str:
    v = _metric(c, key)
    if c is None or v is None:
        return "-"
    if ci is None:  # a mean (NGOM, or its rotation part) with its normal half-width
        half = _metric(c, key.replace("_mean", "_ci_half"))
        return f"{v:.3f}" + ("" if half is None else f" +- {half:.3f}")
    iv = _interval(c, ci)
    return f"{v:.1f}" if iv.lo is None or iv.hi is None else f"{v:.1f} [{iv.lo:.1f}, {iv.hi:.1f}]"


_BAR_CASES = ("SLM", "HM", "CM", "CM-I:0.8", "CM-IV:0.8-0.2", "RandomCM", "FixedCM")
"""The cases of ``bars.png``, where a run has them: the paper's headline rows, then the two
reference rows (random CM actions, and FixedCM, the best constant sequence of them)."""


def _summary_figures(out: Path, results: dict[str, ReportResults], table: Table,
                     folders: dict[str, Path]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from affordance import AffordanceDataset
    from domains.hooks.experiments.report import success_reliability

    tasks = list(results)
    names = []
    cases = [c for c in _BAR_CASES if any(table[t].get(c) for t in tasks)]
    fig, axes = plt.subplots(2, 2, figsize=(13.0, 8.0), dpi=110)
    width = 0.8 / max(1, len(cases))
    for ax, (label, key, ci, paper_key) in zip(axes.flat, (
            ("success (% of executed)", "success_pct", "success_ci", "success_pct"),
            ("dropped (% of executed)", "dropped_pct", "dropped_ci", "dropped_pct"),
            ("NGOM (m; the paper's adds quaternion units)", "ngom_mean", None, "ngom"),
            ("discarded (% of drawn)", "discarded_pct", "discarded_ci", "discarded_pct")), strict=True):
        for j, case in enumerate(cases):
            xs, ys, lo, hi, px, py = [], [], [], [], [], []
            for i, t in enumerate(tasks):
                c = table[t].get(case)
                x = i + (j - (len(cases) - 1) / 2) * width
                v = _metric(c, key)
                if c is not None and v is not None:
                    xs.append(x)
                    ys.append(v)
                    if ci is not None:
                        iv = _interval(c, ci)
                        lo.append(v - (v if iv.lo is None else iv.lo))
                        hi.append((v if iv.hi is None else iv.hi) - v)
                    else:
                        half = c.figures.ngom_ci_half or 0.0
                        lo.append(half)
                        hi.append(half)
                paper = results[t].paper_figure(case, paper_key)
                if paper is not None:
                    px.append(x)
                    py.append(paper)
            ax.bar(xs, ys, width=width * 0.95, yerr=[lo, hi], capsize=2, label=case)
            ax.plot(px, py, "kx", ms=5, label="paper (in-sample)" if j == 0 else None)
        ax.set_xticks(range(len(tasks)), tasks)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=2)
    fig.suptitle("held-out test scenes of each task, 95 % intervals; x: the paper's Fig. 8 number", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "bars.png")
    plt.close(fig)
    names.append("bars.png")

    def task_row(name: str, draw: Callable[[Any, str], None], xlabel: str, ylabel: str, xmax: float,
                 title: str) -> None:
        """One panel per task, ``draw(ax, task)`` filling each; saved as ``out/name``."""
        fig, axes = plt.subplots(1, len(tasks), figsize=(3.6 * len(tasks), 3.6), dpi=110, squeeze=False)
        for ax, t in zip(axes[0], tasks, strict=True):
            draw(ax, t)
            ax.set_title(t)
            ax.set_xlim(0, xmax)
            ax.set_ylim(0, xmax)
            ax.set_xlabel(xlabel)
            ax.grid(alpha=0.3)
        axes[0, 0].set_ylabel(ylabel)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(title, fontsize=9)
        fig.tight_layout()
        save_figure(fig, out / name)
        plt.close(fig)
        names.append(name)

    def coverage(ax: Any, t: str) -> None:
        for policy, c in results[t].risk_coverage.items():
            ax.plot(100 * np.asarray(c.coverage), c.success_pct, lw=1.3, label=policy)

    def reliability(ax: Any, t: str) -> None:
        ax.plot([0, 1], [0, 1], color="grey", lw=1, ls="--")
        for policy in results[t].run_config().label.policies:
            f = Path(folders[t]) / "evaluation" / f"outcomes-{policy}.npz"
            if f.exists():
                xs, ys, _ = success_reliability(AffordanceDataset.load(f))
                ax.plot(xs, ys, "o-", ms=3, lw=1.2, label=policy)

    task_row("risk_coverage.png", coverage, "accepted (% of test episodes)", "success among accepted (%)", 100,
             "risk-coverage on test scenes: accepting the best-predicted TAGs first (each policy's own MAP)")
    task_row("reliability.png", reliability, "predicted P(success)", "realised success rate", 1,
             "reliability of the MAP's success head on test scenes (5 equal bins)")

    for t in tasks:
        src = Path(folders[t]) / "report" / "filtered_scene.png"
        if src.exists():
            dst = f"filtered_scene_{folder_name('', t)[1:]}.png"
            shutil.copyfile(src, out / dst)
            names.append(dst)
    return names


_PAPER_CASES = ("SLM", "HM", "CM", "CM-I:0.8", "CM-I:0.98", "CM-II:0.1", "CM-III:0.2", "CM-III:0.1",
                "CM-IV:0.8-0.2", "CM-IV:0.9-0.1")


def _paper_rows(results: dict[str, ReportResults], table: Table) -> str:
    """The paper's Fig. 8 rows, ours beside the paper's, one compact table per metric."""
    tasks = list(results)
    out = ["\n## The paper's rows: ours (held-out test scenes) / the paper's (in-sample)\n",
           "Success and dropped with the 95 % Clopper-Pearson interval of ours; then the episodes (n) "
           "ours rests on. The reference rows (RandomCM, and FixedCM beside it where the runs have it), the "
           "guarantee cases and the rest of the grid follow below.\n"]
    for metric, key, ci, paper_key, fmt in (("success %", "success_pct", "success_ci", "success_pct", "{:.1f}"),
                                            ("dropped %", "dropped_pct", "dropped_ci", "dropped_pct", "{:.1f}"),
                                            ("NGOM (ours m; paper m + quaternion)", "ngom_mean", None, "ngom", "{:.3f}"),
                                            ("NGOM rotation (ours rad; the paper gives none)", "ngom_rotation_mean",
                                             None, "ngom_rotation", "{:.3f}"),
                                            ("discarded %", "discarded_pct", None, "discarded_pct", "{:.1f}")):
        out += [f"\n**{metric}**\n", "| case | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
        for case in _PAPER_CASES:
            cells = []
            for t in tasks:
                c = table[t].get(case)
                paper = results[t].paper_figure(case, paper_key)
                v = _metric(c, key)
                ours = "-" if v is None else fmt.format(v)
                iv = None if c is None or ci is None else _interval(c, ci)
                if iv is not None and iv.lo is not None and iv.hi is not None:
                    ours += f" [{iv.lo:.0f}, {iv.hi:.0f}]"
                cells.append(f"{ours} / {'-' if paper is None else fmt.format(paper)}")
            out.append(f"| {case} | " + " | ".join(cells) + " |")
    out += ["\n**episodes executed (ours)**\n", "| case | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    for case in _PAPER_CASES:
        out.append(f"| {case} | " + " | ".join(_executed(table[t].get(case)) for t in tasks) + " |")
    return "\n".join(out) + "\n"


def _executed_of_drawn(c: CaseResult | None) -> str:
    return "-" if c is None else f"{c.figures.executed} / {c.figures.drawn}"


def _executed(c: CaseResult | None) -> str:
    return "-" if c is None else str(c.figures.executed)


@dataclass(frozen=True)
class TaskSummary:
    """What :func:`write_task_summary` wrote: the folder, the tasks and cases of the table, the
    figure files (``summary.json`` holds the numbers)."""

    folder: Path
    tasks: tuple[str, ...]
    cases: tuple[str, ...]
    figures: tuple[str, ...]


def write_task_summary(out: Path, folders: dict[str, Path], cross: CrossTaskResults | None = None) -> TaskSummary:
    """``summary.md``, ``summary.json`` and the figures in ``out`` from each task folder's
    report (and the cross-task MAP's results ``cross``, if given)."""
    results = {t: ReportResults.load(Path(f) / "report" / "results.json") for t, f in folders.items()}
    evaluations = {t: r.evaluation for t, r in results.items()}
    cases: list[str] = []
    for ev in evaluations.values():
        for c in beside_random_cm(ev.cases):  # FixedCM's rows after RandomCM's
            if c.name not in cases:
                cases.append(c.name)
    table: Table = {}
    for t, ev in evaluations.items():
        by_name = {c.name: c for c in ev.cases}
        table[t] = {name: by_name.get(name) for name in cases}
    lines = ["# GAM across tasks\n", _paper_rows(results, table),
             "Held-out test scenes of each task's run folder; 95 % Clopper-Pearson intervals; "
             "'paper' is the paper's Fig. 8 number for the same case (in-sample: its MAP was scored on "
             "the grasps it was trained on, and its NGOM adds quaternion components to metres).\n"]
    seeded = {t: list(ev.agent_seeds) for t, ev in evaluations.items() if ev.agent_seeds is not None}
    if seeded:
        lines.append("Agent cases (CM, HM and CM's filtered cases) pool the agents of several training seeds, each "
                     "filtered by its own MAP, as the paper averages three: "
                     + "; ".join(f"{t}: seeds {s}" for t, s in seeded.items())
                     + ". Each task's report gives every agent alone.\n")
    for metric, key, ci, paper_key in (("success %", "success_pct", "success_ci", "success_pct"),
                                       ("success % with the scene-bootstrap interval (whole test scenes resampled)",
                                        "success_pct", "success_ci_scenes", "success_pct"),
                                       ("dropped %", "dropped_pct", "dropped_ci", "dropped_pct"),
                                       ("NGOM (m)", "ngom_mean", None, "ngom"),
                                       ("NGOM rotation (rad)", "ngom_rotation_mean", None, "ngom_rotation"),
                                       ("discarded %", "discarded_pct", "discarded_ci", "discarded_pct")):
        lines.append(f"\n## {metric}\n")
        lines.append("| case | " + " | ".join(f"{t} | {t} paper" for t in results) + " |")
        lines.append("|---|" + "---|---|" * len(results))
        for name in cases:
            cells = []
            for t, r in results.items():
                paper = r.paper_figure(name, paper_key)
                cells += [_cell(table[t][name], key, ci), "-" if paper is None else f"{paper:g}"]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("\n## Episodes per case\n")
    lines.append("| case | " + " | ".join(results) + " |")
    lines.append("|---|" + "---|" * len(results))
    for name in cases:
        lines.append(f"| {name} | " + " | ".join(
            _executed_of_drawn(table[t][name]) for t in results) + " |")
    lines.append("\nRun folders: " + ", ".join(f"{t}: `{Path(f).name}`" for t, f in folders.items()) + ".\n")
    out.mkdir(parents=True, exist_ok=True)
    figures = _summary_figures(out, results, table, folders)
    lines.append("\n## Figures\n")
    lines += [f"![{f}]({f})\n" for f in figures]
    if cross is not None:
        from domains.hooks.experiments.cross_task import format_cross_task

        lines.append("\n## One MAP across tasks (the paper's C+ and S filters were trained on C data)\n")
        lines.append(format_cross_task(cross))
    summary = {"tasks": list(results), "cases": cases,
               "table": {t: {n: None if c is None else c.to_json() for n, c in row.items()} for t, row in table.items()},
               "paper": {t: None if r.paper is None else {c: f.to_json() for c, f in r.paper.items()}
                         for t, r in results.items()},
               "folders": {t: Path(f).name for t, f in folders.items()},
               "configs": {t: dict(r.config) for t, r in results.items()}, "figures": figures,
               "cross_task": None if cross is None else "cross_task.json"}
    write_json_atomic(out / "summary.json", summary)
    write_text_atomic(out / "summary.md", "\n".join(lines))
    return TaskSummary(folder=out, tasks=tuple(results), cases=tuple(cases), figures=tuple(figures))
