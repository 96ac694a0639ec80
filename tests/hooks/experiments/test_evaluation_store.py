"""The evaluate stage keeps its realised outcomes in the core's chunk store: a kill loses only
the chunks in flight, a damaged chunk is rolled out again, the results are the uninterrupted
run's, and the store's key changes with what decides the outcomes."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from affordance import AffordanceDataset
from affordance.store import DamagedChunkWarning
from domains.hooks.experiments import evaluation
from domains.hooks.experiments.labels import RolloutJob, load_tags
from domains.hooks.experiments.pipeline import run_pipeline
from tests.hooks.tiny_run import tiny_config, tiny_run


class _Killed(Exception):
    pass


@pytest.mark.slow
def test_a_killed_evaluation_resumes_from_its_chunks_and_equals_the_uninterrupted_one(tmp_path, monkeypatch):
    _root, summary = tiny_run()
    reference = summary.folder
    real = evaluation.run_rollouts
    calls: list[int] = []
    saved = [0]

    def counted(work, on_chunk, **kwargs):
        calls.append(len(work))
        return real(work, on_chunk, **kwargs)

    def killed_after_two(work, on_chunk, **kwargs):
        def keep(i, result):
            if saved[0] == 2:
                raise _Killed
            on_chunk(i, result)
            saved[0] += 1

        return counted(work, keep, **kwargs)

    def evaluate(name):
        shutil.copytree(reference.root, tmp_path / name / "tiny", symlinks=True, dirs_exist_ok=True)
        return run_pipeline(tiny_config(), runs_dir=tmp_path / name, stages=["evaluate"], redo=["evaluate"],
                            workers=1, progress=False, log=lambda _: None)

    monkeypatch.setattr(evaluation, "run_rollouts", counted)
    evaluate("whole")
    n_chunks = sum(calls)  # an uninterrupted evaluation's chunks
    assert n_chunks >= 3
    calls.clear()
    monkeypatch.setattr(evaluation, "run_rollouts", killed_after_two)
    with pytest.raises(_Killed):
        evaluate("killed")
    parts = tmp_path / "killed" / "tiny" / "evaluation" / evaluation.PARTS
    kept = sorted(parts.glob("part-*.npz"))
    assert len(kept) == 2  # the chunks that finished before the kill
    data = bytearray(kept[0].read_bytes())
    data[len(data) // 2] ^= 0xFF  # one of them damaged on disk
    kept[0].write_bytes(bytes(data))

    calls.clear()
    monkeypatch.setattr(evaluation, "run_rollouts", counted)
    with pytest.warns(DamagedChunkWarning):
        done = evaluate("killed")
    assert done.stages == {"evaluate": "ran"}
    assert sum(calls) == n_chunks - 1  # the damaged chunk again, not the sound one
    assert not parts.exists()  # the store is removed once every outcome is written
    for ev in (tmp_path / "whole" / "tiny" / "evaluation", done.folder.evaluation):
        ref = reference.evaluation
        assert json.loads((ev / "results.json").read_text()) == json.loads((ref / "results.json").read_text())
        for p in ("SLM", "RandomCM", "CM", "HM"):
            a, b = AffordanceDataset.load(ev / f"outcomes-{p}.npz"), AffordanceDataset.load(ref / f"outcomes-{p}.npz")
            np.testing.assert_array_equal(a.Y, b.Y)
            for k in b.extras:
                np.testing.assert_array_equal(a.extras[k], b.extras[k])


@pytest.mark.slow
def test_the_outcome_store_key_follows_what_decides_the_outcomes(tmp_path):
    _root, summary = tiny_run()
    table = load_tags(summary.folder.tags)
    job = RolloutJob(tags_path=str(table.path), task=table.task, policy="RandomCM", slm_lift_height=0.1,
                     max_actions=3, n_rollouts=1, seed=13)
    key = evaluation._outcome_store(table, job, tmp_path).digest
    assert evaluation._outcome_store(table, job, tmp_path / "other").digest == key  # the folder is not content
    for change in ({"seed": 14}, {"policy": "SLM"}, {"max_actions": 4}, {"slm_lift_height": 0.2},
                   {"gripper": (("grip_force", 0.5),)}):
        assert evaluation._outcome_store(table, dataclasses.replace(job, **change), tmp_path).digest != key, change
    rows = table.rows_of("test")[:2]
    ident = evaluation._chunk_identity(table, rows)
    moved = dataclasses.replace(table, states=table.states + 1e-12)  # another start state: another chunk
    assert evaluation._chunk_identity(moved, rows) != ident
    assert evaluation._chunk_identity(table, rows[:1]) != ident
