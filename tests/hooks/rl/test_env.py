"""HookDisentangleEnv: the gymnasium contract, rewards and terminations, determinism."""

from __future__ import annotations

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import domains.hooks  # noqa: F401  (registers the ids)
from domains.hooks.errors import InvalidConfigError, UnknownTaskError
from domains.hooks.rl.env import GraspStart, HookDisentangleEnv
from domains.hooks.rl.registration import TASK_IDS, env_id
from domains.hooks.sim.grasp_script import scripted_grasp
from domains.hooks.sim.gripper import GripperConfig
from tests.hooks.sim.gripper_scenes import apart

CM = ("+x", "-x", "+y", "-y", "+z", "-z", "+rx", "-rx", "+ry", "-ry", "+rz", "-rz")


def lone_start(env: HookDisentangleEnv) -> GraspStart:
    """Hook 0 alone at the plate centre (the others far away), grasped top-down."""
    apart(env.scene, env.gripper)
    grasp = scripted_grasp(env.scene, env.gripper, 0)
    assert grasp is not None
    return GraspStart(grasp.state, 0, "scripted")


@pytest.fixture(scope="module")
def env2c():
    env = HookDisentangleEnv("2C", max_actions=6)
    return env, lone_start(env)


@pytest.mark.slow
@pytest.mark.parametrize("task", TASK_IDS)
def test_check_env_passes(task):
    env = gymnasium.make(env_id(task)).unwrapped
    check_env(env)  # with a spec, it also builds and renders an rgb_array env
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    n, k = env.task.n_hooks, env._n_keypoints[0]
    assert obs.shape == (n * (3 * k + 4) + 3 + 4 + 1 + n,)
    assert obs[-n:].tolist() == [float(i == info["grasped_hook"]) for i in range(n)]
    env.close()


def test_make_by_id_and_hm_space():
    env = gymnasium.make("gam/Hooks-3C-v0", action_space="HM")
    assert env.action_space.n == 25
    assert env.unwrapped.task.name == "3C"
    env.close()


def test_rgb_render_falls_back_without_opengl():
    env = HookDisentangleEnv("2C", render_mode="rgb_array", render_size=(64, 48))
    env.reset(seed=0)
    picture = env.render()
    assert picture.shape == (48, 64, 3) and picture.dtype == np.uint8
    assert picture.std() > 0
    env.close()


def test_same_seed_same_episode():
    runs = []
    for _ in range(2):
        env = HookDisentangleEnv("3C")
        obs, info = env.reset(seed=11)
        trace = [obs]
        for a in (4, 10, 0):
            obs, r, term, _trunc, step_info = env.step(a)
            trace += [obs, np.array([r])]
            if term:
                break
        runs.append((np.concatenate(trace), info["tangle_seed"], step_info["physics_steps"]))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1:] == runs[1][1:]


def test_a_clean_episode_succeeds(env2c):
    env, start = env2c
    env.max_actions = 3
    try:
        _, info = env.reset(options={"start": start})
        assert info["start_source"] == "scripted" and info["grasped_hook"] == 0
        total = 0.0
        for name in ("+z", "+rz", "-z"):
            _obs, r, term, trunc, info = env.step(CM.index(name))
            total += r
            assert r == pytest.approx(info["reward_movement"] + info["reward_outcome"])
        assert term and not trunc and info["lifted"] and info["success"]
        assert info["reward_outcome"] == 10.0
        assert info["ngom_translation"] < 1e-3
        assert total == pytest.approx(10.0, abs=0.01)
        assert info["physics_steps"] <= 400 + 200  # the action, then the scripted lift
    finally:
        env.max_actions = 6


def test_leaving_the_workspace_terminates_with_the_penalty(env2c):
    env, start = env2c
    env.reset(options={"start": start})
    env.step(CM.index("+z"))
    for _ in range(4):
        obs, _r, term, _trunc, info = env.step(CM.index("+x"))
        if term:
            break
    assert term and info["out_of_workspace"] and not info["lifted"]
    assert info["reward_outcome"] == -10.0
    assert env.observation_space.contains(obs)


