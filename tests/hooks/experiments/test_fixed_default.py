"""FixedCM beside the other policies: adding it to a run changes none of their outputs (each
policy's rollouts are seeded by the label or evaluation seed and the TAG row alone, never by the
policy list), so the default run that gains FixedCM keeps every other row it had."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.experiments.multi_task import write_task_summary
from domains.hooks.experiments.pipeline import run_pipeline
from tests.hooks.archive_digests import archive_arrays
from tests.hooks.tiny_run import tiny_config_with_fixed_cm, tiny_run


def _layout_and_bytes(a: np.ndarray) -> str:
    """The SHA-256 of an array's bytes, its dtype and shape included."""
    return hashlib.sha256(f"{a.dtype}{a.shape}".encode() + np.ascontiguousarray(a).tobytes()).hexdigest()


def _arrays(path: Path) -> dict[str, str]:
    """Each array of an archive by :func:`_layout_and_bytes`."""
    return archive_arrays(path, _layout_and_bytes)


@pytest.mark.slow
def test_adding_fixedcm_changes_no_other_policys_agents_labels_maps_or_evaluation(tmp_path: Path) -> None:
    _root, without = tiny_run()
    config = tiny_config_with_fixed_cm()
    assert config.resolved_seeds == without.config.resolved_seeds  # the same seeds: only the policy list differs
    done = run_pipeline(config, runs_dir=tmp_path, workers=1, progress=False, log=lambda _: None)
    a, b = Path(without.folder.root), Path(done.folder.root)
    assert (b / "labels" / "FixedCM.npz").is_file() and (b / "evaluation" / "outcomes-FixedCM.npz").is_file()
    compared = 0
    for sub, pattern in (("agents", "*/policy.npz"), ("labels", "*.npz"), ("maps", "*.npz"),
                         ("evaluation", "outcomes-*.npz")):
        for path in sorted((a / sub).glob(pattern)):
            other = b / path.relative_to(a)
            assert _arrays(path) == _arrays(other), f"{path.relative_to(a)} differs with FixedCM in the run"
            compared += 1
    assert compared >= 2 + 4 + 4 * 6 + 4  # CM and HM; SLM, RandomCM, CM and HM each
    for p in ("SLM", "RandomCM", "CM", "HM"):  # the label arrays themselves, not only their digests
        x, y = AffordanceDataset.load(a / "labels" / f"{p}.npz"), AffordanceDataset.load(b / "labels" / f"{p}.npz")
        np.testing.assert_array_equal(np.asarray(x.Y), np.asarray(y.Y))
    cases_a = {c["name"]: c for c in json.loads((a / "evaluation" / "results.json").read_text())["cases"]}
    cases_b = {c["name"]: c for c in json.loads((b / "evaluation" / "results.json").read_text())["cases"]}
    assert {n for n in cases_b if n not in cases_a} == {"FixedCM", "FixedCM-I:0.5", "FixedCM-G:0.8", "FixedCM-G:0.9"}
    for name, case in cases_a.items():  # every figure of every other case, as the report reads them
        assert cases_b[name] == case, f"case {name} differs with FixedCM in the run"
    # the tables show the two reference rows together: FixedCM's cases right after RandomCM's
    rows = [line.split(" | ")[0].lstrip("| ") for line in (b / "report" / "table.md").read_text().splitlines()[2:]]
    random_cm = [r for r in rows if r.split(" ")[0].split("-")[0] == "RandomCM"]
    fixed_cm = [r for r in rows if r.split(" ")[0].split("-")[0] == "FixedCM"]
    first = rows.index(random_cm[0])
    assert rows[first:first + len(random_cm) + len(fixed_cm)] == random_cm + fixed_cm and len(fixed_cm) == 4
    assert "so is FixedCM beside it" in (b / "report" / "report.md").read_text()
    summary = write_task_summary(tmp_path / "summary", {"2C": b})
    names = list(summary.cases)
    assert names.index("FixedCM") == names.index("RandomCM") + len(random_cm)
