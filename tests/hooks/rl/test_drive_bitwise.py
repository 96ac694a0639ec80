"""The env's trajectory is bitwise that of the reference forms: speed-ups of
``Gripper.drive`` and of the readings around it (observation, movement, plate clamp, stop
test, success, action targets) must not change a single bit of any state, observation,
reward or info."""

from __future__ import annotations

import math
import types
from collections.abc import Callable

import mujoco
import numpy as np
import pytest

import domains.hooks.rl.env as env_module
import domains.hooks.sim.actions as actions_module
from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.env import HookDisentangleEnv
from domains.hooks.sim.actions import (
    CartesianActions,
    _lowest_point_estimate,
    _lowest_point_offset,
    axis_angle_quat,
    clamp_above_plate,
)
from domains.hooks.sim.geometry import PLATE_TOP_Z
from domains.hooks.sim.gripper import Gripper, _smoothstep, hold_config, interpolate_poses
from domains.hooks.sim.measurements import (
    DROP_WIDTH,
    UNSTABLE_WARNINGS,
    HookMeasurements,
    HookPoses,
    Movement,
    movement,
)
from domains.hooks.sim.scene import quat_to_mat

FIRM = hold_config("firm")  # the physics these references pin: the firm hold, named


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
    fast = HookDisentangleEnv(task="2C", gripper=FIRM)
    ref = HookDisentangleEnv(task="2C", gripper=FIRM)
    ref.gripper.drive = types.MethodType(_reference_drive, ref.gripper)  # resets and steps use it
    try:
        a, b = _episodes(fast, range(3), 3), _episodes(ref, range(3), 3)
    finally:
        fast.close()
        ref.close()
    assert len(a) == len(b) >= 3
    for step, (x, y) in enumerate(zip(a, b, strict=True)):
        assert x == y, f"step {step} differs from the reference controller"


# -- the per-action readings, as they were before they moved to Python floats --------------
def _reference_movement(before: HookPoses, after: HookPoses, grasped: int | None) -> Movement:
    n = before.positions.shape[0]
    keep = np.ones(n, dtype=bool)
    if grasped is not None:
        keep[grasped] = False
    if not keep.any():
        return Movement(0.0, 0.0, 0.0)
    dp = after.positions[keep] - before.positions[keep]
    q0, q1 = before.quaternions[keep], after.quaternions[keep]
    cos_half = np.clip(np.abs(np.sum(q0 * q1, axis=1)), 0.0, 1.0)
    angle = 2.0 * np.arccos(cos_half)
    combined = np.linalg.norm(np.concatenate([dp, q1 - q0], axis=1), axis=1)
    return Movement(float(np.linalg.norm(dp, axis=1).mean()), float(angle.mean()), float(combined.mean()))


