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

A setting overrides the *run's* gripper (its ``config.json``'s ``hold`` with its ``gripper`` on
top, e.g. of ``gam run --hold firm --grip-force 10``): the setting ``default`` ({}) is the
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
from domains.hooks.experiments.results import Interval
from domains.hooks.rl.hook_training import gripper_items, gripper_json
from domains.hooks.sim.gripper import GripperConfig

__all__ = ["DEFAULT_SETTINGS", "DropsResults", "GripperSetting", "Rate", "SettingResult", "format_drops", "study_drops"]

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


@dataclasses.dataclass(frozen=True)
class Rate:
    """``k`` of ``n`` episodes, in % with its 95 % Clopper-Pearson interval (``drops.json``:
    ``{"percent", "k", "n", "ci95": [lo, hi]}``)."""

    percent: float | None
    k: int
    n: int
    ci95: Interval

    def to_json(self) -> dict[str, Any]:
        return {"percent": self.percent, "k": self.k, "n": self.n, "ci95": self.ci95.to_json()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Rate:
        return cls(percent=data["percent"], k=data["k"], n=data["n"], ci95=Interval.from_json(data["ci95"]))


def _rate(flags: np.ndarray, confidence: float = 0.95) -> Rate:
    k, n = int(np.sum(flags >= 0.5)), int(flags.size)
    lo, hi = binomial_interval(k, n, confidence)
    return Rate(percent=100.0 * k / n if n else None, k=k, n=n,
                ci95=Interval(None if lo is None else 100.0 * lo, None if hi is None else 100.0 * hi))


_RATES = ("success", "drop", "out_of_workspace", "unstable")


@dataclasses.dataclass(frozen=True)
class SettingResult:
    """One gripper setting's rollouts: its hold (2 x grip force x pad friction, N), the fields it
    overrides, the rates of success, drop, leaving the workspace and instability, the mean NGOM
    (m), and per TAG the outcomes by measurement name."""

    setting: str
    hold_n: float
    overrides: Mapping[str, Any]
    success: Rate
    drop: Rate
    out_of_workspace: Rate
    unstable: Rate
    ngom_m: float
    outcomes: Mapping[str, tuple[float, ...]]

    def to_json(self) -> dict[str, Any]:
        return {"setting": self.setting, "hold_n": self.hold_n, "overrides": dict(self.overrides),
                **{k: getattr(self, k).to_json() for k in _RATES}, "ngom_m": self.ngom_m,
                "outcomes": {m: list(v) for m, v in self.outcomes.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SettingResult:
        return cls(setting=data["setting"], hold_n=data["hold_n"], overrides=dict(data["overrides"]),
                   success=Rate.from_json(data["success"]), drop=Rate.from_json(data["drop"]),
                   out_of_workspace=Rate.from_json(data["out_of_workspace"]),
                   unstable=Rate.from_json(data["unstable"]), ngom_m=data["ngom_m"],
                   outcomes={m: tuple(v) for m, v in data["outcomes"].items()})


@dataclasses.dataclass(frozen=True)
class DropsResults:
    """``drops/drops.json``: the run, task, policy, seeds and TAG rows, the run's gripper
    overrides, the default gripper it layers on (``default_gripper``: grip force, pad friction,
    hold, motion guard) and per setting its :class:`SettingResult`."""

    run: str
    task: str
    policy: str
    seed: int
    n_tags: int
    rows: tuple[int, ...]
    rollout_seed: int
    run_gripper: Mapping[str, Any]
    default_gripper: Mapping[str, Any]
    settings: tuple[SettingResult, ...]

    def to_json(self) -> dict[str, Any]:
        return {"run": self.run, "task": self.task, "policy": self.policy, "seed": self.seed, "n_tags": self.n_tags,
                "rows": list(self.rows), "rollout_seed": self.rollout_seed, "run_gripper": dict(self.run_gripper),
                "default_gripper": dict(self.default_gripper), "settings": [s.to_json() for s in self.settings]}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> DropsResults:
        return cls(run=data["run"], task=data["task"], policy=data["policy"], seed=data["seed"],
                   n_tags=data["n_tags"], rows=tuple(data["rows"]), rollout_seed=data["rollout_seed"],
                   run_gripper=dict(data["run_gripper"]), default_gripper=dict(data["default_gripper"]),
                   settings=tuple(SettingResult.from_json(s) for s in data["settings"]))

    @classmethod
    def load(cls, path: str | Path) -> DropsResults:
        import json

        return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))


def study_drops(run: str | Path, *, policy: str = "RandomCM", settings: Sequence[GripperSetting] = DEFAULT_SETTINGS,
                n_tags: int = 200, seed: int = 0, workers: int | ExecutorOptions = 1,
                progress: bool = True) -> DropsResults:
    """Roll ``policy`` out once from ``n_tags`` held-out TAGs of run folder ``run`` under each
    gripper setting (module docstring); writes ``run/drops/`` and returns its record."""
    from domains.hooks.experiments.pipeline import RunFolder, agent_policy_path

    folder = Path(run)
    rf = RunFolder(folder)
    config = RunConfig.load(folder / "config.json")
    if policy == "SLM":
        raise InvalidConfigError("SLM lifts straight up and never moves sideways: study a CM policy")
    if not settings:
        raise InvalidConfigError("no gripper settings to study")
    base = dict(config.episode_gripper())  # the run's gripper (its hold and overrides): every setting overrides it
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
    out: list[SettingResult] = []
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
        out.append(SettingResult(
            setting=setting.name, hold_n=2.0 * cfg.grip_force * cfg.pad_friction[0],
            overrides={k: v for k, v in cfg.model_dump(mode="json").items() if k in setting.overrides},
            success=_rate(hook_column(Y, "success")), drop=_rate(hook_column(Y, "drop")),
            out_of_workspace=_rate(oow), unstable=_rate(unstable), ngom_m=float(np.mean(hook_column(Y, "ngom"))),
            outcomes={m: tuple(hook_column(Y, m).tolist()) for m in ("success", "drop", "ngom")}))
    g = GripperConfig(**base)
    result = DropsResults(
        run=folder.name, task=config.task, policy=policy, seed=seed, n_tags=int(rows.size), rows=tuple(rows.tolist()),
        rollout_seed=job.seed, run_gripper=gripper_json(gripper_items(base)),
        default_gripper={"grip_force_n": g.grip_force, "pad_friction": list(g.pad_friction),
                         "hold_n": 2.0 * g.grip_force * g.pad_friction[0], "max_force_n": g.max_force,
                         "max_torque_nm": g.max_torque},
        settings=tuple(out))
    dest = folder / "drops"
    dest.mkdir(parents=True, exist_ok=True)
    write_json_atomic(dest / "drops.json", result.to_json())
    write_text_atomic(dest / "drops.md", format_drops(result))
    _plot(result, dest / "drops.png")
    return result


def format_drops(result: DropsResults) -> str:
    """The study's table (markdown)."""

    def cell(r: Rate) -> str:
        if r.percent is None or r.ci95.lo is None or r.ci95.hi is None:
            return "-"
        return f"{r.percent:.1f} [{r.ci95.lo:.1f}, {r.ci95.hi:.1f}]"

    g = result.default_gripper
    lines = [f"# Drops under gripper settings: {result.task}, {result.policy}", "",
             f"{result.n_tags} held-out TAGs of `{result.run}`, one rollout each (seed {result.seed}); "
             f"default gripper: {g['grip_force_n']:g} N per finger, pad friction {g['pad_friction'][0]:g} "
             f"(hold about {g['hold_n']:g} N), motion guard at {g['max_force_n']:g} N / {g['max_torque_nm']:g} N m.",
             "", "| setting | hold (N) | success % [95 % CI] | dropped % [95 % CI] | out of workspace % | NGOM (m) |",
             "|---|---|---|---|---|---|"]
    for s in result.settings:
        oow = "-" if s.out_of_workspace.percent is None else f"{s.out_of_workspace.percent:.1f}"
        lines.append(f"| {s.setting} | {s.hold_n:g} | {cell(s.success)} | {cell(s.drop)} | {oow} | {s.ngom_m:.3f} |")
    return "\n".join(lines) + "\n"


def _plot(result: DropsResults, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from domains.hooks.figures import save_figure

    names = [f"{s.setting} (hold {s.hold_n:g} N)" for s in result.settings]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key in zip(axes, ("drop", "success"), strict=True):
        rates = [getattr(s, key) for s in result.settings]
        vals = np.array([r.percent for r in rates], dtype=float)
        lo = np.array([r.ci95.lo for r in rates], dtype=float)
        hi = np.array([r.ci95.hi for r in rates], dtype=float)
        ax.barh(range(len(names)), vals, xerr=[vals - lo, hi - vals], color="tab:red" if key == "drop" else "tab:blue",
                capsize=3)
        ax.set_yticks(range(len(names)), names if key == "drop" else [""] * len(names))
        ax.invert_yaxis()
        ax.set_xlabel(f"{key} % (95 % CI)")
    axes[0].axvspan(3.0, 10.0, color="0.85", zorder=0, label="the authors' range (3-10 %)")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{result.task}, {result.policy}: {result.n_tags} held-out TAGs per setting")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
