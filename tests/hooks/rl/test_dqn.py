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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_seeded_runs_are_bitwise_identical_and_seeds_differ(tmp_path):
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        train_chain(tmp_path / name, total_steps=700, seed=seed)
    a, b, c = (_policy_arrays(tmp_path / n / "checkpoint.npz") for n in "abc")
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert (tmp_path / "a" / "curve.csv").read_text() == (tmp_path / "b" / "curve.csv").read_text()
    assert not np.array_equal(a["online.mlp.0.weight.npy"], c["online.mlp.0.weight.npy"])


@pytest.mark.slow
def test_continuing_a_run_equals_a_longer_run(tmp_path):
    train_chain(tmp_path / "long", total_steps=1000)
    first = train_chain(tmp_path / "two", total_steps=500)
    second = train_chain(tmp_path / "two", total_steps=1000)
    assert first.steps == 500 and second.resumed_from == 500
    a, b = _policy_arrays(tmp_path / "long" / "checkpoint.npz"), _policy_arrays(tmp_path / "two" / "checkpoint.npz")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert (tmp_path / "long" / "curve.csv").read_text() == (tmp_path / "two" / "curve.csv").read_text()


@pytest.mark.slow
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
    assert [r.split(",")[0] for r in rows] == ["step", "400", "800", "900"]  # 900: the final evaluation
    a, b = _policy_arrays(parts / "policy.npz"), _policy_arrays(straight / "policy.npz")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    a, b = _policy_arrays(parts / "checkpoint.npz"), _policy_arrays(straight / "checkpoint.npz")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_two_environment_copies_in_worker_processes(tmp_path):
    """n_envs = 2 (AsyncVectorEnv, spawned workers) learns the chain and is reproducible."""
    cfg = dict(total_steps=1600, n_envs=2)
    r1 = train_dqn(Chain, chain_config(**cfg), tmp_path / "v1", progress=False)
    train_dqn(Chain, chain_config(**cfg), tmp_path / "v2", progress=False)
    a, b = _policy_arrays(tmp_path / "v1" / "policy.npz"), _policy_arrays(tmp_path / "v2" / "policy.npz")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert r1.curve[-1]["return"] == 1.0


@pytest.mark.slow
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


@pytest.mark.slow
def test_gam_train_on_hook_tags_runs_end_to_end(tmp_path, capsys):
    import shutil

    from domains.hooks.cli import main
    from tests.hooks.tiny_run import tiny_run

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


# -- issue 24.1: the learner object, its options, presets and the final evaluation ---------------
def _archive(path: Path):
    from affordance.archive import read_archive
    from domains.hooks.rl.dqn import CHECKPOINT_FORMAT, POLICY_FORMAT

    fmt = CHECKPOINT_FORMAT if path.name == "checkpoint.npz" else POLICY_FORMAT
    return read_archive(path, expected_format=fmt, supported_versions=(1,))


def test_n_step_returns_hand_computed():
    """n = 3, gamma 0.5, rewards 1, 2, 4, 8: the first transition spans three steps (1 + 0.5 * 2
    + 0.25 * 4 = 3); the episode's end flushes the rest with the return cut there (m = 3, 2, 1);
    a termination does not bootstrap, a truncation does (from the final observation, gamma^m)."""
    from domains.hooks.rl.dqn import NStepBuffer

    o = [np.full(2, k, np.float32) for k in range(5)]
    for terminated in (True, False):
        nb = NStepBuffer(3, 0.5)
        out = [nb.push(0, o[k], k, r, o[k + 1], terminated and k == 3, k == 3) for k, r in enumerate((1, 2, 4, 8))]
        assert [len(x) for x in out] == [0, 0, 1, 3]
        got = [(float(t[0][0]), t[1], t[2], float(t[3][0]), t[4], t[5]) for x in out for t in x]
        assert got == [(0.0, 0, 3.0, 3.0, False, 3), (1.0, 1, 6.0, 4.0, terminated, 3),
                       (2.0, 2, 8.0, 4.0, terminated, 2), (3.0, 3, 8.0, 4.0, terminated, 1)]
        assert nb.pending == {0: []}
    # their double-Q targets: y = R + gamma^m (1 - terminated) Q_target(s', argmax Q_online(s'))
    steps = torch.tensor([3, 3, 2, 1])
    y = double_q_targets(torch.tensor([3.0, 6.0, 8.0, 8.0]), torch.tensor([0.0, 0.0, 0.0, 1.0]),
                         torch.tensor([[0.0, 1.0]] * 4), torch.tensor([[10.0, 4.0]] * 4),
                         gamma=0.5 ** steps.float(), clip=None)
    assert y.tolist() == [3.5, 6.5, 9.0, 8.0]  # 3 + 4/8, 6 + 4/8, 8 + 4/4, terminal 8 (not 10: online argmax)


