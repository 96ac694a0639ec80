"""The basic manipulation stability test of a grasp (paper section 4.2).

From the settled scene (gripper parked), for a grasp with world pose ``(p, R)`` and contact
width ``w``:

1. restore the scene state and wake every tree (sleep flags are not part of the state);
   teleport the open gripper to the pre-grasp ``p - d a`` (``a = R[:, 2]`` the approach axis,
   ``d = pre_grasp_distance``), fingers opened to ``w / 2 + open_clearance`` each;
2. approach: move the tip to ``(p, R)`` in ``approach_steps`` physics steps;
3. close: the gripper's ramped close (``GripperConfig.ramp_steps + settle_steps``);
   the grasp fails unless both fingers touch one hook and the width is in the held range;
4. lift ``lift_height`` straight up in ``lift_steps + lift_hold_steps``; fails unless the same
   hook is still held and the physics stayed healthy. The state now is the **post-grasp
   state** (``mjSTATE_INTEGRATION``): what the TAG dataset records and RL episodes start from;
5. every action of the CM space once (12 motions of ``motion_move_steps + motion_hold_steps``),
   each started from the post-grasp state restored exactly (and every tree woken); the grasp is stable only if the
   hook stays held (same hook, width in range, healthy physics) after every one. The test
   stops at the first failing motion. A motion the gripper reports as blocked (the tip held
   back by contact, :meth:`domains.hooks.sim.gripper.Gripper.drive`) ends early and is judged
   where it stopped.

Step budget with the defaults: 55 + 70 + 70 + 12 x 60 = 915 physics steps for a stable grasp
(docs/reference.md, *Grasping measured here*: the prototype used ~710 with 45-step motions; here a 0.05 m motion in
40 steps makes the tip lag its target by more than the gripper's 15 mm "blocked" limit, 55
steps does not). Steps are counted exactly as run.

Gripper frames: the grasp frame has ``x`` closing, ``y`` along the pads, ``z`` approach
(:mod:`~domains.hooks.grasping.protocol`); the simulator's tip frame has ``y`` closing and
``z`` approach (:mod:`domains.hooks.sim.gripper`), so ``R_tip = [-y, x, z]`` of the grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from pydantic import Field

from domains.hooks.config import FrozenConfig
from domains.hooks.sim.actions import CartesianActions, MotionConfig, execute, move_to
from domains.hooks.sim.gripper import Gripper
from domains.hooks.sim.measurements import HookMeasurements
from domains.hooks.sim.scene import HookScene

__all__ = [
    "StabilityConfig",
    "StabilityResult",
    "StabilityTest",
    "grasp_to_tip",
]


class StabilityConfig(FrozenConfig):
    """Distances (m) and physics-step budgets of the stability test."""

    pre_grasp_distance: float = Field(0.05, ge=0.0)
    open_clearance: float = Field(0.004, ge=0.0, description="finger opening beyond each contact (m)")
    approach_steps: int = Field(55, ge=1)
    lift_height: float = Field(0.02, gt=0.0)
    lift_steps: int = Field(50, ge=1)
    lift_hold_steps: int = Field(20, ge=0)
    motion_move_steps: int = Field(55, ge=1)
    motion_hold_steps: int = Field(5, ge=0)
    plate_clearance: float = Field(0.001, ge=0.0)

    def motion_config(self) -> MotionConfig:
        return MotionConfig(
            move_steps=self.motion_move_steps, hold_steps=self.motion_hold_steps,
            plate_clearance=self.plate_clearance,
        )


@dataclass(frozen=True)
class StabilityResult:
    """Outcome of one candidate.

    ``stage``: ``"stable"``, or where it failed: ``"grasp"`` (not held after closing),
    ``"lift"``, ``"motion"``. ``hook``: the grasped hook (None if never grasped);
    ``failed_motion``: index of the first CM action that lost the hook; ``post_grasp_state``:
    the state after the lift (None when it failed before); ``physics_steps``: steps run.
    """

    stage: str
    hook: int | None
    failed_motion: int | None
    post_grasp_state: np.ndarray | None
    physics_steps: int

    @property
    def stable(self) -> bool:
        return self.stage == "stable"


def grasp_to_tip(position: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's tip pose (position (3,), quaternion (4,) w, x, y, z) of a grasp pose
    (world frame): ``R_tip = [-R[:, 1], R[:, 0], R[:, 2]]``, same origin."""
    r = np.asarray(rotation, dtype=np.float64)
    r_tip = np.stack([-r[:, 1], r[:, 0], r[:, 2]], axis=1)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(r_tip).reshape(-1))
    return np.asarray(position, dtype=np.float64).copy(), quat


