"""The paper's end-to-end baseline (section 4.4, "End-to-end baselines"): the task
``EndToEndTask`` (registered as ``"end_to_end"``, configured by
:class:`~domains.hooks.rl.env_config.EndToEndTaskConfig`) and ``EndToEndHookEnv``, the
:class:`HookDisentangleEnv` that runs it.

The agent must grasp *and* separate: an episode starts from a settled tangle with the gripper
open, pointing straight down (tip quaternion ``TOP_DOWN_QUAT``) with its tip ``start_height``
(default 0.15 m, :data:`DEFAULT_START_HEIGHT`) above the plate centre (x = y = 0), no hook
held; should the gripper touch anything there (a taller pile) it is raised in 1 cm steps
until it does not (up to 0.25 m; ``info["start_height"]`` says where it started). The action space is CM (12)
or HM (25) followed by two finger actions, ``open`` (:meth:`Gripper.open`) and ``close``
(:meth:`Gripper.close`): 14 or 27 actions. An episode has N = ``max_actions`` (30) actions;
after the N-th the scripted straight lift of 0.1 m decides success.

"Held" after an action: the finger width is in the grasped range (``HookMeasurements.holds``)
and both fingers touch one hook (``HookMeasurements.grasped_hook``); h_t is that hook or none.

Reward of step t: ``R_t = sigma d_t + c [h_t exists] + r_t`` with

* d_t the mean centre displacement (m) during the action of the hooks other than the held one
  (h_t, else h_{t-1}); zero when no hook is held before or after the action;
* c = ``grasp_reward`` (default 0.1) per step that ends with a hook held;
* r_t = ``r_fail`` (-10) when the tip leaves the workspace (terminated); after the N-th action
  and the lift ``r_success`` (+10) if the hook held after the lift passes the normal env's
  success test (:meth:`HookMeasurements.success`), else 0 (terminated); 0 otherwise.

Dropping a held hook does not terminate (nor costs anything beyond the lost c); unstable
physics terminates with zero reward, as in :class:`HookDisentangleEnv`.

Why c = 0.1: 30 held steps earn at most 3, below the +10 of a success, so holding never
outweighs separating; and 0.1 is above the movement cost of a typical held step (a few
centimetres of NGOM at sigma = -1), so a grasp is worth keeping. The paper does not give c.

Observation: :class:`HookDisentangleEnv`'s without the one-hot of the grasped hook (per hook
keypoints and quaternion, tip position and quaternion, finger width; 2C: 2 x (9 + 4) + 8 = 34).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.end_to_end_task import (
    END_TO_END_ACTIONS,
    EndToEndTask,
    SceneStart,
    SceneStartProvider,
)
from domains.hooks.rl.env import HookDisentangleEnv
from domains.hooks.rl.env_config import (
    DEFAULT_GRASP_REWARD,
    DEFAULT_START_HEIGHT,
    EndToEndTaskConfig,
    EnvConfig,
    env_config,
)
from domains.hooks.sim.actions import MotionConfig
from domains.hooks.sim.config import PhysicsConfig, SceneConfig
from domains.hooks.sim.gripper import GripperConfig
from domains.hooks.sim.tangles import TangleConfig

__all__ = ["DEFAULT_GRASP_REWARD", "DEFAULT_START_HEIGHT", "END_TO_END_ACTIONS", "EndToEndHookEnv", "EndToEndTask",
           "SceneStart", "SceneStartProvider"]


class EndToEndHookEnv(HookDisentangleEnv):
    """:class:`HookDisentangleEnv` running the ``"end_to_end"`` task (module docstring); its
    keyword form has that task's defaults (2C, N = 30)."""

    _task_name = "end_to_end"

    def __init__(
        self,
        task: str | None = None,
        action_space: Literal["CM", "HM"] | None = None,
        max_actions: int | None = None,
        physics: PhysicsConfig | None = None,
        sigma: float | None = None,
        r_success: float | None = None,
        r_fail: float | None = None,
        initial_states: Sequence[SceneStart] | SceneStartProvider | None = None,
        render_mode: str | None = None,
        *,
        config: EnvConfig | None = None,
        grasp_reward: float | None = None,
        start_height: float | None = None,
        movement_measure: Literal["translation", "paper"] | None = None,
        motion: MotionConfig | None = None,
        gripper: GripperConfig | None = None,
        tangle: TangleConfig | None = None,
        scene: SceneConfig | None = None,
        render_size: tuple[int, int] | None = None,
    ) -> None:
        if config is not None and not isinstance(config.task, EndToEndTaskConfig):
            raise InvalidConfigError(
                f"EndToEndHookEnv runs the 'end_to_end' task, got config.task.name={config.task.name!r}")
        cfg = env_config(config, task_name="end_to_end", task="2C" if task is None and config is None else task,
                         action_space=action_space, max_actions=max_actions, physics=physics, sigma=sigma,
                         r_success=r_success, r_fail=r_fail, render_mode=render_mode, grasp_reward=grasp_reward,
                         start_height=start_height, movement_measure=movement_measure, motion=motion,
                         gripper=gripper, tangle=tangle, scene=scene, render_size=render_size)
        self._build(cfg, initial_states)

    @property
    def grasp_reward(self) -> float:
        return float(self.config.task.grasp_reward)  # type: ignore[union-attr]

    @property
    def start_height(self) -> float:
        return float(self.config.task.start_height)  # type: ignore[union-attr]

    @property
    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The gripper's start tip pose (:attr:`EndToEndTask.start_pose`)."""
        return self.episode_task.start_pose  # type: ignore[attr-defined]
