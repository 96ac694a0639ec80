"""A tiny ``gam run`` shared by the pipeline tests: 2C, a handful of TAGs, a tiny MAP, 1 seed.

Built once per test process (``tiny_run()`` is cached) in a temporary folder removed at exit.
The split seed 5 puts scenes 0..3 in test, train, train, validation, so every split has rows.
"""

from __future__ import annotations

import atexit
import functools
import json
import shutil
import tempfile
from pathlib import Path

from domains.hooks.experiments.config import RunConfig, Seeds
from domains.hooks.experiments.pipeline import RunSummary, run_pipeline

SPLIT_SEED = 5


def tiny_config(**changes: object) -> RunConfig:
    data: dict[str, object] = {
        "name": "tiny", "task": "2C", "grasps": 10, "seed": 3,
        "hold": "firm",  # the hold its recorded fingerprint (test_core_move_unchanged.py) was made with
        "collect": {"grasps_per_scene": 3, "scenes_per_shard": 1, "train": 0.5, "validation": 0.25},
        "train": {"agents": ["CM", "HM"], "steps": 40, "n_envs": 1,
                  "dqn": {"learning_starts": 10, "batch_size": 8, "hidden_sizes": [16], "eval_interval": 20,
                          "eval_episodes": 2, "checkpoint_interval": 20, "epsilon_decay_steps": 30}},
        "label": {"policies": ["SLM", "RandomCM", "CM", "HM"],
                  "rollouts": {"SLM": 1, "RandomCM": 2, "CM": 1, "HM": 1}, "chunk_rows": 4},
        "map": {"hidden_sizes": [8], "steps_grid": [5, 20], "batch_size": 8},
        "evaluate": {"n_seeds": 1, "intents": {"RandomCM": ["I:0.5", "III:0.1"], "SLM": ["I:0.5"],
                                                "CM": ["I:0.5"]}},
        "seeds": Seeds(collect=3, split=SPLIT_SEED, train=7, labels=11, map=12, evaluate=(13,)).model_dump(),
    }
    data.update(changes)
    return RunConfig(**data)


def tiny_config_with_fixed_cm() -> RunConfig:
    """The tiny configuration with FixedCM trained (a 3-row search), labelled and evaluated beside the others."""
    base = tiny_config().model_dump(mode="json")
    return tiny_config(
        train={**base["train"], "agents": ["CM", "HM", "FixedCM"],
               "fixed": {"tags": 3, "rounds": 0, "finalists": 1, "confirm_tags": 0}},
        label={**base["label"], "policies": [*base["label"]["policies"], "FixedCM"],
               "rollouts": {**base["label"]["rollouts"], "FixedCM": 1}},
        evaluate={**base["evaluate"], "intents": {**base["evaluate"]["intents"], "FixedCM": ["I:0.5"]}})


@functools.lru_cache(maxsize=1)
def tiny_run() -> tuple[Path, RunSummary]:
    root = Path(tempfile.mkdtemp(prefix="gam-tiny-run-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    summary = run_pipeline(tiny_config(), runs_dir=root, workers=1, progress=False, log=lambda _: None)
    return root, summary


def grip_run(tmp_path: Path, grip: float, keep_agents: bool) -> Path:
    """A copy of the tiny run (at ``tmp_path/tiny``) whose configuration is the tiny one made with ``gam run
    --grip-force grip`` (the TAGs are the same: a grip override acts after the grasp)."""
    _root, summary = tiny_run()
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run, symlinks=True)
    if not keep_agents:
        shutil.rmtree(run / "agents")
    done = run_pipeline(tiny_config(gripper={"grip_force": grip}), runs_dir=tmp_path, stages=["collect"], force=True,
                        workers=1, progress=False, log=lambda _: None)
    assert done.stages == {"collect": "skipped"}
    assert json.loads((run / "config.json").read_text())["gripper"] == {"grip_force": grip}
    return run
