"""``RunConfig``: everything that determines a ``gam run``'s results, and the run folder.

The configuration is written as ``runs/<name>/config.json``. Every stage depends on a part of
it (its :class:`StageInputs` in :data:`STAGE_INPUTS`, the one list of stages, from which the
registry :data:`domains.hooks.experiments.stages.REGISTRY` is built); a stage's *fingerprint*
is the SHA-256 of that part plus its upstream stage's fingerprint:

    fp(collect)  = H(task, grasps, seeds.collect, seeds.split, collect)
    fp(train)    = H(fp(collect), seeds.train, train)
    fp(label)    = H(fp(train), seeds.labels, label)
    fp(map)      = H(fp(label), seeds.map, map)
    fp(evaluate) = H(fp(map), seeds.evaluate, evaluate)
    fp(report)   = H(fp(evaluate))

so a finished stage is skipped exactly when nothing it depends on changed. The worker count
and the run's name change no result and are not part of any fingerprint.

Seeds: one root ``seed``; the per-stage seeds are derived from it,
``seed_k = SeedSequence([seed, k]).generate_state(1)[0]`` with a fixed k per purpose, and
written into ``config.json`` (``seeds``), so every seed a result used is on record.

Full scale (the paper): 250k TAGs per task (``grasps``), the MAP network 512-512-256 with
batch 1024 and 1e4 steps (``map.hidden_sizes``, ``map.batch_size``, ``map.steps_grid``),
3 evaluation seeds of 15000 drawn TAGs each (``evaluate.draws``), agents of 2e6 steps
(``train.steps``).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from domains.hooks.config import FrozenConfig
from domains.hooks.errors import HookDomainError, InvalidConfigError
from domains.hooks.grasping.collect_options import CollectOptions
from domains.hooks.grasping.split import SplitConfig
from domains.hooks.rl.baselines import BASELINES, PAPER_SLM_LIFT_HEIGHT
from domains.hooks.sim.geometry import get_task

__all__ = [
    "SCALES",
    "STAGES",
    "STAGE_INPUTS",
    "CollectSection",
    "EvaluateSection",
    "LabelSection",
    "MapSection",
    "PolicyInstance",
    "RunConfig",
    "RunConfigMismatchError",
    "RunError",
    "Seeds",
    "StageInputs",
    "TrainSection",
    "derive_seed",
    "parse_intent",
    "stage_fingerprint",
]


_SEED_KEYS = {"collect": 1, "split": 2, "labels": 3, "map": 4, "evaluate": 5, "train": 6}


class RunError(HookDomainError, RuntimeError):
    """A ``gam run`` stage cannot proceed (missing or invalid inputs, inconsistent folder)."""


class RunConfigMismatchError(RunError):
    """The run folder holds results of a different configuration (rerun with ``--force``)."""


def derive_seed(root: int, purpose: str, index: int = 0) -> int:
    """``SeedSequence([root, k, index]).generate_state(1)[0]`` with k fixed per purpose (< 2^32)."""
    if purpose not in _SEED_KEYS:
        raise InvalidConfigError(f"unknown seed purpose {purpose!r}; expected one of {sorted(_SEED_KEYS)}")
    return int(np.random.SeedSequence([int(root), _SEED_KEYS[purpose], int(index)]).generate_state(1)[0])


_Section = FrozenConfig  # frozen, extra="forbid", errors as InvalidConfigError


_SPLIT = SplitConfig.model_fields


class CollectSection(CollectOptions):
    """TAG collection (:class:`~domains.hooks.grasping.collect_options.CollectOptions`, the
    fields :class:`domains.hooks.grasping.collect.CollectConfig` shares) and the split
    fractions (defaults from :class:`~domains.hooks.grasping.split.SplitConfig`); test scenes
    are the rest."""

    train: float = Field(default=_SPLIT["train"].default, gt=0.0, lt=1.0,
                         description=_SPLIT["train"].description)
    validation: float = Field(default=_SPLIT["validation"].default, gt=0.0, lt=1.0,
                              description=_SPLIT["validation"].description)

    @model_validator(mode="after")
    def _leaves_test(self) -> CollectSection:
        if self.train + self.validation >= 1.0:
            raise ValueError(f"train {self.train} + validation {self.validation} must leave test scenes (< 1)")
        return self

    def split_config(self, seed: int) -> SplitConfig:
        """The scene split these fractions give, with the split ``seed``."""
        return SplitConfig.leaving_test(self.train, self.validation, seed)


AGENTS = ("CM", "HM", "FixedCM")
"""Policies the train stage makes and a run can label with: the double-DQN agents (their action
space is the name) and FixedCM, the best constant CM sequence searched on the train TAGs
(:mod:`domains.hooks.experiments.fixed_search`; not in the defaults)."""


class TrainSection(_Section):
    """The double-DQN agents trained on the train scenes' TAGs (:mod:`domains.hooks.rl.dqn`).

    The embedded default is a laptop budget, 1e4 steps per agent (0.5 % of the paper's 2e6),
    sized so that the whole default run fits 30 minutes on two cores. ``dqn``
    overrides any other :class:`~domains.hooks.rl.dqn.DQNConfig` field (the paper's defaults)."""

    agents: tuple[str, ...] = ("CM", "HM")
    steps: int = Field(default=10_000, ge=1, description="environment steps per agent (the paper: 2e6)")
    n_envs: int = Field(default=1, ge=1, description="environment worker processes per agent (1: the agents "
                                                      "train side by side, one per executor worker)")
    dqn: dict[str, Any] = Field(default_factory=lambda: {"epsilon_decay_steps": 5_000, "eval_interval": 5_000,
                                                         "checkpoint_interval": 2_000})
    observation: Literal["egocentric", "world"] = Field(
        default="egocentric", description="the agents' observation (HookDisentangleEnv; world: the paper's state)")
    seeds: int = Field(default=1, ge=1, description="training seeds per agent (the paper: 3); every seed's agent "
                                                     "labels, gets its own MAP and is evaluated, and the table pools them")
    fixed: dict[str, Any] = Field(default_factory=dict, description="FixedSearchConfig overrides of the FixedCM "
                                  "search (when agents names FixedCM; domains.hooks.rl.fixed_sequence)")

    @field_validator("agents")
    @classmethod
    def _known_agents(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [a for a in v if a not in AGENTS]
        if bad or len(set(v)) != len(v):
            raise ValueError(f"agents must be distinct names among {list(AGENTS)}, got {list(v)}")
        return v

    @field_validator("fixed")
    @classmethod
    def _fixed_fields(cls, v: dict[str, Any]) -> dict[str, Any]:
        from domains.hooks.rl.fixed_sequence import FixedSearchConfig

        FixedSearchConfig(**v)  # an unknown field or a bad value fails here
        return v

    @field_validator("dqn")
    @classmethod
    def _dqn_fields(cls, v: dict[str, Any]) -> dict[str, Any]:
        from domains.hooks.rl.dqn import DQNConfig

        bad = sorted(set(v) - set(DQNConfig.model_fields) | ({"total_steps", "seed", "n_envs"} & set(v)))
        if bad:
            raise ValueError(f"train.dqn cannot set {bad} (steps, seed and n_envs have their own fields; "
                             f"the others must be DQNConfig fields)")
        DQNConfig(**v)  # every value checked here (NaN, a bad bound), not after an agent folder is deleted
        return v

    def dqn_config(self, seed: int) -> Any:
        """The :class:`~domains.hooks.rl.dqn.DQNConfig` of this section's agents."""
        from domains.hooks.rl.dqn import DQNConfig

        return DQNConfig(**{**self.dqn, "total_steps": self.steps, "seed": seed, "n_envs": self.n_envs})


class LabelSection(_Section):
    """Which policies label every TAG, and how many rollouts each: the baselines (SLM, RandomCM)
    and the trained agents of the train stage (CM, HM; greedy, so one rollout)."""

    policies: tuple[str, ...] = ("SLM", "RandomCM", "CM", "HM")
    rollouts: dict[str, int] = Field(default_factory=lambda: {"SLM": 1, "RandomCM": 1, "CM": 1, "HM": 1})
    slm_lift_height: float = Field(default=PAPER_SLM_LIFT_HEIGHT, gt=0.0, le=0.3, description="m; 0.10 in the authors' code")
    max_actions: int = Field(default=3, ge=1, description="N manipulation actions before the env's lift")
    chunk_rows: int = Field(default=32, ge=1, description="TAGs per resumable label chunk")

    @field_validator("policies")
    @classmethod
    def _known(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [p for p in v if p not in (*BASELINES, *AGENTS)]
        if bad or not v or len(set(v)) != len(v):
            raise ValueError(f"policies must be distinct names among {[*BASELINES, *AGENTS]}, got {list(v)}")
        return v

    @model_validator(mode="after")
    def _rollouts_for_each(self) -> LabelSection:
        for p in self.policies:
            if self.rollouts.get(p, 0) < 1:
                raise ValueError(f"rollouts[{p!r}] must be an int >= 1, got {self.rollouts.get(p)!r}")
        return self


class MapSection(_Section):
    """The MAP at laptop scale: the paper's network (:class:`affordance.MLPAffordancePredictor`)
    and gradient boosting (:class:`affordance.GradientBoostingAffordancePredictor`), each fitted
    on the train scenes with its length chosen on the validation scenes (``steps_grid``,
    ``gb_iter_grid``: the early-stopping analogue; the paper used 512-512-256, batch 1024,
    10_000 steps). The learner with the lower validation loss is the run's MAP."""

    hidden_sizes: tuple[int, ...] = (64, 64)
    batch_size: int = Field(default=128, ge=2)
    learning_rate: float = Field(default=1e-3, gt=0.0)
    weight_decay: float = Field(default=1e-2, ge=0.0)
    steps_grid: tuple[int, ...] = (50, 100, 200, 400)
    n_threads: int = Field(default=1, ge=1)
    learners: tuple[str, ...] = Field(default=("mlp", "gb"), description="MAP learners fitted and compared: "
                                      "mlp (the paper's network) and gb (gradient boosting)")
    gb_iter_grid: tuple[int, ...] = Field(default=(25, 50, 100, 200),
                                          description="boosting iterations tried (chosen on validation scenes)")
    gb_learning_rate: float = Field(default=0.1, gt=0.0)
    gb_max_leaf_nodes: int = Field(default=31, ge=2)
    gb_min_samples_leaf: int = Field(default=20, ge=1)

    @field_validator("steps_grid", "hidden_sizes", "gb_iter_grid")
    @classmethod
    def _positive(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v or any(s < 1 for s in v):
            raise ValueError(f"must be a non-empty tuple of positive ints, got {list(v)}")
        return v

    @field_validator("learners")
    @classmethod
    def _known_learners(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if not v or len(set(v)) != len(v) or any(x not in ("mlp", "gb") for x in v):
            raise ValueError(f"learners must be distinct names among ['mlp', 'gb'], got {list(v)}")
        return v


_DEFAULT_INTENTS = {
    # the paper's whole grid (its Fig. 8), and I:0.5; the cases share one set of realised outcomes,
    # so each costs no rollout
    "CM": ("I:0.8", "I:0.9", "I:0.95", "I:0.98", "II:0.1", "II:0.2", "II:0.3", "III:0.1", "III:0.2", "III:0.3",
           "IV:0.8-0.2", "IV:0.8-0.1", "IV:0.9-0.2", "IV:0.9-0.1", "I:0.5"),
    "RandomCM": ("I:0.8", "IV:0.8-0.2", "I:0.5"),
    "SLM": ("I:0.8", "IV:0.8-0.2", "I:0.5"),
}


def parse_intent(label: str) -> Any:
    """The intent of a case label (:func:`affordance.filters.parse_strategy_label`: "I:0.8",
    "IV:0.9-0.1", or the same grammar at another threshold), checked against the hook
    measurements; a bad label raises :class:`InvalidConfigError`."""
    from affordance.errors import AffordanceError
    from affordance.filters import PAPER_INTENTS, parse_strategy_label
    from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS

    try:
        intent = parse_strategy_label(label)
        intent.check_measurements(HOOK_MEASUREMENTS)
        return intent
    except AffordanceError as err:
        raise InvalidConfigError(
            f"intent label {label!r}: {err} (the paper's: {', '.join(PAPER_INTENTS)})") from None


class EvaluateSection(_Section):
    """The paper's protocol in miniature on the test scenes (see :mod:`.evaluation`)."""

    n_seeds: int = Field(default=3, ge=1, description="evaluation seeds (3 in the paper)")
    draws: int | None = Field(default=None, ge=1, description="TAGs drawn per seed; None = every test TAG")
    intents: dict[str, tuple[str, ...]] = Field(default_factory=lambda: dict(_DEFAULT_INTENTS))
    confidence: float = Field(default=0.95, gt=0.0, lt=1.0, description="two-sided Clopper-Pearson level")
    guarantees: tuple[float, ...] = Field(default=(0.8, 0.9), description="guarantee mode: for each target t, "
                                          "the threshold on P(success) chosen on validation scenes so that success "
                                          "among the accepted is >= t with confidence guarantee_confidence")
    guarantee_confidence: float = Field(default=0.9, gt=0.0, lt=1.0, description="1 - delta of the guarantee mode")
    guarantee_min_accepted: int = Field(default=30, ge=1, description="validation TAGs the first threshold "
                                        "tested must accept (affordance.calibration.choose_threshold)")

    @field_validator("guarantees")
    @classmethod
    def _rates(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(set(v)) != len(v) or any(not 0.0 < t < 1.0 for t in v):
            raise ValueError(f"guarantees must be distinct rates in (0, 1), got {list(v)}")
        return v

    @field_validator("intents")
    @classmethod
    def _paper_labels(cls, v: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
        for labels in v.values():
            for lab in labels:
                parse_intent(lab)
        return v


@dataclass(frozen=True)
class PolicyInstance:
    """One labelled policy of a run: a baseline, or one trained agent. ``name`` is its file stem
    (``labels/<name>.npz``, ``maps/<name>.npz``, ``evaluation/outcomes-<name>.npz``): the policy
    for a baseline and an agent's first training seed, ``<policy>.<k>`` for its (k+1)-th seed."""

    name: str
    policy: str
    seed_index: int
    train_seed: int | None


class Seeds(_Section):
    """Every seed of a run (derived from the root seed unless given). ``train`` trains the first
    agent of each action space; ``agents`` the others when ``train.seeds`` > 1."""

    collect: int = Field(ge=0)
    split: int = Field(ge=0)
    train: int = Field(ge=0)
    agents: tuple[int, ...] = Field(default=(), description="training seeds of the 2nd, 3rd, ... agent per action space")
    labels: int = Field(ge=0)
    map: int = Field(ge=0)
    evaluate: tuple[int, ...]


class RunConfig(_Section):
    """The whole ``gam run`` configuration (``config.json``)."""

    name: str = Field(default="default", description="run folder name: letters, digits, '_', '.' and '-' "
                      "(not '.' or '..')")
    task: str = Field(default="3C", description="2C, 3C, 4C, 3C+ or 3S")
    grasps: int = Field(default=1200, ge=1, description="stable TAGs to collect (rounded up to whole shards)")
    seed: int = Field(default=0, ge=0, description="root seed; every stage seed derives from it")
    collect: CollectSection = CollectSection()
    train: TrainSection = TrainSection()
    label: LabelSection = LabelSection()
    map: MapSection = MapSection()
    evaluate: EvaluateSection = EvaluateSection()
    gripper: dict[str, Any] = Field(
        default_factory=dict, description="GripperConfig overrides of every episode after the grasp (training, "
        "labels, evaluation; e.g. {'grip_force': 10, 'pad_friction': [0.3, 0.005, 0.0001]}): the TAGs are "
        "collected with the default gripper, and a weaker hold acts from the first control step")
    seeds: Seeds | None = None

    @field_validator("name")
    @classmethod
    def _plain_folder_name(cls, v: str) -> str:
        # '.' and '..' as a folder would name the runs folder itself or its parent
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", v) or v in (".", ".."):
            raise ValueError(f"the run name must be a plain folder name (letters, digits, '_', '.', '-'; "
                             f"not '.' or '..'), got {v!r}")
        return v

    @field_validator("gripper")
    @classmethod
    def _gripper_fields(cls, v: dict[str, Any]) -> dict[str, Any]:
        from domains.hooks.rl.hook_training import gripper_config

        checked = gripper_config(v)  # an unknown field or a bad value fails here, not in a worker
        return {k: list(getattr(checked, k)) if isinstance(getattr(checked, k), tuple) else getattr(checked, k)
                for k in sorted(v)}

    def gripper_items(self) -> tuple[tuple[str, Any], ...]:
        """``gripper`` as a :class:`~domains.hooks.experiments.labels.RolloutJob` holds it
        (:func:`~domains.hooks.rl.hook_training.gripper_items`; () for the default gripper)."""
        from domains.hooks.rl.hook_training import gripper_items

        return gripper_items(self.gripper)

    @model_validator(mode="after")
    def _resolve(self) -> RunConfig:
        get_task(self.task)  # UnknownTaskError lists the tasks
        for p in self.evaluate.intents:
            if p not in self.label.policies:
                raise ValueError(f"evaluate.intents names policy {p!r}, which label.policies {list(self.label.policies)} lacks")
        for p in self.label.policies:
            if p in AGENTS and p not in self.train.agents:
                raise ValueError(f"label.policies names agent {p!r}, which train.agents {list(self.train.agents)} lacks")
        if self.seeds is None:
            s = self.seed
            seeds = Seeds(collect=s, split=s, train=derive_seed(s, "train"), labels=derive_seed(s, "labels"),
                          map=derive_seed(s, "map"),
                          agents=tuple(derive_seed(s, "train", k) for k in range(1, self.train.seeds)),
                          evaluate=tuple(derive_seed(s, "evaluate", k) for k in range(self.evaluate.n_seeds)))
            object.__setattr__(self, "seeds", seeds)
        else:
            if len(self.seeds.evaluate) != self.evaluate.n_seeds:
                raise ValueError(f"seeds.evaluate has {len(self.seeds.evaluate)} seeds, evaluate.n_seeds is "
                                 f"{self.evaluate.n_seeds}")
            want = self.train.seeds - 1
            have = self.seeds.agents
            if len(have) != want:  # fewer agent seeds keep the first ones; more derive the missing ones
                agents = have[:want] + tuple(derive_seed(self.seed, "train", k) for k in range(1 + len(have), 1 + want))
                object.__setattr__(self, "seeds", self.seeds.model_copy(update={"agents": agents}))
            if len(set((self.seeds.train, *self.seeds.agents))) != self.train.seeds:
                raise ValueError(f"the agents' training seeds {[self.seeds.train, *self.seeds.agents]} must be distinct")
        return self

    @property
    def agent_seeds(self) -> tuple[int, ...]:
        """The training seeds of each action space's agents (``train.seeds`` of them)."""
        s = self.resolved_seeds
        return (s.train, *s.agents)

    def instances(self, policy: str | None = None) -> list[PolicyInstance]:
        """Every labelled policy instance, in ``label.policies`` order: one per baseline, one per
        training seed of each agent (of ``policy`` alone when given)."""
        out = []
        for p in self.label.policies if policy is None else (policy,):
            if p in AGENTS:
                out += [PolicyInstance(p if k == 0 else f"{p}.{k}", p, k, seed)
                        for k, seed in enumerate(self.agent_seeds)]
            else:
                out.append(PolicyInstance(p, p, 0, None))
        return out

    @property
    def resolved_seeds(self) -> Seeds:
        assert self.seeds is not None
        return self.seeds

    def fingerprint(self, stage: str) -> str:
        """SHA-256 of what ``stage`` depends on (module docstring; the stage's
        :data:`STAGE_INPUTS` entry says which part of the config)."""
        inputs = STAGE_INPUTS.get(stage)
        if inputs is None:
            raise InvalidConfigError(f"unknown stage {stage!r}; expected one of {', '.join(STAGE_INPUTS)}")
        upstream = self.fingerprint(inputs.needs[0]) if inputs.needs else ""
        return stage_fingerprint(stage, upstream, inputs.fingerprinted(self))

    def comparable(self) -> dict[str, Any]:
        """The config without the fields that change no result (the run's name)."""
        return self.model_dump(mode="json", exclude={"name"})

    @classmethod
    def at_scale(cls, scale: str, **fields: Any) -> RunConfig:
        """The configuration of a named scale (:data:`SCALES`), with ``fields`` overriding it."""
        if scale not in SCALES:
            raise InvalidConfigError(f"unknown scale {scale!r}; expected one of {', '.join(SCALES)}")
        return cls(**_merged(SCALES[scale], fields))

    @classmethod
    def load(cls, path: str | Path) -> RunConfig:
        """The RunConfig a JSON file holds (e.g. a run folder's ``config.json``); a file that is
        not UTF-8 JSON of an object raises :class:`RunError`, a bad field
        :class:`~domains.hooks.errors.InvalidConfigError`."""
        p = Path(path)
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except UnicodeDecodeError as err:
            raise RunError(f"cannot read run config {str(p)!r}: not UTF-8 text (byte "
                           f"{err.object[err.start:err.start + 1]!r} at offset {err.start})") from None
        except (OSError, json.JSONDecodeError) as err:
            raise RunError(f"cannot read run config {str(p)!r}: {err}") from err
        if not isinstance(data, dict):
            raise RunError(f"run config {str(p)!r} holds a JSON {_json_kind(data)}, expected an object of "
                           f"RunConfig fields (like a run folder's config.json)")
        return cls(**data)


# -- what each stage's results depend on (fingerprinted) -------------------------------------
# Here rather than in the stage registry (domains.hooks.experiments.stages), which is built on
# these records and sits above the stage implementations: the configuration imports no stage.
@dataclass(frozen=True)
class StageInputs:
    """The part of a :class:`RunConfig` one stage's results depend on: the ``sections`` (field
    paths), the JSON of them its fingerprint hashes (``fingerprinted``), and the stage it
    ``needs`` (none or one: its fingerprint chains into this one's)."""

    name: str
    sections: tuple[str, ...]
    needs: tuple[str, ...]
    fingerprinted: Callable[[RunConfig], dict[str, Any]]


def stage_fingerprint(stage: str, upstream: str, section_json: dict[str, Any]) -> str:
    """``sha256(json({"stage": stage, "upstream": upstream, **section_json}))`` (sorted keys),
    ``upstream`` the fingerprint of the stage it needs ("" for none)."""
    blob = json.dumps({"stage": stage, "upstream": upstream, **section_json}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _collect_json(config: RunConfig) -> dict[str, Any]:
    s = config.resolved_seeds
    return {"task": config.task, "grasps": config.grasps, "seeds": [s.collect, s.split],
            "collect": config.collect.model_dump(mode="json")}


def _train_json(config: RunConfig) -> dict[str, Any]:
    # a field at its old default is left out, so runs made before it keep their fingerprints
    s = config.resolved_seeds
    train = config.train.model_dump(mode="json")
    more: dict[str, Any] = {"gripper": config.gripper} if config.gripper else {}
    if not train["fixed"]:
        del train["fixed"]
    if train["seeds"] == 1:
        del train["seeds"]
    else:
        more["agent_seeds"] = list(s.agents)
    return {"seed": s.train, "train": train, **more}


def _label_json(config: RunConfig) -> dict[str, Any]:
    return {"seed": config.resolved_seeds.labels, "label": config.label.model_dump(mode="json")}


def _map_json(config: RunConfig) -> dict[str, Any]:
    return {"seed": config.resolved_seeds.map, "map": config.map.model_dump(mode="json")}


def _evaluate_json(config: RunConfig) -> dict[str, Any]:
    return {"seeds": list(config.resolved_seeds.evaluate), "evaluate": config.evaluate.model_dump(mode="json")}


def _report_json(config: RunConfig) -> dict[str, Any]:
    return {}


STAGE_INPUTS: dict[str, StageInputs] = {s.name: s for s in (
    StageInputs("collect", ("task", "grasps", "seeds.collect", "seeds.split", "collect"), (), _collect_json),
    StageInputs("train", ("seeds.train", "seeds.agents", "train", "gripper"), ("collect",), _train_json),
    StageInputs("label", ("seeds.labels", "label"), ("train",), _label_json),
    StageInputs("map", ("seeds.map", "map"), ("label",), _map_json),
    StageInputs("evaluate", ("seeds.evaluate", "evaluate"), ("map",), _evaluate_json),
    StageInputs("report", (), ("evaluate",), _report_json),
)}
"""The pipeline's stages in order, each after the stage it needs, by name."""

STAGES: tuple[str, ...] = tuple(STAGE_INPUTS)
"""The pipeline's stages, in order (also ``stages.STAGES``, the registry's names)."""


def _json_kind(value: Any) -> str:
    """The JSON type name of a parsed value (for messages)."""
    names = {dict: "object", list: "list", str: "string", bool: "boolean", type(None): "null"}
    return names.get(type(value), "number")


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` written into it, section by section (one level deep)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for k, v in over.items():
        out[k] = {**out[k], **v} if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


SCALES: dict[str, dict[str, Any]] = {
    "default": {},
    "paper": {
        "name": "paper",
        "grasps": 250_000,
        "train": {"agents": ["CM", "HM"], "steps": 2_000_000, "n_envs": 1, "seeds": 3,
                  # the paper's epsilon schedule (DQNConfig's default: 1.0 -> 0.05 over 5e4 steps)
                  "dqn": {"eval_interval": 10_000, "checkpoint_interval": 20_000}},
        "label": {"policies": ["SLM", "RandomCM", "CM", "HM"],
                  "rollouts": {"SLM": 1, "RandomCM": 1, "CM": 1, "HM": 1}, "chunk_rows": 256},
        "map": {"hidden_sizes": [512, 512, 256], "batch_size": 1024, "learning_rate": 1e-3,
                "weight_decay": 0.0, "steps_grid": [10_000], "n_threads": 2},
        "evaluate": {"n_seeds": 3, "draws": 15_000},
    },
}
"""Named configurations of ``gam run --scale``. ``default`` is the embedded laptop run
(RunConfig's defaults, sized for 2 cores; ``gam run --plan`` prints its cost). ``paper`` is the paper's scale per task
(Yang et al. 2024, sections 4.4-5 and its protocol; docs/reference.md): 250k TAGs, CM and HM
agents of 2e6 steps, every TAG labelled once by SLM, the agents and RandomCM (our reference
row), the MAP 512-512-256 with Adam 1e-3 at batch 1024 for 1e4 steps, 3 evaluation seeds of
15,000 drawn TAGs, and three training seeds per agent (the paper's Fig. 7-8 average three
agents), each with its labels and MAP, pooled in the table. ``gam run --scale paper --plan``
prints its cost (:mod:`.cost`) without running it."""