class StabilityTest:
    """Runs the stability test on a scene with a gripper (see the module docstring)."""

    def __init__(self, scene: HookScene, gripper: Gripper, config: StabilityConfig | None = None) -> None:
        self.scene = scene
        self.gripper = gripper
        self.config = config or StabilityConfig()
        self.measurements = HookMeasurements(scene, gripper)
        self.actions = CartesianActions()
        self._motion = self.config.motion_config()

    @property
    def max_steps(self) -> int:
        """Physics steps of a candidate that passes (the most any candidate runs)."""
        c, g = self.config, self.gripper.config
        return (c.approach_steps + g.ramp_steps + g.settle_steps + c.lift_steps + c.lift_hold_steps
                + len(self.actions) * (c.motion_move_steps + c.motion_hold_steps))

    def restore(self, state: np.ndarray) -> None:
        """Restore ``state`` and wake every tree: MuJoCo's sleep flags are not part of
        ``mjSTATE_INTEGRATION``, so without this a motion would depend on what ran before it
        (the RL environment restores its starts the same way)."""
        self.scene.set_state(state)
        self.scene.wake()
        self.gripper.wake()
        mujoco.mj_forward(self.scene.model, self.scene.data)

    def _held(self, hook: int, baseline: tuple[int, ...]) -> bool:
        m = self.measurements
        return m.holds() and m.grasped_hook() == hook and not m.unstable(baseline)

    def grasp(self, scene_state: np.ndarray, position: np.ndarray, rotation: np.ndarray,
              width: float) -> StabilityResult:
        """Steps 1-4: approach, close and lift from ``scene_state``; stage ``"stable"`` here
        means the lift held (the motions are :meth:`motions`)."""
        cfg, scene, gripper, meas = self.config, self.scene, self.gripper, self.measurements
        self.restore(scene_state)
        tip, quat = grasp_to_tip(position, rotation)
        approach = np.asarray(rotation, dtype=np.float64)[:, 2]
        opening = min(gripper.config.finger_stroke, width / 2.0 + cfg.open_clearance)
        gripper.teleport(tip - cfg.pre_grasp_distance * approach, quat, finger_q=opening)
        scene.wake()
        steps = move_to(gripper, tip, quat, cfg.approach_steps, 0, clearance=cfg.plate_clearance)
        steps += gripper.close()
        hook = meas.grasped_hook()
        if hook is None or not meas.holds():
            return StabilityResult("grasp", hook, None, None, steps)
        baseline = meas.watch_warnings()
        target, tquat = gripper.target_pose()
        steps += move_to(gripper, target + np.array([0.0, 0.0, cfg.lift_height]), tquat,
                         cfg.lift_steps, cfg.lift_hold_steps, clearance=cfg.plate_clearance,
                         stop=meas.stop_predicate(baseline))
        if not self._held(hook, baseline):
            return StabilityResult("lift", hook, None, None, steps)
        return StabilityResult("stable", hook, None, scene.get_state(), steps)

    def motion(self, post_grasp_state: np.ndarray, hook: int, index: int) -> tuple[bool, int]:
        """CM action ``index`` from ``post_grasp_state``: (hook still held, physics steps)."""
        self.restore(post_grasp_state)
        baseline = self.measurements.watch_warnings()
        steps = execute(self.actions, index, self.gripper, self._motion,
                        stop=self.measurements.stop_predicate(baseline))
        return self._held(hook, baseline), steps

    def motions(self, post_grasp_state: np.ndarray, hook: int) -> tuple[int | None, int]:
        """Step 5: every CM action once from ``post_grasp_state``. Returns (index of the first
        action that lost ``hook`` or None, physics steps run)."""
        steps = 0
        for i in range(len(self.actions)):
            held, n = self.motion(post_grasp_state, hook, i)
            steps += n
            if not held:
                return i, steps
        return None, steps

    def run(self, scene_state: np.ndarray, position: np.ndarray, rotation: np.ndarray,
            width: float) -> StabilityResult:
        """The whole test (steps 1-5) of one grasp (world pose, contact width)."""
        first = self.grasp(scene_state, position, rotation, width)
        if not first.stable or first.hook is None or first.post_grasp_state is None:
            return first
        failed, steps = self.motions(first.post_grasp_state, first.hook)
        total = first.physics_steps + steps
        if failed is not None:
            return StabilityResult("motion", first.hook, failed, first.post_grasp_state, total)
        return StabilityResult("stable", first.hook, None, first.post_grasp_state, total)
