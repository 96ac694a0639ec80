"""The hook pipeline is a client of the core's workflow (executor, chunk store, splits, learner
selection, evaluation statistics): moving that machinery out of ``domains/`` changed no output.

``data/tiny_run_fingerprint.json`` is :func:`fingerprint` of the tiny run (tests/hooks/tiny_run.py)
made at commit d1398e0, the last one before the move. To remake it after a change that is meant
to alter outputs, run ``python -m tests.hooks.experiments.test_core_move_unchanged tests/hooks/data/tiny_run_fingerprint.json``
and say why in the commit."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from affordance import AffordanceDataset, load_predictor
from tests.hooks.archive_digests import archive_arrays
from tests.hooks.tiny_run import tiny_run

RECORDED = Path(__file__).resolve().parents[1] / "data" / "tiny_run_fingerprint.json"


def _digest(a: Any) -> str:
    a = np.ascontiguousarray(np.asarray(a))
    return hashlib.sha256(a.tobytes()).hexdigest()[:16]


def _archive_arrays(path: Path) -> dict[str, str]:
    """Each array of an archive by its digest (not the file's bytes: the manifest may change form)."""
    return archive_arrays(path, _digest)


def fingerprint(folder: Any) -> dict[str, Any]:
    """TAG shards and agents by array digests, labels and MAP predictions on every labelled TAG,
    and the evaluation's cases as results.json has them."""
    root = Path(folder.root)
    out: dict[str, Any] = {
        "tags": {str(p.relative_to(root)): _archive_arrays(p) for p in sorted(Path(folder.tags).rglob("*.npz"))},
        "agents": {str(p.relative_to(root)): _archive_arrays(p) for p in sorted(root.glob("agents/**/policy.npz"))},
    }
    for p in ("SLM", "RandomCM", "CM", "HM"):
        ds = AffordanceDataset.load(folder.label_file(p))
        out[f"labels.{p}"] = {"X": _digest(ds.X), "Y": _digest(ds.Y), "Y_list": np.round(ds.Y, 12).tolist(),
                              **{f"extras.{k}": _digest(v) for k, v in sorted(ds.extras.items())}}
        out[f"map.{p}"] = np.round(load_predictor(Path(folder.maps) / f"{p}.npz").predict(ds.X), 10).tolist()
    out["cases"] = json.loads((Path(folder.report) / "results.json").read_text())["evaluation"]["cases"]
    return json.loads(json.dumps(out, sort_keys=True, default=str))


def test_tiny_run_equals_the_run_recorded_before_the_move():
    recorded = json.loads(RECORDED.read_text())
    now = fingerprint(tiny_run()[1].folder)
    assert sorted(now) == sorted(recorded)
    for key in ("tags", "agents", *(k for k in recorded if k.startswith(("labels.", "map.")))):
        assert now[key] == recorded[key], f"{key} differs from the run recorded before the move"
    by_name = {c["name"]: c for c in now["cases"]}
    assert sorted(by_name) == sorted(c["name"] for c in recorded["cases"])
    for case in recorded["cases"]:
        changed = {k: (v, by_name[case["name"]].get(k)) for k, v in case.items() if by_name[case["name"]].get(k) != v}
        assert not changed, f"case {case['name']}: {changed}"


if __name__ == "__main__":  # remake the recorded fingerprint (see the module docstring)
    Path(sys.argv[1]).write_text(json.dumps(fingerprint(tiny_run()[1].folder), indent=1, sort_keys=True) + "\n")
