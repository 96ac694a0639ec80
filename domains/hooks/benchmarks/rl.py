"""``gam bench rl``: the RL agent's training throughput (a stub).

The double-DQN agent is not built yet; its engineer fills this module (env steps + updates per
second, vectorised envs vs one, the collector on :mod:`domains.hooks.parallel`). Until then the
suite lists it as not measured, and ``gam bench scale`` times the paper's update on a bare
network for the paper-scale plan.
"""

from __future__ import annotations

import argparse

from domains.hooks.benchmarks import Figure, info


def summary(smoke: bool) -> list[Figure]:
    return [info("rl", "agent training throughput", None, note="not built yet (stub)")]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gam bench rl", description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="accepted for the suite's smoke test")
    parser.parse_args(argv)
    print("gam bench rl: the RL agent is not built yet; nothing to measure")
    return 0
