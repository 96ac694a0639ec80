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
  the table from those files).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from affordance.atomic import write_json_atomic, write_text_atomic
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.pipeline import RunSummary, run_pipeline
from domains.hooks.parallel import ExecutorOptions
from domains.hooks.sim.geometry import TASKS

__all__ = ["folder_name", "parse_tasks", "run_tasks", "write_task_summary"]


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
              redo: Sequence[str] = ()) -> dict[str, RunSummary]:
    """Run the pipeline for every task of ``tasks`` (``config`` with its task and name
    replaced), then write the cross-task summary into ``runs_dir/config.name``."""
    summaries: dict[str, RunSummary] = {}
    base = config.model_dump(mode="json")  # the same (resolved) seeds for every task
    for task in tasks:
        log(f"== task {task}")
        cfg = RunConfig(**{**base, "task": task, "name": folder_name(config.name, task)})
        summaries[task] = run_pipeline(cfg, runs_dir=runs_dir, stages=stages, workers=workers, force=force,
                                       progress=progress, log=log, redo=redo)
    if all((s.folder.report / "results.json").exists() for s in summaries.values()):
        write_task_summary(Path(runs_dir) / config.name, {t: s.folder.root for t, s in summaries.items()})
    return summaries


def _cell(c: dict[str, Any] | None, key: str, ci: str | None) -> str:
    if c is None:
        return "-"
    v = c[key]
    if v is None:
        return "-"
    if ci is None:
        return f"{v:.3f}" + ("" if c.get("ngom_ci_half") is None else f" +- {c['ngom_ci_half']:.3f}")
    lo, hi = c[ci]
    return f"{v:.1f} [{lo:.1f}, {hi:.1f}]"


def write_task_summary(out: Path, folders: dict[str, Path]) -> dict[str, Any]:
    """``summary.md`` and ``summary.json`` in ``out`` from each task folder's report."""
    results = {t: json.loads((Path(f) / "report" / "results.json").read_text()) for t, f in folders.items()}
    cases: list[str] = []
    for r in results.values():
        for c in r["evaluation"]["cases"]:
            if c["name"] not in cases:
                cases.append(c["name"])
    table: dict[str, dict[str, Any]] = {}
    for t, r in results.items():
        by_name = {c["name"]: c for c in r["evaluation"]["cases"]}
        table[t] = {name: by_name.get(name) for name in cases}
    lines = ["# GAM across tasks\n",
             "Held-out test scenes of each task's run folder; 95 % Clopper-Pearson intervals; "
             "'paper' is the paper's Fig. 8 number for the same case (in-sample: its MAP was scored on "
             "the grasps it was trained on, and its NGOM adds quaternion components to metres).\n"]
    for metric, key, ci, paper_key in (("success %", "success_pct", "success_ci", "success_pct"),
                                       ("dropped %", "dropped_pct", "dropped_ci", "dropped_pct"),
                                       ("NGOM (m)", "ngom_mean", None, "ngom"),
                                       ("discarded %", "discarded_pct", "discarded_ci", "discarded_pct")):
        lines.append(f"\n## {metric}\n")
        lines.append("| case | " + " | ".join(f"{t} | {t} paper" for t in results) + " |")
        lines.append("|---|" + "---|---|" * len(results))
        for name in cases:
            cells = []
            for t, r in results.items():
                paper = r.get("paper", {}).get(name, {}).get(paper_key)
                cells += [_cell(table[t][name], key, ci), "-" if paper is None else f"{paper:g}"]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("\n## Episodes per case\n")
    lines.append("| case | " + " | ".join(results) + " |")
    lines.append("|---|" + "---|" * len(results))
    for name in cases:
        lines.append(f"| {name} | " + " | ".join(
            "-" if table[t][name] is None else f"{table[t][name]['executed']} / {table[t][name]['drawn']}"
            for t in results) + " |")
    lines.append("\nRun folders: " + ", ".join(f"{t}: `{Path(f).name}`" for t, f in folders.items()) + ".\n")
    summary = {"tasks": list(results), "cases": cases, "table": table,
               "paper": {t: r.get("paper", {}) for t, r in results.items()},
               "folders": {t: Path(f).name for t, f in folders.items()},
               "configs": {t: r["config"] for t, r in results.items()}}
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "summary.json", summary)
    write_text_atomic(out / "summary.md", "\n".join(lines))
    return summary
