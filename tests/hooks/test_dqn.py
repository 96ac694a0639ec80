"""Double DQN (domains/hooks/rl/dqn.py): schedule, target, learning, reproducibility, resume."""

from __future__ import annotations

import functools
import subprocess
import sys
import time
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from chain_env import Chain  # a module without torch: spawned env workers import it quickly

from affordance.policies import BaselinePolicy
from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.agent import DQNPolicy
from domains.hooks.rl.dqn import (
    DQNConfig,
    DQNTrainingError,
    ObservationScaling,
    double_q_targets,
    linear_schedule,
    make_q_network,
    train_dqn,
)


def chain_config(**kw) -> DQNConfig:
    base = {"total_steps": 1500, "learning_starts": 200, "buffer_size": 5000, "batch_size": 32,
            "learning_rate": 1e-3, "gamma": 0.9, "target_update_interval": 50, "epsilon_decay_steps": 600,
            "hidden_sizes": (32, 32), "eval_interval": 500, "eval_episodes": 2, "checkpoint_interval": 500,
            "seed": 0}
    base.update(kw)
    return DQNConfig(**base)


def train_chain(out: Path, **kw):
    return train_dqn(Chain, chain_config(**kw), out, progress=False)


def test_defaults_are_the_papers():
    c = DQNConfig()
    assert (c.buffer_size, c.learning_starts, c.learning_rate, c.batch_size, c.gamma) == (1_000_000, 2_000, 1e-4, 128, 0.99)
    assert c.target_clip == (-50.0, 50.0) and c.target_update_interval == 1_000
    assert (c.epsilon_start, c.epsilon_end, c.epsilon_decay_steps) == (1.0, 0.05, 50_000)
    assert c.hidden_sizes == (256, 256, 256) and c.train_frequency == 1
    assert (c.eval_interval, c.eval_episodes, c.total_steps) == (10_000, 30, 2_000_000)


def test_epsilon_decays_linearly_then_stays():
    f = functools.partial(linear_schedule, 1.0, 0.05, 50_000)
    assert f(0) == 1.0
    assert f(25_000) == pytest.approx(0.525)
    assert f(50_000) == pytest.approx(0.05)
    assert f(2_000_000) == pytest.approx(0.05)
    assert [round(f(t), 6) for t in (10_000, 20_000)] == [0.81, 0.62]


def test_training_explores_as_scheduled(tmp_path):
    """Early in the run nearly every action is random (both actions frequent); after the decay
    with epsilon 0.05 the learned greedy policy (always right on the chain) dominates."""
    train_chain(tmp_path / "a", total_steps=1500)
    actions = _policy_arrays(tmp_path / "a" / "checkpoint.npz")["replay.actions.npy"]
    early, late = actions[:200], actions[-300:]
    assert 0.3 < early.mean() < 0.7  # uniform warm-up: about half right
    assert late.mean() > 0.85  # epsilon 0.05, greedy = right


def test_double_q_target_hand_computed():
    r = torch.tensor([1.0, 0.5, -2.0])
    term = torch.tensor([0.0, 1.0, 0.0])
    q_online = torch.tensor([[1.0, 3.0], [5.0, 0.0], [0.0, -1.0]])  # argmax: 1, 0, 0
    q_target = torch.tensor([[10.0, 2.0], [7.0, 9.0], [4.0, 100.0]])
    y = double_q_targets(r, term, q_online, q_target, gamma=0.5, clip=None)
    # row 0: 1 + 0.5 * Qt[1] = 1 + 1 = 2 (not max Qt = 10: the online net chooses)
    # row 1: terminal, no bootstrap: 0.5
    # row 2: -2 + 0.5 * Qt[0] = -2 + 2 = 0 (not 100)
    assert y.tolist() == [2.0, 0.5, 0.0]
    clipped = double_q_targets(torch.tensor([60.0]), torch.tensor([0.0]), torch.tensor([[1.0]]),
                               torch.tensor([[1.0]]), gamma=0.99, clip=(-50.0, 50.0))
    assert clipped.tolist() == [50.0]


