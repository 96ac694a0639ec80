"""Scripted scenes for the gripper, action, measurement and env tests: hooks placed apart on
the plate (or one hook resting across another), settled, with the gripper parked."""

from __future__ import annotations

import mujoco
import numpy as np

from domains.hooks.sim.gripper import Gripper, GripperConfig, add_gripper
from domains.hooks.sim.measurements import HookMeasurements
from domains.hooks.sim.scene import HookScene, build_spec

UPRIGHT = np.array([1.0, 0.0, 0.0, 0.0])  # C hook: back bar along x on the plate, arms up
BAR_Z = 0.007  # centre height of a bar lying on the plate


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def make_scene(task: str = "2C", config: GripperConfig | None = None
               ) -> tuple[HookScene, Gripper, HookMeasurements]:
    spec = build_spec(task, with_gripper=False)
    add_gripper(spec, config)
    scene = HookScene(spec, task)
    gripper = Gripper(scene.model, scene.data, config)
    gripper.park()
    return scene, gripper, HookMeasurements(scene, gripper)


def place(scene: HookScene, gripper: Gripper, pos: np.ndarray, quat: np.ndarray,
          settle_steps: int = 300) -> None:
    """Pose the hooks, park the gripper open, and let everything settle."""
    scene.set_hook_poses(np.asarray(pos, dtype=float), np.asarray(quat, dtype=float))
    gripper.park()
    mujoco.mj_step(scene.model, scene.data, settle_steps)


def apart(scene: HookScene, gripper: Gripper) -> None:
    """Every hook upright on the plate, 0.08 m or more apart (hook 0 at the centre)."""
    spots = np.array([[0.0, 0.0], [0.07, 0.09], [-0.07, 0.09], [0.07, -0.09]])[: scene.n_hooks]
    pos = np.column_stack([spots, np.full(scene.n_hooks, BAR_Z + 0.0002)])
    place(scene, gripper, pos, np.tile(UPRIGHT, (scene.n_hooks, 1)))


def crossed(scene: HookScene, gripper: Gripper) -> None:
    """2C: hook 1 turned 90 deg lying across hook 0's back bar near its +x end, touching it."""
    pos = np.array([[0.0, 0.0, BAR_Z + 0.0002], [0.028, 0.0, 3 * BAR_Z + 0.001]])
    place(scene, gripper, pos, np.stack([UPRIGHT, yaw_quat(np.pi / 2)]), settle_steps=500)