def test_n_step_replay_holds_the_one_step_sequence_summed(tmp_path):
    """Before learning starts the actions are the same uniform draws whatever n, so the 3-step
    replay is the 1-step replay's transitions summed three at a time, in the order they
    complete, cut at each episode's end (a termination at state 4, a truncation after 20
    steps); the checkpoint holds the running episode's steps not yet stored."""
    kw = dict(total_steps=70, learning_starts=1000, checkpoint_interval=1000, eval_interval=1000, gamma=0.9)
    train_chain(tmp_path / "one", **kw)
    train_chain(tmp_path / "three", n_step=3, **kw)
    one, three = (_policy_arrays(tmp_path / n / "checkpoint.npz") for n in ("one", "three"))
    obs, act, rew = one["replay.obs.npy"], one["replay.actions.npy"], one["replay.rewards.npy"]
    nxt, term = one["replay.next_obs.npy"], one["replay.terminated.npy"]
    expected, pending, t, ends = [], [], 0, 0
    for j in range(len(obs)):
        pending.append(j)
        t += 1
        if term[j] or t == 20:  # the episode ends at j: every pending step, its return cut at j
            expected += [(k, j) for k in pending]
            pending, t, ends = [], 0, ends + 1
        elif len(pending) == 3:
            expected.append((pending.pop(0), j))
    assert ends >= 2  # flushes are exercised
    assert len(three["replay.obs.npy"]) == len(expected)
    for row, (k, last) in enumerate(expected):
        ret = sum(0.9 ** (j - k) * float(rew[j]) for j in range(k, last + 1))
        assert np.array_equal(three["replay.obs.npy"][row], obs[k]) and three["replay.actions.npy"][row] == act[k]
        assert three["replay.rewards.npy"][row] == pytest.approx(ret, abs=1e-6)
        assert np.array_equal(three["replay.next_obs.npy"][row], nxt[last])
        assert three["replay.terminated.npy"][row] == term[last] and three["replay.steps.npy"][row] == last - k + 1
    np.testing.assert_array_equal(three["nstep.obs.npy"], obs[pending])  # not stored yet
    assert "replay.steps.npy" not in one and "nstep.obs.npy" not in one  # n = 1 stores what it always did


def test_updates_per_step_and_train_frequency_count_exactly(tmp_path):
    from domains.hooks.rl.dqn import DoubleDQN

    def counts(**kw):
        learner = DoubleDQN(chain_config(**kw), Chain, tmp_path / "unused")
        return [learner.updates_at(t) for t in range(1, 13)]

    assert counts() == [1] * 12  # the default: one per step
    assert counts(train_frequency=3) == [0, 0, 1] * 4  # the old meaning: every third step
    assert counts(updates_per_step=0.25) == [0, 0, 0, 1] * 3
    assert counts(updates_per_step=2.0) == [2] * 12
    assert counts(updates_per_step=1.5) == [1, 2] * 6
    assert counts(updates_per_step=2.0, train_frequency=3) == [0, 1, 1] * 4  # 2/3 per step
    for u, total in ((0.5, 50), (2.0, 200)):  # 100 steps after learning starts at 200
        train_chain(tmp_path / f"u{u}", total_steps=300, updates_per_step=u, eval_interval=300)
        manifest, _ = _archive(tmp_path / f"u{u}" / "checkpoint.npz")
        assert manifest["updates"] == total


