"""``gam bench rl``: the double-DQN agent's training throughput on a hook task.

Measured in one run, on starts made by the environment's own scripted grasp (no TAG dataset
needed): environment actions per second with 1 and with 2 worker processes (random CM actions,
gymnasium's vector envs as the learner uses them), physics steps per CM action; one double-DQN
update (``DoubleDQN._update``: batch 128 from the replay, the 3 x 256 Q network, one torch
thread) against the bare forward+backward+Adam floor of the same network measured in the same
run, interleaved; the learner's time per transition (a greedy action plus the updates of one
step) against the environment's; and short real training runs (1 and 2 workers) whose learner
share and rate project the wall time of 1e5 steps and of the paper's 2e6. Issue 24's goals
(update within 1.5x of the floor, learner <= 0.2 of the env per transition) are printed beside
the ratios; nothing is asserted.
"""

from __future__ import annotations

import argparse
import functools
import shutil
import tempfile
import time
from typing import Any

import numpy as np

from domains.hooks.benchmarks import Figure, format_table, info


def _starts(task: str, n: int) -> tuple[Any, ...]:
    from domains.hooks.rl.env import HookDisentangleEnv

    env = HookDisentangleEnv(task=task)
    out = []
    for k in range(n):
        env.reset(seed=1000 + k)
        out.append(env.current_start)
    env.close()
    return tuple(out)


def _make_env(task: str, starts: tuple[Any, ...]) -> Any:
    from domains.hooks.rl.env import HookDisentangleEnv

    return HookDisentangleEnv(task=task, initial_states=starts)


def _env_rate(factory: Any, n_envs: int, steps: int) -> tuple[float, float]:
    """(actions/s, physics steps per action) of random actions through a vector env."""
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

    fns = [factory] * n_envs
    vec = (SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP) if n_envs == 1 else
           AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP, context="spawn"))
    try:
        vec.reset(seed=0)
        rng = np.random.default_rng(0)
        vec.step(rng.integers(0, 12, size=n_envs))  # warm-up (worker imports done)
        physics, done = 0, 0
        t0 = time.perf_counter()
        while done < steps:
            _, _, term, trunc, infos = vec.step(rng.integers(0, 12, size=n_envs))
            ended = np.asarray(term) | np.asarray(trunc)
            final = infos.get("final_info", {})
            for i in range(n_envs):  # a finished episode's step info is in final_info (same-step reset)
                src = final if ended[i] else infos
                physics += int(np.asarray(src.get("physics_steps", np.zeros(n_envs)))[i])
            done += n_envs
        dt = time.perf_counter() - t0
    finally:
        vec.close()
    return done / dt, physics / done


def _learner(obs_dim: int, fill: int, seed: int = 0) -> Any:
    """A :class:`~domains.hooks.rl.dqn.DoubleDQN` at the paper's network and batch (3 x 256, 128),
    its replay holding ``fill`` random transitions: what one real update reads."""
    from domains.hooks.rl.dqn import DoubleDQN, DQNConfig

    learner = DoubleDQN(DQNConfig(batch_size=128, hidden_sizes=(256, 256, 256), seed=seed),
                        functools.partial(_make_env, "3C", ()), tempfile.gettempdir())  # no env is made
    learner._build(obs_dim, 12)
    rng = np.random.default_rng(seed)
    for _ in range(fill):
        learner.buffer.add(rng.standard_normal(obs_dim).astype(np.float32), int(rng.integers(12)),
                           float(rng.standard_normal()), rng.standard_normal(obs_dim).astype(np.float32),
                           bool(rng.random() < 0.3))
    return learner


