"""docs/tutorial.md is executed block by block; its claims are checked on the numbers it prints."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

TUTORIAL = Path(__file__).resolve().parents[2] / "docs" / "tutorial.md"


def test_tutorial_runs_and_filter_beats_baseline_on_held_out_maps() -> None:
    blocks = re.findall(r"```python\n(.*?)```", TUTORIAL.read_text(), flags=re.S)
    assert len(blocks) == 5
    ns: dict[str, object] = {"__name__": "tutorial"}
    exec(compile("\n".join(blocks), str(TUTORIAL), "exec"), ns)
    results = ns["results"]
    assert isinstance(results, dict)
    base = results["unfiltered"][:, 0].astype(float)
    for name in ("reach", "reach-fast"):
        filtered = results[name][:, 0].astype(float)
        se = np.sqrt(base.var() / base.size + filtered.var() / filtered.size)
        # the improvement must be large against its standard error, not a fluke
        assert filtered.mean() - base.mean() > 5 * se, (name, filtered.mean(), base.mean(), se)
    # the held-out maps really are disjoint from the training maps
    assert not set(ns["train_groups"]) & set(range(1000, 1100))  # type: ignore[arg-type]