def test_a_weak_grip_drops_the_hook(env2c):
    _, start = env2c
    # 2 x 0.15 N of friction cannot carry the 0.04 kg hook; the damped fingers then close
    # at about 7.5 mm/s until the width leaves the range
    weak = HookDisentangleEnv("2C", max_actions=6, gripper=GripperConfig(grip_force=0.15))
    weak.reset(options={"start": start})
    for _ in range(6):
        _obs, _r, term, _trunc, info = weak.step(CM.index("+z"))
        if term:
            break
    assert term and info["dropped"] and info["reward_outcome"] == -10.0
    assert info["physics_steps"] < 160  # the motion stopped early on the drop


def test_unstable_physics_terminates_cleanly(env2c):
    env, start = env2c
    env.reset(options={"start": start})
    env.scene.data.qvel[env.scene.hook_qvel_adr[1]] = 1e12
    obs, r, term, _trunc, info = env.step(0)
    assert term and info["unstable"] and r == 0.0
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)


def test_recorded_starts_are_drawn_and_validated(env2c):
    _env, start = env2c
    recorded = HookDisentangleEnv("2C", initial_states=[start])
    _obs, info = recorded.reset(seed=3)
    assert info["start_source"] == "scripted" and info["start_attempts"] == 0
    np.testing.assert_array_equal(recorded.current_start.state, start.state)
    bad = GraspStart(start.state[:-1], 0)
    with pytest.raises(InvalidConfigError, match=r"GraspStart.state must have shape"):
        recorded.reset(options={"start": bad})
    with pytest.raises(InvalidConfigError, match=r"GraspStart.hook must be in 0..1"):
        HookDisentangleEnv("2C", initial_states=[GraspStart(start.state, 2)])
    with pytest.raises(InvalidConfigError, match="unknown reset options"):
        recorded.reset(options={"strat": start})
    with pytest.raises(InvalidConfigError, match=r"not in Discrete\(12\)"):
        recorded.step(12)


def test_step_before_reset_is_an_error():
    env = HookDisentangleEnv("2C")
    with pytest.raises(InvalidConfigError, match=r"step\(\) before reset\(\)"):
        env.step(0)


def test_constructor_validation():
    with pytest.raises(UnknownTaskError, match="unknown task '5C'"):
        HookDisentangleEnv("5C")
    with pytest.raises(InvalidConfigError, match="max_actions"):
        HookDisentangleEnv("2C", max_actions=0)
    with pytest.raises(InvalidConfigError, match="sigma"):
        HookDisentangleEnv("2C", sigma=float("nan"))
    with pytest.raises(InvalidConfigError, match="unknown action space"):
        HookDisentangleEnv("2C", action_space="XM")
    with pytest.raises(InvalidConfigError, match="render_mode"):
        HookDisentangleEnv("2C", render_mode="human")


def test_state_restore_is_exact(env2c):
    env, start = env2c
    out = []
    for _ in range(2):
        env.reset(options={"start": start})
        obs, *_ = env.step(CM.index("+ry"))
        out.append((obs, env.scene.get_state()))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert mujoco.mj_stateSize(env.scene.model, mujoco.mjtState.mjSTATE_INTEGRATION) == start.state.size


