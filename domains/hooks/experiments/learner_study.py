"""The learner ablation (``gam study learner``): which double-DQN options learn the hook task in
a short budget (issue 24, item 1).

For a run folder with TAGs (``runs/NAME/tags``; ``gam collect`` or ``gam run``), a grid of
learner *variants* x training *seeds* is trained on the train scenes' TAGs, each cell in its
own resumable folder ``runs/NAME/learner/cells/<variant>-s<seed>/`` (the learner's
``checkpoint.npz``: a cell killed and restarted continues, a finished cell is not retrained,
and asking for more steps continues every cell). A variant is a named set of
:class:`~domains.hooks.rl.dqn.DQNConfig` overrides (:data:`VARIANTS`: ``default`` is what ``gam
run`` trains, the run's ``train`` section; ``n3`` three-step returns; ``lr5e-4`` a learning rate
of 5e-4; ``upd2`` two updates per environment step; ``soft`` a Polyak target, tau = 0.005 every
update; ...) or an explicit list ``field=value+field=value`` (e.g. ``n_step=2+tau=0.01``). Every
cell starts from the run's own agent configuration (its ``train.dqn``, observation, gripper and
``max_actions``; a folder without ``config.json`` uses :class:`RunConfig`'s defaults for its
task) with the study's ``steps``, ``eval_interval`` and ``eval_episodes``, then the variant's
overrides on top. The evaluations do not change the training (they read no training
generator), so the ``default`` cell of a seed trains the same network as ``gam run``'s agent of
that seed and step count.

Two measures of each cell, both on the *validation* scenes (the test scenes are never read, so
a default chosen from this study stays honest on the test TAGs):

* **the curve**: the learner's greedy evaluations every ``eval_interval`` steps and at the end,
  ``eval_episodes`` episodes from the same validation starts every time (``curve.csv``);
* **the final validation success**: the final greedy policy rolled out once from *every*
  validation TAG (or ``validation_tags`` of them, drawn with ``SeedSequence([seed, 7])``), cached
  in the cell's ``validation.npz`` (keyed by the policy file and the rows).

Per variant: the pooled final validation success over its seeds (seeds x TAGs episodes) with a
Clopper-Pearson interval, each seed's rate, and the difference from the ``reference`` variant
*paired by TAG* (per TAG the mean over seeds of this variant's success minus the reference's),
with an interval from resampling whole validation scenes. The curve's mean over seeds and its
band (the range over seeds) are drawn per variant. The reference policies (``baselines``: SLM
once, RandomCM ``baseline_rollouts`` times per TAG, and the run's best constant sequence FixedCM
once, by default where the run has searched it) are scored on the same validation TAGs, with the
same paired difference, cached in ``learner/baselines/<name>.npz``.

Output ``runs/NAME/learner/``: ``results.json`` (:class:`LearnerStudyResult`, read back by
:func:`load_learner_study`), ``table.md`` and ``curves.png`` (success against steps, mean and
band over seeds, beside the final validation success with its interval).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar

import numpy as np
from pydantic import Field, field_validator, model_validator

from domains.hooks.config import FrozenConfig
from domains.hooks.errors import InvalidConfigError

if TYPE_CHECKING:
    from domains.hooks.experiments.config import RunConfig

__all__ = ["BASELINES", "VARIANTS", "BaselineResult", "CellResult", "LearnerGrid", "LearnerStudyResult", "VariantResult",
           "format_learner_study", "load_learner_study", "study_learner", "variant_overrides"]

RESULT_FORMAT = "gam-learner-study"
VALIDATION_FORMAT = "gam-learner-study-validation"

VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "n3": {"n_step": 3},
    "n2": {"n_step": 2},
    "lr5e-4": {"learning_rate": 5e-4},
    "lr3e-4": {"learning_rate": 3e-4},
    "upd2": {"updates_per_step": 2.0},
    "soft": {"tau": 0.005, "target_update_interval": 1},
    "n3-lr5e-4": {"n_step": 3, "learning_rate": 5e-4},
    "n3-soft": {"n_step": 3, "tau": 0.005, "target_update_interval": 1},
    "hold": {"explore_hold": 1.0},  # temporally extended exploration: an exploratory action held to the end
    "n3-hold": {"n_step": 3, "explore_hold": 1.0},
    "step": {"observation": "egocentric-step"},  # the observation also tells the fraction of actions taken
    "n3-step": {"n_step": 3, "observation": "egocentric-step"},
    "h64": {"hidden_sizes": [64, 64]},  # a smaller Q network: fewer ways to fit the starts' noise
    "scenes0.25": {"train_scenes": 0.25},  # a quarter of the train scenes: does the count of distinct starts matter?
    "scenes0.5": {"train_scenes": 0.5},
    "paper": {},  # the paper's hyperparameters, its 5e4-step epsilon schedule included (variant_overrides)
}
"""Named learner variants: :class:`~domains.hooks.rl.dqn.DQNConfig` overrides on top of the
run's agent configuration (``default``: none, what ``gam run`` trains), and optionally
``observation``, the agents' observation in place of the run's (a registered name,
:data:`~domains.hooks.rl.observations.OBSERVATIONS`), and ``train_scenes``, the fraction of the
run's train scenes whose TAGs the cell trains from (a seeded subset per training seed,
:func:`~domains.hooks.rl.hook_training.scene_subset`; absent: every train scene)."""

BASELINES = ("SLM", "RandomCM", "FixedCM")
"""The reference policies the study can score beside the variants, on the same validation TAGs
(``FixedCM``: the run's best constant sequence of its first training seed,
``agents/FixedCM-s<seed>/policy.npz``, which ``gam run`` searches on the train TAGs)."""

_STUDY_FIELDS = frozenset({"total_steps", "seed", "n_envs", "eval_interval", "eval_episodes", "eval_seed",
                           "checkpoint_interval", "torch_threads"})
"""DQNConfig fields the study sets itself (a variant may not)."""

_NAME = re.compile(r"^[A-Za-z0-9_.=+-]+$")


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def variant_overrides(name: str) -> dict[str, Any]:
    """The DQNConfig overrides of variant ``name``: a registered name (:data:`VARIANTS`) or
    ``field=value[+field=value...]`` (values as JSON: ``n_step=3+learning_rate=5e-4``), where
    ``observation=NAME`` replaces the run's observation and ``train_scenes=F`` trains from a
    fraction F in (0, 1] of the train scenes; a field that is not a DQNConfig field, one the
    study sets itself (steps, seed, evaluation), an unknown observation or a fraction outside
    (0, 1] raises :class:`InvalidConfigError`."""
    from domains.hooks.rl.dqn import PAPER_HYPERPARAMETERS, DQNConfig
    from domains.hooks.rl.hook_training import train_scenes_fraction
    from domains.hooks.rl.observations import OBSERVATIONS

    if name == "paper":
        return {k: list(v) if isinstance(v, tuple) else v for k, v in PAPER_HYPERPARAMETERS.items()}
    if name in VARIANTS:
        return dict(VARIANTS[name])
    if not _NAME.match(name) or "=" not in name:
        raise InvalidConfigError(f"unknown learner variant {name!r}: expected one of {', '.join(VARIANTS)} or "
                                 "field=value[+field=value] (e.g. n_step=3+learning_rate=5e-4)")
    out: dict[str, Any] = {}
    for part in name.split("+"):
        key, sep, value = part.partition("=")
        if not sep or not key or not value:
            raise InvalidConfigError(f"learner variant {name!r}: {part!r} is not field=value")
        if key == "observation":
            if value not in OBSERVATIONS:
                raise InvalidConfigError(f"learner variant {name!r}: observation {value!r} is not one of "
                                         f"{', '.join(OBSERVATIONS)}")
            out[key] = value
            continue
        if key == "train_scenes":
            try:
                out[key] = train_scenes_fraction(_parse_value(value))
            except InvalidConfigError as err:
                raise InvalidConfigError(f"learner variant {name!r}: {err}") from None
            continue
        if key not in DQNConfig.model_fields:
            raise InvalidConfigError(f"learner variant {name!r}: {key!r} is not a DQNConfig field, observation "
                                     "or train_scenes")
        if key in _STUDY_FIELDS:
            raise InvalidConfigError(f"learner variant {name!r}: {key!r} is set by the study itself")
        out[key] = _parse_value(value)
    return out


Seed = Annotated[int, Field(ge=0)]
Count = Annotated[int, Field(ge=1)]


class LearnerGrid(FrozenConfig):
    """What :func:`study_learner` trains and how it scores it: variants x seeds, steps, the
    curve's evaluations, the final validation TAGs (``gam study learner``'s flags:
    :class:`~domains.hooks.experiments.studies.LearnerStudyConfig` is this grid)."""

    variants: tuple[str, ...] = Field(default=("default", "n3", "lr5e-4", "upd2", "soft"), min_length=1,
                                      description="learner variants (registered names or field=value+field=value; "
                                                  "observation=NAME and train_scenes=F as well as DQNConfig fields)")
    seeds: tuple[Seed, ...] = Field(default=(0, 1, 2), min_length=1, description="training seeds of every variant")
    steps: Count = Field(default=10_000, description="environment steps per cell")
    eval_interval: Count = Field(default=2_000, description="steps between the curve's greedy evaluations")
    eval_episodes: Count = Field(default=50, description="validation episodes per curve evaluation")
    validation_tags: Count | None = Field(default=None, description="validation TAGs of the final evaluation "
                                          "(None: every one)")
    train_tags: Count | None = Field(default=None, description="also score every final policy and reference on "
                                     "this many train TAGs, the starts the cells trained from (None: not scored); "
                                     "train minus validation is the generalization gap")
    actions: str = Field(default="CM", description="the agents' action space (CM or HM)")
    reference: str = Field(default="default", description="the variant the others are compared with")
    baselines: tuple[str, ...] | None = Field(default=None, description="reference policies scored on the same "
                                              "validation TAGs, among SLM, RandomCM, FixedCM (default: SLM, "
                                              "RandomCM, and FixedCM where the run has searched it)")
    baseline_rollouts: Count = Field(default=3, description="rollouts per validation TAG of RandomCM (SLM, FixedCM: one)")
    seed: Seed = Field(default=0, description="seed of the validation TAG draw and the scene bootstrap")

    @field_validator("variants")
    @classmethod
    def _known(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if len(set(v)) != len(v):
            raise ValueError(f"variants must be distinct, got {list(v)}")
        for name in v:
            try:
                variant_overrides(name)
            except InvalidConfigError as err:
                raise ValueError(str(err)) from None
        return v

    @field_validator("baselines")
    @classmethod
    def _baselines(cls, v: tuple[str, ...] | None) -> tuple[str, ...] | None:
        if v is not None and (any(b not in BASELINES for b in v) or len(set(v)) != len(v)):
            raise ValueError(f"baselines are distinct names among {', '.join(BASELINES)}, got {list(v)}")
        return v

    @field_validator("actions")
    @classmethod
    def _actions(cls, v: str) -> str:
        if v.upper() not in ("CM", "HM"):
            raise ValueError(f"actions are CM or HM, got {v!r}")
        return v.upper()

    @model_validator(mode="after")
    def _reference_in(self) -> LearnerGrid:
        if self.reference not in self.variants:
            raise ValueError(f"reference {self.reference!r} is not one of the variants {list(self.variants)}")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct, got {list(self.seeds)}")
        return self


# -- the typed record ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class CellResult:
    """One (variant, seed) cell: its curve rows ``(step, success, return)``, the final
    validation episodes and successes, its training seconds (all calls summed) and folder
    (relative to the run folder)."""

    variant: str
    seed: int
    folder: str
    steps: int
    seconds: float
    curve: tuple[tuple[float, float | None, float], ...]
    validation_episodes: int
    validation_successes: int
    validation_drops: int
    train_episodes: int = 0  # the final policy once from each of the study's train TAGs (0: not scored)
    train_successes: int = 0

    @property
    def validation_success(self) -> float:
        return self.validation_successes / self.validation_episodes


@dataclasses.dataclass(frozen=True)
class VariantResult:
    """A variant over its seeds: its overrides, the pooled final validation success (%) with its
    interval, the paired difference from the reference (points, None for the reference itself);
    with ``train_tags``, the same on the train TAGs (``train_*``, None without them)."""

    name: str
    overrides: Mapping[str, Any]
    cells: tuple[CellResult, ...]
    success_pct: float
    success_ci: tuple[float, float]
    dropped_pct: float
    difference: float | None
    difference_ci: tuple[float, float] | None
    train_success_pct: float | None = None
    train_success_ci: tuple[float, float] | None = None
    train_difference: float | None = None
    train_difference_ci: tuple[float, float] | None = None

    def curve_band(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(steps, mean, low, high) of the curve's success over the seeds, at the steps every
        seed evaluated (band: the range over seeds)."""
        common = sorted(set.intersection(*[{s for s, v, _ in c.curve if v is not None} for c in self.cells]))
        vals = np.array([[dict((s, v) for s, v, _ in c.curve)[t] for t in common] for c in self.cells], float)
        return np.asarray(common, float), vals.mean(axis=0), vals.min(axis=0), vals.max(axis=0)