def test_soft_target_update_arithmetic():
    from domains.hooks.rl.dqn import soft_update

    online = make_q_network(2, 2, (3,), ObservationScaling.identity(2))
    target = make_q_network(2, 2, (3,), ObservationScaling.identity(2))
    with torch.no_grad():
        for p in online.parameters():
            p.fill_(1.0)
        for p in target.parameters():
            p.fill_(-1.0)
    soft_update(target, online, 0.25)  # 0.25 * 1 + 0.75 * (-1) = -0.5
    assert all(torch.all(p == -0.5) for p in target.parameters())
    soft_update(target, online, 0.25)  # 0.25 + 0.75 * (-0.5) = -0.125
    assert all(torch.all(p == -0.125) for p in target.parameters())
    soft_update(target, online, 1.0)  # a hard copy
    assert all(torch.all(p == 1.0) for p in target.parameters())
    assert torch.equal(target.scale, torch.ones(2))  # buffers stay


@pytest.mark.slow
def test_soft_target_updates_learn_the_chain(tmp_path):
    res = train_chain(tmp_path / "soft", total_steps=1500, tau=0.05, target_update_interval=1)
    a = _policy_arrays(tmp_path / "soft" / "checkpoint.npz")
    assert not np.array_equal(a["online.mlp.0.weight.npy"], a["target.mlp.0.weight.npy"])  # never a copy
    assert res.curve[-1]["return"] == 1.0 and res.curve[-1]["length"] == 4.0


@pytest.mark.slow
def test_n_step_learns_the_chain_faster_than_one_step(tmp_path):
    """After 200 updates (400 steps, learning from 200), the 4-step learner's Q(s, right) is
    within 0.27 of the optimal 0.9^(3 - s) on every seed; the 1-step learner's error is at
    least 0.43 on every seed (its reward has travelled fewer states back): measured 0.27, 0.24,
    0.19 against 0.66, 0.50, 0.44."""
    from domains.hooks.rl.dqn import DoubleDQN

    right = 0.9 ** (3 - np.arange(4))
    obs = np.eye(Chain.N, dtype=np.float32)[: Chain.N - 1]
    errors = {}
    for n in (1, 4):
        for seed in (0, 1, 2):
            learner = DoubleDQN(chain_config(total_steps=400, eval_interval=10**6, checkpoint_interval=10**6,
                                             eval_episodes=1, n_step=n, seed=seed), Chain, tmp_path / f"{n}-{seed}")
            learner.learn(progress=False)
            errors[n, seed] = float(np.abs(learner.policy().q_values(obs)[:, 1] - right).max())
    assert max(errors[4, s] for s in range(3)) < 0.35 < min(errors[1, s] for s in range(3)), errors


@pytest.mark.slow
@pytest.mark.parametrize("hold", [0.0, 0.5])
def test_the_options_resume_bitwise(tmp_path, hold):
    """n-step (pending steps in the checkpoint), soft targets, fractional updates per step and
    held exploration (the held actions in the checkpoint): a run continued from 520 to 1000 steps
    equals one run of 1000."""
    kw = dict(n_step=3, tau=0.1, target_update_interval=5, updates_per_step=0.5, explore_hold=hold)
    train_chain(tmp_path / "long", total_steps=1000, **kw)
    train_chain(tmp_path / "two", total_steps=520, **kw)
    assert len(_policy_arrays(tmp_path / "two" / "checkpoint.npz")["nstep.obs.npy"]) > 0
    res = train_chain(tmp_path / "two", total_steps=1000, **kw)
    assert res.resumed_from == 520
    a, b = _policy_arrays(tmp_path / "long" / "checkpoint.npz"), _policy_arrays(tmp_path / "two" / "checkpoint.npz")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert (tmp_path / "long" / "curve.csv").read_bytes() == (tmp_path / "two" / "curve.csv").read_bytes()