def test_learner_reaches_the_optimal_values_of_a_chain(tmp_path):
    res = train_chain(tmp_path / "chain", total_steps=3000)
    pol = DQNPolicy.load(tmp_path / "chain" / "policy.npz")
    obs = np.eye(Chain.N, dtype=np.float32)[: Chain.N - 1]
    q = pol.q_values(obs)  # (4, 2)
    right = 0.9 ** (3 - np.arange(4))
    left = 0.9 * right[np.maximum(np.arange(4) - 1, 0)]
    assert np.all(q.argmax(axis=1) == 1)
    np.testing.assert_allclose(q[:, 1], right, atol=0.08)
    np.testing.assert_allclose(q[:, 0], left, atol=0.12)
    assert res.curve[-1]["return"] == 1.0 and res.curve[-1]["length"] == 4.0


def _policy_arrays(path: Path) -> dict[str, np.ndarray]:
    import zipfile

    with zipfile.ZipFile(path) as z:
        return {n: np.lib.format.read_array(z.open(n)) for n in z.namelist() if n.endswith(".npy")}


def test_seeded_runs_are_bitwise_identical_and_seeds_differ(tmp_path):
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        train_chain(tmp_path / name, total_steps=700, seed=seed)
    a, b, c = (_policy_arrays(tmp_path / n / "checkpoint.npz") for n in "abc")
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert (tmp_path / "a" / "curve.csv").read_text() == (tmp_path / "b" / "curve.csv").read_text()
    assert not np.array_equal(a["online.mlp.0.weight.npy"], c["online.mlp.0.weight.npy"])


def test_continuing_a_run_equals_a_longer_run(tmp_path):
    train_chain(tmp_path / "long", total_steps=1000)
    first = train_chain(tmp_path / "two", total_steps=500)
    second = train_chain(tmp_path / "two", total_steps=1000)
    assert first.steps == 500 and second.resumed_from == 500
    a, b = _policy_arrays(tmp_path / "long" / "checkpoint.npz"), _policy_arrays(tmp_path / "two" / "checkpoint.npz")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert (tmp_path / "long" / "curve.csv").read_text() == (tmp_path / "two" / "curve.csv").read_text()


