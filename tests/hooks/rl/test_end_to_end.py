"""The end-to-end variant (paper 6.1): no one-hot, grasping by closing, drops that do not end the
episode, 30 actions then the lift, the gymnasium checks, and ``gam train --end-to-end``."""

from __future__ import annotations

import csv
import json
import shutil
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import domains.hooks  # noqa: F401 (registers the ids)
from domains.hooks.cli import main
from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.end_to_end import (
    DEFAULT_START_HEIGHT,
    END_TO_END_ACTIONS,
    EndToEndHookEnv,
    SceneStart,
)
from domains.hooks.rl.env import HookDisentangleEnv
from domains.hooks.rl.hook_training import end_to_end_episode_metrics, load_scene_starts
from domains.hooks.rl.registration import end_to_end_env_id
from domains.hooks.sim.geometry import PLATE_TOP_Z
from domains.hooks.sim.grasp_script import grasp_candidates
from domains.hooks.sim.gripper import GripperConfig
from tests.hooks.tiny_run import tiny_run

C = 0.25
CM_MINUS_Z, CM_PLUS_Z, CM_PLUS_X = 5, 4, 0
OPEN, CLOSE = 12, 13  # CM has 12 actions; open and close follow


@pytest.fixture(scope="module")
def env():
    e = EndToEndHookEnv(task="2C", action_space="CM", grasp_reward=C)
    yield e
    e.close()


@pytest.fixture(scope="module")
def start(env):
    env.reset(seed=0)  # a fresh tangle
    return env.current_start


def _grasp(env, start):
    """From hand-placed poses 5 cm above bars of the tangle: -z, then close. Returns the
    (reward, info) of the first close that holds a hook, and every failed close's."""
    failed = []
    for hook in range(env.task.n_hooks):
        env.reset(options={"start": start})
        for centre, quat in grasp_candidates(env.scene, hook):
            env.reset(options={"start": start})
            env.gripper.teleport(centre + np.array([0.0, 0.0, 0.05]), quat,
                                 finger_q=env.gripper_config.finger_stroke)
            _, r_down, *_ = env.step(CM_MINUS_Z)
            _, reward, terminated, _, info = env.step(CLOSE)
            assert not terminated and r_down == 0.0  # nothing held yet: no movement charged
            if info["held"]:
                return reward, info, failed
            failed.append((reward, info))
    pytest.fail("no close held a hook from any bar of the tangle")


def test_actions_are_cm_or_hm_plus_open_and_close():
    cm = gymnasium.make(end_to_end_env_id("2C"))
    hm = gymnasium.make(end_to_end_env_id("2C"), action_space="HM")
    try:
        assert cm.action_space.n == 12 + 2 and hm.action_space.n == 25 + 2
        assert cm.unwrapped.action_names[-2:] == END_TO_END_ACTIONS
        assert cm.unwrapped.max_actions == 30
    finally:
        cm.close()
        hm.close()


def test_observation_lacks_the_one_hot_and_starts_open_above_the_plate(env, start):
    normal = HookDisentangleEnv(task="2C")
    try:
        assert env.observation_space.shape == (normal.observation_space.shape[0] - env.task.n_hooks,)
    finally:
        normal.close()
    obs, info = env.reset(options={"start": start})
    assert obs.shape == env.observation_space.shape and env.observation_space.contains(obs)
    assert obs[-1] == pytest.approx(GripperConfig().open_width, abs=1e-4)  # finger width, open
    tip = obs[-8:-5]  # tip position precedes its quaternion and the width
    np.testing.assert_allclose(tip, [0.0, 0.0, PLATE_TOP_Z + DEFAULT_START_HEIGHT], atol=1e-3)
    assert info["held_hook"] == -1 and info["start_height"] == pytest.approx(DEFAULT_START_HEIGHT)
    assert not (env.measure.contact_owners() <= -2).any()  # the gripper touches nothing


def test_a_gripper_that_would_touch_a_tall_pile_starts_higher():
    e = EndToEndHookEnv(task="2C", start_height=0.10)
    try:
        _, info = e.reset(seed=23)  # this tangle has a hook standing up to about 0.12 m
        assert 0.10 < info["start_height"] <= 0.25
        assert not (e.measure.contact_owners() <= -2).any()
        assert e.gripper.tip_pose()[0][2] == pytest.approx(PLATE_TOP_Z + info["start_height"], abs=1e-3)
    finally:
        e.close()


def test_closing_on_a_bar_holds_the_hook_and_earns_c(env, start):
    reward, info, failed = _grasp(env, start)
    assert info["held_hook"] == env.measure.grasped_hook() >= 0
    assert info["reward_grasp"] == C
    assert reward == pytest.approx(C + info["reward_movement"])
    assert info["reward_movement"] == pytest.approx(-info["ngom_translation"])
    for r, i in failed:  # a close that holds nothing: no c, and no movement charged
        assert i["reward_grasp"] == 0.0 and r == 0.0


