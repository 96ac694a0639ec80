"""``gam bench sim``: the hook environment's physics throughput, measured in one run.

1. **Stepping path vs raw MuJoCo.** Random-action episodes of ``HookDisentangleEnv`` (made
   through ``gymnasium.make`` with its default wrappers) from
   recorded starts; every control update (mocap pose, finger target, steps until the next) is
   logged, and the same updates are replayed from the same start in a bare loop of
   ``mujoco.mj_step(model, data, k)`` on the same compiled model (the replay retraces the
   episode exactly: same steps). Episodes and replays alternate, so load hits both alike. Ratios of physics steps/s:
   the controller loop (``Gripper.drive``: interpolation, guards, stop checks) over the
   replay, and whole ``env.step`` calls (plus observation, measurements, contacts) over the
   replay. Target >= 0.9 for the controller loop.
2. **Env steps (RL actions) per second** on one core, and physics steps per action.
3. **Two worker processes** (multiprocessing, spawn) each running the workload of 2: total
   actions/s of two over one. Other processes on the machine share the cores: the figure is
   only meaningful on an otherwise idle machine with >= 2 cores.

4. Optionally (``--budgets 80,120,160,400``) the step-budget check: the same random-action
   episodes at each physics-step budget per action; how often the outcome and how closely
   the episode NGOM agree with the largest budget.

Prints figures; asserts nothing about timing. ``gam bench sim --episodes 40 --task 3C``.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from domains.hooks.errors import InvalidConfigError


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
    """Per episode, interleaved so that machine load hits both alike: (1) run it once logging
    every control update; (2) run it again timing ``Gripper.drive`` and ``env.step``; (3) time
    a bare replay of the logged updates from the same start state."""
    import gymnasium
    import mujoco

    import domains.hooks.sim.gripper as gripper_module
    from domains.hooks.benchmarks import discrete_actions
    from domains.hooks.rl.env import HookDisentangleEnv
    from domains.hooks.rl.registration import env_id

    wrapped = gymnasium.make(env_id(task))  # the path users take: the registered id and its wrappers
    env = wrapped.unwrapped
    if not isinstance(env, HookDisentangleEnv):
        raise InvalidConfigError(f"{env_id(task)} unwraps to {type(env).__name__}, expected HookDisentangleEnv")
    starts = _starts(env, n_starts, seed)
    model, data = env.scene.model, env.scene.data
    m = env.gripper.mocap_id
    rec = _Recorder(env.gripper)
    n_actions = discrete_actions(env)
    rng = np.random.default_rng(seed)
    actions = steps = replay_steps = 0
    env_seconds = replay_seconds = 0.0
    for e in range(episodes):
        start = starts[e % len(starts)]
        sequence = rng.integers(n_actions, size=env.max_actions).tolist()
        # (1) log the control updates
        env.reset(options={"start": start})
        state = env.scene.get_state()
        rec.log = []
        gripper_module.mujoco.mj_step = rec.logging_step  # the module object drive() calls
        try:
            for a in sequence:
                if env.step(a)[2]:
                    break
        finally:
            gripper_module.mujoco.mj_step = rec.real_step
        # (2) the env path through gymnasium.make's wrappers, timed
        wrapped.reset(options={"start": start})
        env.gripper.drive = rec.timed_drive
        try:
            for a in sequence:
                t = time.perf_counter()
                _, _, term, _, info = wrapped.step(a)
                env_seconds += time.perf_counter() - t
                actions += 1
                steps += info["physics_steps"]
                if term:
                    break
        finally:
            del env.gripper.drive  # back to the class method
        # (3) the bare replay
        env.scene.set_state(state)
        env.scene.wake()
        mujoco.mj_forward(model, data)
        t = time.perf_counter()
        for pos, quat, ctrl, k in rec.log:
            data.mocap_pos[m] = pos
            data.mocap_quat[m] = quat
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, k)
            replay_steps += k
        replay_seconds += time.perf_counter() - t
    drive_rate = rec.steps / rec.seconds
    env_rate = steps / env_seconds
    raw_rate = replay_steps / replay_seconds
    return {
        "actions": actions, "physics_steps": steps, "steps_per_action": steps / actions,
        "drive_steps_per_s": drive_rate, "env_steps_per_s": env_rate, "raw_steps_per_s": raw_rate,
        "drive_over_raw": drive_rate / raw_rate, "env_over_raw": env_rate / raw_rate,
        "actions_per_s": actions / env_seconds, "replay_steps": replay_steps,
    }


@dataclass(frozen=True)
class _EpisodesTask:
    """A worker of the process benchmark: random-action episodes from its own starts."""

    task: str
    n_starts: int
    episodes: int

    def setup(self) -> Any:
        return _env(self.task)

    def run(self, env: Any, seed: int) -> tuple[int, float]:
        starts = _starts(env, self.n_starts, seed)
        actions, _, seconds = _episodes(env, starts, self.episodes, seed)
        return actions, seconds


def processes(task: str, n_starts: int, episodes: int, seed: int) -> dict[str, float]:
    """Actions/s of 1 and of 2 spawned workers (:mod:`affordance.execution`); each worker
    times its own episodes (start generation excluded), throughput = sum of their rates."""
    from affordance.execution import ExecutorOptions, imap

    rates = {}
    for n in (1, 2):
        results = [r for _, r in imap(_EpisodesTask(task, n_starts, episodes),
                                      [seed + 1000 * i for i in range(n)], ExecutorOptions(workers=n))]
        rates[n] = sum(a / s for a, s in results)
    return {"one_process_actions_per_s": rates[1], "two_processes_actions_per_s": rates[2],
            "two_over_one": rates[2] / rates[1]}


def budgets(task: str, n_episodes: int, budget_list: list[int], seed: int) -> list[str]:
    """Outcome / NGOM agreement of each step budget (move 3/4, hold 1/4) with the largest."""
    from domains.hooks.rl.env import HookDisentangleEnv
    from domains.hooks.sim.actions import MotionConfig

    base = _env(task)
    starts = _starts(base, n_episodes, seed)
    seqs = np.random.default_rng(seed).integers(0, base.action_space.n, size=(n_episodes, base.max_actions))
    results = {}
    for b in budget_list:
        env = HookDisentangleEnv(task, motion=MotionConfig(move_steps=b * 3 // 4, hold_steps=b - b * 3 // 4))
        rows = []
        for start, seq in zip(starts, seqs, strict=True):
            env.reset(options={"start": start})
            ngom = 0.0
            for a in seq:
                _, _, term, _, info = env.step(int(a))
                ngom += info["ngom_translation"]
                if term:
                    break
            rows.append((info["success"], info["dropped"], info["unstable"], ngom))
        results[b] = np.array(rows, dtype=float)
    ref = results[max(budget_list)]
    lines = []
    for b in budget_list:
        r = results[b]
        corr = float(np.corrcoef(r[:, 3], ref[:, 3])[0, 1]) if r[:, 3].std() > 0 else float("nan")
        lines.append(f"  budget {b:4d}: success {r[:, 0].mean():.3f} drop {r[:, 1].mean():.3f} "
                     f"unstable {r[:, 2].mean():.3f} NGOM {r[:, 3].mean():.4f} m; vs {max(budget_list)}: "
                     f"outcome agrees {int((r[:, 0] == ref[:, 0]).sum())}/{len(r)}, NGOM corr {corr:.2f}")
    return lines


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench sim", description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="3C")
    parser.add_argument("--starts", type=int, default=10, help="recorded starts (generated first)")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-processes", action="store_true", help="skip the 2-process part")
    parser.add_argument("--budgets", default="", help="e.g. 80,120,160,400: step-budget check")
    parser.add_argument("--smoke", action="store_true", help="a tiny run (2 starts, 2 episodes)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.starts, args.episodes = 2, 2
    import mujoco

    print(f"gam bench sim: task {args.task}, {args.episodes} episodes from {args.starts} starts, "
          f"seed {args.seed}, mujoco {mujoco.__version__}, {os.cpu_count()} CPUs")
    r = stepping_path(args.task, args.starts, args.episodes, args.seed)
    print(f"  RL actions: {r['actions']}, physics steps: {r['physics_steps']} "
          f"({r['steps_per_action']:.0f} per action, limit 400)")
    print(f"  raw mj_step replay        {r['raw_steps_per_s']:10.0f} steps/s "
          f"({r['replay_steps']} steps replayed)")
    print(f"  controller loop (drive)   {r['drive_steps_per_s']:10.0f} steps/s  "
          f"ratio {r['drive_over_raw']:.3f} (target >= 0.9)")
    print(f"  whole env.step            {r['env_steps_per_s']:10.0f} steps/s  ratio {r['env_over_raw']:.3f}")
    print(f"  env steps (RL actions)    {r['actions_per_s']:10.1f} per s on one core")
    if not args.no_processes:
        p = processes(args.task, args.starts, args.episodes, args.seed)
        print(f"  1 process  {p['one_process_actions_per_s']:8.1f} actions/s; "
              f"2 processes {p['two_processes_actions_per_s']:8.1f} actions/s: "
              f"ratio {p['two_over_one']:.2f} (target >= 1.8; shared cores lower it)")
    if args.budgets:
        print(f"  step budgets over {args.episodes} episodes (physics steps per action):")
        for line in budgets(args.task, args.episodes, [int(b) for b in args.budgets.split(",")], args.seed):
            print(line)
    return 0


def summary(smoke: bool) -> list[Any]:
    """The suite's figures: env.step and the controller loop over the bare replay, actions/s,
    2 processes over 1."""
    from domains.hooks.benchmarks import at_least, info

    starts, episodes = (2, 2) if smoke else (6, 24)
    r = stepping_path("3C", starts, episodes, 0)
    p = processes("3C", 1 if smoke else 2, 1 if smoke else 8, 0)
    return [
        at_least("sim", "env.step (gymnasium.make) / bare mj_step replay", r["env_over_raw"], 0.95,
                 note=f"{r['physics_steps']} physics steps, {r['steps_per_action']:.0f} per action"),
        at_least("sim", "controller loop (Gripper.drive) / bare replay", r["drive_over_raw"], 0.9),
        info("sim", "RL env steps per second, one core", r["actions_per_s"], "1/s"),
        at_least("sim", "2 processes / 1 (actions/s)", p["two_over_one"], 1.8,
                 note="needs 2 idle cores"),
    ]
