"""The hook domain as an :class:`affordance.RolloutSimulator`: (scene, TAG) -> pi_hat -> outcome.

The core estimates y^pi_hat(s, a) by "restore s, apply a, follow pi_hat until done, measure"
(:func:`affordance.estimate_consequences`). Here

* **s** is a scene (:class:`SceneState`): the settled tangle with the gripper parked, as the
  TAG dataset recorded it (``scene_table()["state"]``). ``reset_to(scene, rng)`` restores it
  and draws the episode's seed from ``rng``;
* **a**, "the action", is the grasp (:class:`TAGAction`): ``step(tag)`` restores the recorded
  post-grasp state of that TAG (a :class:`~domains.hooks.rl.env.GraspStart`) through
  ``HookDisentangleEnv.reset(options={"start": ...})``. The grasp is not re-simulated: the
  dataset holds its exact result, so the label describes precisely the recorded grasp;
* then the policy's manipulation actions follow: CM indices go to ``env.step`` (the env ends
  the episode after N actions with its 0.1 m lift); a :class:`~domains.hooks.rl.baselines.FinalLift`
  (SLM) lifts by its height and ends the episode.

Outcomes (``measure()``), per episode, read from the env's record of it
(:class:`~domains.hooks.rl.tasks.EpisodeOutcome`, ``env.episode_outcome``; an SLM lift is added
with :meth:`~domains.hooks.rl.tasks.EpisodeOutcome.after_lift`):

* ``success``: 1 if the env (or the SLM lift) reported success, else 0;
* ``drop``: 1 if the hook dropped during a manipulation action, or is no longer held
  (finger width outside [0.0163, 0.038] m) after the final lift; 0 for an unstable episode;
* ``ngom``: sum over the episode's motions (manipulation actions *and* the final lift) of the
  mean centre translation of the non-grasped hooks, metres. The translation variant: the
  paper's metres-plus-quaternion sum is not used (docs/reference.md, *Defects of the authors' code we avoid*);
* ``ngom_rotation``: the same sum of the non-grasped hooks' mean rotation (2 acos|<q, q'>|,
  radians): NGOM's rotation part, beside the translation (not a MAP target; the evaluation
  reports it);
* ``unstable``, ``out_of_workspace``: 0/1 flags (not measurements; reported by the evaluation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
from domains.hooks.rl.baselines import FinalLift
from domains.hooks.rl.env import GraspStart, HookDisentangleEnv
from domains.hooks.rl.tasks import EpisodeOutcome
from domains.hooks.sim.measurements import movement

__all__ = ["EPISODE_EXTRAS", "EPISODE_FLAGS", "HOOK_MEASUREMENTS", "HookRolloutSimulator", "SceneState", "TAGAction"]

EPISODE_FLAGS = ("unstable", "out_of_workspace")
"""Per-episode 0/1 flags :meth:`HookRolloutSimulator.measure` returns beside the measurements
(``estimate_consequences(..., extras=EPISODE_FLAGS)`` averages them per TAG)."""

EPISODE_EXTRAS = (*EPISODE_FLAGS, "ngom_rotation")
"""Everything :meth:`HookRolloutSimulator.measure` returns beside the measurements: the flags
and NGOM's rotation part (radians). Labels record the flags; the evaluation reads all."""


@dataclass(frozen=True)
class SceneState:
    """A settled scene of the TAG dataset (gripper parked): the s of (s, a)."""

    scene_id: int
    state: np.ndarray


@dataclass(frozen=True)
class TAGAction:
    """A recorded TAG: ``row`` in the TAG dataset, its scene and its post-grasp start."""

    row: int
    scene_id: int
    start: GraspStart


class HookRolloutSimulator:
    """``RolloutSimulator`` over one :class:`HookDisentangleEnv` (module docstring)."""

    def __init__(self, env: HookDisentangleEnv) -> None:
        if not isinstance(env, HookDisentangleEnv) or env.episode_task.name != "separation":
            raise InvalidConfigError(
                "HookRolloutSimulator needs a HookDisentangleEnv running the 'separation' task, got "
                f"{type(env).__name__}" + (f" running {env.episode_task.name!r}"
                                           if isinstance(env, HookDisentangleEnv) else ""))
        self.env = env
        self._scene: SceneState | None = None
        self._seed = 0
        self._phase = "idle"  # idle -> scene -> running -> done
        self._hook = 0
        self._baseline: tuple[int, ...] = ()
        self._outcome = EpisodeOutcome()

    def reset_to(self, state: SceneState, rng: np.random.Generator) -> None:
        if not isinstance(state, SceneState):
            raise InvalidConfigError(f"reset_to expects a SceneState, got {type(state).__name__}")
        scene = self.env.scene
        scene.set_state(np.asarray(state.state, dtype=np.float64))
        mujoco.mj_forward(scene.model, scene.data)
        self._scene = state
        self._seed = int(rng.integers(0, 2**63 - 1))
        self._phase = "scene"
        return None

    def step(self, action: Any) -> tuple[Any, bool]:
        if self._phase == "scene":
            return self._grasp(action), False
        if self._phase != "running":
            raise InvalidConfigError(f"step() in phase {self._phase!r}: call reset_to(scene) first")
        if isinstance(action, FinalLift):
            self._final_lift(action.height)
            return None, True
        obs, _, terminated, truncated, _ = self.env.step(action)
        self._outcome = self.env.episode_outcome
        if terminated or truncated:
            self._phase = "done"
        return obs, self._phase == "done"

    def _grasp(self, action: Any) -> np.ndarray:
        if not isinstance(action, TAGAction):
            raise InvalidConfigError(f"the first action after reset_to must be a TAGAction, got {action!r}")
        assert self._scene is not None
        if action.scene_id != self._scene.scene_id:
            raise InvalidConfigError(
                f"TAG row {action.row} belongs to scene {action.scene_id}, not to the restored scene "
                f"{self._scene.scene_id}")
        obs, _ = self.env.reset(seed=self._seed, options={"start": action.start})
        self._hook = int(action.start.hook)
        self._baseline = self.env.measure.watch_warnings()
        self._outcome = self.env.episode_outcome
        self._phase = "running"
        return obs

    def _final_lift(self, height: float) -> None:
        env, meas = self.env, self.env.measure
        before = meas.hook_poses()
        env.physics.lift(height, meas.stop_predicate(self._baseline))
        unstable = meas.unstable(self._baseline)
        if unstable:
            self._outcome = self._outcome.after_lift(unstable=True)
        else:
            self._outcome = self._outcome.after_lift(
                unstable=False, success=meas.success(self._hook), dropped=meas.dropped(),
                out_of_workspace=meas.out_of_workspace(), moved=movement(before, meas.hook_poses(), self._hook))
        self._phase = "done"

    def measure(self) -> dict[str, float]:
        if self._phase != "done":
            raise InvalidConfigError(f"measure() before the episode ended (phase {self._phase!r})")
        return self._outcome.measurements()
