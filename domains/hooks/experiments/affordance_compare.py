"""AffCM against RandomCM and a DQN CM agent of the same simulation cost, on a run's test TAGs.

``python -m domains.hooks.experiments.affordance_compare RUN OUT [--budget 3000] [--rule success]
[--learner mlp] [--validation-tags 150]`` on a run folder with collected TAGs (``gam run
--stages collect``):

1. policy iteration (:func:`~domains.hooks.rl.affordance_policy.train_affordance_agent`, 3
   rounds at most) with ``--budget`` environment actions of data, into ``OUT/AffCM-<tag>/``;
2. a double-DQN CM agent (``gam train``, seed 0) trained for exactly the environment actions
   policy iteration spent (its data cost), epsilon decaying over half of them, learning from a
   fifth of them (at most 2,000), into ``OUT/dqn-<steps>/``;
3. every test TAG once with the deployed AffCM, each round's AffCM and the agent (greedy), and
   three times with RandomCM (evaluation seeds 0, 1, 2): success with its 95 % Clopper-Pearson
   interval, drop, NGOM, into ``OUT/test-<case>.json``.

Every episode after the grasp uses the environment's default gripper (the firm hold of
:data:`~domains.hooks.sim.gripper.HOLDS`, which ``gam train`` also uses), for every policy alike.
Each step writes its result and is skipped when the result exists, so an interrupted comparison
resumes at the step it was in.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main"]


def _log(msg: str) -> None:
    print(time.strftime("%H:%M:%S"), msg, flush=True)


def _test(env: Any, starts: Any, policy: Any, seed: int) -> np.ndarray:
    from domains.hooks.rl.affordance_policy import record_episode

    rng = np.random.default_rng(seed)
    rows = []
    for s in starts:
        rec = record_episode(env, s, lambda t, o: int(policy.act(o, rng)))
        rows.append([rec.outcome["success"], rec.outcome["drop"], rec.outcome["ngom"], rec.n_steps])
    return np.array(rows)


def main(argv: list[str] | None = None) -> int:
    from affordance.atomic import write_json_atomic
    from affordance.statistics import binomial_interval
    from domains.hooks.experiments.measurements import HOOK_MEASUREMENTS
    from domains.hooks.grasping.dataset import TAGDataset
    from domains.hooks.rl.affordance_policy import (
        AffordancePolicy,
        AffordanceTrainingConfig,
        train_affordance_agent,
    )
    from domains.hooks.rl.agent import DQNPolicy
    from domains.hooks.rl.baselines import RandomCM
    from domains.hooks.rl.env import HookDisentangleEnv
    from domains.hooks.rl.hook_training import load_starts

    p = argparse.ArgumentParser(prog="python -m domains.hooks.experiments.affordance_compare",
                                description=(__doc__ or "").splitlines()[0])
    p.add_argument("run", type=Path, help="a run folder with collected TAGs")
    p.add_argument("out", type=Path, help="where the comparison writes")
    p.add_argument("--budget", type=int, default=3000, help="AffCM's data budget in environment actions")
    p.add_argument("--rule", choices=("success", "iv"), default="success")
    p.add_argument("--learner", choices=("mlp", "gb"), default="mlp")
    p.add_argument("--validation-tags", type=int, default=150, help="validation TAGs per round (0: all)")
    args = p.parse_args(argv)
    run, out = args.run, args.out
    out.mkdir(parents=True, exist_ok=True)
    task = TAGDataset.open(run / "tags").manifest.task
    tag = f"{args.rule}-{args.budget}" if args.learner == "mlp" else f"{args.rule}-{args.learner}-{args.budget}"
    aff_dir, info_file = out / f"AffCM-{tag}", out / f"affcm-{tag}-train.json"
    if not info_file.exists():
        t = time.time()
        cfg = AffordanceTrainingConfig(env_actions=args.budget, rounds=3, validation_tags=args.validation_tags,
                                       seed=0, rule=args.rule, learner=args.learner)
        res = train_affordance_agent(run, task, cfg, aff_dir, measurements=HOOK_MEASUREMENTS, log=_log)
        write_json_atomic(info_file, {"seconds": time.time() - t, "data_env_actions": res.env_actions,
                                      "rounds": [vars(r) for r in res.rounds], "deployed": res.deployed_round})
    info = json.loads(info_file.read_text())
    steps = int(info["data_env_actions"])
    _log(f"AffCM data cost {steps} env actions")
    dqn = out / f"dqn-{steps}"
    if not (dqn / "agents" / "CM-s0" / "policy.npz").exists():
        dqn.mkdir(exist_ok=True)
        if not (dqn / "tags").exists():
            (dqn / "tags").symlink_to((run / "tags").resolve())
        t = time.time()
        cmd = [sys.executable, "-m", "domains.hooks.cli", "train", "--task", task, "--actions", "cm", "--steps",
               str(steps), "--seed", "0", "--out", str(dqn), "--no-progress", "--epsilon-decay-steps", str(steps // 2),
               "--learning-starts", str(min(2000, steps // 5)), "--eval-interval", str(max(steps // 3, 1)),
               "--checkpoint-interval", str(max(steps // 4, 1))]
        _log(" ".join(cmd[1:]))
        subprocess.run(cmd, check=True)
        write_json_atomic(out / f"dqn-{steps}-train.json", {"seconds": time.time() - t, "cmd": cmd[1:]})
    env = HookDisentangleEnv(task=task, action_space="CM", max_actions=3, observation="egocentric")
    test = load_starts(run / "tags", "test")
    cases: dict[str, Any] = {f"AffCM-{tag}": lambda: AffordancePolicy.load(aff_dir / "policy.npz")}
    for k in range(len(info["rounds"])):
        cases[f"AffCM-{tag}-round{k}"] = lambda k=k: AffordancePolicy.load(aff_dir / f"round-{k}.npz")
    cases[f"DQN-{steps}"] = lambda: DQNPolicy.load(dqn / "agents" / "CM-s0" / "policy.npz")
    cases["RandomCM"] = RandomCM
    for name, make in cases.items():
        f = out / f"test-{name}.json"
        if f.exists():
            continue
        t = time.time()
        seeds = (0, 1, 2) if name == "RandomCM" else (0,)
        policy = make()
        rows = np.concatenate([_test(env, test, policy, s) for s in seeds])
        k, n = int(rows[:, 0].sum()), len(rows)
        lo, hi = binomial_interval(k, n, 0.95)
        write_json_atomic(f, {"name": name, "success": k / n, "interval": [lo, hi], "n": n,
                              "drop": float(rows[:, 1].mean()), "ngom": float(rows[:, 2].mean()),
                              "env_actions": int(rows[:, 3].sum()), "seconds": time.time() - t, "seeds": list(seeds)})
        _log(f"{name}: success {k}/{n} = {k / n:.3f} [{lo:.3f}, {hi:.3f}]")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