def test_a_drop_does_not_terminate(env, start):
    _grasp(env, start)
    _, reward, terminated, truncated, info = env.step(OPEN)
    assert info["dropped"] and not info["held"]
    assert not terminated and not truncated
    assert info["reward_outcome"] == 0.0 and info["reward_grasp"] == 0.0
    assert reward == pytest.approx(info["reward_movement"])  # the drop's movement is still charged


def test_episode_ends_after_30_actions_with_the_lift(env, start):
    env.reset(options={"start": start})
    infos = []
    for t in range(1, 31):
        _, _, terminated, truncated, info = env.step(CLOSE if t % 2 else OPEN)  # on nothing
        infos.append(info)
        assert not truncated and terminated == (t == 30) and info["lifted"] == (t == 30)
    assert env.gripper.target_pose()[0][2] == pytest.approx(PLATE_TOP_Z + DEFAULT_START_HEIGHT + 0.10)
    assert not info["success"] and info["reward_outcome"] == 0.0
    m = end_to_end_episode_metrics(infos)
    assert m["grasped"] == 0.0 and m["grasped_fraction"] == 0.0 and m["success"] == 0.0


def test_leaving_the_workspace_terminates_with_r_fail(env, start):
    env.reset(options={"start": start})
    steps = 0
    terminated = False
    while not terminated and steps < 5:
        _, reward, terminated, _, info = env.step(CM_PLUS_X)
        steps += 1
    assert terminated and steps in (3, 4) and info["out_of_workspace"]
    assert reward == pytest.approx(-10.0)


def test_passes_the_gymnasium_env_checker(start):
    e = EndToEndHookEnv(task="2C", initial_states=[start])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", UserWarning)
            check_env(e, skip_render_check=True)
    finally:
        e.close()


def test_bad_input_is_refused(start):
    with pytest.raises(InvalidConfigError, match="grasp_reward"):
        EndToEndHookEnv(task="2C", grasp_reward=float("nan"))
    with pytest.raises(InvalidConfigError, match="start_height"):
        EndToEndHookEnv(task="2C", start_height=1.0)
    e = EndToEndHookEnv(task="2C", initial_states=[start])
    try:
        with pytest.raises(InvalidConfigError, match="shape"):
            e.reset(options={"start": SceneStart(np.zeros(3))})
        with pytest.raises(InvalidConfigError, match="SceneStart"):
            e.reset(options={"start": start.state})
        e.reset(seed=0)
        with pytest.raises(InvalidConfigError, match="Discrete"):
            e.step(14)
    finally:
        e.close()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    _root, summary = tiny_run()
    run = tmp_path_factory.mktemp("e2e") / "run"
    shutil.copytree(summary.folder.tags, run / "tags")
    return run


def test_scene_starts_follow_the_split(run_dir):
    from domains.hooks.grasping.dataset import TAGDataset

    ds = TAGDataset.open(run_dir / "tags")
    for split in ("train", "validation"):
        starts = load_scene_starts(run_dir / "tags", split)
        ids = np.array([s.meta["scene_id"] for s in starts])
        assert len(ids) >= 1 and (ds.split_of_scenes(ids) == split).all()


@pytest.mark.slow
def test_gam_train_end_to_end_runs(run_dir, capsys):
    args = ["train", "--task", "2C", "--actions", "cm", "--end-to-end", "--steps", "200", "--seed", "1",
            "--out", str(run_dir), "--learning-starts", "20", "--batch-size", "8", "--hidden-sizes", "16",
            "--eval-interval", "100", "--eval-episodes", "1", "--checkpoint-interval", "100",
            "--epsilon-decay-steps", "100", "--grasp-reward", "0.2", "--no-progress"]
    assert main(args) == 0, capsys.readouterr().err
    out = run_dir / "agents" / "E2E-CM-s1"
    assert (out / "policy.npz").exists() and (out / "checkpoint.npz").exists()
    rows = list(csv.DictReader((out / "curve.csv").open()))
    assert [float(r["step"]) for r in rows] == [100.0, 200.0]
    for r in rows:
        assert 0.0 <= float(r["grasped_fraction"]) <= 1.0 and 0.0 <= float(r["success"]) <= 1.0
        assert 1.0 <= float(r["length"]) <= 30.0
    meta = json.loads((out / "config.json").read_text())["meta"]
    assert meta["end_to_end"] and meta["grasp_reward"] == 0.2 and meta["max_actions"] == 30
    assert main(["train", "--task", "2C", "--actions", "cm", "--grasp-reward", "0.2", "--steps", "10",
                 "--out", str(run_dir)]) == 2
    assert "--end-to-end" in capsys.readouterr().err
