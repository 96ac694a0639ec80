"""Why hooks are rarely dropped (``gam study drops``): the gripper's hold and its motion guard.

The GAM authors' CM agent dropped the grasped hook in about 6.5 % of their 3C label episodes
(docs/reference.md, *The authors' label statistics*); ours drop it in 0-0.5 %, which leaves strategies II
and III with nothing to act on. Two mechanisms keep a hook in our gripper:

* **the hold**: each finger presses with up to ``grip_force`` (20 N) through pads of friction
  ``pad_friction[0]`` (1.0), so a bar resists about 2 x 20 N x 1.0 = 40 N of pull along it;
* **the motion guard** (:meth:`~domains.hooks.sim.gripper.Gripper.drive`): a motion stops
  where it is once the weld that carries the gripper transmits more than ``max_force`` (30 N)
  or ``max_torque`` (3 N m), or the tip lags its target by ``max_position_lag`` /
  ``max_rotation_lag``. A compliant arm would stop like that; a position-controlled one keeps
  pulling. With the guard below the hold, a snagged hook stops the motion before it can be
  pulled out of the fingers.

The study rolls a policy (RandomCM by default: uniform random CM actions, the paper's "random
CM" reference) out once from each of ``n_tags`` held-out TAGs of a finished run (validation +
test scenes, drawn with ``SeedSequence([seed, 0])``), under each gripper *setting* (overrides of
:class:`~domains.hooks.sim.gripper.GripperConfig`; :data:`DEFAULT_SETTINGS` takes the guard away,
weakens the hold, and both). The recorded post-grasp states are restored as they are: a weaker
grip only acts from the first control step on. The same rollout seed runs every setting, so
the settings differ only in the gripper. Per setting: success, drop and out-of-workspace rates
with 95 % Clopper-Pearson intervals, and the mean NGOM (m).

A setting overrides the *run's* gripper (its ``config.json``'s ``gripper``, e.g. of ``gam run
--grip-force``; the default gripper for a run without one): the setting ``default`` ({}) is the
gripper the run's labels and agents used, and ``drops.json`` records the run's overrides
(``run_gripper``) and, under ``default_gripper``, that gripper's hold and guard.

Writes ``<run>/drops/drops.json``, ``drops.md`` and ``drops.png``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordance.atomic import write_json_atomic, write_text_atomic
from affordance.execution import ExecutorOptions, executor_for, imap
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.evaluation import binomial_interval
from domains.hooks.experiments.labels import (
    RolloutJob,
    RolloutTask,
    load_tags,
)
from domains.hooks.experiments.measurements import hook_column
from domains.hooks.rl.hook_training import gripper_items, gripper_json
from domains.hooks.sim.gripper import GripperConfig

__all__ = ["DEFAULT_SETTINGS", "GripperSetting", "format_drops", "study_drops"]

_NO_GUARD = {"max_force": 1e4, "max_torque": 1e3, "max_position_lag": 1.0, "max_rotation_lag": 10.0}


@dataclasses.dataclass(frozen=True)
class GripperSetting:
    """A named set of :class:`GripperConfig` overrides (``{}``: the run's gripper)."""

    name: str
    overrides: Mapping[str, Any]

    def config(self, base: Mapping[str, Any] | None = None) -> GripperConfig:
        """The gripper of this setting: ``base`` overrides (a run's ``gripper``; None: the
        default gripper) with this setting's on top."""
        unknown = sorted(set(self.overrides) - set(GripperConfig.model_fields))
        if unknown:
            raise InvalidConfigError(f"setting {self.name!r}: {unknown} are not GripperConfig fields")
        return GripperConfig(**{**dict(base or {}), **dict(self.overrides)})


def _friction(mu: float) -> tuple[float, float, float]:
    g = GripperConfig().pad_friction
    return (mu, g[1], g[2])


def _hold(grip: float, mu: float) -> GripperSetting:
    return GripperSetting(f"grip {grip:g} N, friction {mu:g}", {"grip_force": grip, "pad_friction": _friction(mu)})


DEFAULT_SETTINGS: tuple[GripperSetting, ...] = (
    GripperSetting("default", {}),
    GripperSetting("no guard", _NO_GUARD),
    _hold(10.0, 1.0), _hold(5.0, 1.0), _hold(20.0, 0.5), _hold(20.0, 0.3),
    _hold(10.0, 0.5), _hold(10.0, 0.3), _hold(20.0, 0.15), _hold(7.5, 0.3), _hold(20.0, 0.1), _hold(5.0, 0.3),
    GripperSetting("no guard, grip 5 N, friction 0.3", {**_NO_GUARD, "grip_force": 5.0, "pad_friction": _friction(0.3)}),
)
"""The default gripper (hold 2 x 20 N x 1.0 = 40 N); its motion guard off; weaker holds from
grip force, pad friction or both, down to 2 x 5 N x 0.3 = 3 N (eight times a C-hook's weight of
0.39 N); the weakest hold without the guard."""


def _rate(flags: np.ndarray, confidence: float = 0.95) -> dict[str, Any]:
    k, n = int(np.sum(flags >= 0.5)), int(flags.size)
    lo, hi = binomial_interval(k, n, confidence)
    return {"percent": 100.0 * k / n if n else None, "k": k, "n": n,
            "ci95": [None if lo is None else 100.0 * lo, None if hi is None else 100.0 * hi]}


def study_drops(run: str | Path, *, policy: str = "RandomCM", settings: Sequence[GripperSetting] = DEFAULT_SETTINGS,
                n_tags: int = 200, seed: int = 0, workers: int | ExecutorOptions = 1,
                progress: bool = True) -> dict[str, Any]:
    """Roll ``policy`` out once from ``n_tags`` held-out TAGs of run folder ``run`` under each
    gripper setting (module docstring); writes ``run/drops/`` and returns its JSON."""
    from domains.hooks.experiments.pipeline import RunFolder, agent_policy_path

    folder = Path(run)
    rf = RunFolder(folder)
    config = RunConfig.load(folder / "config.json")
    if policy == "SLM":
        raise InvalidConfigError("SLM lifts straight up and never moves sideways: study a CM policy")
    if not settings:
        raise InvalidConfigError("no gripper settings to study")
    base = dict(config.gripper)  # the run's gripper: every setting overrides it
    for s in settings:
        s.config(base)  # bad overrides fail before any rollout
    table = load_tags(folder / "tags")
    held = np.concatenate([table.rows_of("validation"), table.rows_of("test")])
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0]))
    rows = np.sort(rng.choice(held, size=min(n_tags, held.size), replace=False))
    job = RolloutJob(tags_path=str(folder / "tags"), task=config.task, policy=policy,
                     slm_lift_height=config.label.slm_lift_height, max_actions=config.label.max_actions,
                     n_rollouts=1, seed=int(np.random.SeedSequence([seed, 1]).generate_state(1)[0]),
                     agent_path=agent_policy_path(rf, config, policy))
    step = config.label.chunk_rows
    out: list[dict[str, Any]] = []
    for setting in settings:
        setting_job = dataclasses.replace(job, gripper=gripper_items({**base, **setting.overrides}))
        task = RolloutTask.of(setting_job)  # the env of this gripper, built once per worker
        items = [(setting_job, rows[i:i + step]) for i in range(0, rows.size, step)]
        Y = np.zeros((rows.size, 3))
        oow = np.zeros(rows.size)
        unstable = np.zeros(rows.size)
        pos = {int(r): i for i, r in enumerate(rows)}
        for _idx, (r, Yc, _s, flags) in imap(task, items, executor_for(workers), weight=lambda it: len(it[1]),
                                             progress=progress, desc=f"{policy}, {setting.name}", unit="rollout"):
            for a, row in enumerate(r):
                Y[pos[int(row)]] = Yc[a]
                oow[pos[int(row)]] = flags["out_of_workspace"][a]
                unstable[pos[int(row)]] = flags["unstable"][a]
        cfg = setting.config(base)
        out.append({"setting": setting.name, "hold_n": 2.0 * cfg.grip_force * cfg.pad_friction[0], "overrides": {k: v for k, v in cfg.model_dump(mode="json").items()
                                                           if k in setting.overrides},
                    "success": _rate(hook_column(Y, "success")), "drop": _rate(hook_column(Y, "drop")),
                    "out_of_workspace": _rate(oow), "unstable": _rate(unstable),
                    "ngom_m": float(np.mean(hook_column(Y, "ngom"))),
                    "outcomes": {m: hook_column(Y, m).tolist() for m in ("success", "drop", "ngom")}})
    g = GripperConfig(**base)
    result = {
        "run": folder.name, "task": config.task, "policy": policy, "seed": seed, "n_tags": int(rows.size),
        "rows": rows.tolist(), "rollout_seed": job.seed, "run_gripper": gripper_json(gripper_items(base)),
        "default_gripper": {"grip_force_n": g.grip_force, "pad_friction": list(g.pad_friction),
                            "hold_n": 2.0 * g.grip_force * g.pad_friction[0], "max_force_n": g.max_force,
                            "max_torque_nm": g.max_torque},
        "settings": out,
    }
    dest = folder / "drops"
    dest.mkdir(parents=True, exist_ok=True)
    write_json_atomic(dest / "drops.json", result)
    write_text_atomic(dest / "drops.md", format_drops(result))
    _plot(result, dest / "drops.png")
    return result