def _reference_quat_to_mat(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(np.asarray(quat, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _reference_observation(env: HookDisentangleEnv) -> np.ndarray:
    def canonical(q: np.ndarray) -> np.ndarray:
        return np.where(q[..., :1] < 0.0, -q, q)

    scene = env.scene
    rot = _reference_quat_to_mat(scene.hook_quaternions())
    keypoints = scene.hook_positions()[:, None, :] + np.einsum("nij,nkj->nki", rot, scene._keypoints_local)
    quats = canonical(scene.hook_quaternions())
    tip_pos, tip_quat = env.gripper.tip_pose()
    if env.observation == "world":
        onehot = np.zeros(scene.n_hooks)
        onehot[env._grasped] = 1.0
    else:
        order = [env._grasped] + [i for i in range(scene.n_hooks) if i != env._grasped]
        keypoints = keypoints[order] - tip_pos
        quats = quats[order]
        onehot = np.zeros(0)
    per_hook = np.concatenate([keypoints.reshape(scene.n_hooks, -1), quats], axis=1)
    obs = np.concatenate([per_hook.ravel(), tip_pos, canonical(tip_quat),
                          [env.gripper.finger_width()], onehot]).astype(np.float32)
    obs = np.nan_to_num(obs, nan=0.0, posinf=2.0, neginf=-2.0)
    return np.clip(obs, env._obs_low, env._obs_high)


def _reference_clamp(gripper: Gripper, pos: np.ndarray, quat: np.ndarray, clearance: float) -> np.ndarray:
    pos = np.array(pos, dtype=float)
    pos[2] = max(pos[2], PLATE_TOP_Z + clearance - _lowest_point_offset(gripper, quat))
    return pos


def _reference_stop_predicate(meas: HookMeasurements, baseline: tuple[int, ...]) -> Callable[[], bool]:
    data, gripper = meas._data, meas.gripper
    warnings = [data.warning[w] for w in UNSTABLE_WARNINGS]
    (left, right), pad = gripper.finger_qpos, 2.0 * gripper.config.pad_half_size[1]

    def stop() -> bool:
        w = float(data.qpos[left] + data.qpos[right] + pad)
        if not DROP_WIDTH[0] <= w <= DROP_WIDTH[1]:
            return True
        if tuple(x.number for x in warnings) != baseline:
            return True
        return not math.isfinite(float(data.qacc.sum()))

    return stop


def _reference_success(meas: HookMeasurements, hook: int) -> bool:
    if not meas.holds():
        return False
    owners = meas.contact_owners()
    left, right = meas._finger_touches(owners)
    if left[hook] == 0 or right[hook] == 0:
        return False
    gripper_side = owners <= -2
    hook_side = owners == hook
    hook_with_gripper = (hook_side[:, 0] & gripper_side[:, 1]) | (hook_side[:, 1] & gripper_side[:, 0])
    clean = np.where(hook_side.any(axis=1) | gripper_side.any(axis=1),
                     hook_with_gripper | gripper_side.all(axis=1), True)
    return bool(clean.all())


def _reference_cm_target(space: CartesianActions, index: int, pos: np.ndarray,
                         quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i = space.check_index(index)
    axis = np.eye(3)[(i % 6) // 2]
    sign = 1.0 if i % 2 == 0 else -1.0
    if i < 6:
        return np.asarray(pos, dtype=float) + sign * space.distance * axis, np.asarray(quat, dtype=float)
    out = np.empty(4)
    mujoco.mju_mulQuat(out, quat, axis_angle_quat(axis, sign * space.angle))
    return np.asarray(pos, dtype=float), out


def _make_reference(env: HookDisentangleEnv, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every reading of ``env`` (and the module functions it calls) set to its reference."""
    env.gripper.drive = types.MethodType(_reference_drive, env.gripper)
    env._observation = lambda: _reference_observation(env)  # type: ignore[method-assign]
    env.measure.stop_predicate = types.MethodType(_reference_stop_predicate, env.measure)
    env.measure.success = types.MethodType(_reference_success, env.measure)
    if isinstance(env.actions, CartesianActions):
        env.actions.target = types.MethodType(_reference_cm_target, env.actions)
    monkeypatch.setattr(actions_module, "clamp_above_plate", _reference_clamp)
    monkeypatch.setattr(env_module, "movement", _reference_movement)


@pytest.mark.parametrize(("task", "space", "observation", "seeds"), [
    ("2C", "CM", "world", range(3)),
    ("3C", "HM", "egocentric", range(10, 12)),
])
def test_every_reading_is_bitwise_its_array_form(task, space, observation, seeds, monkeypatch):
    """States, observations, rewards and infos of whole episodes (tangle, scripted grasp,
    actions, final lift) equal those of the array forms the faster code replaced."""
    fast = HookDisentangleEnv(task=task, action_space=space, observation=observation, gripper=FIRM)
    ref = HookDisentangleEnv(task=task, action_space=space, observation=observation, gripper=FIRM)
    try:
        a = _episodes_with_infos(fast, seeds)
        _make_reference(ref, monkeypatch)
        b = _episodes_with_infos(ref, seeds)
    finally:
        fast.close()
        ref.close()
    assert len(a) == len(b) >= len(seeds)
    for step, (x, y) in enumerate(zip(a, b, strict=True)):
        assert x == y, f"step {step} differs from the array forms"


def _episodes_with_infos(env: HookDisentangleEnv, seeds: range) -> list[tuple[bytes, bytes, str]]:
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        out.append((env.scene.get_state().tobytes(), obs.tobytes(), ""))
        rng = np.random.default_rng(seed)
        for _ in range(env.max_actions):
            obs, reward, term, _, info = env.step(int(rng.integers(env.action_space.n)))
            out.append((env.scene.get_state().tobytes(), obs.tobytes(), repr((reward, sorted(info.items())))))
            if term:
                break
    return out


def test_quat_to_mat_of_few_and_of_many_is_bitwise_the_array_formula():
    rng = np.random.default_rng(3)
    for n in (1, 3, 32, 33, 500):  # 32 and fewer on floats, more as arrays
        q = rng.standard_normal((n, 4)) * rng.uniform(0.1, 3.0, size=(n, 1))  # not unit: no rescue by norms
        assert quat_to_mat(q).tobytes() == _reference_quat_to_mat(q).tobytes(), n
    q = rng.standard_normal((2, 5, 4))
    assert quat_to_mat(q).tobytes() == _reference_quat_to_mat(q).tobytes()
    assert quat_to_mat(q[0, 0]).tobytes() == _reference_quat_to_mat(q[0, 0]).tobytes()


def test_movement_on_floats_is_bitwise_the_array_formula():
    rng = np.random.default_rng(4)
    for trial in range(300):
        n = int(rng.integers(1, 6))
        scale = 10.0 ** rng.uniform(-6, 0)
        before = HookPoses(rng.standard_normal((n, 3)), rng.standard_normal((n, 4)))
        after = HookPoses(before.positions + scale * rng.standard_normal((n, 3)),
                          before.quaternions + scale * rng.standard_normal((n, 4)))
        for grasped in (None, int(rng.integers(n))):
            got, want = movement(before, after, grasped), _reference_movement(before, after, grasped)
            assert (got.translation, got.paper) == (want.translation, want.paper), (trial, grasped)
            # acos: libm's against numpy's, which may differ by an ulp on other machines
            assert got.rotation == pytest.approx(want.rotation, rel=1e-14, abs=1e-300), (trial, grasped)


def test_clamp_estimate_never_skips_a_raise():
    """Random orientations (unit or not, as a caller may pass them) and targets within a
    millimetre of the floor: the clamp raises exactly as the exact offset says, and the
    estimate is within 1e-15 m of it."""
    env = HookDisentangleEnv(task="2C", gripper=FIRM)
    try:
        env.reset(seed=0)
        gripper = env.gripper
        rng = np.random.default_rng(5)
        for trial in range(300):
            quat = rng.standard_normal(4)
            quat *= (1.0 if trial % 3 else rng.uniform(0.5, 2.0)) / np.linalg.norm(quat)  # and not unit
            exact = _lowest_point_offset(gripper, quat)
            assert abs(_lowest_point_estimate(gripper, quat) - exact) < 1e-15
            pos = np.array([0.0, 0.0, PLATE_TOP_Z + 0.001 - exact + rng.uniform(-1e-3, 1e-3)])
            for z in (pos[2], PLATE_TOP_Z + 0.001 - exact):  # and exactly on the floor
                pos[2] = z
                got = clamp_above_plate(gripper, pos, quat, 0.001)
                assert got.tobytes() == _reference_clamp(gripper, pos, quat, 0.001).tobytes()
    finally:
        env.close()


def test_stop_catches_a_non_finite_acceleration_through_its_warning():
    """The stop test reads no ``qacc``: a NaN force makes mj_step warn (and reset), and the
    warning stops the motion."""
    env = HookDisentangleEnv(task="2C", gripper=FIRM)
    try:
        env.reset(seed=0)
        stop = env.measure.stop_predicate(env.measure.warning_counts())
        assert not stop()
        env.scene.data.qfrc_applied[0] = np.nan
        mujoco.mj_step(env.scene.model, env.scene.data, 1)
        assert np.isfinite(env.scene.data.qacc).all()  # MuJoCo reset it
        assert stop()
        assert env.measure.unstable(env._baseline)
    finally:
        env.close()


def test_success_on_ints_is_the_array_rule_on_random_contact_tables(monkeypatch):
    """Random contact tables (hooks 0-2, world, left, right and other gripper geoms): the
    one-pass rule decides as the array form did, and both kinds of answer occur."""
    env = HookDisentangleEnv(task="3C", gripper=FIRM)
    try:
        meas = env.measure
        monkeypatch.setattr(meas, "holds", lambda: True)
        rng = np.random.default_rng(6)
        answers = set()
        for trial in range(3000):
            n = int(rng.integers(0, 7))
            # mostly hook-finger contacts, so that clean grasps are common enough to compare
            pool = np.array([0, 1, 2, -1, -2, -3, -4])
            weights = np.array([4, 1, 1, 1, 3, 3, 1], dtype=float)
            owners = rng.choice(pool, size=(n, 2), p=weights / weights.sum())
            monkeypatch.setattr(meas, "contact_owners", lambda owners=owners: owners)
            hook = int(rng.integers(0, 3))
            got = meas.success(hook)
            assert got == _reference_success(meas, hook), (trial, owners.tolist(), hook)
            answers.add(got)
        assert answers == {True, False}
    finally:
        env.close()
