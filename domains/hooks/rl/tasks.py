"""Episode tasks of the hook environments (dm_control's ``Task``), registered by name, and the
records they report: :class:`StepOutcome` per action and :class:`EpisodeOutcome` per episode.

A task runs an MDP on a :class:`~domains.hooks.rl.physics.HookPhysics`: it starts an episode
(``initialize_episode``: a recorded or a generated start), applies one action and judges it
(``step`` -> :class:`StepOutcome`: what happened, the reward terms, whether the episode ended)
and writes the step's ``info`` dict. It owns no observation (the builders of
:mod:`domains.hooks.rl.observations` do) and no gymnasium plumbing (the environment does).

Registered tasks (:data:`TASKS`; ``EnvConfig.task.name``):

* ``"separation"``: the paper's episode, :class:`~domains.hooks.rl.env.SeparationTask`;
* ``"end_to_end"``: grasp and separate, :class:`~domains.hooks.rl.end_to_end_task.EndToEndTask`
  (re-exported by :mod:`domains.hooks.rl.end_to_end`).

Each is registered by the module that defines it; :mod:`domains.hooks.rl.env` imports both, so
they are registered whenever an environment can be built. This module imports neither (the
registry sits below the tasks and the environments that use it).

:class:`EpisodeOutcome` is the one record of an episode's outcome: the environment keeps it
up to date after every step (``env.episode_outcome``) and the rollout simulator
(:class:`~domains.hooks.experiments.rollouts.HookRolloutSimulator`) reads its measurements
from it, adding an SLM lift of its own with :meth:`EpisodeOutcome.after_lift`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.sim.measurements import Movement

if TYPE_CHECKING:
    from domains.hooks.rl.env_config import StartsConfig
    from domains.hooks.rl.physics import HookPhysics

__all__ = ["NO_MOVEMENT", "TASKS", "EpisodeOutcome", "EpisodeTask", "StepOutcome", "TaskFactory",
           "check_state", "make_task", "register_task", "tuple_of_starts"]

NO_MOVEMENT = Movement(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class StepOutcome:
    """What one action did and how the task judged it.

    ``moved``: the non-grasped (or non-held) hooks' movement during the action;
    ``lift_moved``: during the final lift (zero without one). ``lost_in_lift``: the hook was
    held before the final lift and is not after it. ``held_hook``: for a task without a fixed
    grasped hook, the hook held after the step (None: nothing held); ``grasped_hook``: the fixed
    grasped hook of a task that has one. ``reward_grasp``: None for a task without that term.
    """

    action_name: str
    reward: float
    reward_movement: float
    reward_outcome: float
    terminated: bool
    dropped: bool
    out_of_workspace: bool
    success: bool
    lifted: bool
    unstable: bool
    moved: Movement
    lift_moved: Movement
    finger_width: float
    physics_steps: int
    actions_taken: int
    lost_in_lift: bool = False
    grasped_hook: int | None = None
    held_hook: int | None = None
    reward_grasp: float | None = None


@dataclass(frozen=True)
class EpisodeOutcome:
    """An episode's outcome so far: the hook measurements (success, drop, NGOM) and the flags.

    ``drop``: the hook dropped during an action or was lost in the final lift; ``ngom``: the sum
    over the episode's motions (actions and the final lift) of the non-grasped hooks' mean
    centre translation (m); ``ngom_rotation``: the same sum of their mean rotation (rad).
    """

    success: bool = False
    drop: bool = False
    ngom: float = 0.0
    ngom_rotation: float = 0.0
    unstable: bool = False
    out_of_workspace: bool = False

    def after_step(self, step: StepOutcome) -> EpisodeOutcome:
        """This outcome with ``step`` added (its lift included)."""
        return EpisodeOutcome(
            success=self.success or step.success,
            drop=self.drop or step.dropped or step.lost_in_lift,
            ngom=self.ngom + (step.moved.translation + step.lift_moved.translation),
            ngom_rotation=self.ngom_rotation + (step.moved.rotation + step.lift_moved.rotation),
            unstable=self.unstable or step.unstable,
            out_of_workspace=self.out_of_workspace or step.out_of_workspace)

    def after_lift(self, *, unstable: bool, success: bool = False, dropped: bool = False,
                   out_of_workspace: bool = False, moved: Movement = NO_MOVEMENT) -> EpisodeOutcome:
        """This outcome after a final lift outside the task (an SLM policy's). An unstable lift
        adds only the flag: nothing measured after it means anything."""
        if unstable:
            return dataclasses.replace(self, unstable=True)
        return EpisodeOutcome(
            success=self.success or success, drop=self.drop or dropped,
            ngom=self.ngom + moved.translation, ngom_rotation=self.ngom_rotation + moved.rotation,
            unstable=self.unstable, out_of_workspace=self.out_of_workspace or out_of_workspace)

    def measurements(self) -> dict[str, float]:
        """``success``, ``drop``, ``ngom``, ``ngom_rotation``, ``unstable``, ``out_of_workspace`` as
        floats (0/1 for the flags): what :meth:`HookRolloutSimulator.measure` returns."""
        return {"success": float(self.success), "drop": float(self.drop), "ngom": self.ngom,
                "ngom_rotation": self.ngom_rotation, "unstable": float(self.unstable),
                "out_of_workspace": float(self.out_of_workspace)}


class EpisodeTask(Protocol):
    """What the environment asks of a task (module docstring)."""

    name: str
    max_actions: int
    action_names: tuple[str, ...]
    with_grasp: bool  # a fixed grasped hook per episode (the observation's one-hot, egocentric order)

    @property
    def grasped(self) -> int | None: ...

    @property
    def baseline(self) -> tuple[int, ...]: ...

    @property
    def current_start(self) -> Any: ...

    def initialize_episode(self, rng: np.random.Generator, start: Any | None) -> dict[str, Any]: ...

    def step(self, index: int) -> StepOutcome: ...

    def info(self, step: StepOutcome) -> dict[str, Any]: ...


TaskFactory = Callable[["HookPhysics", Any, "StartsConfig", "Sequence[Any] | Callable[..., Any] | None"],
                       EpisodeTask]
TASKS: dict[str, TaskFactory] = {}
"""The registered tasks by name (``EnvConfig.task.name``): ``factory(physics, task_config,
starts_config, initial_states) -> task``. Filled by the modules that define the tasks; importing
:mod:`domains.hooks.rl.env` registers both built-in ones (module docstring)."""


def register_task(name: str, factory: TaskFactory) -> None:
    """Register ``factory`` under ``name``; a name taken by another factory raises."""
    if not isinstance(name, str) or not name:
        raise InvalidConfigError(f"a task name must be a non-empty string, got {name!r}")
    if TASKS.get(name, factory) is not factory:
        raise InvalidConfigError(f"task {name!r} is already registered")
    TASKS[name] = factory


def make_task(name: str, physics: HookPhysics, config: Any, starts: StartsConfig,
              initial_states: Sequence[Any] | Callable[..., Any] | None) -> EpisodeTask:
    """The task registered as ``name``, built by its factory; an unregistered name raises."""
    try:
        factory = TASKS[name]
    except KeyError:
        raise InvalidConfigError(f"unknown task {name!r}; expected one of {sorted(TASKS)}") from None
    return factory(physics, config, starts, initial_states)


def tuple_of_starts(initial_states: Sequence[Any] | Callable[..., Any] | None,
                    check: Callable[[Any], None], what: str) -> tuple[Any, ...] | Callable[..., Any] | None:
    """``initial_states`` as the tasks keep it: None, a callable, or a non-empty checked tuple."""
    if initial_states is None or callable(initial_states):
        return initial_states
    starts = tuple(initial_states)
    if not starts:
        raise InvalidConfigError(f"initial_states must not be empty (pass None to generate {what})")
    for s in starts:
        check(s)
    return starts


def check_state(physics: HookPhysics, state: Any, what: str) -> None:
    """``state`` is a finite ``mjSTATE_INTEGRATION`` vector of ``physics``'s model."""
    state = np.asarray(state)
    if state.shape != (physics.state_size,):
        raise InvalidConfigError(
            f"{what}.state must have shape ({physics.state_size},) for task {physics.task.name!r}, got {state.shape}")
    if not np.all(np.isfinite(state)):
        raise InvalidConfigError(f"{what}.state contains non-finite values")