@pytest.mark.slow
def test_a_short_run_ends_with_a_greedy_evaluation_that_changes_no_weight(tmp_path):
    """600 steps with the first scheduled evaluation at 1e4: the final evaluation writes the
    curve (one row, at 600) and its figure; the weights equal those of a run evaluated every
    200 steps (evaluations read no training generator); the checkpoint does not hold the row."""
    only_final = train_chain(tmp_path / "final", total_steps=600, eval_interval=10_000)
    rows = (tmp_path / "final" / "curve.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows] == ["step", "600"] and len(only_final.curve) == 1
    assert (tmp_path / "final" / "curve.png").stat().st_size > 0
    train_chain(tmp_path / "often", total_steps=600, eval_interval=200)
    a, b = (_policy_arrays(tmp_path / n / "policy.npz") for n in ("final", "often"))
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    often = (tmp_path / "often" / "curve.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in often] == ["step", "200", "400", "600"]  # 600 is scheduled: no extra row
    assert often[-1].split(",")[1] == rows[-1].split(",")[1]  # the same network, the same greedy return
    assert _archive(tmp_path / "final" / "checkpoint.npz")[0]["curve"] == []


def test_callbacks_hear_evaluations_checkpoints_curve_and_the_end(tmp_path):
    from domains.hooks.rl.dqn import Callback, DoubleDQN

    class Record(Callback):
        def __init__(self):
            self.events = []

        def on_evaluation(self, row):
            self.events.append(("evaluation", row["step"]))

        def on_curve(self, rows, path):
            self.events.append(("curve", len(rows), path.name))

        def on_checkpoint(self, step, path):
            self.events.append(("checkpoint", step, path.name))

        def on_progress(self, progress):
            self.events.append(("progress", progress.step))

        def on_training_end(self, result):
            self.events.append(("end", result.steps))

    rec = Record()
    learner = DoubleDQN(chain_config(total_steps=250, eval_interval=100, checkpoint_interval=200), Chain,
                        tmp_path / "cb")
    result = learner.learn(callbacks=[rec], progress=False)
    core = [e for e in rec.events if e[0] != "progress"]
    assert core == [("evaluation", 100.0), ("curve", 1, "curve.csv"), ("evaluation", 200.0), ("curve", 2, "curve.csv"),
                    ("checkpoint", 200, "checkpoint.npz"), ("checkpoint", 250, "checkpoint.npz"),
                    ("evaluation", 250.0), ("curve", 3, "curve.csv"), ("end", 250)]
    assert ("progress", 250) in rec.events and result.curve[-1]["step"] == 250.0
    quiet = train_chain(tmp_path / "quiet", total_steps=250, eval_interval=100, checkpoint_interval=200)
    assert quiet.curve == result.curve  # callbacks change nothing
    a, b = (_policy_arrays(tmp_path / n / "policy.npz") for n in ("cb", "quiet"))
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    pol = learner.policy()
    np.testing.assert_array_equal(pol.q_values(np.eye(5, dtype=np.float32)),
                                  DQNPolicy.load(tmp_path / "cb" / "policy.npz").q_values(np.eye(5, dtype=np.float32)))


def test_the_policy_records_its_network_and_old_files_without_it_load(tmp_path):
    from affordance.archive import write_archive

    train_chain(tmp_path / "n", total_steps=300)
    manifest, arrays = _archive(tmp_path / "n" / "policy.npz")
    assert manifest["network"] == {"kind": "mlp", "obs_dim": 5, "n_actions": 2, "hidden_sizes": [32, 32],
                                   "activation": "relu", "layers": [["mlp.0.weight", "mlp.0.bias"],
                                                                    ["mlp.2.weight", "mlp.2.bias"],
                                                                    ["mlp.4.weight", "mlp.4.bias"]],
                                   "scaling": ["shift", "scale"]}
    assert _archive(tmp_path / "n" / "checkpoint.npz")[0]["network"] == manifest["network"]
    x = np.random.default_rng(1).random((8, 5)).astype(np.float32)
    expected = DQNPolicy.load(tmp_path / "n" / "policy.npz").q_values(x)
    from affordance._persist import RESERVED_KEYS

    kept = {k: v for k, v in manifest.items() if k not in RESERVED_KEYS}
    old = {k: v for k, v in kept.items() if k != "network"}
    write_archive(tmp_path / "old.npz", old, arrays)
    np.testing.assert_array_equal(DQNPolicy.load(tmp_path / "old.npz").q_values(x), expected)
    wrong = {**manifest["network"], "hidden_sizes": [32, 16]}
    write_archive(tmp_path / "bad.npz", {**old, "network": wrong}, arrays)
    with pytest.raises(DQNTrainingError, match=r"mlp.2.weight is \(32, 32\).*spec says \(16, 32\)"):
        DQNPolicy.load(tmp_path / "bad.npz")


def test_presets_paper_and_default():
    """'paper' pins the paper's hyperparameters (docs/reference.md, RL); 'default' is the class's
    defaults (today the same: the study that is to choose new defaults has not run)."""
    from domains.hooks.rl.dqn import PRESETS

    paper = DQNConfig.from_preset("paper")
    assert paper.hidden_sizes == (256, 256, 256) and paper.learning_rate == 1e-4 and paper.batch_size == 128
    assert paper.gamma == 0.99 and paper.buffer_size == 1_000_000 and paper.learning_starts == 2_000
    assert paper.target_update_interval == 1_000 and paper.tau == 1.0 and paper.target_clip == (-50.0, 50.0)
    assert (paper.epsilon_start, paper.epsilon_end, paper.epsilon_decay_steps) == (1.0, 0.05, 50_000)
    assert paper.n_step == 1 and paper.update_ratio == 1
    assert DQNConfig.from_preset("default") == DQNConfig() and sorted(PRESETS) == ["default", "paper"]
    assert DQNConfig.from_preset("paper", learning_rate=3e-4, seed=2).learning_rate == 3e-4
    with pytest.raises(InvalidConfigError, match="unknown DQN preset 'fast'; expected one of default, paper"):
        DQNConfig.from_preset("fast")
    for bad in ({"n_step": 0}, {"updates_per_step": 0.0}, {"tau": 1.5}, {"tau": 0.0}):
        with pytest.raises(InvalidConfigError):
            DQNConfig(**bad)


def test_gam_train_preset_flag():
    import argparse

    from domains.hooks.cli import train as cli_train

    parser = argparse.ArgumentParser()
    cli_train.register(parser.add_subparsers())
    args = parser.parse_args(["train", "--env-id", "CartPole-v1", "--steps", "10", "--out", "x", "--preset", "paper",
                              "--learning-rate", "0.001", "--n-step", "3", "--tau", "0.01"])
    config = cli_train._config(args, args.config_fields)
    assert config == DQNConfig.from_preset("paper", total_steps=10, seed=0, learning_rate=1e-3, n_step=3, tau=0.01)
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--steps", "10", "--out", "x", "--preset", "fast"])


def test_an_agent_recorded_before_the_new_options_still_matches():
    """agent_mismatches fills the fields added since a policy was written with their defaults
    (which keep the old behaviour), so a finished agent of an older version is not retrained."""
    from domains.hooks.rl.hook_training import _filled

    recorded = {k: v for k, v in DQNConfig(seed=3).model_dump(mode="json").items()
                if k not in ("n_step", "updates_per_step", "tau")}
    assert _filled(recorded) == DQNConfig(seed=3).model_dump(mode="json")
    assert _filled({**recorded, "learning_rate": 5e-4})["learning_rate"] == 5e-4


def _runs(actions: np.ndarray) -> list[tuple[int, int]]:
    """(action, length) of each run of equal consecutive actions."""
    edges = np.flatnonzero(np.diff(actions)) + 1
    return [(int(seg[0]), len(seg)) for seg in np.split(actions, edges)]


@pytest.mark.slow
def test_held_exploration_repeats_an_exploratory_action_to_the_episodes_end(tmp_path):
    """explore_hold 1 in the uniform warm-up: every chain episode is one action repeated, so the
    replay holds runs of 'right' in whole 4-step episodes (start to goal) and of 'left' in whole
    20-step ones (to the time limit); plain epsilon-greedy draws every step afresh."""
    train_chain(tmp_path / "held", total_steps=800, learning_starts=800, explore_hold=1.0)
    held = _policy_arrays(tmp_path / "held" / "checkpoint.npz")["replay.actions.npy"]
    runs = _runs(np.asarray(held))[:-1]  # the last episode may be cut by the end of the run
    assert len(runs) > 10 and {a for a, _ in runs} == {0, 1}
    assert all(length % (4 if a == 1 else 20) == 0 for a, length in runs), runs
    train_chain(tmp_path / "plain", total_steps=800, learning_starts=800)
    plain = _runs(np.asarray(_policy_arrays(tmp_path / "plain" / "checkpoint.npz")["replay.actions.npy"]))[:-1]
    assert not all(length % (4 if a == 1 else 20) == 0 for a, length in plain)


def test_held_exploration_is_a_checked_option():
    assert DQNConfig().explore_hold == 0.0 and DQNConfig(explore_hold=0.5).explore_hold == 0.5
    for bad in (-0.1, 1.5):
        with pytest.raises(InvalidConfigError, match="explore_hold"):
            DQNConfig(explore_hold=bad)
