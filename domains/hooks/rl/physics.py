"""``HookPhysics``: the simulated world of a hook environment (dm_control's ``Physics``).

One object holds what every task runs on: the compiled scene (:class:`HookScene`, the hooks
of one task id and the plate), the gripper (:class:`Gripper`), the measurements read from
them (:class:`HookMeasurements`: poses, finger width, drops, workspace, success, instability
warnings) and the motion primitives (the CM or HM :class:`ActionSpace` with its
:class:`MotionConfig`, the straight lift, opening and closing). It knows nothing of rewards,
episode length or observations: those are the task's (:mod:`domains.hooks.rl.tasks`) and the
observation builder's (:mod:`domains.hooks.rl.observations`).

Built from a :class:`~domains.hooks.rl.env_config.PhysicsSpec`; the scene is compiled with the
gripper of ``spec.gripper``.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from domains.hooks.rl.env_config import PhysicsSpec
from domains.hooks.sim.actions import execute, lift, make_action_space
from domains.hooks.sim.geometry import get_task, hook_keypoints
from domains.hooks.sim.gripper import Gripper, add_gripper
from domains.hooks.sim.measurements import HookMeasurements
from domains.hooks.sim.scene import HookScene, build_spec

__all__ = ["HookPhysics"]


class HookPhysics:
    """Scene, gripper, measurements and motion primitives of one hook set (module docstring)."""

    def __init__(self, spec: PhysicsSpec) -> None:
        self.spec = spec
        self.task = get_task(spec.hooks)
        self.actions = make_action_space(spec.action_space)
        self.motion = spec.motion
        self.gripper_config = spec.gripper
        model_spec = build_spec(self.task, spec.physics, spec.scene, with_gripper=False)
        add_gripper(model_spec, spec.gripper)
        self.scene = HookScene(model_spec, self.task, spec.physics, spec.scene)
        self.gripper = Gripper(self.scene.model, self.scene.data, spec.gripper)
        self.measure = HookMeasurements(self.scene, self.gripper)
        self.state_size = mujoco.mj_stateSize(self.scene.model, HookScene.STATE_SPEC)
        self.n_keypoints = [len(hook_keypoints(t)) for t in self.task.hook_types]

    @property
    def n_hooks(self) -> int:
        return self.task.n_hooks

    # -- state --------------------------------------------------------------------------------
    def set_state(self, state: np.ndarray) -> None:
        """Restore an ``mjSTATE_INTEGRATION`` state (no forward pass, no waking)."""
        self.scene.set_state(np.asarray(state, dtype=np.float64))

    def forward(self) -> None:
        mujoco.mj_forward(self.scene.model, self.scene.data)

    # -- motion primitives --------------------------------------------------------------------
    def move(self, index: int, stop: Callable[[], bool] | None) -> int:
        """Action ``index`` of the CM/HM space; returns the physics steps taken."""
        return execute(self.actions, index, self.gripper, self.motion, stop=stop)

    def lift(self, height: float, stop: Callable[[], bool] | None) -> int:
        """The straight lift by ``height`` (m)."""
        return lift(self.gripper, height, self.motion, stop=stop)

    def open_fingers(self, stop: Callable[[], bool] | None) -> int:
        return self.gripper.open(stop=stop)

    def close_fingers(self, stop: Callable[[], bool] | None) -> int:
        return self.gripper.close(stop=stop)
