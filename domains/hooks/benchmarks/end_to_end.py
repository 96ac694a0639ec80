"""``gam bench end_to_end``: speed of the end-to-end env and a uniform random policy's outcomes.

``--episodes`` episodes of :class:`EndToEndHookEnv` (task ``--task``, ``--actions`` CM or HM,
N = 30), episode k starting from a fresh tangle (``reset(seed=k)``) and acting uniformly at
random with ``default_rng([seed, k])``. Prints:

* environment steps (RL actions) per second on one core, the tangle generation at reset
  excluded (reported apart): per wall-clock second and per CPU second of this process (the
  latter is what one core gives when the machine is shared); physics steps per action;
* the random policy's success rate, grasped rate (episodes with a hook held after some
  action), mean grasped fraction of the actions, out-of-workspace, drop and unstable rates,
  mean length and return (mean +- standard error over episodes); how many starts had to be
  raised above ``start_height`` to clear the pile.

Single process; timing depends on the machine's load. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from domains.hooks.benchmarks import Figure, discrete_actions, info
from domains.hooks.rl.end_to_end import DEFAULT_GRASP_REWARD, EndToEndHookEnv
from domains.hooks.rl.hook_training import end_to_end_episode_metrics


def run(task: str, actions: str, episodes: int, seed: int, grasp_reward: float) -> dict[str, object]:
    env = EndToEndHookEnv(task=task, action_space=actions.upper(), grasp_reward=grasp_reward)  # type: ignore[arg-type]
    n_actions = discrete_actions(env)
    rows: list[dict[str, float]] = []
    step_time = step_cpu = reset_time = 0.0
    n_steps = physics = raised = 0
    for k in range(episodes):
        rng = np.random.default_rng([seed, k])
        t0 = time.perf_counter()
        _, start_info = env.reset(seed=k)
        raised += start_info["start_height"] > env.start_height + 1e-9
        reset_time += time.perf_counter() - t0
        infos, ret = [], 0.0
        t0, c0 = time.perf_counter(), time.process_time()
        while True:
            _, reward, terminated, truncated, info = env.step(int(rng.integers(n_actions)))
            infos.append(info)
            ret += reward
            physics += int(info["physics_steps"])
            if terminated or truncated:
                break
        step_time += time.perf_counter() - t0
        step_cpu += time.process_time() - c0
        n_steps += len(infos)
        rows.append({**end_to_end_episode_metrics(infos), "length": float(len(infos)), "return": ret})
    env.close()

    def mean_se(key: str) -> tuple[float, float]:
        x = np.array([r[key] for r in rows])
        return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")

    out: dict[str, object] = {
        "task": task, "actions": actions.upper(), "episodes": episodes, "grasp_reward": grasp_reward,
        "env_steps_per_s": n_steps / step_time,
        "env_steps_per_cpu_s": n_steps / step_cpu, "physics_steps_per_action": physics / n_steps,
        "reset_s_per_episode": reset_time / episodes, "raised_starts": raised,
    }
    for key in ("success", "grasped", "grasped_fraction", "out_of_workspace", "drops", "unstable",
                "length", "return"):
        out[key], out[key + "_se"] = mean_se(key)
    return out


def summary(smoke: bool) -> list[Figure]:
    r = run("2C", "CM", 2 if smoke else 20, 0, DEFAULT_GRASP_REWARD)
    n = r["episodes"]
    return [
        info("end_to_end", "end-to-end env steps per CPU-second, one core", float(r["env_steps_per_cpu_s"]), "/s"),  # type: ignore[arg-type]
        info("end_to_end", "random policy: episodes with a hook grasped", float(r["grasped"]),  # type: ignore[arg-type]
             note=f"2C, CM + open/close, {n} episodes"),
    ]


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="gam bench end_to_end", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="2C")
    p.add_argument("--actions", default="CM", type=str.upper, choices=("CM", "HM"))
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grasp-reward", type=float, default=DEFAULT_GRASP_REWARD)
    p.add_argument("--smoke", action="store_true", help="2 episodes: only checks that it runs")
    args = p.parse_args(argv)
    result = run(args.task, args.actions, 2 if args.smoke else args.episodes, args.seed, args.grasp_reward)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
