"""``EnvConfig``: what a hook environment is made of, as one frozen pydantic model.

The environment is split the way dm_control splits ``Physics`` and ``Task``
(:mod:`domains.hooks.rl.physics`, :mod:`domains.hooks.rl.tasks`,
:mod:`domains.hooks.rl.observations`), and so is its configuration:

* ``physics`` (:class:`PhysicsSpec`): the hook set (``"3C"``...), the motion primitives (CM or
  HM and their :class:`MotionConfig`), the gripper, MuJoCo's options and the scene layout;
* ``task`` (:class:`SeparationTaskConfig` or :class:`EndToEndTaskConfig`, told apart by
  ``name``): the MDP run on that physics: episode length, reward terms;
* ``observation``: the name of a registered observation builder (``"world"``, ``"egocentric"``),
  looked up in :data:`~domains.hooks.rl.observations.OBSERVATIONS` when the environment is
  built (these records import none of the parts they name, so a name registered later counts);
* ``starts`` (:class:`StartsConfig`): how a fresh start is generated when none is recorded
  (tangle, scripted grasp, attempts). Recorded starts are data, not configuration: they are
  the environment's ``initial_states`` argument.

``HookDisentangleEnv(config=EnvConfig(...))`` builds from it; the keyword form
``HookDisentangleEnv(task="3C", max_actions=3, ...)`` builds the same config through
:func:`env_config`. A bad value raises :class:`~domains.hooks.errors.InvalidConfigError` naming
the field; an unknown hook set :class:`~domains.hooks.errors.UnknownTaskError`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, field_validator

from domains.hooks.config import FrozenConfig
from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.actions import ACTION_SPACES, MotionConfig
from domains.hooks.sim.config import PhysicsConfig, SceneConfig
from domains.hooks.sim.geometry import get_task
from domains.hooks.sim.grasp_script import GraspScriptConfig
from domains.hooks.sim.gripper import GripperConfig
from domains.hooks.sim.tangles import TangleConfig

__all__ = ["DEFAULT_GRASP_REWARD", "DEFAULT_START_HEIGHT", "EndToEndTaskConfig", "EnvConfig", "PhysicsSpec",
           "SeparationTaskConfig", "StartsConfig", "TaskConfig", "env_config"]

DEFAULT_GRASP_REWARD = 0.1
"""c, the end-to-end reward per step that ends with a hook held (:mod:`domains.hooks.rl.end_to_end`: why 0.1)."""
DEFAULT_START_HEIGHT = 0.15
"""Start height of the end-to-end tip above the plate (m): its pads (0.037 m long) then clear
every 2C pile of the fresh tangles of seeds 0-49, whose tallest hook box reaches 0.122 m (the
90th percentile 0.100 m); at 0.10 m the gripper touched a hook in 5 of those 50."""

_Finite = Annotated[float, Field(strict=True)]  # an int or a float, never a bool or a string
_Count = Annotated[int, Field(strict=True, ge=1)]


class PhysicsSpec(FrozenConfig):
    """The simulated world and what the gripper can do in it (module docstring)."""

    hooks: str = Field(default="3C", description="the hook set: a task id of domains.hooks.sim.geometry")
    action_space: str = Field(default="CM", description="the motion primitives: 'CM' (12) or 'HM' (25)")
    physics: PhysicsConfig = PhysicsConfig()
    scene: SceneConfig = SceneConfig()
    gripper: GripperConfig = GripperConfig()
    motion: MotionConfig = MotionConfig()

    @field_validator("hooks")
    @classmethod
    def _known_hooks(cls, value: str) -> str:
        get_task(value)  # UnknownTaskError (a KeyError: pydantic lets it through as it is)
        return value

    @field_validator("action_space")
    @classmethod
    def _known_space(cls, value: str) -> str:
        if value not in ACTION_SPACES:
            raise InvalidConfigError(f"unknown action space {value!r}; expected one of {', '.join(ACTION_SPACES)}")
        return value


class _RewardTerms(FrozenConfig):
    sigma: _Finite = Field(default=-1.0, description="weight of the movement d_t (paper: -1)")
    r_success: _Finite = Field(default=10.0, description="outcome reward of a success")
    r_fail: _Finite = Field(default=-10.0, description="outcome reward of a failure that ends the episode")
    movement_measure: Literal["translation", "paper"] = Field(
        default="translation", description="d_t: mean centre translation, or the authors' metres-plus-quaternion")


class SeparationTaskConfig(_RewardTerms):
    """The paper's episode (section 4.4): a hook is grasped at the start; N actions, then a
    0.1 m lift decides success (:class:`~domains.hooks.rl.env.SeparationTask`)."""

    name: Literal["separation"] = "separation"
    max_actions: _Count = Field(default=3, description="N, actions before the final lift")


class EndToEndTaskConfig(_RewardTerms):
    """The end-to-end baseline (section 4.4): grasp and separate from an open gripper above the
    pile (:class:`~domains.hooks.rl.end_to_end.EndToEndTask`)."""

    name: Literal["end_to_end"] = "end_to_end"
    max_actions: _Count = Field(default=30, description="N, actions before the final lift")
    grasp_reward: _Finite = Field(default=DEFAULT_GRASP_REWARD, description="c, per step ending with a hook held")
    start_height: _Finite = Field(default=DEFAULT_START_HEIGHT, ge=0.03, le=0.25,
                                  description="tip above the plate at the start (m)")


TaskConfig = Annotated[SeparationTaskConfig | EndToEndTaskConfig, Field(discriminator="name")]


class StartsConfig(FrozenConfig):
    """How a start is generated when none is recorded: a fresh tangle (``tangle``) and, for the
    separation task, the built-in grasp (``grasp``), over up to ``max_start_attempts`` tangles."""

    tangle: TangleConfig = TangleConfig()
    grasp: GraspScriptConfig = GraspScriptConfig()
    max_start_attempts: _Count = 20


class EnvConfig(FrozenConfig):
    """A whole hook environment (module docstring). ``EnvConfig()`` is the paper's 3C CM env."""

    physics: PhysicsSpec = PhysicsSpec()
    task: TaskConfig = SeparationTaskConfig()
    observation: str = Field(default="world", min_length=1,
                             description="a registered observation builder (looked up when the env is built)")
    starts: StartsConfig = StartsConfig()
    render_mode: Literal["rgb_array"] | None = None
    render_size: tuple[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1)]] = (320, 240)