def test_resume_between_evaluations_is_byte_identical(tmp_path):
    """A run interrupted at a checkpoint between two evaluations (step 600; the evaluations
    at 400 and 800) and resumed writes the same curve.csv bytes and the same policy and
    checkpoint as one uninterrupted run: the checkpoint holds the losses since the last
    evaluation, the return window and the counters the curve reads."""
    cfg = dict(checkpoint_interval=300, eval_interval=400)
    train_chain(tmp_path / "straight", total_steps=900, **cfg)
    for total in (600, 900):
        res = train_chain(tmp_path / "parts", total_steps=total, **cfg)
    assert res.resumed_from == 600
    straight, parts = (tmp_path / n for n in ("straight", "parts"))
    assert (parts / "curve.csv").read_bytes() == (straight / "curve.csv").read_bytes()
    rows = (straight / "curve.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows] == ["step", "400", "800"]
    a, b = _policy_arrays(parts / "policy.npz"), _policy_arrays(straight / "policy.npz")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    a, b = _policy_arrays(parts / "checkpoint.npz"), _policy_arrays(straight / "checkpoint.npz")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_training_reports_its_progress(tmp_path):
    """``report`` hears where the run stands (steps, rate, epsilon, the last greedy return)
    during training and at the end; the result is the run's without it."""
    seen = []
    train_chain(tmp_path / "quiet", total_steps=300, eval_interval=100)
    train_dqn(Chain, chain_config(total_steps=300, eval_interval=100), tmp_path / "told", progress=False,
              report=seen.append)
    last = seen[-1]
    assert (last.step, last.total_steps) == (300, 300) and last.steps_per_s > 0
    assert last.epsilon == pytest.approx(linear_schedule(1.0, 0.05, 600, 300))
    assert last.success is None and last.greedy_return is not None  # the chain reports no success
    assert last.text() == f"300/300 {last.steps_per_s:.0f}/s eps 0.53 return {last.greedy_return:.2f}"
    assert last.text(steps=False).startswith("eps 0.53")
    a, b = _policy_arrays(tmp_path / "quiet" / "policy.npz"), _policy_arrays(tmp_path / "told" / "policy.npz")
    assert all(np.array_equal(a[k], b[k]) for k in a)


_KILL_SCRIPT = """
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_dqn import chain_config
from chain_env import Chain
from domains.hooks.rl.dqn import train_dqn
train_dqn(Chain, chain_config(total_steps=20000, checkpoint_interval=300), Path({out!r}), progress=False)
"""


def test_resume_after_kill_9_equals_an_uninterrupted_run(tmp_path):
    out = tmp_path / "killed"
    code = _KILL_SCRIPT.format(tests=str(Path(__file__).parent), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    ckpt = out / "checkpoint.npz"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not ckpt.exists():
        time.sleep(0.05)
    time.sleep(0.5)
    proc.kill()  # SIGKILL: no cleanup runs
    proc.wait()
    assert ckpt.exists(), "no checkpoint within 120 s"
    resumed = train_dqn(Chain, chain_config(total_steps=1800, checkpoint_interval=300), out, progress=False)
    assert 0 < resumed.resumed_from < 1800
    train_dqn(Chain, chain_config(total_steps=1800, checkpoint_interval=300), tmp_path / "straight", progress=False)
    a, b = _policy_arrays(out / "policy.npz"), _policy_arrays(tmp_path / "straight" / "policy.npz")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert (out / "curve.csv").read_bytes() == (tmp_path / "straight" / "curve.csv").read_bytes()


def test_a_different_configuration_refuses_to_resume(tmp_path):
    train_chain(tmp_path / "x", total_steps=300)
    with pytest.raises(DQNTrainingError, match="learning_rate"):
        train_chain(tmp_path / "x", total_steps=600, learning_rate=5e-4)


def test_policy_is_a_baseline_policy_and_matches_the_torch_network(tmp_path):
    train_chain(tmp_path / "p", total_steps=400)
    pol = DQNPolicy.load(tmp_path / "p" / "policy.npz", name="chain")
    assert isinstance(pol, BaselinePolicy) and pol.name == "chain"
    arrays = _policy_arrays(tmp_path / "p" / "policy.npz")
    net = make_q_network(5, 2, (32, 32), ObservationScaling.identity(5))
    net.load_state_dict({k[2:-4]: torch.from_numpy(v) for k, v in arrays.items()})
    x = np.random.default_rng(0).random((64, 5)).astype(np.float32)
    with torch.no_grad():
        expected = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(pol.q_values(x), expected, rtol=1e-5, atol=1e-6)
    rng = np.random.default_rng(0)
    assert [pol.act(o, rng) for o in x] == expected.argmax(axis=1).tolist()


def test_damaged_policy_file_is_a_clear_error(tmp_path):
    train_chain(tmp_path / "d", total_steps=300)
    f = tmp_path / "d" / "policy.npz"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(DQNTrainingError, match="cannot load a DQN policy"):
        DQNPolicy.load(f)


def test_rejects_non_discrete_or_non_box_spaces(tmp_path):
    with pytest.raises(InvalidConfigError, match="Discrete action space"):
        train_dqn(functools.partial(gymnasium.make, "Pendulum-v1"), chain_config(total_steps=10), tmp_path / "p",
                  progress=False)


@pytest.mark.parametrize("bad", [{"target_clip": (5.0, -5.0)}, {"hidden_sizes": ()}, {"gamma": 1.5},
                                 {"batch_size": 0}, {"epsilon_end": -0.1}])
def test_bad_config_values_are_typed_errors(bad):
    with pytest.raises(InvalidConfigError):
        DQNConfig(**bad)


def test_scaling_from_box_maps_finite_bounds_to_unit_interval():
    space = gymnasium.spaces.Box(np.array([0.0, -2.0, -np.inf], np.float32), np.array([4.0, 2.0, np.inf], np.float32),
                                 dtype=np.float32)
    s = ObservationScaling.from_box(space)
    x = np.array([[0.0, -2.0, 7.0], [4.0, 2.0, -3.0]], np.float32)
    np.testing.assert_allclose((x - s.shift) / s.scale, [[-1.0, -1.0, 7.0], [1.0, 1.0, -3.0]])


def test_two_environment_copies_in_worker_processes(tmp_path):
    """n_envs = 2 (AsyncVectorEnv, spawned workers) learns the chain and is reproducible."""
    cfg = dict(total_steps=1600, n_envs=2)
    r1 = train_dqn(Chain, chain_config(**cfg), tmp_path / "v1", progress=False)
    train_dqn(Chain, chain_config(**cfg), tmp_path / "v2", progress=False)
    a, b = _policy_arrays(tmp_path / "v1" / "policy.npz"), _policy_arrays(tmp_path / "v2" / "policy.npz")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert r1.curve[-1]["return"] == 1.0


def test_gam_train_env_id_runs_end_to_end(tmp_path, capsys):
    from domains.hooks.cli import main

    out = tmp_path / "cartpole"
    args = ["train", "--env-id", "CartPole-v1", "--steps", "300", "--seed", "1", "--out", str(out),
            "--learning-starts", "100", "--eval-interval", "150", "--eval-episodes", "2",
            "--checkpoint-interval", "150", "--hidden-sizes", "32,32", "--no-progress"]
    assert main(args) == 0
    assert "300 steps (from scratch)" in capsys.readouterr().out
    rows = (out / "curve.csv").read_text().splitlines()
    assert rows[0].startswith("step,return") and [r.split(",")[0] for r in rows[1:]] == ["150", "300"]
    assert (out / "curve.png").stat().st_size > 0
    pol = DQNPolicy.load(out / "policy.npz")
    assert pol.obs_dim == 4 and pol.n_actions == 2 and pol.meta["env_id"] == "CartPole-v1"
    assert main(args) == 0  # finished: rerunning resumes at the end and trains nothing more
    assert "resumed at 300" in capsys.readouterr().out


def test_gam_train_on_hook_tags_runs_end_to_end(tmp_path, capsys):
    import shutil

    from tiny_run import tiny_run

    from domains.hooks.cli import main

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.tags, tmp_path / "run" / "tags")
    args = ["train", "--task", "2C", "--actions", "cm", "--steps", "40", "--seed", "0", "--out",
            str(tmp_path / "run"), "--learning-starts", "10", "--batch-size", "8", "--eval-interval", "20",
            "--eval-episodes", "2", "--checkpoint-interval", "20", "--hidden-sizes", "16", "--no-progress"]
    assert main(args) == 0
    agent = tmp_path / "run" / "agents" / "CM-s0"
    header = (agent / "curve.csv").read_text().splitlines()[0].split(",")
    assert {"step", "return", "success", "drop", "out_of_workspace", "ngom"} <= set(header)
    pol = DQNPolicy.load(agent / "policy.npz")
    assert pol.n_actions == 12 and pol.meta["task"] == "2C" and pol.meta["actions"] == "CM"
    assert pol.meta["observation"] == "egocentric" and pol.obs_dim == 34  # 2 x (3 x 3 + 4) + 3 + 4 + 1
    # rollouts build the environment the agent was trained on, and refuse another one
    from domains.hooks.experiments.labels import RolloutJob, RolloutTask, rollout_chunk

    job = RolloutJob(str(tmp_path / "run" / "tags"), "2C", "CM", 0.15, 3, 1, 0, str(agent / "policy.npz"))
    assert RolloutTask.of(job).observation == "egocentric"
    rows, Y, _std, _flags = rollout_chunk(job, [0])
    assert rows.tolist() == [0] and Y.shape == (1, 3)
    world_state = RolloutTask(job.tags_path, "2C", 3, "CM", "world").setup()
    with pytest.raises(InvalidConfigError, match="trained on 'egocentric' observations"):
        rollout_chunk(job, [0], world_state)
    assert main([*args, "--observation", "world", "--seed", "5"]) == 0
    world = DQNPolicy.load(tmp_path / "run" / "agents" / "CM-s5" / "policy.npz")
    assert world.meta["observation"] == "world" and world.obs_dim == 36
    assert main([*args[:4], "hm", *args[5:]]) == 0
    assert DQNPolicy.load(tmp_path / "run" / "agents" / "HM-s0" / "policy.npz").n_actions == 25
    assert main([*args[:2], "3C", *args[3:]]) == 2  # the TAGs are of task 2C
    assert "not '3C'" in capsys.readouterr().err
