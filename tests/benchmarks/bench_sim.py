"""``gam bench sim``: the hook environment's physics throughput, measured in one run.

1. **Stepping path vs raw MuJoCo.** Random-action episodes of ``HookDisentangleEnv`` from
   recorded starts; every control update (mocap pose, finger target, steps until the next) is
   recorded. The same updates are then replayed from the same starts in a bare loop of
   ``mujoco.mj_step(model, data, k)`` on the same compiled model. Ratios of physics steps/s:
   the controller loop (``Gripper.drive``: interpolation, guards, stop checks) over the
   replay, and whole ``env.step`` calls (plus observation, measurements, contacts) over the
   replay. Target >= 0.9 for the controller loop.
2. **Env steps (RL actions) per second** on one core, and physics steps per action.
3. **Two worker processes** (multiprocessing, spawn) each running the workload of 2: total
   actions/s of two over one. Other processes on the machine share the cores: the figure is
   only meaningful on an otherwise idle machine with >= 2 cores.

Prints figures; asserts nothing about timing. ``gam bench sim --episodes 40 --task 3C``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from typing import Any

import numpy as np


def _env(task: str) -> Any:
    from domains.hooks.rl.env import HookDisentangleEnv

    return HookDisentangleEnv(task)


def _starts(env: Any, n: int, seed: int) -> list[Any]:
    starts = []
    for i in range(n):
        env.reset(seed=seed + i)
        starts.append(env.current_start)
    return starts


def _episodes(env: Any, starts: list[Any], episodes: int, seed: int) -> tuple[int, int, float]:
    """Random-action episodes from ``starts``; returns (actions, physics steps, seconds in
    env.step)."""
    rng = np.random.default_rng(seed)
    actions = steps = 0
    seconds = 0.0
    for e in range(episodes):
        env.reset(options={"start": starts[e % len(starts)]})
        done = False
        while not done:
            a = int(rng.integers(env.action_space.n))
            t = time.perf_counter()
            _, _, term, trunc, info = env.step(a)
            seconds += time.perf_counter() - t
            actions += 1
            steps += info["physics_steps"]
            done = term or trunc
    return actions, steps, seconds


class _Recorder:
    """Wraps ``Gripper.drive`` to time it and to log every control update it makes."""

    def __init__(self, gripper: Any) -> None:
        import mujoco

        self.gripper = gripper
        self.original = gripper.drive
        self.log: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
        self.seconds = 0.0
        self.steps = 0
        real_step = mujoco.mj_step
        recorder = self

        def logging_step(model: Any, data: Any, nstep: int = 1) -> None:
            m = gripper.mocap_id
            recorder.log.append((data.mocap_pos[m].copy(), data.mocap_quat[m].copy(),
                                 data.ctrl.copy(), nstep))
            real_step(model, data, nstep)

        self.logging_step = logging_step
        self.real_step = real_step

    def timed_drive(self, *args: Any, **kwargs: Any) -> int:
        t = time.perf_counter()
        n = self.original(*args, **kwargs)
        self.seconds += time.perf_counter() - t
        self.steps += n
        return n


def stepping_path(task: str, n_starts: int, episodes: int, seed: int) -> dict[str, float]:
    import mujoco

    import domains.hooks.sim.gripper as gripper_module

    env = _env(task)
    starts = _starts(env, n_starts, seed)
    model, data = env.scene.model, env.scene.data

    # pass 1: timing of the controller loop and of env.step (no logging overhead)
    rec = _Recorder(env.gripper)
    env.gripper.drive = rec.timed_drive
    actions, steps, env_seconds = _episodes(env, starts, episodes, seed)
    drive_rate = rec.steps / rec.seconds
    env_rate = steps / env_seconds

    # pass 2: the same episodes again, logging every control update, then a bare replay
    env.gripper.drive = rec.original
    logs: list[tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray, np.ndarray, int]]]] = []
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        env.reset(options={"start": starts[e % len(starts)]})
        state = env.scene.get_state()
        rec.log = []
        gripper_module.mujoco.mj_step = rec.logging_step  # the module's own reference
        try:
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
                done = term or trunc
        finally:
            gripper_module.mujoco.mj_step = rec.real_step
        logs.append((state, rec.log))
    replay_steps = 0
    replay_seconds = 0.0
    m = env.gripper.mocap_id
    for state, log in logs:
        env.scene.set_state(state)
        env.scene.wake()
        mujoco.mj_forward(model, data)
        t = time.perf_counter()
        for pos, quat, ctrl, k in log:
            data.mocap_pos[m] = pos
            data.mocap_quat[m] = quat
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, k)
            replay_steps += k
        replay_seconds += time.perf_counter() - t
    raw_rate = replay_steps / replay_seconds
    return {
        "actions": actions, "physics_steps": steps, "steps_per_action": steps / actions,
        "drive_steps_per_s": drive_rate, "env_steps_per_s": env_rate, "raw_steps_per_s": raw_rate,
        "drive_over_raw": drive_rate / raw_rate, "env_over_raw": env_rate / raw_rate,
        "actions_per_s": actions / env_seconds,
    }


def _worker(args: tuple[str, int, int, int]) -> tuple[int, float]:
    task, n_starts, episodes, seed = args
    env = _env(task)
    starts = _starts(env, n_starts, seed)
    actions, _, seconds = _episodes(env, starts, episodes, seed)
    return actions, seconds


def processes(task: str, n_starts: int, episodes: int, seed: int) -> dict[str, float]:
    """Wall-clock actions/s of 1 and of 2 spawned workers (start generation excluded)."""
    ctx = mp.get_context("spawn")
    rates = {}
    for n in (1, 2):
        with ctx.Pool(n) as pool:
            results = pool.map(_worker, [(task, n_starts, episodes, seed + 1000 * i) for i in range(n)])
        # each worker timed its own episodes; throughput = sum of per-worker rates
        rates[n] = sum(a / s for a, s in results)
    return {"one_process_actions_per_s": rates[1], "two_processes_actions_per_s": rates[2],
            "two_over_one": rates[2] / rates[1]}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench sim", description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="3C")
    parser.add_argument("--starts", type=int, default=10, help="recorded starts (generated first)")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-processes", action="store_true", help="skip the 2-process part")
    args = parser.parse_args(argv)
    import mujoco

    print(f"gam bench sim: task {args.task}, {args.episodes} episodes from {args.starts} starts, "
          f"seed {args.seed}, mujoco {mujoco.__version__}, {os.cpu_count()} CPUs")
    r = stepping_path(args.task, args.starts, args.episodes, args.seed)
    print(f"  RL actions: {r['actions']}, physics steps: {r['physics_steps']} "
          f"({r['steps_per_action']:.0f} per action, limit 400)")
    print(f"  raw mj_step replay        {r['raw_steps_per_s']:10.0f} steps/s")
    print(f"  controller loop (drive)   {r['drive_steps_per_s']:10.0f} steps/s  "
          f"ratio {r['drive_over_raw']:.3f} (target >= 0.9)")
    print(f"  whole env.step            {r['env_steps_per_s']:10.0f} steps/s  ratio {r['env_over_raw']:.3f}")
    print(f"  env steps (RL actions)    {r['actions_per_s']:10.1f} per s on one core")
    if not args.no_processes:
        p = processes(args.task, args.starts, args.episodes, args.seed)
        print(f"  1 process  {p['one_process_actions_per_s']:8.1f} actions/s; "
              f"2 processes {p['two_processes_actions_per_s']:8.1f} actions/s: "
              f"ratio {p['two_over_one']:.2f} (target >= 1.8; shared cores lower it)")
    return 0