def format_drops(result: Mapping[str, Any]) -> str:
    """The study's table (markdown)."""

    def cell(r: Mapping[str, Any]) -> str:
        lo, hi = r["ci95"]
        return f"{r['percent']:.1f} [{lo:.1f}, {hi:.1f}]"

    g = result["default_gripper"]
    lines = [f"# Drops under gripper settings: {result['task']}, {result['policy']}", "",
             f"{result['n_tags']} held-out TAGs of `{result['run']}`, one rollout each (seed {result['seed']}); "
             f"default gripper: {g['grip_force_n']:g} N per finger, pad friction {g['pad_friction'][0]:g} "
             f"(hold about {g['hold_n']:g} N), motion guard at {g['max_force_n']:g} N / {g['max_torque_nm']:g} N m.",
             "", "| setting | hold (N) | success % [95 % CI] | dropped % [95 % CI] | out of workspace % | NGOM (m) |",
             "|---|---|---|---|---|---|"]
    for s in result["settings"]:
        lines.append(f"| {s['setting']} | {s['hold_n']:g} | {cell(s['success'])} | {cell(s['drop'])} | "
                     f"{s['out_of_workspace']['percent']:.1f} | {s['ngom_m']:.3f} |")
    return "\n".join(lines) + "\n"


def _plot(result: Mapping[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from domains.hooks.figures import save_figure

    names = [f"{s['setting']} (hold {s['hold_n']:g} N)" for s in result["settings"]]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key in zip(axes, ("drop", "success"), strict=True):
        vals = np.array([s[key]["percent"] for s in result["settings"]])
        lo = np.array([s[key]["ci95"][0] for s in result["settings"]])
        hi = np.array([s[key]["ci95"][1] for s in result["settings"]])
        ax.barh(range(len(names)), vals, xerr=[vals - lo, hi - vals], color="tab:red" if key == "drop" else "tab:blue",
                capsize=3)
        ax.set_yticks(range(len(names)), names if key == "drop" else [""] * len(names))
        ax.invert_yaxis()
        ax.set_xlabel(f"{key} % (95 % CI)")
    axes[0].axvspan(3.0, 10.0, color="0.85", zorder=0, label="the authors' range (3-10 %)")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{result['task']}, {result['policy']}: {result['n_tags']} held-out TAGs per setting")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
