"""``gam bench rl``: the double-DQN agent's training throughput on a hook task.

Measured in one run, on starts made by the environment's own scripted grasp (no TAG dataset
needed): environment actions per second with 1 and with 2 worker processes (random CM actions,
gymnasium's vector envs as the learner uses them), gradient updates per second (batch 128, the
3 x 256 Q network, one torch thread), the learner's time per transition as a share of the
environment's (goal <= 10 %), physics steps per CM action, and a short real training run whose
rate projects the wall time of 1e5 steps and of the paper's 2e6.
"""

from __future__ import annotations

import argparse
import functools
import shutil
import tempfile
import time
from typing import Any

import numpy as np

from domains.hooks.benchmarks import Figure, at_most, format_table, info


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


def _update_rate(obs_dim: int, updates: int) -> float:
    import torch

    from domains.hooks.rl.dqn import ObservationScaling, double_q_targets, make_q_network

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        net = make_q_network(obs_dim, 12, (256, 256, 256), ObservationScaling.identity(obs_dim))
        tgt = make_q_network(obs_dim, 12, (256, 256, 256), ObservationScaling.identity(obs_dim))
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        g = torch.Generator().manual_seed(0)
        o, nx = torch.randn(128, obs_dim, generator=g), torch.randn(128, obs_dim, generator=g)
        r, d = torch.randn(128, generator=g), torch.zeros(128)
        a = torch.randint(0, 12, (128,), generator=g)
        for k in range(updates + 10):
            if k == 10:
                t0 = time.perf_counter()
            with torch.no_grad():
                y = double_q_targets(r, d, net(nx), tgt(nx), 0.99, (-50.0, 50.0))
            q = net(o).gather(1, a[:, None]).squeeze(1)
            loss = torch.nn.functional.huber_loss(q, y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return updates / (time.perf_counter() - t0)
    finally:
        torch.set_num_threads(old)


def _training_rate(task: str, starts: tuple[Any, ...], steps: int, n_envs: int) -> float:
    from domains.hooks.rl.dqn import DQNConfig, train_dqn

    out = tempfile.mkdtemp(prefix="gam-bench-rl-")
    try:
        cfg = DQNConfig(total_steps=steps, learning_starts=max(steps // 4, 1), eval_interval=10 * steps,
                        checkpoint_interval=10 * steps, n_envs=n_envs, batch_size=128)
        res = train_dqn(functools.partial(_make_env, task, starts), cfg, out, progress=False)
        return steps / res.seconds
    finally:
        shutil.rmtree(out, ignore_errors=True)


def measure(task: str = "3C", steps: int = 400, updates: int = 300, train_steps: int = 800) -> dict[str, float]:
    starts = _starts(task, 6)
    factory = functools.partial(_make_env, task, starts)
    one, physics = _env_rate(factory, 1, steps)
    two, _ = _env_rate(factory, 2, steps)
    obs_dim = int(_make_env(task, starts).observation_space.shape[0])
    upd = _update_rate(obs_dim, updates)
    train = _training_rate(task, starts, train_steps, 2)
    return {"env_actions_per_s_1": one, "env_actions_per_s_2": two, "two_over_one": two / one,
            "physics_steps_per_action": physics, "updates_per_s": upd,
            "learner_share": (1.0 / upd) / (1.0 / two), "train_steps_per_s": train,
            "hours_1e5": 1e5 / train / 3600.0, "hours_2e6": 2e6 / train / 3600.0}


def summary(smoke: bool, task: str = "3C") -> list[Figure]:
    m = measure(task, steps=8, updates=5, train_steps=24) if smoke else measure(task)
    return [
        info("rl", "env actions/s, 1 worker", m["env_actions_per_s_1"], "/s"),
        info("rl", "env actions/s, 2 workers / 1 worker", m["two_over_one"], "x"),
        info("rl", "physics steps per CM action", m["physics_steps_per_action"]),
        info("rl", "gradient updates/s (batch 128, 3x256)", m["updates_per_s"], "/s"),
        at_most("rl", "learner time / env time per transition (2 workers)", m["learner_share"], 0.10),
        info("rl", "training steps/s (2 workers, learner included)", m["train_steps_per_s"], "/s",
             note=f"1e5 steps {m['hours_1e5'] * 60:.0f} min; the paper's 2e6 {m['hours_2e6']:.1f} h"),
    ]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench rl", description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="a tiny run that only checks it works")
    parser.add_argument("--task", default="3C")
    args = parser.parse_args(argv)
    print(format_table(summary(args.smoke, args.task)))
    return 0
