"""``gam bench scale``: how the stages scale out, and what the paper's scale costs.

Measured in one run:

1. **Executor scaling** (:mod:`affordance.execution`) on collection shards, warmed-up
   workers (start-up and each worker's first shard excluded): candidates/s of 2 local workers
   over 1, and of 2 Ray actors on a local Ray instance (2 CPUs) over 2 local workers (Ray's
   start-up is reported apart);
2. **Per-unit costs** on one core: core-seconds per stable TAG collected (1 worker, steady
   state), per labelling rollout (RandomCM from recorded TAGs: up to 3 actions and the lift),
   per RL env step (random actions from recorded TAGs) and per double-DQN update (the paper's
   3 x 256 MLP, batch 128, Adam; a bare PyTorch loop: the agent is not built yet), per MAP
   training step (batch 1024, 512-512-256);
3. **The paper-scale plan**: those costs times the paper's counts (:data:`PAPER`) = the
   core-hours of each stage, and the Ray workers (one core each) that bring the whole paper
   under one day, with the critical path (one RL agent's 2e6 sequential steps) stated apart.

Prints figures; asserts nothing about timing. ``gam bench scale [--task 3C] [--smoke]``.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: The paper's counts (Yang et al. 2024; see docs/reference.md).
PAPER = {
    "tasks": 5,
    "tags_per_task": 250_000,
    "rl_steps_per_agent": 2_000_000,
    "action_spaces": 2,
    "rl_seeds": 3,
    "label_policies": 3,  # SLM, the CM agent, the HM agent; one rollout per TAG each
    "map_steps": 10_000,
    "map_batch": 1024,
    "eval_rollouts_per_policy": 3 * 15_000,  # 3 seeds x 15000 drawn TAGs, shared by the cases
}


@dataclass(frozen=True)
class UnitCosts:
    """Core-seconds per unit of work, measured on this machine."""

    per_tag: float  # per stable TAG collected
    per_rollout: float  # per labelling / evaluation rollout
    per_env_step: float  # per RL env step (one action)
    per_dqn_update: float  # per double-DQN update (batch 128)
    per_map_step: float  # per MAP training step (batch 1024)


def _steady(task: str, sps: int, options: Any, n_blocks: int) -> tuple[float, float, float]:
    """(candidates/s, stable TAGs/s, seconds) of ``n_blocks`` shards on warmed-up workers."""
    from affordance.execution import WorkerPool
    from domains.hooks.grasping.collect import CollectConfig, CollectTask

    cfg = CollectConfig(task=task, scenes_per_shard=sps, camera_backend="raycast").model_dump_json()
    with WorkerPool(CollectTask(cfg), options) as pool:
        list(pool.imap(range(10_000, 10_000 + options.workers)))  # one warm-up shard per worker
        t0 = time.perf_counter()
        shards = [r for _, r in pool.imap(range(n_blocks))]
        wall = time.perf_counter() - t0
    cand = sum(int(s.scenes["n_candidates"].sum()) for s, _ in shards)
    rows = sum(s.n_rows for s, _ in shards)
    return cand / wall, rows / wall, wall


def executor_scaling(task: str, sps: int, n_blocks: int, ray: bool, again: bool = True) -> dict[str, float]:
    """Steady-state collection rates: 1 local, 2 local, 2 Ray (when ``ray``; then, with
    ``again``, 2 local once more and the better of the two local figures is kept)."""
    from affordance.execution import ExecutorOptions

    out: dict[str, float] = {}
    out["local1_cand_s"], out["local1_tag_s"], _ = _steady(task, sps, ExecutorOptions(workers=1), n_blocks)
    out["local2_cand_s"], _, _ = _steady(task, sps, ExecutorOptions(workers=2), n_blocks)
    if ray:
        from affordance.execution import RayStartError, start_ray

        t0 = time.perf_counter()
        try:
            ray_module = start_ray(2)
        except RayStartError as err:
            print(f"Ray: {err}")
            return out
        out["ray_start_s"] = time.perf_counter() - t0
        try:
            out["ray2_cand_s"], _, _ = _steady(task, sps, ExecutorOptions(workers=2, backend="ray"), n_blocks)
            if again:  # the local pool again, right after: load that changed meanwhile hits both
                rate, _, _ = _steady(task, sps, ExecutorOptions(workers=2), n_blocks)
                out["local2_cand_s"] = max(out["local2_cand_s"], rate)
        finally:
            ray_module.shutdown()
    return out


def _dqn_update_seconds(obs_dim: int, n_actions: int, updates: int) -> float:
    """Seconds per double-DQN update of the paper's agent (3 x 256 ReLU, batch 128, Adam 1e-4):
    online Q(s), online and target Q(s') for the double target, Huber loss, one Adam step."""
    import torch

    g = torch.Generator().manual_seed(0)

    def mlp() -> torch.nn.Module:
        return torch.nn.Sequential(torch.nn.Linear(obs_dim, 256), torch.nn.ReLU(), torch.nn.Linear(256, 256),
                                   torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(),
                                   torch.nn.Linear(256, n_actions))

    online, target = mlp(), mlp()
    opt = torch.optim.Adam(online.parameters(), lr=1e-4)
    s = torch.randn(128, obs_dim, generator=g)
    s2 = torch.randn(128, obs_dim, generator=g)
    a = torch.randint(0, n_actions, (128,), generator=g)
    r = torch.randn(128, generator=g)

    def update() -> None:
        with torch.no_grad():
            best = online(s2).argmax(1, keepdim=True)
            y = (r + 0.99 * target(s2).gather(1, best).squeeze(1)).clamp(-50, 50)
        q = online(s).gather(1, a[:, None]).squeeze(1)
        loss = torch.nn.functional.smooth_l1_loss(q, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(5):
        update()
    t0 = time.perf_counter()
    for _ in range(updates):
        update()
    return (time.perf_counter() - t0) / updates


def _map_step_seconds(steps: int) -> float:
    from domains.hooks.benchmarks.map import estimator_fit

    fit = estimator_fit(4096)
    fit(2)  # warm-up
    return float(fit(steps).train_seconds_) / steps


def unit_costs(task: str, local1_tag_s: float, n_tags: int, episodes: int, updates: int,
               map_steps: int) -> UnitCosts:
    """Per-unit costs (module docstring); ``local1_tag_s``: stable TAGs/s of one worker."""
    import gymnasium
    import torch

    from affordance.execution import single_threaded_blas
    from domains.hooks.benchmarks import discrete_actions
    from domains.hooks.benchmarks.sim import _episodes
    from domains.hooks.experiments.labels import RolloutJob, RolloutTask, load_tags, rollout_chunk
    from domains.hooks.grasping.collect import CollectConfig, collect, dataset_path
    from domains.hooks.rl.env import GraspStart, HookDisentangleEnv

    with tempfile.TemporaryDirectory() as tmp, single_threaded_blas():
        torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)  # every figure is per core
        try:
            cfg = CollectConfig(task=task, scenes_per_shard=1, camera_backend="raycast")
            collect(cfg, tmp, n_tags, workers=1, progress=False)
            tags = str(dataset_path(tmp))
            job = RolloutJob(tags_path=tags, task=task, policy="RandomCM", slm_lift_height=0.1,
                             max_actions=3, n_rollouts=1, seed=0)
            state = RolloutTask.of(job).setup()
            rows = np.arange(len(state[1]))
            t0 = time.perf_counter()
            rollout_chunk(job, rows, state)
            per_rollout = (time.perf_counter() - t0) / rows.size
            table = load_tags(Path(tags))
            env = HookDisentangleEnv(task=task)
            starts = [GraspStart(table.states[i], int(table.hooks[i]), "tag") for i in rows]
            actions, _, seconds = _episodes(env, starts, episodes, 0)
            obs_dim = gymnasium.spaces.flatdim(env.observation_space)  # a (d,) Box: d
            n_actions = discrete_actions(env)
            env.close()
            per_update = _dqn_update_seconds(obs_dim, n_actions, updates)
            per_map = _map_step_seconds(map_steps)
        finally:
            torch.set_num_threads(torch_threads)
    return UnitCosts(per_tag=1.0 / max(local1_tag_s, 1e-12), per_rollout=per_rollout,
                     per_env_step=seconds / actions, per_dqn_update=per_update, per_map_step=per_map)


def paper_plan(c: UnitCosts, hours: float = 24.0, efficiency: float = 0.9) -> dict[str, Any]:
    """Core-hours per stage at the paper's counts, and the workers for ``hours`` of wall time
    (``efficiency``: the share of ideal scaling kept, e.g. the 2-worker speed-up / 2)."""
    p = PAPER
    tags = p["tasks"] * p["tags_per_task"]
    agents = p["tasks"] * p["action_spaces"] * p["rl_seeds"]
    stages = {
        "collect TAGs": tags * c.per_tag,
        "train RL agents": agents * p["rl_steps_per_agent"] * (c.per_env_step + c.per_dqn_update),
        "label TAGs": tags * p["label_policies"] * c.per_rollout,
        "train MAPs": p["tasks"] * p["label_policies"] * p["map_steps"] * c.per_map_step,
        "evaluate": p["tasks"] * p["label_policies"] * p["eval_rollouts_per_policy"] * c.per_rollout,
    }
    core_h = {k: v / 3600 for k, v in stages.items()}
    total = sum(core_h.values())
    one_agent_h = p["rl_steps_per_agent"] * (c.per_env_step + c.per_dqn_update) / 3600
    return {"core_hours": core_h, "total_core_hours": total, "agents": agents,
            "one_agent_hours": one_agent_h,
            "workers_for_day": math.ceil(total / (hours * efficiency)),
            "fits_in_day": one_agent_h <= hours}


def _print_plan(c: UnitCosts, plan: dict[str, Any]) -> None:
    print("per-unit costs (one core):")
    print(f"  collect      {c.per_tag:8.3f} core-s per stable TAG")
    print(f"  rollout      {c.per_rollout:8.3f} core-s per labelling/evaluation rollout (RandomCM)")
    print(f"  RL env step  {1e3 * c.per_env_step:8.1f} ms;  DQN update {1e3 * c.per_dqn_update:.2f} ms (batch 128)")
    print(f"  MAP step     {1e3 * c.per_map_step:8.1f} ms (batch 1024)")
    print(f"paper-scale plan ({', '.join(f'{k} {v:,}' for k, v in PAPER.items())}):")
    for k, v in plan["core_hours"].items():
        print(f"  {k:<16} {v:12,.0f} core-hours")
    print(f"  {'total':<16} {plan['total_core_hours']:12,.0f} core-hours -> {plan['workers_for_day']} Ray "
          "workers (1 core each, 90 % efficiency) for one day")
    print(f"  critical path: one RL agent's {PAPER['rl_steps_per_agent']:,} sequential steps take "
          f"{plan['one_agent_hours']:.1f} h on one core"
          + ("" if plan["fits_in_day"] else " (over a day: needs vectorised envs per agent or a faster step)"))


def _has_ray() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _measure(task: str, smoke: bool) -> tuple[dict[str, float], UnitCosts, dict[str, Any]]:
    sps, n_blocks = (1, 1) if smoke else (1, 4)
    scaling = executor_scaling(task, sps, n_blocks, ray=_has_ray() and not smoke, again=False)
    costs = unit_costs(task, scaling["local1_tag_s"], n_tags=2 if smoke else 8, episodes=2 if smoke else 10,
                       updates=5 if smoke else 100, map_steps=2 if smoke else 10)
    return scaling, costs, paper_plan(costs)


def summary(smoke: bool) -> list[Any]:
    from domains.hooks.benchmarks import at_least, info

    scaling, c, plan = _measure("2C" if smoke else "3C", smoke)
    out = [at_least("scale", "collection, 2 local workers / 1", scaling["local2_cand_s"] / scaling["local1_cand_s"],
                    1.8, note="steady state; needs 2 idle cores")]
    if "ray2_cand_s" in scaling:
        out.append(at_least("scale", "collection, Ray (local, 2 CPUs) / local pool, 2 workers",
                            scaling["ray2_cand_s"] / scaling["local2_cand_s"], 0.9,
                            note=f"steady state; Ray start-up {scaling['ray_start_s']:.1f} s apart"))
    else:
        why = ("skipped in a smoke run" if smoke else "ray not installed: pip install -e '.[ray]'" if not _has_ray()
               else "a local Ray instance did not start (see the log)")
        out.append(info("scale", "collection, Ray / local pool", None, note=why))
    out += [
        info("scale", "core-seconds per stable TAG", c.per_tag, "s"),
        info("scale", "core-seconds per labelling rollout", c.per_rollout, "s"),
        info("scale", "per RL env step + DQN update", 1e3 * (c.per_env_step + c.per_dqn_update), "ms"),
        info("scale", "per MAP training step (batch 1024)", 1e3 * c.per_map_step, "ms"),
        info("scale", "paper scale, all stages", plan["total_core_hours"], "core-h",
             note=f"{plan['workers_for_day']} one-core workers for one day; one RL agent "
                  f"{plan['one_agent_hours']:.0f} h sequential"),
    ]
    return out


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench scale", description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="3C")
    parser.add_argument("--smoke", action="store_true", help="a tiny run (task 2C, 2 shards of 1 scene)")
    args = parser.parse_args(argv)
    task = "2C" if args.smoke else args.task
    scaling, costs, plan = _measure(task, args.smoke)
    print(f"gam bench scale: task {task}")
    print(f"  collection, steady state: 1 local worker {scaling['local1_cand_s']:.2f} cand/s, "
          f"2 local {scaling['local2_cand_s']:.2f} cand/s: "
          f"{scaling['local2_cand_s'] / scaling['local1_cand_s']:.2f}x (target >= 1.8)")
    if "ray2_cand_s" in scaling:
        print(f"  2 Ray actors (local instance, 2 CPUs) {scaling['ray2_cand_s']:.2f} cand/s: "
              f"{scaling['ray2_cand_s'] / scaling['local2_cand_s']:.2f} of the local pool (target >= 0.9); "
              f"Ray start-up {scaling['ray_start_s']:.1f} s")
    else:
        print("  Ray: " + ("skipped in a smoke run" if args.smoke else "not installed (pip install -e '.[ray]')"))
    _print_plan(costs, plan)
    return 0
