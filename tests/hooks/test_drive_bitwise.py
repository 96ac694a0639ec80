"""The env's trajectory is bitwise that of the reference controller loop: speed-ups of
``Gripper.drive`` must not change a single bit of any state, observation or reward."""

from __future__ import annotations

import math
import types
from collections.abc import Callable

import mujoco
import numpy as np

from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.env import HookDisentangleEnv
from domains.hooks.sim.gripper import Gripper, _smoothstep, interpolate_poses


def _reference_drive(self: Gripper, n_steps: int, *, pos: np.ndarray | None = None, quat: np.ndarray | None = None,
          finger: float | None = None, finger_steps: int | None = None,
          stop: Callable[[], bool] | None = None) -> int:
    """The controller loop as it was before its row views were cached (a verbatim reference)."""
    if n_steps < 0:
        raise InvalidConfigError(f"n_steps must be >= 0, got {n_steps}")
    if n_steps == 0:
        return 0
    chunk = self.config.chunk_steps
    ends = np.minimum(np.arange(chunk, n_steps + chunk, chunk), n_steps)  # (m,) steps done
    t = ends / n_steps  # (m,) fraction after each chunk
    mocap_path = None
    if pos is not None or quat is not None:
        p0, q0 = self.target_pose()
        p1 = p0 if pos is None else np.asarray(pos, dtype=float)
        q1 = q0 if quat is None else np.asarray(quat, dtype=float) / np.linalg.norm(quat)
        mocap_path = interpolate_poses(p0, q0, p1, q1, _smoothstep(t))
    finger_path = None
    if finger is not None:
        f0 = self.finger_command()
        fs = n_steps if finger_steps is None else max(1, finger_steps)
        finger_path = f0 + np.minimum(ends / fs, 1.0) * (float(finger) - f0)  # (m,)
    # the loop body does nothing but set controls and step: chunked mj_step runs in C
    model, data, mocap, (a0, a1) = self.model, self.data, self.mocap_id, self.actuators
    tip, base = self.tip_site, self.base_body
    max_lag2 = self.config.max_position_lag ** 2
    min_cos = math.cos(self.config.max_rotation_lag / 2.0)
    self.blocked = False
    done = 0
    back_pos, back_quat = data.site_xpos[tip].copy(), data.xquat[base].copy()
    for k, end in enumerate(ends.tolist()):
        if mocap_path is not None:
            data.mocap_pos[mocap] = mocap_path[0][k]
            data.mocap_quat[mocap] = mocap_path[1][k]
        if finger_path is not None:
            data.ctrl[a0] = data.ctrl[a1] = finger_path[k]
        mujoco.mj_step(model, data, end - done)
        done = end
        lag = data.site_xpos[tip] - data.mocap_pos[mocap]
        cos_half = abs(float(data.xquat[base] @ data.mocap_quat[mocap]))
        if (float(lag @ lag) > max_lag2 or cos_half < min_cos
                or self._weld_overloaded()):
            data.mocap_pos[mocap] = back_pos
            data.mocap_quat[mocap] = back_quat
            self.blocked = True
            break
        if stop is not None and stop():
            break
        back_pos[:] = data.site_xpos[tip]
        back_quat[:] = data.xquat[base]
    return done


def _episodes(env: HookDisentangleEnv, seeds: range, n_actions: int) -> list[tuple[bytes, bytes, float, int]]:
    """Per step of random-action episodes: (state bytes, observation bytes, reward, physics steps)."""
    out = []
    for seed in seeds:
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(n_actions):
            obs, reward, term, _, info = env.step(int(rng.integers(env.action_space.n)))
            out.append((env.scene.get_state().tobytes(), obs.tobytes(), reward, info["physics_steps"]))
            if term:
                break
    return out


def test_env_trajectory_is_bitwise_the_reference_controllers():
    fast = HookDisentangleEnv(task="2C")
    ref = HookDisentangleEnv(task="2C")
    ref.gripper.drive = types.MethodType(_reference_drive, ref.gripper)  # resets and steps use it
    try:
        a, b = _episodes(fast, range(3), 3), _episodes(ref, range(3), 3)
    finally:
        fast.close()
        ref.close()
    assert len(a) == len(b) >= 3
    for step, (x, y) in enumerate(zip(a, b, strict=True)):
        assert x == y, f"step {step} differs from the reference controller"