# keyword of the environments' constructors -> (section, field) of EnvConfig
_KEYWORDS: dict[str, tuple[str | None, str]] = {
    "task": ("physics", "hooks"), "action_space": ("physics", "action_space"), "physics": ("physics", "physics"),
    "scene": ("physics", "scene"), "gripper": ("physics", "gripper"), "motion": ("physics", "motion"),
    "max_actions": ("task", "max_actions"), "sigma": ("task", "sigma"), "r_success": ("task", "r_success"),
    "r_fail": ("task", "r_fail"), "movement_measure": ("task", "movement_measure"),
    "grasp_reward": ("task", "grasp_reward"), "start_height": ("task", "start_height"),
    "tangle": ("starts", "tangle"), "grasp": ("starts", "grasp"),
    "max_start_attempts": ("starts", "max_start_attempts"),
    "observation": (None, "observation"), "render_mode": (None, "render_mode"), "render_size": (None, "render_size"),
}
_TASK_CONFIGS: dict[str, type[SeparationTaskConfig] | type[EndToEndTaskConfig]] = {
    "separation": SeparationTaskConfig, "end_to_end": EndToEndTaskConfig}


def env_config(config: EnvConfig | None = None, *, task_name: str = "separation", **keywords: Any) -> EnvConfig:
    """The :class:`EnvConfig` of the constructors' keyword form.

    Without ``config``: the defaults of task ``task_name`` with every keyword that is not None
    set (None keeps the default, as the constructors always did). With ``config``: that config;
    a keyword given beside it must agree with it (``gymnasium.make(id, config=...)`` passes the
    id's hook set as ``task``), else :class:`InvalidConfigError` names both values.
    """
    unknown = sorted(set(keywords) - set(_KEYWORDS))
    if unknown:
        raise InvalidConfigError(f"unknown environment keywords {unknown}; expected some of {sorted(_KEYWORDS)}")
    given = {k: v for k, v in keywords.items() if v is not None}
    if config is not None:
        if not isinstance(config, EnvConfig):
            raise InvalidConfigError(f"config must be an EnvConfig, got {type(config).__name__}")
        for key, value in given.items():
            section, name = _KEYWORDS[key]
            holder = config if section is None else getattr(config, section)
            have = getattr(holder, name, None)
            if have != value:
                where = name if section is None else f"{section}.{name}"
                raise InvalidConfigError(f"{key}={value!r} contradicts config.{where}={have!r}")
        return config
    if task_name not in _TASK_CONFIGS:
        raise InvalidConfigError(f"unknown task {task_name!r}; expected one of {sorted(_TASK_CONFIGS)}")
    sections: dict[str, dict[str, Any]] = {"physics": {}, "task": {}, "starts": {}}
    top: dict[str, Any] = {}
    for key, value in given.items():
        section, name = _KEYWORDS[key]
        (top if section is None else sections[section])[name] = value
    if "render_size" in top:
        top["render_size"] = tuple(top["render_size"])
    return EnvConfig(physics=PhysicsSpec(**sections["physics"]), task=_TASK_CONFIGS[task_name](**sections["task"]),
                     starts=StartsConfig(**sections["starts"]), **top)
