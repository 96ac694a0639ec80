"""``gam bench rl``: the double-DQN agent's training throughput on a hook task.

Measured in one run, on starts made by the environment's own scripted grasp (no TAG dataset
needed): environment actions per second with 1 and with 2 worker processes (random CM actions,
gymnasium's vector envs as the learner uses them), physics steps per CM action; one double-DQN
update (``DoubleDQN._update``: batch 128 from the replay, the 3 x 256 Q network, one torch
thread) and its plain form ``DoubleDQN._update_reference`` (the same result bit for bit,
checked here on two identical learners) against the bare forward+backward+Adam floor of the
same network, interleaved call by call in one loop; the learner's time per transition (a
greedy action plus the updates of one step) against the environment's, measured in
interleaved blocks of the same process (random actions through the same vector env, then the
learner's work for as many steps); and short real training runs (1 and 2 workers) whose
learner share and rate project the wall time of 1e5 steps and of the paper's 2e6. The same
update timing runs for the Q network shared over the actions (``DQNConfig.action_features``
= 10, on the task's ``egocentric-sweep`` observation size, 167 numbers on 3C): its update and
its floor, which trains the taken actions' rows alone as its update does (the update also
evaluates all B x 12 rows of the next states unless every transition terminates).

The replay the updates read holds episodes of the task's ``max_actions`` steps, each ending in
a termination (the hook task's episodes: a drop, a lift after the last action), stored
through the learner's own n-step path, so the minibatches have the real mix of terminating and
bootstrapping transitions. ``n_step`` and ``updates_per_step`` are ``DQNConfig``'s defaults
(``--n-step`` / ``--updates-per-step`` to measure others). Times are per-call medians of both
CPU time and wall time: on a shared machine the wall time of a call includes waiting for a
core, which the two sides of a ratio measured at different moments do not share; the CPU-time
ratios are the headline, the wall-time ones are in the notes, with the load average at the
start and the end of the run. Issue 24's goals (update within 1.5x of the floor, learner <=
0.2 of the env per transition) are the targets; nothing is asserted.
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


def _learner(obs_dim: int, fill: int, episode_length: int, seed: int = 0, **dqn: Any) -> Any:
    """A :class:`~domains.hooks.rl.dqn.DoubleDQN` at the paper's network and batch (3 x 256, 128)
    and ``dqn`` (``n_step``, ...), its replay holding ``fill`` transitions of random episodes of
    ``episode_length`` steps, each ending in a termination, stored as training stores them
    (``_store``: n-step returns formed), rewards a small movement term per step and +-10 or 0 at
    the end (the hook task's): what one real update reads."""
    from domains.hooks.rl.dqn import DoubleDQN, DQNConfig

    learner = DoubleDQN(DQNConfig(**{"batch_size": 128, "hidden_sizes": (256, 256, 256), "seed": seed, **dqn}),
                        functools.partial(_make_env, "3C", ()), tempfile.gettempdir())  # no env is made
    learner._build(obs_dim, 12)
    rng = np.random.default_rng(seed)
    while len(learner.buffer) < fill:
        obs = rng.standard_normal(obs_dim).astype(np.float32)
        for t in range(episode_length):
            nxt = rng.standard_normal(obs_dim).astype(np.float32)
            end = t == episode_length - 1
            reward = float(rng.normal(0.0, 0.1)) + (float(rng.choice([-10.0, 0.0, 10.0])) if end else 0.0)
            learner._store(0, obs, int(rng.integers(12)), reward, nxt, end, end)
            obs = nxt
    return learner


def _state_bytes(learner: Any) -> list[bytes]:
    """The learner's networks, Adam state and losses as bytes (a bitwise comparison)."""
    out = [v.numpy().tobytes() for net in (learner.online, learner.target) for v in net.state_dict().values()]
    out += [np.asarray(v).tobytes() for st in learner.opt.state_dict()["state"].values() for v in st.values()]
    return [*out, np.asarray(learner.losses, np.float64).tobytes()]


def _update_times(obs_dim: int, calls: int, episode_length: int, dqn: dict[str, Any],
                  action_features: int = 0) -> dict[str, float]:
    """Per-call medians (CPU ms and wall ms) of the double-DQN update, its reference form, the
    bare floor and a greedy action of one observation, called in turn ``calls`` times each
    (one torch thread), and whether update and reference stayed bitwise equal.

    The update is :meth:`DoubleDQN._update` itself (a minibatch drawn from the replay, the
    double-Q target from two forward passes of the next observations unless every transition
    of the minibatch terminates, Huber loss, backward, Adam, the target-copy check); the
    reference is :meth:`DoubleDQN._update_reference` on an identical second learner. The floor
    is the least any update must do: one forward pass of a fixed batch through a same-sized
    network, the loss against fixed targets, backward and Adam (torch's defaults, as the
    learner's). ``action_features`` > 0: the network shared over the actions, whose floor's
    forward pass computes the taken actions' rows (``q_taken``)."""
    import torch

    from domains.hooks.rl.dqn import ObservationScaling, make_q_network

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if action_features:
            dqn = {**dqn, "action_features": action_features}
        learner = _learner(obs_dim, 5_000, episode_length, **dqn)
        reference = _learner(obs_dim, 5_000, episode_length, **dqn)
        net = make_q_network(obs_dim, 12, (256, 256, 256), ObservationScaling.identity(obs_dim), action_features)
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        g = torch.Generator().manual_seed(0)
        o, y = torch.randn(128, obs_dim, generator=g), torch.randn(128, generator=g)
        a = torch.randint(0, 12, (128,), generator=g)
        one = torch.randn(1, obs_dim, generator=g)

        def floor() -> None:
            q = net.q_taken(o, a) if action_features else net(o).gather(1, a[:, None]).squeeze(1)
            loss = torch.nn.functional.huber_loss(q, y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        def act() -> None:
            with torch.no_grad():
                learner.online(one).argmax(dim=1)

        fns = {"update": learner._update, "reference": reference._update_reference, "floor": floor, "act": act}
        for fn in fns.values():  # warm-up
            for _ in range(5):
                fn()
        cpu: dict[str, list[float]] = {k: [] for k in fns}
        wall: dict[str, list[float]] = {k: [] for k in fns}
        for _ in range(calls):
            for k, fn in fns.items():
                c0, w0 = time.process_time(), time.perf_counter()
                fn()
                wall[k].append(time.perf_counter() - w0)
                cpu[k].append(time.process_time() - c0)
        out = {f"{k}_cpu": float(np.median(v)) for k, v in cpu.items()}
        out.update({f"{k}_wall": float(np.median(v)) for k, v in wall.items()})
        out["bitwise"] = float(_state_bytes(learner) == _state_bytes(reference))
        return out
    finally:
        torch.set_num_threads(old)


def _learner_vs_env(factory: Any, obs_dim: int, episode_length: int, dqn: dict[str, Any], rounds: int,
                    steps: int) -> dict[str, float]:
    """Seconds (CPU and wall) of the environment and of the learner per transition, measured in
    ``rounds`` interleaved blocks in this process: ``steps`` random actions through a one-copy
    vector env (as the learner steps it), then the learner's work of ``steps`` environment
    steps (a greedy action each and the updates the schedule gives it, ``DoubleDQN.updates_at``),
    once with :meth:`_update` and once with :meth:`_update_reference`."""
    import torch
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    vec = SyncVectorEnv([factory], autoreset_mode=AutoresetMode.SAME_STEP)
    try:
        learners = {"update": _learner(obs_dim, 5_000, episode_length, **dqn),
                    "reference": _learner(obs_dim, 5_000, episode_length, **dqn)}
        obs, _ = vec.reset(seed=0)
        rng = np.random.default_rng(0)
        vec.step(rng.integers(0, 12, size=1))  # warm-up
        cpu = dict.fromkeys(("env", *learners), 0.0)
        wall = dict(cpu)
        t = 0
        for _ in range(rounds):
            c0, w0 = time.process_time(), time.perf_counter()
            for _ in range(steps):
                obs, *_ = vec.step(rng.integers(0, 12, size=1))
            cpu["env"] += time.process_time() - c0
            wall["env"] += time.perf_counter() - w0
            x = torch.as_tensor(np.asarray(obs, np.float32))
            for name, learner in learners.items():
                update = learner._update if name == "update" else learner._update_reference
                c0, w0 = time.process_time(), time.perf_counter()
                for k in range(steps):
                    with torch.no_grad():
                        learner.online(x).argmax(dim=1).numpy()
                    for _ in range(learner.updates_at(t + k + 1)):
                        update()
                cpu[name] += time.process_time() - c0
                wall[name] += time.perf_counter() - w0
            t += steps
        n = rounds * steps
        return {**{f"{k}_cpu": v / n for k, v in cpu.items()}, **{f"{k}_wall": v / n for k, v in wall.items()}}
    finally:
        vec.close()
        torch.set_num_threads(old)


def _training_rate(task: str, starts: tuple[Any, ...], steps: int, n_envs: int,
                   dqn: dict[str, Any]) -> tuple[float, float]:
    """(steps/s, learner seconds / env seconds) of a short real training run (learning from a
    quarter of the way; with one env the two times do not overlap)."""
    from domains.hooks.rl.dqn import DQNConfig, train_dqn

    out = tempfile.mkdtemp(prefix="gam-bench-rl-")
    try:
        cfg = DQNConfig(total_steps=steps, learning_starts=max(steps // 4, 1), eval_interval=10 * steps,
                        eval_episodes=1, checkpoint_interval=10 * steps, n_envs=n_envs, batch_size=128, **dqn)
        res = train_dqn(functools.partial(_make_env, task, starts), cfg, out, progress=False)
        return steps / res.seconds, res.timing["learner"] / max(res.timing["env_wait"], 1e-12)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _load() -> float:
    import os

    try:
        return float(os.getloadavg()[0])
    except OSError:  # not every platform has it
        return float("nan")


def measure(task: str = "3C", steps: int = 400, calls: int = 200, train_steps: int = 800,
            n_step: int | None = None, updates_per_step: float | None = None, rounds: int = 6,
            round_steps: int = 20) -> dict[str, float]:
    from domains.hooks.rl.dqn import DQNConfig

    defaults = DQNConfig()
    dqn = {"n_step": defaults.n_step if n_step is None else n_step,
           "updates_per_step": defaults.updates_per_step if updates_per_step is None else updates_per_step}
    load_start = _load()
    starts = _starts(task, 6)
    factory = functools.partial(_make_env, task, starts)
    one, physics = _env_rate(factory, 1, steps)
    two, _ = _env_rate(factory, 2, steps)
    probe = _make_env(task, starts)
    obs_dim, length = int(probe.observation_space.shape[0]), int(probe.max_actions)
    probe.close()
    from domains.hooks.rl.env import HookDisentangleEnv

    sweep_env: Any = HookDisentangleEnv(task=task, observation="egocentric-sweep")  # its size only
    sweep_dim = int(sweep_env.observation_space.shape[0])
    sweep_env.close()
    t = _update_times(obs_dim, calls, length, dqn)
    pa = _update_times(sweep_dim, calls, length, dqn, action_features=10)
    share = _learner_vs_env(factory, obs_dim, length, dqn, rounds, round_steps)
    train, share_1 = _training_rate(task, starts, train_steps, 1, dqn)
    train_2, _ = _training_rate(task, starts, train_steps, 2, dqn)
    out = {"env_actions_per_s_1": one, "env_actions_per_s_2": two, "two_over_one": two / one,
           "physics_steps_per_action": physics, **dqn, "episode_length": float(length),
           "update_ms": 1e3 * t["update_cpu"], "reference_ms": 1e3 * t["reference_cpu"],
           "floor_ms": 1e3 * t["floor_cpu"], "act_ms": 1e3 * t["act_cpu"], "update_wall_ms": 1e3 * t["update_wall"],
           "update_over_floor": t["update_cpu"] / t["floor_cpu"],
           "reference_over_floor": t["reference_cpu"] / t["floor_cpu"],
           "update_over_floor_wall": t["update_wall"] / t["floor_wall"],
           "reference_over_floor_wall": t["reference_wall"] / t["floor_wall"],
           "bitwise": t["bitwise"], "updates_per_s": 1.0 / t["update_cpu"],
           "sweep_obs_dim": float(sweep_dim), "pa_update_ms": 1e3 * pa["update_cpu"],
           "pa_floor_ms": 1e3 * pa["floor_cpu"], "pa_act_ms": 1e3 * pa["act_cpu"],
           "pa_update_over_floor": pa["update_cpu"] / pa["floor_cpu"],
           "pa_update_over_floor_wall": pa["update_wall"] / pa["floor_wall"], "pa_bitwise": pa["bitwise"],
           "env_ms": 1e3 * share["env_cpu"], "env_wall_ms": 1e3 * share["env_wall"],
           "learner_over_env": share["update_cpu"] / share["env_cpu"],
           "reference_learner_over_env": share["reference_cpu"] / share["env_cpu"],
           "learner_over_env_wall": share["update_wall"] / share["env_wall"],
           "reference_learner_over_env_wall": share["reference_wall"] / share["env_wall"],
           "learner_over_env_run": share_1, "train_steps_per_s": train, "train_steps_per_s_2": train_2,
           "hours_1e5": 1e5 / train_2 / 3600.0, "hours_2e6": 2e6 / train_2 / 3600.0,
           "load_start": load_start, "load_end": _load()}
    return out


def summary(smoke: bool, task: str = "3C", n_step: int | None = None,
            updates_per_step: float | None = None) -> list[Figure]:
    from domains.hooks.benchmarks import at_most

    m = (measure(task, steps=8, calls=3, train_steps=24, n_step=n_step, updates_per_step=updates_per_step,
                 rounds=1, round_steps=2) if smoke
         else measure(task, n_step=n_step, updates_per_step=updates_per_step))
    setting = f"n_step {m['n_step']:g}, {m['updates_per_step']:g} update/step"
    return [
        info("rl", "load average (1 min) at the start / the end", m["load_start"], "",
             note=f"{m['load_end']:.1f} at the end"),
        info("rl", "env actions/s, 1 worker", m["env_actions_per_s_1"], "/s"),
        info("rl", "env actions/s, 2 workers / 1 worker", m["two_over_one"], "x"),
        info("rl", "physics steps per CM action", m["physics_steps_per_action"]),
        info("rl", "double-DQN update (batch 128, 3x256), CPU", m["update_ms"], "ms",
             note=f"{setting}; wall {m['update_wall_ms']:.2f} ms; {m['updates_per_s']:.0f} updates/s"),
        info("rl", "the reference update (DoubleDQN._update_reference)", m["reference_ms"], "ms"),
        info("rl", "bare forward+backward+Adam (the floor), CPU", m["floor_ms"], "ms"),
        at_most("rl", "update / floor (issue 24: within 1.5)", m["update_over_floor"], 1.5, "x",
                note=f"CPU medians; wall {m['update_over_floor_wall']:.2f}"),
        info("rl", "reference update / floor", m["reference_over_floor"], "x",
             note=f"wall {m['reference_over_floor_wall']:.2f}"),
        info("rl", "update and reference bitwise equal (1 = yes)", m["bitwise"]),
        info("rl", "shared per-action Q update (action_features 10), CPU", m["pa_update_ms"], "ms",
             note=f"obs {m['sweep_obs_dim']:.0f} (egocentric-sweep), 12 actions, batch 128, 3x256; {setting}; "
                  f"greedy action {m['pa_act_ms']:.2f} ms; bitwise equal to its reference: {m['pa_bitwise']:.0f}"),
        info("rl", "its floor (taken rows forward+backward+Adam), CPU", m["pa_floor_ms"], "ms"),
        info("rl", "shared per-action update / its floor", m["pa_update_over_floor"], "x",
             note=f"CPU medians; wall {m['pa_update_over_floor_wall']:.2f}"),
        at_most("rl", "learner / env time per transition (1 worker)", m["learner_over_env"], 0.2, "x",
                note=f"{setting} + a greedy action, interleaved blocks, CPU; wall {m['learner_over_env_wall']:.3f}; "
                     f"env {m['env_ms']:.1f} ms CPU / {m['env_wall_ms']:.1f} ms wall per action"),
        info("rl", "the same with the reference update", m["reference_learner_over_env"], "x",
             note=f"wall {m['reference_learner_over_env_wall']:.3f}"),
        info("rl", "learner / env time in a real run (1 worker)", m["learner_over_env_run"], "x",
             note="wall; learning from a quarter of the run"),
        info("rl", "training steps/s (1 worker, learner included)", m["train_steps_per_s"], "/s"),
        info("rl", "training steps/s (2 workers, learner included)", m["train_steps_per_s_2"], "/s",
             note=f"1e5 steps {m['hours_1e5'] * 60:.0f} min; the paper's 2e6 {m['hours_2e6']:.1f} h"),
    ]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench rl", description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="a tiny run that only checks it works")
    parser.add_argument("--task", default="3C")
    parser.add_argument("--n-step", type=int, default=None, help="the learner's n_step (default: DQNConfig's)")
    parser.add_argument("--updates-per-step", type=float, default=None,
                        help="gradient updates per environment step (default: DQNConfig's)")
    args = parser.parse_args(argv)
    print(format_table(summary(args.smoke, args.task, args.n_step, args.updates_per_step)))
    return 0