def test_egocentric_observation_is_the_world_one_seen_from_the_tip():
    """Same start, same physics: the egocentric observation is the world one with the grasped
    hook moved first, every keypoint taken relative to the tip and no one-hot, before and after
    an action; a bad name is a typed error."""
    world = HookDisentangleEnv("3C", max_actions=2)
    ego = HookDisentangleEnv("3C", max_actions=2, observation="egocentric")
    apart(world.scene, world.gripper)
    grasp = scripted_grasp(world.scene, world.gripper, 1)
    assert grasp is not None
    start = GraspStart(grasp.state, 1, "scripted")
    n, k = 3, world._n_keypoints[0]
    per = 3 * k + 4
    assert ego.observation_space.shape == (world.observation_space.shape[0] - n,)
    for action in (None, CM.index("+z")):
        if action is None:
            w, _ = world.reset(options={"start": start})
            e, _ = ego.reset(options={"start": start})
        else:
            w, *_ = world.step(action)
            e, *_ = ego.step(action)
        assert ego.observation_space.contains(e)
        w_hooks, e_hooks = w[:n * per].reshape(n, per), e[:n * per].reshape(n, per)
        tip = w[n * per:n * per + 3]
        np.testing.assert_array_equal(e[n * per:], w[n * per:-n])  # tip pose and width
        assert w[-n:].tolist() == [0.0, 1.0, 0.0]
        for slot, hook in enumerate((1, 0, 2)):  # grasped first, then the others in order
            np.testing.assert_allclose(e_hooks[slot, :3 * k].reshape(k, 3) + tip,
                                       w_hooks[hook, :3 * k].reshape(k, 3), atol=1e-6)
            np.testing.assert_array_equal(e_hooks[slot, 3 * k:], w_hooks[hook, 3 * k:])
    with pytest.raises(InvalidConfigError, match="observation must be one of"):
        HookDisentangleEnv("2C", observation="tip")


def test_the_step_observation_is_the_egocentric_one_and_the_fraction_of_actions_taken():
    """Same start, same actions: ``egocentric-step`` is the egocentric observation followed by
    t / N at every decision point (and 1 at the end); that column is left unscaled by the
    start scaling, whose other columns are the egocentric ones; gymnasium's checker passes."""
    from domains.hooks.rl.hook_training import start_scaling

    ego = HookDisentangleEnv("3C", max_actions=3, observation="egocentric")
    step = HookDisentangleEnv("3C", max_actions=3, observation="egocentric-step")
    apart(ego.scene, ego.gripper)
    grasp = scripted_grasp(ego.scene, ego.gripper, 1)
    assert grasp is not None
    start = GraspStart(grasp.state, 1, "scripted")
    d = ego.observation_space.shape[0]
    assert step.observation_space.shape == (d + 1,) and step.unscaled_columns == (d,) and ego.unscaled_columns == ()
    e, _ = ego.reset(options={"start": start})
    s, _ = step.reset(options={"start": start})
    fractions = [float(s[-1])]
    np.testing.assert_array_equal(s[:-1], e)
    for action in (CM.index("+z"), CM.index("-rx"), CM.index("+ry")):
        e, _, e_done, *_ = ego.step(action)
        s, _, s_done, *_ = step.step(action)
        assert step.observation_space.contains(s) and e_done == s_done
        np.testing.assert_array_equal(s[:-1], e)
        fractions.append(float(s[-1]))
    assert fractions == pytest.approx([0.0, 1 / 3, 2 / 3, 1.0]) and s_done
    a, b = start_scaling(ego, [start]), start_scaling(step, [start])
    np.testing.assert_array_equal(b.shift[:-1], a.shift)
    np.testing.assert_array_equal(b.scale[:-1], a.scale)
    assert (b.shift[-1], b.scale[-1]) == (0.0, 1.0)  # a std floor of 1e-3 would turn t = 1/3 into 333
    check_env(HookDisentangleEnv("2C", observation="egocentric-step"), skip_render_check=True)


def test_a_second_automatic_reset_is_still_unstable():
    """MuJoCo's automatic reset after a bad acceleration zeroes every warning counter and then
    counts its own: the second one in an env's life must not pass as stable physics."""
    env = HookDisentangleEnv(task="2C")
    try:
        env.reset(seed=0)
        start = env.current_start
        for _ in range(2):
            env.reset(options={"start": start})
            env.scene.data.qfrc_applied[0] = np.nan  # the first chunk computes a NaN qacc
            _, reward, terminated, _, info = env.step(0)
            assert info["unstable"] and terminated and reward == 0.0
    finally:
        env.close()
