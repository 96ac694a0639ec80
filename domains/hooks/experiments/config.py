"""``RunConfig``: everything that determines a ``gam run``'s results, and the run folder.

The configuration is written as ``runs/<name>/config.json`` (its format: docs/hooks.md,
"Configuration"). Every section is typed: the agents' learner overrides (``train.dqn``,
:class:`DQNOverrides`), the gripper overrides (``gripper``, :class:`GripperOverrides`), one
section per MAP learner (``map.mlp``, ``map.gb``), and the filtered cases (``evaluate.intents``:
the paper's labels, or the core's intent JSON). Older forms of a field are read into its one
form (a flat ``map.gb_iter_grid``, a gripper as ``[field, value]`` pairs), so every older
``config.json`` loads.

Every stage depends on a part of it (its :class:`StageInputs` in :data:`STAGE_INPUTS`, the one
list of stages, from which the registry :data:`domains.hooks.experiments.stages.REGISTRY` is
built); a stage's *fingerprint* is the SHA-256 of that part plus its upstream stage's
fingerprint (:func:`fingerprinted` gives the JSON hashed):

    fp(collect)  = H(task, grasps, seeds.collect, seeds.split, collect)
    fp(train)    = H(fp(collect), seeds.train, train, gripper, hold)
    fp(label)    = H(fp(train), seeds.labels, label)
    fp(map)      = H(fp(label), seeds.map, map)
    fp(evaluate) = H(fp(map), seeds.evaluate, evaluate)
    fp(report)   = H(fp(evaluate))

so a finished stage is skipped exactly when nothing it depends on changed. The worker count,
the run's name and ``evaluate.intent_modules`` change no result and are not part of any
fingerprint. The hashed JSON has *layouts* with versions (:data:`FINGERPRINT_VERSION`,
:data:`FIELD_VERSIONS`): a field added to the configuration names the first layout that hashes
it and the value every earlier layout implies, and a stage hashes at the oldest layout that can
express its configuration, so the folders made before a field existed keep their fingerprints.

Seeds: one root ``seed``; the per-stage seeds are derived from it,
``seed_k = SeedSequence([seed, k]).generate_state(1)[0]`` with a fixed k per purpose, filled in
before validation and written into ``config.json`` (``seeds``), so every seed a result used is
on record.

Full scale (the paper): 250k TAGs per task (``grasps``), the MAP network 512-512-256 with
batch 1024 and 1e4 steps (``map.mlp``), 3 evaluation seeds of 15000 drawn TAGs each
(``evaluate.draws``), agents of 2e6 steps (``train.steps``).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import (
    BaseModel,
    Field,
    SerializerFunctionWrapHandler,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

from domains.hooks.config import FrozenConfig
from domains.hooks.errors import HookDomainError, InvalidConfigError
from domains.hooks.grasping.collect_options import CollectOptions
from domains.hooks.grasping.split import SplitConfig
from domains.hooks.rl.baselines import BASELINES, PAPER_SLM_LIFT_HEIGHT
from domains.hooks.sim.geometry import get_task

__all__ = [
    "FIELD_VERSIONS",
    "FINGERPRINT_VERSION",
    "HOLD_BEFORE_FIELD",
    "LAYOUT_1_FIELDS",
    "MAP_FLAT_KEYS",
    "MAP_LEARNERS",
    "SCALES",
    "STAGES",
    "STAGE_INPUTS",
    "UNHASHED_FIELDS",
    "CollectSection",
    "DQNOverrides",
    "EvaluateSection",
    "GbSection",
    "GripperOverrides",
    "IntentCase",
    "LabelSection",
    "MapSection",
    "MlpSection",
    "PolicyInstance",
    "RunConfig",
    "RunConfigMismatchError",
    "RunError",
    "Seeds",
    "StageInputs",
    "TrainSection",
    "agent_identity_problems",
    "apply_settings",
    "derive_seed",
    "field_paths",
    "fingerprint_version",
    "fingerprinted",
    "intent_name",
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


class _Overrides(_Section, Mapping[str, Any]):
    """Typed overrides of another config (``target()``): every field optional, None (or left
    out) keeps the target's default. The JSON holds only the fields given, so a run folder's
    ``config.json`` lists what was changed. A key that is not a field is refused with the list of
    the allowed ones. Also a read-only mapping of the target's keywords it sets
    (``dict(overrides)``, ``overrides["grip_force"]``), as the env and learner builders take them."""

    _refused: ClassVar[dict[str, str]] = {}  # fields of the target set elsewhere: name -> why
    _target: ClassVar[tuple[str, str]]  # (module, class) of the target, imported when first asked for

    @classmethod
    def target(cls) -> type[FrozenConfig]:
        """The config these override (imported here, so that importing the run config does not
        import the learner or the simulator)."""
        module, name = cls._target
        target: type[FrozenConfig] = getattr(importlib.import_module(module), name)
        return target

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        refused = sorted(k for k in data if k in cls._refused)
        if refused:
            raise ValueError("; ".join(f"cannot set {k!r} ({cls._refused[k]})" for k in refused))
        unknown = sorted(str(k) for k in data if k not in cls.model_fields)
        if unknown:
            raise ValueError(f"unknown field{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                             f"(the {cls.target().__name__} fields it may set: {', '.join(cls.model_fields)})")
        return data

    @model_serializer(mode="wrap")
    def _only_given(self, handler: SerializerFunctionWrapHandler) -> Any:
        data = handler(self)
        return {k: data[k] for k in sorted(data) if data[k] is not None} if isinstance(data, dict) else data

    @model_validator(mode="after")
    def _target_accepts(self) -> _Overrides:
        self.target()(**self.keywords())  # every value checked by the target (bounds, NaN) now, not in a worker
        return self

    def keywords(self) -> dict[str, Any]:
        """The overrides as the target's keyword arguments (the fields given, sorted by name)."""
        return {k: getattr(self, k) for k in sorted(type(self).model_fields) if getattr(self, k) is not None}

    def overrides(self) -> dict[str, Any]:
        """The overrides as JSON holds them (sorted by name, tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.keywords().items()}

    def __getitem__(self, key: str) -> Any:
        keywords = self.keywords()
        if key not in keywords:
            raise KeyError(key)
        return keywords[key]

    def __iter__(self) -> Iterator[str]:  # type: ignore[override]  # the mapping's keys, not pydantic's pairs
        return iter(self.keywords())

    def __len__(self) -> int:
        return len(self.keywords())

    def __bool__(self) -> bool:
        """Whether anything is overridden (False: the target's defaults)."""
        return bool(self.keywords())

    def __repr_args__(self) -> Any:
        return [(k, v) for k, v in super().__repr_args__() if v is not None]  # the fields given


class DQNOverrides(_Overrides):
    """``train.dqn``: :class:`~domains.hooks.rl.dqn.DQNConfig` fields that differ from the
    learner's defaults (the paper's), each optional. ``total_steps``, ``seed`` and ``n_envs`` are
    ``train.steps``, the run's seeds and ``train.n_envs``. ``target_clip: "off"`` (or null, as
    older files wrote it) trains without clipping the TD target."""

    _target = ("domains.hooks.rl.dqn", "DQNConfig")
    _refused: ClassVar[dict[str, str]] = {
        "total_steps": "train.steps sets it", "seed": "the run's seeds set it", "n_envs": "train.n_envs sets it"}

    buffer_size: int | None = None
    learning_starts: int | None = None
    learning_rate: float | None = None
    batch_size: int | None = None
    gamma: float | None = None
    target_clip: tuple[float, float] | Literal["off"] | None = None
    target_update_interval: int | None = None
    epsilon_start: float | None = None
    epsilon_end: float | None = None
    epsilon_decay_steps: int | None = None
    train_frequency: int | None = None
    hidden_sizes: tuple[int, ...] | None = None
    huber_delta: float | None = None
    eval_interval: int | None = None
    eval_episodes: int | None = None
    eval_seed: int | None = None
    checkpoint_interval: int | None = None
    torch_threads: int | None = None
    n_step: int | None = None
    updates_per_step: float | None = None
    tau: float | None = None
    explore_hold: float | None = None
    action_features: int | None = None

    @model_validator(mode="before")
    @classmethod
    def _null_clip_is_off(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and "target_clip" in data and data["target_clip"] is None:
            return {**data, "target_clip": "off"}  # older files: null meant no clipping
        return data

    def keywords(self) -> dict[str, Any]:
        out = super().keywords()
        if out.get("target_clip") == "off":
            out["target_clip"] = None
        return out


class GripperOverrides(_Overrides):
    """``gripper``: :class:`~domains.hooks.sim.gripper.GripperConfig` fields that differ from
    the default gripper, each optional, in every episode after the grasp (training, labels,
    evaluation; the TAGs are collected with the default gripper). Older forms are read into
    this one: a dict of overrides, a list of ``[field, value]`` pairs (how a rollout job holds
    them), a whole ``GripperConfig`` (the fields it changes) or null (the default gripper).
"""

    _target = ("domains.hooks.sim.gripper", "GripperConfig")

    pad_half_size: tuple[float, float, float] | None = None
    pad_solref: tuple[float, float] | None = None
    pad_friction: tuple[float, float, float] | None = None
    pad_condim: int | None = None
    finger_link_half_length: float | None = None
    finger_mass: float | None = None
    finger_armature: float | None = None
    finger_damping: float | None = None
    finger_stroke: float | None = None
    finger_kp: float | None = None
    grip_force: float | None = None
    close_target: float | None = None
    ramp_steps: int | None = None
    settle_steps: int | None = None
    palm_half_size: tuple[float, float, float] | None = None
    palm_mass: float | None = None
    weld_solref: tuple[float, float] | None = None
    weld_solimp: tuple[float, float, float, float, float] | None = None
    park_position: tuple[float, float, float] | None = None
    chunk_steps: int | None = None
    max_position_lag: float | None = None
    max_rotation_lag: float | None = None
    max_force: float | None = None
    max_torque: float | None = None

    @model_validator(mode="before")
    @classmethod
    def _older_forms(cls, data: Any) -> Any:
        if data is None:
            return {}
        target = cls.target()
        if isinstance(data, target):  # a whole GripperConfig: the fields it changes
            default = target()
            return {k: getattr(data, k) for k in type(data).model_fields if getattr(data, k) != getattr(default, k)}
        if isinstance(data, list | tuple):  # [[field, value], ...]: a rollout job's items
            if not all(isinstance(p, list | tuple) and len(p) == 2 and isinstance(p[0], str) for p in data):
                raise ValueError(f"a list of gripper overrides must hold [field, value] pairs, got {data!r}")
            return dict(data)
        return data

    def as_items(self) -> tuple[tuple[str, Any], ...]:
        """The overrides as a hashable, sorted key (``(field, value)`` pairs, sequences as
        tuples; () for the default gripper): how a rollout job and its worker task hold them."""
        return tuple(self.keywords().items())

    def config(self) -> Any:
        """The :class:`~domains.hooks.sim.gripper.GripperConfig` of these overrides (None for the
        default gripper, as the env takes it)."""
        return self.target()(**self.keywords()) if self else None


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


AGENTS = ("CM", "HM", "FixedCM", "AffCM", "AffSeq")
"""Policies the train stage makes and a run can label with: the double-DQN agents (their action
space is the name), FixedCM, the best constant CM sequence searched on the train TAGs
(:mod:`domains.hooks.experiments.fixed_search`), AffCM, the affordance policy over the CM
actions trained by policy iteration (:mod:`domains.hooks.experiments.affordance_training`), and
AffSeq, the affordance over the 12 constant CM sequences
(:mod:`domains.hooks.experiments.sequence_affordance_training`); AffCM and AffSeq are not in
the defaults."""

DEFAULT_FIXED_SEARCH: dict[str, Any] = {"tags": 32, "rounds": 1, "confirm_tags": 96}
"""``train.fixed`` of a run that trains FixedCM and gives no search settings: the
:class:`~domains.hooks.rl.fixed_sequence.FixedSearchConfig` fields the default run overrides, so
that its search costs about ``32 * (12 + 33) + 3 * 96 = 1,728`` episodes (the 12 repeated
sequences and one coordinate sweep on 32 train TAGs, the 3 finalists on 96 further ones)."""


class TrainSection(_Section):
    """The policies the train stage makes from the train scenes' TAGs: the double-DQN agents
    (:mod:`domains.hooks.rl.dqn`; CM and HM by default), FixedCM's search (by default, with
    ``fixed``'s settings) and AffCM (when named, with ``affordance``'s).

    The embedded default is a laptop budget, 1e4 steps per agent (0.5 % of the paper's 2e6),
    sized so that the whole default run fits 30 minutes on two cores. ``dqn`` overrides any
    other :class:`~domains.hooks.rl.dqn.DQNConfig` field (:class:`DQNOverrides`; the others keep
    the paper's defaults)."""

    agents: tuple[str, ...] = ("CM", "HM", "FixedCM")
    steps: int = Field(default=10_000, ge=1, description="environment steps per agent (the paper: 2e6)")
    n_envs: int = Field(default=1, ge=1, description="environment worker processes per agent (1: the agents "
                                                      "train side by side, one per executor worker)")
    dqn: DQNOverrides = Field(default_factory=lambda: DQNOverrides(
        epsilon_decay_steps=5_000, eval_interval=5_000, checkpoint_interval=2_000),
        description="DQNConfig fields that differ from the learner's defaults")
    observation: Literal["egocentric", "world", "egocentric-sweep", "egocentric-step"] = Field(
        default="egocentric", description="the agents' observation (HookDisentangleEnv; world: the paper's state; "
                                          "egocentric-step: egocentric and the fraction of the actions taken)")
    seeds: int = Field(default=1, ge=1, description="training seeds per agent (the paper: 3); every seed's agent "
                                                     "labels, gets its own MAP and is evaluated, and the table pools them")
    fixed: dict[str, Any] = Field(default_factory=lambda: dict(DEFAULT_FIXED_SEARCH), description="FixedSearchConfig "
                                  "overrides of the FixedCM search (when agents names FixedCM; domains.hooks.rl."
                                  "fixed_sequence); not given: DEFAULT_FIXED_SEARCH when agents names FixedCM, else {}")
    affordance: dict[str, Any] = Field(default_factory=dict, description="AffordanceTrainingConfig overrides of "
                                       "AffCM (when agents names AffCM; domains.hooks.rl.affordance_policy); its "
                                       "data budget env_actions defaults to train.steps")

    @model_validator(mode="before")
    @classmethod
    def _no_search_without_fixed_cm(cls, data: Any) -> Any:
        """``fixed`` not given and ``agents`` given without FixedCM: no search settings ({}), as
        every section written before FixedCM was a default agent meant (so their fingerprints
        keep the layout they had; the field changes no result without FixedCM)."""
        if isinstance(data, Mapping) and "fixed" not in data and "agents" in data and \
                isinstance(data["agents"], list | tuple) and "FixedCM" not in data["agents"]:
            return {**data, "fixed": {}}
        return data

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

    @field_validator("affordance")
    @classmethod
    def _affordance_fields(cls, v: dict[str, Any]) -> dict[str, Any]:
        from domains.hooks.rl.affordance_policy import AffordanceTrainingConfig

        if "seed" in v:
            raise ValueError("train.affordance cannot set seed (each AffCM's seed is its agent seed)")
        AffordanceTrainingConfig(**v)  # an unknown field or a bad value fails here
        return v

    def dqn_config(self, seed: int) -> Any:
        """The :class:`~domains.hooks.rl.dqn.DQNConfig` of this section's agents."""
        from domains.hooks.rl.dqn import DQNConfig

        return DQNConfig(**{**self.dqn.keywords(), "total_steps": self.steps, "seed": seed, "n_envs": self.n_envs})


class LabelSection(_Section):
    """Which policies label every TAG, and how many rollouts each: the baselines (SLM, RandomCM)
    and the policies of the train stage (the CM and HM agents, greedy, and FixedCM; each
    deterministic, so one rollout)."""

    policies: tuple[str, ...] = ("SLM", "RandomCM", "CM", "HM", "FixedCM")
    rollouts: dict[str, int] = Field(default_factory=lambda: {"SLM": 1, "RandomCM": 1, "CM": 1, "HM": 1,
                                                              "FixedCM": 1})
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


def _positive_ints(v: tuple[int, ...]) -> tuple[int, ...]:
    if not v or any(s < 1 for s in v):
        raise ValueError(f"must be a non-empty tuple of positive ints, got {list(v)}")
    return v


class MlpSection(_Section):
    """``map.mlp``: the paper's network (:class:`affordance.MLPAffordancePredictor`), one fit per
    length of ``steps_grid`` (the early-stopping analogue, chosen on the validation scenes; the
    paper: 512-512-256, batch 1024, 10_000 steps)."""

    hidden_sizes: tuple[int, ...] = (64, 64)
    batch_size: int = Field(default=128, ge=2)
    learning_rate: float = Field(default=1e-3, gt=0.0)
    weight_decay: float = Field(default=1e-2, ge=0.0)
    steps_grid: tuple[int, ...] = (50, 100, 200, 400)

    @field_validator("hidden_sizes", "steps_grid")
    @classmethod
    def _positive(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        return _positive_ints(v)


class GbSection(_Section):
    """``map.gb``: gradient boosting (:class:`affordance.GradientBoostingAffordancePredictor`),
    one fit per length of ``iter_grid`` (boosting iterations, chosen on the validation scenes)."""

    iter_grid: tuple[int, ...] = Field(default=(25, 50, 100, 200),
                                       description="boosting iterations tried (chosen on validation scenes)")
    learning_rate: float = Field(default=0.1, gt=0.0)
    max_leaf_nodes: int = Field(default=31, ge=2)
    min_samples_leaf: int = Field(default=20, ge=1)

    @field_validator("iter_grid")
    @classmethod
    def _positive(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        return _positive_ints(v)


MAP_LEARNERS = ("mlp", "gb")
"""The MAP learners a run can fit, each with its section of :class:`MapSection`."""

MAP_FLAT_KEYS: dict[str, tuple[str, str]] = {
    "hidden_sizes": ("mlp", "hidden_sizes"), "batch_size": ("mlp", "batch_size"),
    "learning_rate": ("mlp", "learning_rate"), "weight_decay": ("mlp", "weight_decay"),
    "steps_grid": ("mlp", "steps_grid"), "gb_iter_grid": ("gb", "iter_grid"),
    "gb_learning_rate": ("gb", "learning_rate"), "gb_max_leaf_nodes": ("gb", "max_leaf_nodes"),
    "gb_min_samples_leaf": ("gb", "min_samples_leaf"),
}
"""The older flat keys of the ``map`` section (one section for both learners, boosting's
fields prefixed ``gb_``) -> (learner, field): still read, into the learner's section."""


class MapSection(_Section):
    """The MAP at laptop scale: each learner of ``learners`` fitted on the train scenes with its
    length chosen on the validation scenes (its own section, ``mlp`` or ``gb``); the learner with
    the lower validation loss is the run's MAP. The older flat keys (:data:`MAP_FLAT_KEYS`) are
    read into the learners' sections (over them, when both are given)."""

    learners: tuple[str, ...] = Field(default=MAP_LEARNERS, description="MAP learners fitted and compared: "
                                      "mlp (the paper's network) and gb (gradient boosting)")
    n_threads: int = Field(default=1, ge=1, description="threads of each learner's fit")
    mlp: MlpSection = MlpSection()
    gb: GbSection = GbSection()

    @model_validator(mode="before")
    @classmethod
    def _flat_keys(cls, data: Any) -> Any:
        if not isinstance(data, Mapping) or not any(k in MAP_FLAT_KEYS for k in data):
            return data
        out = {k: v for k, v in data.items() if k not in MAP_FLAT_KEYS}
        for key, (learner, name) in MAP_FLAT_KEYS.items():
            if key in data:
                section = out.get(learner, {})
                section = section.model_dump() if isinstance(section, BaseModel) else dict(section)
                out[learner] = {**section, name: data[key]}
        return out

    @field_validator("learners")
    @classmethod
    def _known_learners(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if not v or len(set(v)) != len(v) or any(x not in MAP_LEARNERS for x in v):
            raise ValueError(f"learners must be distinct names among {list(MAP_LEARNERS)}, got {list(v)}")
        return v


_DEFAULT_INTENTS: dict[str, tuple[str | IntentCase, ...]] = {
    # the paper's whole grid (its Fig. 8), and I:0.5; the cases share one set of realised outcomes,
    # so each costs no rollout
    "CM": ("I:0.8", "I:0.9", "I:0.95", "I:0.98", "II:0.1", "II:0.2", "II:0.3", "III:0.1", "III:0.2", "III:0.3",
           "IV:0.8-0.2", "IV:0.8-0.1", "IV:0.9-0.2", "IV:0.9-0.1", "I:0.5"),
    "RandomCM": ("I:0.8", "II:0.1", "IV:0.8-0.2", "I:0.5"),
    "SLM": ("I:0.8", "IV:0.8-0.2", "I:0.5"),
    # the reference row an agent must beat, filtered as RandomCM is
    "FixedCM": ("I:0.8", "II:0.1", "IV:0.8-0.2", "I:0.5"),
}

_LABELLED_INTENTS: dict[str, tuple[str | IntentCase, ...]] = {
    "AffSeq": ("I:0.8", "II:0.1", "IV:0.8-0.2", "I:0.5"),  # filtered as FixedCM is
}
"""The default cases of policies not labelled by default: a run whose ``label.policies`` names
one and whose ``evaluate.intents`` is not given gets them (not in the field's default, so
``--set evaluate.intents.CM=...`` on the defaults names no unlabelled policy)."""


def parse_intent(entry: str | Mapping[str, Any] | IntentCase, allow_import: bool | Sequence[str] = False) -> Any:
    """The core intent (:class:`affordance.intents.Intent`) of a case: a label in the paper's
    grammar (:func:`affordance.filters.parse_strategy_label`: "I:0.8", "IV:0.9-0.1", or the same
    grammar at another threshold) or the core's JSON of an intent (``intent.model_dump()``, a
    user's own intent with its ``"module"``, imported only when ``allow_import`` allows it; an
    :class:`IntentCase`'s intent), checked against the hook measurements; a bad one raises :class:`InvalidConfigError`."""
    from affordance.errors import AffordanceError
    from affordance.filters import PAPER_INTENTS, parse_strategy_label
    from affordance.intents import intent_from_dict
    from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS

    if isinstance(entry, IntentCase):
        entry = entry.intent
    try:
        if isinstance(entry, str):
            intent = parse_strategy_label(entry)
        else:
            intent = intent_from_dict(dict(entry), allow_import=allow_import)
        intent.check_measurements(HOOK_MEASUREMENTS)
        return intent
    except AffordanceError as err:
        if isinstance(entry, str):
            raise InvalidConfigError(
                f"intent label {entry!r}: {err} (the paper's: {', '.join(PAPER_INTENTS)})") from None
        raise InvalidConfigError(f"intent {json.dumps(entry, sort_keys=True, default=str)}: {err}") from None


_RELATIONS = {"at_least": ">=", "at_most": "<="}


def intent_name(data: Mapping[str, Any], nested: bool = False) -> str:
    """A short name of an intent's JSON for tables: ``success>=0.9``, ``0<=ngom<=0.1``,
    ``success>=0.8 & ngom<=0.2`` (AllOf), ``a | b`` (AnyOf; nested composites in parentheses),
    else ``TYPE#`` and 8 hex digits of the JSON's SHA-256."""
    kind = data.get("type")
    if kind in _RELATIONS and {"measurement", "threshold"} <= set(data):
        return f"{data['measurement']}{_RELATIONS[kind]}{data['threshold']:g}"
    if kind == "within" and {"measurement", "low", "high"} <= set(data):
        return f"{data['low']:g}<={data['measurement']}<={data['high']:g}"
    if kind in ("all_of", "any_of") and isinstance(data.get("intents"), list | tuple):
        text = (" & " if kind == "all_of" else " | ").join(intent_name(i, nested=True) for i in data["intents"])
        return f"({text})" if nested else text
    digest = hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:8]
    return f"{kind}#{digest}"


class IntentCase(_Section):
    """One filtered case given as the core's intent JSON: its ``name`` in the tables and the
    ``intent`` (``Intent.model_dump(mode="json")``: a ``type`` tag, a user's intent with its
    ``"module"``). Written as ``{"name": ..., "intent": {...}}``, or the intent's JSON alone
    (named by :func:`intent_name`)."""

    name: str = Field(min_length=1)
    intent: dict[str, Any]


class EvaluateSection(_Section):
    """The paper's protocol in miniature on the test scenes (see :mod:`.evaluation`).

    ``intents`` maps a labelled policy to its filtered cases, each a label in the paper's grammar
    (the sugar: ``"I:0.8"``, ``"IV:0.8-0.2"``) or a core intent (:class:`IntentCase`; e.g. a
    user's ``AnyOf``); :meth:`cases` gives each case's name and intent."""

    n_seeds: int = Field(default=3, ge=1, description="evaluation seeds (3 in the paper)")
    draws: int | None = Field(default=None, ge=1, description="TAGs drawn per seed; None = every test TAG")
    intents: dict[str, tuple[str | IntentCase, ...]] = Field(default_factory=lambda: dict(_DEFAULT_INTENTS))
    confidence: float = Field(default=0.95, gt=0.0, lt=1.0, description="two-sided Clopper-Pearson level")
    guarantees: tuple[float, ...] = Field(default=(0.8, 0.9), description="guarantee mode: for each target t, "
                                          "the threshold on P(success) chosen on validation scenes so that success "
                                          "among the accepted is >= t with confidence guarantee_confidence")
    guarantee_confidence: float = Field(default=0.9, gt=0.0, lt=1.0, description="1 - delta of the guarantee mode")
    guarantee_min_accepted: int = Field(default=30, ge=1, description="validation TAGs the first threshold "
                                        "tested must accept (affordance.calibration.choose_threshold)")
    drop_guarantees: tuple[float, ...] = Field(default=(), description="drop-guarantee mode (strategy II with "
                                               "a guarantee): for each target t, a case <policy>-GD:<t> keeping "
                                               "the TAGs whose P(drop) is at most a threshold chosen on validation "
                                               "scenes so that drops among the kept are <= t with confidence "
                                               "guarantee_confidence; none by default")
    intent_modules: tuple[str, ...] = Field(default=(), description="modules a configured intent's JSON may "
                                            "import to define its class (its \"module\"); changes no result")

    @field_validator("guarantees", "drop_guarantees")
    @classmethod
    def _rates(cls, v: tuple[float, ...], info: ValidationInfo) -> tuple[float, ...]:
        if len(set(v)) != len(v) or any(not 0.0 < t < 1.0 for t in v):
            raise ValueError(f"{info.field_name} must be distinct rates in (0, 1), got {list(v)}")
        return v

    @model_validator(mode="before")
    @classmethod
    def _intent_objects(cls, data: Any) -> Any:
        # an intent's JSON -> IntentCase(name, the core's canonical JSON), checked now
        if not isinstance(data, Mapping) or not isinstance(data.get("intents"), Mapping):
            return data
        modules = data.get("intent_modules", ())
        allow = list(modules) if isinstance(modules, list | tuple) else False
        intents: dict[Any, Any] = {}
        for policy, entries in data["intents"].items():
            if not isinstance(entries, list | tuple):
                intents[policy] = entries  # the field reports it
                continue
            out: list[Any] = []
            for k, entry in enumerate(entries):
                if isinstance(entry, Mapping):
                    if "type" in entry:
                        name, raw = None, entry
                    elif "intent" in entry and set(entry) <= {"name", "intent"}:
                        name, raw = entry.get("name"), entry["intent"]
                    else:
                        raise ValueError(f"intents[{policy!r}][{k}]: an intent object is the core's intent JSON "
                                         f"(with a \"type\") or {{\"name\": ..., \"intent\": {{...}}}}, got "
                                         f"keys {sorted(entry)}")
                    if not isinstance(raw, Mapping):
                        raise ValueError(f"intents[{policy!r}][{k}]: \"intent\" must be an intent's JSON object")
                    try:
                        canonical = parse_intent(raw, allow_import=allow).model_dump(mode="json")
                    except InvalidConfigError as err:
                        raise ValueError(f"intents[{policy!r}][{k}]: {err}") from None
                    out.append(IntentCase(name=name or intent_name(canonical), intent=canonical))
                else:
                    out.append(entry)
            intents[policy] = out
        return {**data, "intents": intents}

    @field_validator("intents")
    @classmethod
    def _paper_labels(cls, v: dict[str, tuple[str | IntentCase, ...]]) -> dict[str, tuple[str | IntentCase, ...]]:
        for policy, entries in v.items():
            names = [e if isinstance(e, str) else e.name for e in entries]
            for e in entries:
                if isinstance(e, str):
                    parse_intent(e)
            if len(set(names)) != len(names):
                raise ValueError(f"intents[{policy!r}] names a case twice: {names}")
        return v

    def cases(self, policy: str) -> dict[str, Any]:
        """The filtered cases of ``policy`` in order: case name -> core intent (a label's name is
        the label; {} for a policy without cases)."""
        out: dict[str, Any] = {}
        for e in self.intents.get(policy, ()):
            if isinstance(e, str):
                out[e] = parse_intent(e)
            else:
                out[e.name] = parse_intent(e.intent, allow_import=list(self.intent_modules))
        return out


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


def _given(value: Any, key: str, default: Any) -> Any:
    """``value[key]`` of raw input (a dict or a model), ``default`` when absent."""
    if isinstance(value, BaseModel):
        return getattr(value, key, default)
    if isinstance(value, Mapping):
        return value.get(key, default)
    return default


_INT = TypeAdapter(int)


def _as_int(value: Any, least: int) -> int | None:
    """A raw value as the int its field will hold (pydantic's lax int: ``"3"`` and ``3.0`` are 3)
    when it is >= ``least``, else None (the field's own check reports it)."""
    try:
        number = _INT.validate_python(value)
    except ValidationError:
        return None
    return number if number >= least else None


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
    gripper: GripperOverrides = Field(
        default_factory=GripperOverrides, description="GripperConfig overrides of every episode after the grasp "
        "(training, labels, evaluation; e.g. {'grip_force': 10, 'pad_friction': [0.3, 0.005, 0.0001]}), on top of "
        "the hold's: the TAGs are collected with the default (firm) gripper, and a weaker hold acts from the first "
        "control step")
    hold: Literal["authors", "firm"] = Field(
        default="authors", description="the named hold of every episode after the grasp (domains.hooks.sim.gripper."
        "HOLDS): 'authors' (9 N per finger x pad friction 0.3, drops near the GAM authors' rate) or 'firm' (the "
        "gripper's defaults, 2 x 20 N x 1.0; every run folder made before this field: a config.json without it "
        "is read as 'firm')")
    seeds: Seeds | None = Field(default=None, description="every stage's seed; derived from seed when not given "
                                "(filled in before validation, so a validated config always has them)")

    @field_validator("name")
    @classmethod
    def _plain_folder_name(cls, v: str) -> str:
        # '.' and '..' as a folder would name the runs folder itself or its parent
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", v) or v in (".", ".."):
            raise ValueError(f"the run name must be a plain folder name (letters, digits, '_', '.', '-'; "
                             f"not '.' or '..'), got {v!r}")
        return v

    @model_validator(mode="before")
    @classmethod
    def _default_cases_of_the_labelled(cls, data: Any) -> Any:
        """``evaluate.intents`` not given: the default cases of the policies ``label.policies``
        names (a run that labels fewer policies than the default needs no cases of its own)."""
        if not isinstance(data, Mapping):
            return data
        evaluate = data.get("evaluate")
        if isinstance(evaluate, EvaluateSection):
            if "intents" in evaluate.model_fields_set:
                return data
            section = evaluate.model_dump()
        elif evaluate is None or isinstance(evaluate, Mapping):
            if evaluate is not None and "intents" in evaluate:
                return data
            section = dict(evaluate or {})
        else:
            return data  # the field reports it
        policies = _given(data.get("label"), "policies", LabelSection.model_fields["policies"].default)
        if not isinstance(policies, list | tuple) or (all(p in policies for p in _DEFAULT_INTENTS)
                                                      and not any(p in policies for p in _LABELLED_INTENTS)):
            return data
        return {**data, "evaluate": {**section, "intents": {p: c for p, c in {**_DEFAULT_INTENTS,
                                                                               **_LABELLED_INTENTS}.items()
                                                             if p in policies}}}

    @model_validator(mode="before")
    @classmethod
    def _fill_seeds(cls, data: Any) -> Any:
        """Derive the seeds not given from the root seed, before validation (nothing is set on
        the validated model): all of them when ``seeds`` is absent; else the agents' seeds that
        ``train.seeds`` asks beyond those given (fewer keep the first ones)."""
        if not isinstance(data, Mapping):
            return data
        root = _as_int(data.get("seed", cls.model_fields["seed"].default), 0)
        n_agents = _as_int(_given(data.get("train"), "seeds", TrainSection.model_fields["seeds"].default), 1)
        n_eval = _as_int(_given(data.get("evaluate"), "n_seeds", EvaluateSection.model_fields["n_seeds"].default), 1)
        if root is None or n_agents is None or n_eval is None:
            return data  # the fields' own checks report the bad value
        given = data.get("seeds")
        if given is None:
            seeds: Any = {"collect": root, "split": root, "train": derive_seed(root, "train"),
                          "agents": [derive_seed(root, "train", k) for k in range(1, n_agents)],
                          "labels": derive_seed(root, "labels"), "map": derive_seed(root, "map"),
                          "evaluate": [derive_seed(root, "evaluate", k) for k in range(n_eval)]}
            return {**data, "seeds": seeds}
        have = _given(given, "agents", ())
        if not isinstance(have, list | tuple) or len(have) == n_agents - 1:
            return data
        agents = [*have[:n_agents - 1], *(derive_seed(root, "train", k) for k in range(1 + len(have), n_agents))]
        fields = given.model_dump() if isinstance(given, BaseModel) else dict(given)
        return {**data, "seeds": {**fields, "agents": agents}}

    @model_validator(mode="after")
    def _consistent(self) -> RunConfig:
        get_task(self.task)  # UnknownTaskError lists the tasks
        for p in self.evaluate.intents:
            if p not in self.label.policies:
                raise ValueError(f"evaluate.intents names policy {p!r}, which label.policies {list(self.label.policies)} lacks")
        for p in self.label.policies:
            if p in AGENTS and p not in self.train.agents:
                raise ValueError(f"label.policies names agent {p!r}, which train.agents {list(self.train.agents)} lacks")
        seeds = self.resolved_seeds
        if len(seeds.evaluate) != self.evaluate.n_seeds:
            raise ValueError(f"seeds.evaluate has {len(seeds.evaluate)} seeds, evaluate.n_seeds is "
                             f"{self.evaluate.n_seeds}")
        if len(set((seeds.train, *seeds.agents))) != self.train.seeds:
            raise ValueError(f"the agents' training seeds {[seeds.train, *seeds.agents]} must be distinct")
        return self

    def episode_gripper(self) -> GripperOverrides:
        """The gripper of every episode after the grasp, as overrides of the default (firm)
        :class:`~domains.hooks.sim.gripper.GripperConfig`: the hold's
        (:data:`~domains.hooks.sim.gripper.HOLDS`) with ``gripper`` on top (empty for the firm
        hold without overrides)."""
        from domains.hooks.sim.gripper import HOLDS

        return GripperOverrides(**{**HOLDS[self.hold], **self.gripper.keywords()})

    def gripper_items(self) -> tuple[tuple[str, Any], ...]:
        """:meth:`episode_gripper` as a :class:`~domains.hooks.experiments.labels.RolloutJob`
        holds it (:meth:`GripperOverrides.as_items`; () for the firm hold without overrides)."""
        return self.episode_gripper().as_items()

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
        """``seeds`` (always set on a validated config: :meth:`_fill_seeds`)."""
        if self.seeds is None:  # only a model built without validation (model_construct) lacks them
            raise InvalidConfigError("this RunConfig has no seeds (built without validation)")
        return self.seeds

    def fingerprint(self, stage: str) -> str:
        """SHA-256 of what ``stage`` depends on (module docstring; the stage's
        :data:`STAGE_INPUTS` entry says which part of the config, :func:`fingerprinted` the
        JSON hashed, at the layout :func:`fingerprint_version` says)."""
        inputs = STAGE_INPUTS.get(stage)
        if inputs is None:
            raise InvalidConfigError(f"unknown stage {stage!r}; expected one of {', '.join(STAGE_INPUTS)}")
        upstream = self.fingerprint(inputs.needs[0]) if inputs.needs else ""
        return stage_fingerprint(stage, upstream, inputs.fingerprinted(self))

    def fingerprint_version(self, stage: str) -> int:
        """The layout ``stage``'s fingerprint hashes (:func:`fingerprint_version`)."""
        return fingerprint_version(self, stage)

    def agent_fingerprint(self, policy: str, seed: int) -> str:
        """SHA-256 of what one policy the train stage makes depends on: the collection
        (``fp(collect)``), the policy's name (``CM``, ``HM``, ``FixedCM``, ``AffCM``, ``AffSeq``)
        and training seed, the ``train`` section but for ``train.agents`` and ``train.seeds``
        (which policies and how many seeds the run trains), and the episode's gripper (hold and
        overrides, :meth:`gripper_items`). Adding an agent or a training seed to a run therefore
        leaves every trained policy's fingerprint as it was, and the train stage keeps them
        (issue 24); changing its steps, learner, observation or gripper, or the collection,
        trains it again. The ``train`` section is hashed at the train stage's layout
        (:func:`fingerprint_version`), so a field added later holds its implied value unhashed."""
        train = _dump(self, "train", self.fingerprint_version("train"))
        for field in ("agents", "seeds"):
            train.pop(field, None)
        train["dqn"] = _as_json(self.train.dqn.keywords())
        section = {"policy": str(policy), "seed": int(seed), "train": train,
                   "gripper": _as_json([list(item) for item in self.gripper_items()])}
        return stage_fingerprint("agent", self.fingerprint("collect"), section)

    def agent_identity(self, policy: str, seed: int) -> dict[str, str]:
        """The identity a trained policy's meta records: its :meth:`agent_fingerprint` (what
        :func:`agent_identity_problems` checks) and, for the reader, the train stage's
        fingerprint of the run that made it (``run_fingerprint``; not checked when the agent
        fingerprint is there, since it changes with ``train.seeds``)."""
        return {"agent_fingerprint": self.agent_fingerprint(policy, seed), "run_fingerprint": self.fingerprint("train")}

    def comparable(self) -> dict[str, Any]:
        """The config without the fields that change no result (the run's name,
        ``evaluate.intent_modules``)."""
        return self.model_dump(mode="json", exclude={"name": True, "evaluate": {"intent_modules"}})

    @classmethod
    def at_scale(cls, scale: str, **fields: Any) -> RunConfig:
        """The configuration of a named scale (:data:`SCALES`), with ``fields`` overriding it
        (sections merged field by field, at every depth)."""
        if scale not in SCALES:
            raise InvalidConfigError(f"unknown scale {scale!r}; expected one of {', '.join(SCALES)}")
        return cls(**_merged(SCALES[scale], fields))

    @classmethod
    def load(cls, path: str | Path) -> RunConfig:
        """The RunConfig a JSON file holds (e.g. a run folder's ``config.json``, older forms
        included); a file that is not UTF-8 JSON of an object raises :class:`RunError`, a bad
        field :class:`~domains.hooks.errors.InvalidConfigError`."""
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
        # a run writes every field; a file without the hold predates it and meant the firm one
        return cls(**{"hold": HOLD_BEFORE_FIELD, **data})


# -- what each stage's results depend on (fingerprinted) -------------------------------------
# Here rather than in the stage registry (domains.hooks.experiments.stages), which is built on
# these records and sits above the stage implementations: the configuration imports no stage.
@dataclass(frozen=True)
class StageInputs:
    """The part of a :class:`RunConfig` one stage's results depend on: the ``sections`` (field
    paths), the JSON of them its fingerprint hashes (``fingerprinted``: :func:`fingerprinted`
    for this stage), and the stage it ``needs`` (none or one: its fingerprint chains into this
    one's)."""

    name: str
    sections: tuple[str, ...]
    needs: tuple[str, ...]
    fingerprinted: Callable[[RunConfig], dict[str, Any]]


def stage_fingerprint(stage: str, upstream: str, section_json: dict[str, Any]) -> str:
    """``sha256(json({"stage": stage, "upstream": upstream, **section_json}))`` (sorted keys),
    ``upstream`` the fingerprint of the stage it needs ("" for none)."""
    blob = json.dumps({"stage": stage, "upstream": upstream, **section_json}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _earlier_train_fingerprints(config: RunConfig, policy: str, seed: int) -> set[str]:
    """The train fingerprints of the runs that would have trained ``policy`` of seed ``seed``
    exactly as ``config`` does: ``config`` with its first n training seeds (``seed`` among them)
    and any set of agents with ``policy`` among them, listed in the run's order or in
    :data:`AGENTS`' (the default's). A run made before agents had fingerprints of their own and
    changed since by its seeds or agents only has one of these."""
    from itertools import combinations

    seeds = config.agent_seeds
    if seed not in seeds or policy not in config.train.agents:
        return set()
    lists = set()
    for order in (tuple(config.train.agents), tuple(AGENTS)):  # the run's order, the canonical one
        others = [a for a in order if a != policy]
        for k in range(len(others) + 1):
            for chosen in combinations(others, k):
                lists.add(tuple(a for a in order if a == policy or a in chosen))
    out = set()
    for n in range(seeds.index(seed) + 1, len(seeds) + 1):
        for agents in sorted(lists):
            fewer = config.model_copy(update={
                "train": config.train.model_copy(update={"agents": agents, "seeds": n}),
                "seeds": config.resolved_seeds.model_copy(update={"agents": tuple(seeds[1:n])})})
            out.add(fewer.fingerprint("train"))
    return out


def agent_identity_problems(name: str, meta: Mapping[str, Any], config: RunConfig, policy: str,
                            seed: int) -> list[str]:
    """Why the trained policy ``name`` whose meta is ``meta`` is not ``config``'s policy
    ``policy`` of training seed ``seed`` by fingerprint ([] when it is): its recorded
    ``agent_fingerprint`` (:meth:`RunConfig.agent_fingerprint`) differs; or, for a policy made
    before agents had fingerprints of their own, which records the train stage's fingerprint
    alone, that ``run_fingerprint`` is neither this configuration's nor that of this
    configuration with fewer training seeds or agents (:func:`_earlier_train_fingerprints`: so a
    one-seed run made before grows to three seeds and another agent keeping its agents; any
    other change of the train section trains them again); or it records neither."""
    if "agent_fingerprint" in meta:
        want = config.agent_fingerprint(policy, seed)
        return [] if meta["agent_fingerprint"] == want else [
            f"{name}: agent_fingerprint is {meta['agent_fingerprint']!r}, the run's is {want!r} (another "
            f"collection, training seed, train setting or gripper)"]
    if "run_fingerprint" in meta:
        want = config.fingerprint("train")
        if meta["run_fingerprint"] == want or meta["run_fingerprint"] in _earlier_train_fingerprints(config, policy,
                                                                                                    seed):
            return []
        return [f"{name}: run_fingerprint is {meta['run_fingerprint']!r}, the run's is {want!r} (made before "
                f"agents had fingerprints of their own: any change of the train section but more seeds or agents)"]
    return [f"{name}: records no agent_fingerprint or run_fingerprint"]


FINGERPRINT_VERSION = 4
"""The newest layout of the fingerprinted JSON (:func:`fingerprinted`). Layout 1 is the one of
every run folder made before layouts had versions (frozen: :func:`_layout_1`); layout ``v >= 2``
hashes ``{"fingerprint_version": v, PATH: value, ...}`` for each config path of the stage's
``sections``, every field included but those added after ``v`` (:data:`FIELD_VERSIONS`)."""

FIELD_VERSIONS: dict[str, tuple[int, Any]] = {
    "train.fixed": (2, {}),
    "train.affordance": (2, {}),
    "hold": (3, "firm"),
    "evaluate.drop_guarantees": (4, ()),
}
"""Fields added to the configuration after layout 1, by dotted path: (the first layout that
hashes the field, the value every earlier layout implies: the behaviour before the field
existed). A stage hashes at the oldest layout in which each of its fields holds what that
layout implies (:func:`fingerprint_version`), so a folder made before a field existed keeps its
fingerprints while the field keeps that value, and a config that sets it hashes at a layout that
names it. Adding a field to a section means adding it here with the next version (and raising
:data:`FINGERPRINT_VERSION`), or to :data:`UNHASHED_FIELDS` when it changes no result."""

HOLD_BEFORE_FIELD = "firm"
"""The hold of every configuration written before ``hold`` existed (layouts 1 and 2 imply it;
:meth:`RunConfig.load` reads a file without the field with it)."""

UNHASHED_FIELDS: frozenset[str] = frozenset({"name", "evaluate.intent_modules"})
"""Fields that change no result: in no fingerprint (the run's name; the modules a configured
intent may import, since the intent's JSON already names its class)."""

LAYOUT_1_FIELDS: frozenset[str] = frozenset({
    "task", "grasps", "seed",
    "collect.scenes_per_shard", "collect.grasps_per_scene", "collect.camera_backend", "collect.train",
    "collect.validation",
    "train.agents", "train.steps", "train.n_envs", "train.dqn", "train.observation", "train.seeds",
    "label.policies", "label.rollouts", "label.slm_lift_height", "label.max_actions", "label.chunk_rows",
    "map.learners", "map.n_threads", "map.mlp.hidden_sizes", "map.mlp.batch_size", "map.mlp.learning_rate",
    "map.mlp.weight_decay", "map.mlp.steps_grid", "map.gb.iter_grid", "map.gb.learning_rate",
    "map.gb.max_leaf_nodes", "map.gb.min_samples_leaf",
    "evaluate.n_seeds", "evaluate.draws", "evaluate.intents", "evaluate.confidence", "evaluate.guarantees",
    "evaluate.guarantee_confidence", "evaluate.guarantee_min_accepted",
    "gripper",
    "seeds.collect", "seeds.split", "seeds.train", "seeds.agents", "seeds.labels", "seeds.map", "seeds.evaluate",
})
"""The configuration's fields (in today's names) as layout 1 knew them. Every field of
:class:`RunConfig` is here, in :data:`FIELD_VERSIONS` or in :data:`UNHASHED_FIELDS`
(tests/hooks/experiments/test_config.py checks it)."""


def field_paths(model: type[BaseModel], prefix: str = "") -> list[str]:
    """Every field of ``model`` as a dotted path, into nested sections (not into overrides,
    mappings or values): ``map.mlp.hidden_sizes``, ``train.dqn``, ``gripper``, ..."""
    out = []
    for name, info in model.model_fields.items():
        kind = _section_type(info.annotation)
        out += field_paths(kind, f"{prefix}{name}.") if kind is not None else [prefix + name]
    return out


def _section_type(annotation: Any) -> type[BaseModel] | None:
    """The nested section class an annotation names (``X`` or ``X | None``), else None;
    overrides (:class:`_Overrides`) are values, not sections."""
    import types
    import typing

    args = typing.get_args(annotation) if isinstance(annotation, types.UnionType) or \
        typing.get_origin(annotation) is typing.Union else (annotation,)
    kinds = [a for a in args if a is not type(None)]
    if len(kinds) == 1 and isinstance(kinds[0], type) and issubclass(kinds[0], FrozenConfig) \
            and not issubclass(kinds[0], _Overrides):
        return kinds[0]
    return None


def _value_at(config: RunConfig, path: str) -> Any:
    value: Any = config
    for part in path.split("."):
        value = getattr(value, part)
    return value


def _as_json(value: Any) -> Any:
    return json.loads(json.dumps(value.model_dump(mode="json") if isinstance(value, BaseModel) else value,
                                 default=list))


def _later_fields(version: int) -> set[str]:
    return {p for p, (v, _) in FIELD_VERSIONS.items() if v > version}


def _dump(config: RunConfig, path: str, version: int) -> Any:
    """The JSON of ``config``'s field or section ``path`` without the fields layout ``version``
    does not hash (unhashed ones, those added after it)."""
    data = _as_json(_value_at(config, path))
    for field in (_later_fields(version) | UNHASHED_FIELDS):
        if field.startswith(path + "."):
            node = data
            *parents, last = field[len(path) + 1:].split(".")
            for part in parents:
                node = node.get(part, {}) if isinstance(node, dict) else {}
            if isinstance(node, dict):
                node.pop(last, None)
    return data


def fingerprint_version(config: RunConfig, stage: str) -> int:
    """The oldest layout that can express ``stage``'s part of ``config``: 1 unless a field of
    its sections added later (:data:`FIELD_VERSIONS`) holds another value than an older layout
    implies, then the first layout that hashes every such field."""
    sections = STAGE_INPUTS[stage].sections
    version = 1
    for path, (added, implied) in FIELD_VERSIONS.items():
        if any(path == s or path.startswith(s + ".") for s in sections) and \
                _as_json(_value_at(config, path)) != _as_json(implied):
            version = max(version, added)
    return version


def fingerprinted(config: RunConfig, stage: str, version: int | None = None) -> dict[str, Any]:
    """The JSON ``stage``'s fingerprint hashes (beside its name and upstream fingerprint), at
    layout ``version`` (default: :func:`fingerprint_version`). Layout 1 is :func:`_layout_1`;
    a layout ``v >= 2`` is ``{"fingerprint_version": v, PATH: JSON, ...}`` over the stage's
    sections, without the fields added after ``v`` or that change no result.

    Raises:
        InvalidConfigError: an unknown stage, or a layout that cannot express the config (a
        field added later that holds another value than the layout implies).
    """
    if stage not in STAGE_INPUTS:
        raise InvalidConfigError(f"unknown stage {stage!r}; expected one of {', '.join(STAGE_INPUTS)}")
    least = fingerprint_version(config, stage)
    version = least if version is None else version
    if not least <= version <= FINGERPRINT_VERSION:
        raise InvalidConfigError(f"fingerprint layout {version} cannot express the {stage} stage of this "
                                 f"configuration (layouts {least} to {FINGERPRINT_VERSION} can)")
    if version == 1:
        return _layout_1(config, stage)
    later = _later_fields(version)
    return {"fingerprint_version": version,
            **{path: _dump(config, path, version) for path in STAGE_INPUTS[stage].sections if path not in later}}


def _layout_1(config: RunConfig, stage: str) -> dict[str, Any]:
    """Layout 1 (frozen, as every run folder made before layouts had versions hashed it):

    * collect: ``task``, ``grasps``, ``seeds`` [collect, split], ``collect``;
    * train: ``seed`` (seeds.train), ``train`` (``dqn`` as the DQNConfig keywords it sets), with
      ``train.seeds`` and ``agent_seeds`` only when an agent has more than one seed, and
      ``gripper`` (its overrides) only when one is set;
    * label: ``seed``, ``label``; evaluate: ``seeds``, ``evaluate`` (its cases as written);
    * map: ``seed`` and ``map`` flat (one section for both learners, boosting's keys ``gb_``);
    * report: nothing.
    """
    s = config.resolved_seeds
    if stage == "collect":
        return {"task": config.task, "grasps": config.grasps, "seeds": [s.collect, s.split],
                "collect": _dump(config, "collect", 1)}
    if stage == "train":
        train = _dump(config, "train", 1)
        train["dqn"] = _as_json(config.train.dqn.keywords())
        more: dict[str, Any] = {"gripper": config.gripper.overrides()} if config.gripper else {}
        if train["seeds"] == 1:
            del train["seeds"]
        else:
            more["agent_seeds"] = list(s.agents)
        return {"seed": s.train, "train": train, **more}
    if stage == "label":
        return {"seed": s.labels, "label": _dump(config, "label", 1)}
    if stage == "map":
        section = _dump(config, "map", 1)
        flat = {k: v for k, v in section.items() if k not in MAP_LEARNERS}
        for key, (learner, name) in MAP_FLAT_KEYS.items():
            flat[key] = section[learner][name]
        return {"seed": s.map, "map": flat}
    if stage == "evaluate":
        return {"seeds": list(s.evaluate), "evaluate": _dump(config, "evaluate", 1)}
    return {}


STAGE_INPUTS: dict[str, StageInputs] = {s.name: s for s in (
    StageInputs("collect", ("task", "grasps", "seeds.collect", "seeds.split", "collect"), (),
                partial(fingerprinted, stage="collect")),
    StageInputs("train", ("seeds.train", "seeds.agents", "train", "gripper", "hold"), ("collect",),
                partial(fingerprinted, stage="train")),
    StageInputs("label", ("seeds.labels", "label"), ("train",), partial(fingerprinted, stage="label")),
    StageInputs("map", ("seeds.map", "map"), ("label",), partial(fingerprinted, stage="map")),
    StageInputs("evaluate", ("seeds.evaluate", "evaluate"), ("map",), partial(fingerprinted, stage="evaluate")),
    StageInputs("report", (), ("evaluate",), partial(fingerprinted, stage="report")),
)}
"""The pipeline's stages in order, each after the stage it needs, by name."""

STAGES: tuple[str, ...] = tuple(STAGE_INPUTS)
"""The pipeline's stages, in order (also ``stages.STAGES``, the registry's names)."""


def _json_kind(value: Any) -> str:
    """The JSON type name of a parsed value (for messages)."""
    names = {dict: "object", list: "list", str: "string", bool: "boolean", type(None): "null"}
    return names.get(type(value), "number")


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` written into it, section by section at every depth (a value that
    is not a dict on either side replaces the other)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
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
        "map": {"n_threads": 2, "mlp": {"hidden_sizes": [512, 512, 256], "batch_size": 1024, "learning_rate": 1e-3,
                                        "weight_decay": 0.0, "steps_grid": [10_000]}},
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


# -- generic overrides: --set section.field=value -------------------------------------------
def _setting_value(text: str) -> Any:
    """A ``--set`` value: JSON when it parses (numbers, true/false/null, lists, objects, quoted
    strings), else the text itself (``3C``, ``I:0.8``, ``egocentric``)."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def _mapping_field(annotation: Any) -> type[_Overrides] | bool:
    """For a field that holds a mapping: its overrides class, or True for a plain dict
    (``label.rollouts``, ``evaluate.intents``, ``train.fixed``, ``train.affordance``); False for any other value."""
    if isinstance(annotation, type) and issubclass(annotation, _Overrides):
        return annotation
    import typing

    return typing.get_origin(annotation) is dict


def _resolved_path(path: str) -> tuple[list[str], list[Any]]:
    """``path``'s parts (older flat map keys read as their learner's field) and, per part, the
    model field's default JSON where the part is a mapping field (None elsewhere); an unknown
    part raises :class:`InvalidConfigError` naming it and what is there."""
    parts = path.split(".")
    if any(not p for p in parts):
        raise InvalidConfigError(f"--set {path!r}: expected a dotted path of field names, e.g. train.steps")
    if len(parts) >= 2 and parts[0] == "map" and parts[1] in MAP_FLAT_KEYS:
        parts = ["map", *MAP_FLAT_KEYS[parts[1]], *parts[2:]]
    defaults: list[Any] = []
    model: type[BaseModel] | None = RunConfig
    k = 0
    while k < len(parts):
        part, where = parts[k], ".".join(parts[:k]) or "the configuration"
        if model is None:
            raise InvalidConfigError(f"--set {path!r}: {where} is a value, not a section (set it whole: "
                                     f"--set {where}=JSON)")
        if part not in model.model_fields:
            raise InvalidConfigError(f"--set {path!r}: {where} has no field {part!r} (its fields: "
                                     f"{', '.join(model.model_fields)})")
        info = model.model_fields[part]
        kind = _mapping_field(info.annotation)
        section = _section_type(info.annotation)
        if kind is not False and k + 1 < len(parts):
            defaults.append(_as_json(info.get_default(call_default_factory=True)))
            if kind is not True:  # an overrides class: the next part is one of its fields
                assert isinstance(kind, type)
                model = kind
            else:  # a plain dict: any key, then its value whole
                defaults.append(None)
                k += 1
                model = None
        else:
            defaults.append(None)
            model = section
        k += 1
    return parts, defaults


def apply_settings(data: Mapping[str, Any], settings: Sequence[str]) -> dict[str, Any]:
    """``data`` (RunConfig fields as JSON holds them) with each ``SECTION.FIELD=VALUE`` of
    ``settings`` written in (``gam run --set``), before validation: the value is JSON when it
    parses, else the text; the path may reach into a section (``map.mlp.hidden_sizes``), the
    overrides (``train.dqn.learning_rate``, ``gripper.grip_force``) or a mapping's key
    (``evaluate.intents.CM``, ``label.rollouts.SLM``), a mapping not given starting from its
    default. Setting ``seed`` or ``evaluate.n_seeds`` drops recorded ``seeds`` (derived again).

    Raises:
        InvalidConfigError: a setting without ``=`` or naming no field (one line, naming it).
    """
    out = json.loads(json.dumps(dict(data), default=list))
    for text in settings:
        path, sep, raw = text.partition("=")
        if not sep or not path.strip():
            raise InvalidConfigError(f"--set {text!r}: expected SECTION.FIELD=VALUE, e.g. train.steps=20000")
        parts, defaults = _resolved_path(path.strip())
        node = out
        for part, default in zip(parts[:-1], defaults[:-1], strict=True):
            child = node.get(part)
            if not isinstance(child, dict):
                child = dict(default) if isinstance(default, dict) else {}
                node[part] = child
            node = child
        node[parts[-1]] = _setting_value(raw)
        if parts in (["seed"], ["evaluate", "n_seeds"]) and not any(s.startswith("seeds.") for s in settings):
            out.pop("seeds", None)
    return out