@dataclasses.dataclass(frozen=True)
class BaselineResult:
    """A reference policy on the validation TAGs: its episodes (TAGs x rollouts), success (%)
    with its interval, drops, and its difference from the reference variant paired by TAG; with
    ``train_tags``, its success and difference on the train TAGs (``train_*``, None without them)."""

    name: str
    rollouts: int
    episodes: int
    successes: int
    success_pct: float
    success_ci: tuple[float, float]
    dropped_pct: float
    difference: float
    difference_ci: tuple[float, float]
    train_success_pct: float | None = None
    train_success_ci: tuple[float, float] | None = None
    train_difference: float | None = None
    train_difference_ci: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class LearnerStudyResult:
    """The study (module docstring): the run, task and action space, the study's configuration,
    the base agent configuration every variant starts from, the validation TAG count, one
    :class:`VariantResult` per variant, one :class:`BaselineResult` per reference policy, and
    the train TAGs scored (``train_tags``, 0: none) with their scenes."""

    run: str
    task: str
    actions: str
    config: Mapping[str, Any]
    base_dqn: Mapping[str, Any]
    validation_tags: int
    validation_scenes: int
    variants: tuple[VariantResult, ...]
    baselines: tuple[BaselineResult, ...] = ()
    train_tags: int = 0
    train_scenes: int = 0

    def variant(self, name: str) -> VariantResult:
        for v in self.variants:
            if v.name == name:
                return v
        raise InvalidConfigError(f"the learner study has no variant {name!r}; it has "
                                 f"{', '.join(v.name for v in self.variants)}")

    def to_json(self) -> dict[str, Any]:
        return {"format": RESULT_FORMAT, "format_version": 1, **dataclasses.asdict(self)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LearnerStudyResult:
        if data.get("format") != RESULT_FORMAT:
            raise InvalidConfigError(f"not a learner study result (format {data.get('format')!r})")

        def cell(c: Mapping[str, Any]) -> CellResult:
            return CellResult(**{**c, "curve": tuple((float(s), None if v is None else float(v), float(r))
                                                     for s, v, r in c["curve"])})

        def pair(x: Any) -> tuple[float, float] | None:
            return None if x is None else (float(x[0]), float(x[1]))

        def intervals(r: Mapping[str, Any]) -> dict[str, Any]:
            return {k: pair(r.get(k)) for k in ("success_ci", "difference_ci", "train_success_ci",
                                                 "train_difference_ci") if k in r}

        def variant(v: Mapping[str, Any]) -> VariantResult:
            return VariantResult(**{**v, "cells": tuple(cell(c) for c in v["cells"]), **intervals(v)})

        def baseline(b: Mapping[str, Any]) -> BaselineResult:
            return BaselineResult(**{**b, **intervals(b)})

        fields = {f.name for f in dataclasses.fields(cls)}
        return cls(**{**{k: v for k, v in data.items() if k in fields},
                      "variants": tuple(variant(v) for v in data["variants"]),
                      "baselines": tuple(baseline(b) for b in data.get("baselines", ()))})


def load_learner_study(path: str | Path) -> LearnerStudyResult:
    """The :class:`LearnerStudyResult` of a ``learner/results.json`` (or its run folder)."""
    p = Path(path)
    if p.is_dir():
        p = p / "learner" / "results.json"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise InvalidConfigError(f"cannot read the learner study {str(p)!r}: {err}") from None
    return LearnerStudyResult.from_json(data)


# -- training one cell (a WorkerTask: cells train side by side with --workers) ------------------
@dataclasses.dataclass(frozen=True)
class LearnerCellTask:
    """Trains (or resumes, or finds finished) one cell: item ``(config_json, folder, observation,
    train_scenes)`` (the last None: every train scene); returns the cell's training seconds of
    this call (0.0 when it was finished already)."""

    run_dir: str
    task: str
    actions: str
    max_actions: int
    gripper: tuple[tuple[str, Any], ...] = ()
    item_timeout: ClassVar[float | None] = None  # a cell trains for many minutes: no executor limit

    def setup(self) -> None:
        return None

    def run(self, state: None, item: tuple[str, str, str, float | None]) -> float:
        from affordance.atomic import write_json_atomic
        from domains.hooks.rl.dqn import DQNConfig
        from domains.hooks.rl.hook_training import agent_mismatches, train_hook_agent

        config_json, out, observation, scenes = item
        config = DQNConfig.model_validate_json(config_json)
        folder = Path(out)
        grip = dict(self.gripper)
        if (folder / "curve.csv").exists() and not agent_mismatches(
                folder, self.task, self.actions, config, max_actions=self.max_actions,
                observation=observation, gripper=grip, train_scenes=scenes):
            return 0.0
        result = train_hook_agent(self.run_dir, self.task, self.actions, config, max_actions=self.max_actions,
                                  observation=observation, out=folder, progress=False, gripper=grip,
                                  train_scenes=scenes)
        info_path = folder / "cell.json"
        before: dict[str, Any] = (json.loads(info_path.read_text()) if info_path.exists()
                                  else {"seconds": 0.0, "calls": []})
        calls = [*before["calls"], {"from": result.resumed_from, "to": result.steps, "seconds": result.seconds,
                                    "learner_s": result.timing.get("learner"), "env_s": result.timing.get("env_wait")}]
        write_json_atomic(info_path, {"seconds": float(before["seconds"]) + result.seconds, "calls": calls})
        return result.seconds


def _cell_name(variant: str, seed: int) -> str:
    return f"{variant}-s{int(seed)}"


def _cached_outcomes(path: Path, job: Any, rows: np.ndarray, workers: Any, progress: bool) -> np.ndarray:
    """(len(rows), 3) [success, drop, ngom], the mean over ``job``'s rollouts from each of
    ``rows``, cached in the file ``path`` (keyed by the job, its policy file and the rows)."""
    from affordance.archive import read_archive, write_archive
    from affordance.errors import DatasetError
    from domains.hooks.experiments.labels import run_rollouts

    h = hashlib.sha256(Path(job.agent_path).read_bytes() if job.agent_path is not None else b"")
    h.update(np.asarray(rows, np.int64).tobytes())
    h.update(json.dumps(dataclasses.asdict(job), sort_keys=True, default=str).encode())
    key = h.hexdigest()
    if path.exists():
        try:
            manifest, arrays = read_archive(path, expected_format=VALIDATION_FORMAT, supported_versions=(1,))
            if manifest.get("key") == key and arrays["outcomes"].shape == (rows.size, 3):
                return np.asarray(arrays["outcomes"], np.float64)
        except DatasetError:
            pass  # damaged: roll out again
    out = np.zeros((rows.size, 3))
    pos = {int(r): i for i, r in enumerate(rows)}

    def keep(_: int, result: Any) -> None:
        r, Y, _std, _flags = result
        for j, row in enumerate(r):
            out[pos[int(row)]] = Y[j]

    run_rollouts([(job, rows[i:i + 32]) for i in range(0, rows.size, 32)], keep, workers=workers,
                 progress=progress, desc=f"validation {path.parent.name}/{path.stem}")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_archive(path, {"format": VALIDATION_FORMAT, "format_version": 1, "key": key},
                  {"rows": np.asarray(rows, np.int64), "outcomes": out})
    return out


def _reference_policies(folder: Path, settings: RunConfig,
                        names: tuple[str, ...] | None) -> list[tuple[str, str | None]]:
    """``(name, policy file or None)`` of each reference policy the study scores: ``names``, or by
    default SLM, RandomCM and FixedCM when the run has its first training seed's sequence. FixedCM
    asked for in a run without that sequence raises :class:`InvalidConfigError`."""
    from domains.hooks.rl.fixed_sequence import fixed_sequence_dir

    fixed = fixed_sequence_dir(folder, settings.agent_seeds[0]) / "policy.npz"
    if names is None:
        names = BASELINES if fixed.is_file() else tuple(b for b in BASELINES if b != "FixedCM")
    elif "FixedCM" in names and not fixed.is_file():
        raise InvalidConfigError(
            f"baseline FixedCM: the run has no searched sequence of its first training seed ({fixed} is missing; "
            "`gam run --stages collect,train` with FixedCM in train.agents searches it)")
    return [(n, str(fixed) if n == "FixedCM" else None) for n in names]


def study_learner(run: str | Path, config: LearnerGrid | None = None, *, workers: Any = 1,
                  progress: bool = True, confidence: float = 0.95) -> LearnerStudyResult:
    """Train every (variant, seed) cell of ``config`` on run folder ``run``'s train TAGs (each
    resumable), evaluate each final policy on the validation TAGs, write ``run/learner/``
    (module docstring) and return the :class:`LearnerStudyResult`."""
    from affordance.atomic import write_json_atomic, write_text_atomic
    from affordance.execution import executor_for, imap
    from domains.hooks.experiments.agents_study import run_settings
    from domains.hooks.experiments.evaluation import binomial_interval, paired_scene_bootstrap
    from domains.hooks.experiments.labels import RolloutJob, load_tags
    from domains.hooks.experiments.measurements import MEASUREMENT_INDEX
    from domains.hooks.rl.dqn import DQNConfig
    from domains.hooks.rl.learning_curve import read_curve

    c = config or LearnerGrid()
    folder = Path(run)
    table = load_tags(folder / "tags")
    settings, _ = run_settings(folder, table.task)
    if table.rows_of("train").size == 0:
        raise InvalidConfigError(f"{folder}/tags has no train TAGs")
    val = table.rows_of("validation")
    if val.size == 0:
        raise InvalidConfigError(f"{folder}/tags has no validation TAGs")
    if c.validation_tags is not None and c.validation_tags < val.size:
        rng = np.random.default_rng(np.random.SeedSequence([c.seed, 7]))
        val = np.sort(rng.choice(val, size=c.validation_tags, replace=False))
    train = np.zeros(0, np.int64)  # the train TAGs scored beside the validation ones (train_tags)
    if c.train_tags is not None:
        train = table.rows_of("train")
        if c.train_tags < train.size:
            rng = np.random.default_rng(np.random.SeedSequence([c.seed, 11]))
            train = np.sort(rng.choice(train, size=c.train_tags, replace=False))
    base = {**settings.train.dqn_config(0).model_dump(), "total_steps": c.steps, "n_envs": 1,
            "eval_interval": c.eval_interval, "eval_episodes": c.eval_episodes,
            "checkpoint_interval": 1_000}  # fixed: a cell continued to more steps keeps its configuration
    base_dqn = DQNConfig(**base).model_dump(mode="json")
    dest = folder / "learner"
    cells: list[tuple[str, int, DQNConfig, Path, str, float | None]] = []  # ..., observation, train_scenes
    for seed in c.seeds:  # seed-major: a budget cut short still has every variant at the first seeds
        for name in c.variants:
            overrides = variant_overrides(name)
            observation = str(overrides.pop("observation", settings.train.observation))
            fraction = overrides.pop("train_scenes", None)
            try:
                dqn = DQNConfig(**{**base, **overrides, "seed": seed})
            except InvalidConfigError as err:
                raise InvalidConfigError(f"learner variant {name!r}: {err}") from None
            cells.append((name, seed, dqn, dest / "cells" / _cell_name(name, seed), observation, fraction))
    task = LearnerCellTask(str(folder), table.task, c.actions, settings.label.max_actions, settings.gripper_items())
    items = [(dqn.model_dump_json(), str(path), obs, frac) for _, _, dqn, path, obs, frac in cells]
    for _ in imap(task, items, executor_for(workers), weight=lambda _it: float(c.steps), progress=progress,
                  desc="learner cells", unit="cell"):
        pass
    outcomes: dict[tuple[str, int], np.ndarray] = {}
    train_outcomes: dict[tuple[str, int], np.ndarray] = {}
    results: dict[tuple[str, int], CellResult] = {}
    for name, seed, dqn, path, _obs, _scenes in cells:
        job = RolloutJob(tags_path=str(table.path), task=table.task, policy=c.actions,
                         slm_lift_height=settings.label.slm_lift_height, max_actions=settings.label.max_actions,
                         n_rollouts=1, seed=c.seed, agent_path=str(path / "policy.npz"),
                         gripper=settings.gripper_items())
        Y = _cached_outcomes(path / "validation.npz", job, val, workers, progress)
        outcomes[(name, seed)] = Y
        train_success = 0
        if train.size:
            T = _cached_outcomes(path / "train.npz", job, train, workers, progress)
            train_outcomes[(name, seed)] = T
            train_success = round(float(T[:, MEASUREMENT_INDEX["success"]].sum()))
        rows = read_curve(path / "curve.csv")
        info_path = path / "cell.json"
        seconds = float(json.loads(info_path.read_text())["seconds"]) if info_path.exists() else 0.0
        success = Y[:, MEASUREMENT_INDEX["success"]]
        drop = Y[:, MEASUREMENT_INDEX["drop"]]
        results[(name, seed)] = CellResult(
            variant=name, seed=seed, folder=str(path.relative_to(folder)), steps=int(dqn.total_steps),
            seconds=seconds, curve=tuple((r["step"], r.get("success"), r["return"]) for r in rows),
            validation_episodes=int(val.size), validation_successes=round(float(success.sum())),
            validation_drops=round(float(drop.sum())), train_episodes=int(train.size), train_successes=train_success)
    scenes = table.scene_ids[val]
    train_scenes = table.scene_ids[train]

    def per_tag(name: str, of: dict[tuple[str, int], np.ndarray] = outcomes) -> np.ndarray:
        """The mean success over the variant's seeds, per validation TAG (per train TAG with
        ``of=train_outcomes``)."""
        return np.mean([of[(name, s)][:, MEASUREMENT_INDEX["success"]] for s in c.seeds], axis=0)

    def on_train(k: int, n: int, d: np.ndarray | None) -> dict[str, Any]:
        """The ``train_*`` fields of a result: k successes of n train episodes, and the paired
        difference ``d`` per train TAG (None for the reference itself)."""
        if not train.size:
            return {}
        lo, hi = binomial_interval(k, n, confidence)
        out: dict[str, Any] = {"train_success_pct": 100.0 * k / n,
                               "train_success_ci": (100.0 * (lo or 0.0), 100.0 * (hi or 0.0))}
        if d is not None:
            b = paired_scene_bootstrap(train_scenes, d, confidence, seed=c.seed)
            out |= {"train_difference": 100.0 * float(d.mean()), "train_difference_ci": (float(b[0]), float(b[1]))}
        return out

    ref = per_tag(c.reference)
    train_ref = per_tag(c.reference, train_outcomes) if train.size else None
    variants = []
    for name in c.variants:
        mine = tuple(results[(name, s)] for s in c.seeds)
        k = sum(x.validation_successes for x in mine)
        n = sum(x.validation_episodes for x in mine)
        lo, hi = binomial_interval(k, n, confidence)
        diff: float | None = None
        diff_ci: tuple[float, float] | None = None
        if name != c.reference:
            d = per_tag(name) - ref
            diff = 100.0 * float(d.mean())
            b = paired_scene_bootstrap(scenes, d, confidence, seed=c.seed)
            diff_ci = (float(b[0]), float(b[1]))
        train_d = (per_tag(name, train_outcomes) - train_ref
                   if train_ref is not None and name != c.reference else None)
        variants.append(VariantResult(
            name=name, overrides=variant_overrides(name), cells=mine, success_pct=100.0 * k / n,
            success_ci=(100.0 * (lo or 0.0), 100.0 * (hi or 0.0)),
            dropped_pct=100.0 * sum(x.validation_drops for x in mine) / n, difference=diff, difference_ci=diff_ci,
            **on_train(sum(x.train_successes for x in mine), sum(x.train_episodes for x in mine), train_d)))
    baselines = []
    for name, agent_path in _reference_policies(folder, settings, c.baselines):
        reps = c.baseline_rollouts if name == "RandomCM" else 1  # SLM and FixedCM are deterministic
        job = RolloutJob(tags_path=str(table.path), task=table.task, policy=name,
                         slm_lift_height=settings.label.slm_lift_height, max_actions=settings.label.max_actions,
                         n_rollouts=reps, seed=c.seed, agent_path=agent_path, gripper=settings.gripper_items())
        Y = _cached_outcomes(dest / "baselines" / f"{name}.npz", job, val, workers, progress)
        k = round(float(Y[:, MEASUREMENT_INDEX["success"]].sum()) * reps)
        n = int(val.size) * reps
        lo, hi = binomial_interval(k, n, confidence)
        d = Y[:, MEASUREMENT_INDEX["success"]] - ref
        b = paired_scene_bootstrap(scenes, d, confidence, seed=c.seed)
        extra: dict[str, Any] = {}
        if train_ref is not None:
            T = _cached_outcomes(dest / "baselines" / f"{name}-train.npz", job, train, workers, progress)
            ts = T[:, MEASUREMENT_INDEX["success"]]
            extra = on_train(round(float(ts.sum()) * reps), int(train.size) * reps, ts - train_ref)
        baselines.append(BaselineResult(
            name=name, rollouts=reps, episodes=n, successes=k, success_pct=100.0 * k / n,
            success_ci=(100.0 * (lo or 0.0), 100.0 * (hi or 0.0)),
            dropped_pct=100.0 * float(Y[:, MEASUREMENT_INDEX["drop"]].mean()), difference=100.0 * float(d.mean()),
            difference_ci=(float(b[0]), float(b[1])), **extra))
    result = LearnerStudyResult(run=folder.name, task=table.task, actions=c.actions, config=c.model_dump(mode="json"),
                                base_dqn=base_dqn, validation_tags=int(val.size),
                                validation_scenes=int(np.unique(scenes).size), variants=tuple(variants),
                                baselines=tuple(baselines), train_tags=int(train.size),
                                train_scenes=int(np.unique(train_scenes).size))
    dest.mkdir(parents=True, exist_ok=True)
    write_json_atomic(dest / "results.json", result.to_json())
    write_text_atomic(dest / "table.md", format_learner_study(result))
    plot_learner_study(result, dest / "curves.png")
    return result


def _overrides_text(overrides: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in overrides.items()) or "(the run's agents)"


def format_learner_study(result: LearnerStudyResult) -> str:
    """The study's table (markdown)."""
    c = result.config
    ref = c["reference"]
    lines = [f"# Learner variants: {result.task}, {result.actions} agents", "",
             f"Run `{result.run}`; {len(c['seeds'])} seed(s) ({', '.join(map(str, c['seeds']))}) x "
             f"{len(result.variants)} variant(s), {c['steps']} environment steps each. Curve: greedy success on "
             f"{c['eval_episodes']} validation episodes every {c['eval_interval']} steps and at the end. "
             f"Final: the final policy once from each of {result.validation_tags} validation TAGs "
             f"({result.validation_scenes} scenes), pooled over seeds; the difference from `{ref}` is paired by "
             "TAG, its interval from resampling validation scenes (95 %).", "",
             "| variant | overrides | curve, last: mean success | final validation success % [95 % CI] | per seed % "
             f"| minus `{ref}` (points) [95 % CI] | dropped % | train min / cell |",
             "|---|---|---|---|---|---|---|---|"]
    for v in result.variants:
        last = [x.curve[-1][1] for x in v.cells if x.curve and x.curve[-1][1] is not None]
        diff = ("—" if v.difference is None or v.difference_ci is None
                else f"{v.difference:+.1f} [{v.difference_ci[0]:+.1f}, {v.difference_ci[1]:+.1f}]")
        minutes = np.mean([x.seconds for x in v.cells]) / 60.0
        lines.append(f"| {v.name} | {_overrides_text(v.overrides)} | "
                     f"{np.mean(last) if last else float('nan'):.2f} | "
                     f"{v.success_pct:.1f} [{v.success_ci[0]:.1f}, {v.success_ci[1]:.1f}] | "
                     f"{', '.join(f'{100 * x.validation_success:.1f}' for x in v.cells)} | {diff} | "
                     f"{v.dropped_pct:.1f} | {minutes:.1f} |")
    for b in result.baselines:
        lines.append(f"| {b.name} (reference policy, {b.rollouts} rollout(s) per TAG) | — | — | "
                     f"{b.success_pct:.1f} [{b.success_ci[0]:.1f}, {b.success_ci[1]:.1f}] | — | "
                     f"{b.difference:+.1f} [{b.difference_ci[0]:+.1f}, {b.difference_ci[1]:+.1f}] | "
                     f"{b.dropped_pct:.1f} | — |")
    if result.train_tags:
        lines += ["", f"On {result.train_tags} train TAGs ({result.train_scenes} scenes), the starts the cells trained "
                  "from: the same final policies and references once from each (RandomCM as above), the difference "
                  f"from `{ref}` paired by TAG with its interval from resampling train scenes. Train minus "
                  "validation success is the generalization gap."
                  + (" A variant with `train_scenes` trained from part of these scenes only, so its train figure "
                     "mixes starts it saw and starts it did not." if any("train_scenes" in v.overrides
                                                                         for v in result.variants) else ""), "",
                  "| policy | train success % [95 % CI] | validation success % | train minus validation (points) "
                  f"| minus `{ref}` on train TAGs (points) [95 % CI] |", "|---|---|---|---|---|"]
        rows: list[VariantResult | BaselineResult] = [*result.variants, *result.baselines]
        for r in rows:
            if r.train_success_pct is None or r.train_success_ci is None:
                continue
            d_txt = ("—" if r.train_difference is None or r.train_difference_ci is None else
                     f"{r.train_difference:+.1f} [{r.train_difference_ci[0]:+.1f}, {r.train_difference_ci[1]:+.1f}]")
            lines.append(f"| {r.name} | {r.train_success_pct:.1f} [{r.train_success_ci[0]:.1f}, "
                         f"{r.train_success_ci[1]:.1f}] | {r.success_pct:.1f} | "
                         f"{r.train_success_pct - r.success_pct:+.1f} | {d_txt} |")
    lines += ["", "Base configuration of every variant (the run's agents, with the study's steps and evaluations):",
              "", "```json", json.dumps(result.base_dqn, sort_keys=True), "```"]
    return "\n".join(lines) + "\n"


def plot_learner_study(result: LearnerStudyResult, path: Path) -> Path:
    """``curves.png``: success against steps per variant (mean over seeds, band: their range),
    and the final validation success with its interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from domains.hooks.figures import save_figure

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [2, 1]})
    colours = plt.get_cmap("tab10")
    for i, v in enumerate(result.variants):
        steps, mean, lo, hi = v.curve_band()
        ax.plot(steps, mean, marker="o", ms=3, color=colours(i % 10), label=v.name)
        if len(v.cells) > 1:
            ax.fill_between(steps, lo, hi, color=colours(i % 10), alpha=0.15)
    for j, b in enumerate(result.baselines):
        ax.axhline(b.success_pct / 100.0, color="0.4", ls=("--", ":", "-.")[j % 3], lw=1,
                   label=f"{b.name} (final validation)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"greedy success ({result.config['eval_episodes']} validation episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    rows: list[VariantResult | BaselineResult] = [*result.variants, *result.baselines]
    y = np.arange(len(rows))
    pct = np.array([v.success_pct for v in rows])
    lo_ci = np.array([v.success_ci[0] for v in rows])
    hi_ci = np.array([v.success_ci[1] for v in rows])
    ax2.errorbar(pct, y, xerr=[pct - lo_ci, hi_ci - pct], fmt="o", color="k", capsize=3)
    for i, v in enumerate(result.variants):
        ax2.scatter([100 * x.validation_success for x in v.cells], [i] * len(v.cells), color=colours(i % 10),
                    s=14, zorder=3)
    ax2.set_yticks(y, [v.name for v in rows])
    ax2.invert_yaxis()
    ax2.set_xlabel("final validation success % (95 % CI)")
    ax2.set_title(f"{result.validation_tags} validation TAGs; dots: seeds", fontsize=9)
    ax2.grid(alpha=0.3)
    fig.suptitle(f"{result.task}, {result.actions}: learner variants, mean and range over "
                 f"{len(result.config['seeds'])} seed(s)", fontsize=10)
    fig.tight_layout()
    try:
        return save_figure(fig, path)
    finally:
        plt.close(fig)