def _update_times(obs_dim: int, updates: int, blocks: int = 5) -> tuple[float, float, float]:
    """Seconds per (double-DQN update, bare floor, greedy action of one observation), each the
    median of ``blocks`` interleaved blocks of ``updates`` calls, one torch thread.

    The update is :meth:`DoubleDQN._update` itself (a minibatch drawn from the replay, the
    double-Q target from two forward passes of the next observations, Huber loss, backward,
    Adam, the target-copy check). The floor is the least any update must do: one forward pass
    of a fixed batch through a same-sized network, the loss against fixed targets, backward and
    Adam."""
    import torch

    from domains.hooks.rl.dqn import ObservationScaling, make_q_network

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        learner = _learner(obs_dim, 5_000)
        net = make_q_network(obs_dim, 12, (256, 256, 256), ObservationScaling.identity(obs_dim))
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        g = torch.Generator().manual_seed(0)
        o, y = torch.randn(128, obs_dim, generator=g), torch.randn(128, generator=g)
        a = torch.randint(0, 12, (128,), generator=g)
        one = torch.randn(1, obs_dim, generator=g)

        def floor() -> None:
            q = net(o).gather(1, a[:, None]).squeeze(1)
            loss = torch.nn.functional.huber_loss(q, y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        def act() -> None:
            with torch.no_grad():
                learner.online(one).argmax(dim=1)

        def block(fn: Any) -> float:
            t0 = time.perf_counter()
            for _ in range(updates):
                fn()
            return (time.perf_counter() - t0) / updates

        for fn in (learner._update, floor, act):  # warm-up
            for _ in range(5):
                fn()
        times: dict[str, list[float]] = {"update": [], "floor": [], "act": []}
        for _ in range(blocks):
            times["update"].append(block(learner._update))
            times["floor"].append(block(floor))
            times["act"].append(block(act))
        med = {k: float(np.median(v)) for k, v in times.items()}
        return med["update"], med["floor"], med["act"]
    finally:
        torch.set_num_threads(old)


def _training_rate(task: str, starts: tuple[Any, ...], steps: int, n_envs: int) -> tuple[float, float]:
    """(steps/s, learner seconds / env seconds) of a short real training run (learning from a
    quarter of the way; with one env the two times do not overlap)."""
    from domains.hooks.rl.dqn import DQNConfig, train_dqn

    out = tempfile.mkdtemp(prefix="gam-bench-rl-")
    try:
        cfg = DQNConfig(total_steps=steps, learning_starts=max(steps // 4, 1), eval_interval=10 * steps,
                        eval_episodes=1, checkpoint_interval=10 * steps, n_envs=n_envs, batch_size=128)
        res = train_dqn(functools.partial(_make_env, task, starts), cfg, out, progress=False)
        return steps / res.seconds, res.timing["learner"] / max(res.timing["env_wait"], 1e-12)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def measure(task: str = "3C", steps: int = 400, updates: int = 100, train_steps: int = 800,
            updates_per_step: float = 1.0) -> dict[str, float]:
    starts = _starts(task, 6)
    factory = functools.partial(_make_env, task, starts)
    one, physics = _env_rate(factory, 1, steps)
    two, _ = _env_rate(factory, 2, steps)
    obs_dim = int(_make_env(task, starts).observation_space.shape[0])
    t_update, t_floor, t_act = _update_times(obs_dim, updates)
    train, share_1 = _training_rate(task, starts, train_steps, 1)
    train_2, _ = _training_rate(task, starts, train_steps, 2)
    learner_per_transition = t_act + updates_per_step * t_update
    return {"env_actions_per_s_1": one, "env_actions_per_s_2": two, "two_over_one": two / one,
            "physics_steps_per_action": physics, "update_ms": 1e3 * t_update, "floor_ms": 1e3 * t_floor,
            "update_over_floor": t_update / t_floor, "act_ms": 1e3 * t_act, "updates_per_s": 1.0 / t_update,
            "learner_over_env": learner_per_transition * one, "updates_per_step": updates_per_step,
            "learner_over_env_run": share_1, "train_steps_per_s": train, "train_steps_per_s_2": train_2,
            "hours_1e5": 1e5 / train_2 / 3600.0, "hours_2e6": 2e6 / train_2 / 3600.0}


def summary(smoke: bool, task: str = "3C") -> list[Figure]:
    m = measure(task, steps=8, updates=3, train_steps=24) if smoke else measure(task)
    return [
        info("rl", "env actions/s, 1 worker", m["env_actions_per_s_1"], "/s"),
        info("rl", "env actions/s, 2 workers / 1 worker", m["two_over_one"], "x"),
        info("rl", "physics steps per CM action", m["physics_steps_per_action"]),
        info("rl", "double-DQN update (batch 128, 3x256)", m["update_ms"], "ms",
             note=f"{m['updates_per_s']:.0f} updates/s"),
        info("rl", "bare forward+backward+Adam (the floor)", m["floor_ms"], "ms"),
        info("rl", "update / floor (issue 24: within 1.5)", m["update_over_floor"], "x"),
        info("rl", "learner / env time per transition (1 worker)", m["learner_over_env"], "x",
             note=f"{m['updates_per_step']:g} update/step + a {m['act_ms']:.2f} ms greedy action; issue 24: <= 0.2"),
        info("rl", "learner / env time in a real run (1 worker)", m["learner_over_env_run"], "x",
             note="learning from a quarter of the run"),
        info("rl", "training steps/s (1 worker, learner included)", m["train_steps_per_s"], "/s"),
        info("rl", "training steps/s (2 workers, learner included)", m["train_steps_per_s_2"], "/s",
             note=f"1e5 steps {m['hours_1e5'] * 60:.0f} min; the paper's 2e6 {m['hours_2e6']:.1f} h"),
    ]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench rl", description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="a tiny run that only checks it works")
    parser.add_argument("--task", default="3C")
    args = parser.parse_args(argv)
    print(format_table(summary(args.smoke, args.task)))
    return 0
