"""The evaluation protocol: consistent counts, exact binomial intervals, test scenes only."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordance import AffordanceDataset
from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments.config import RunConfig, parse_intent
from domains.hooks.experiments.evaluation import (
    CaseCounts,
    binomial_interval,
    case_counts,
    summarise_case,
)
from domains.hooks.grasping.dataset import TAGDataset
from tests.hooks.tiny_run import tiny_run


def test_case_counts_add_up():
    accept = np.array([True, False, True, True, False])
    Y = np.array([[1, 0, 0.1], [1, 0, 0.2], [0, 1, 0.3], [1, 0, 0.4], [0, 0, 9.0]], dtype=float)
    c = case_counts(accept, Y)
    assert c.executed + c.discarded == c.drawn == 5
    assert (c.executed, c.successes, c.drops) == (3, 2, 1)
    assert c.ngom_sum == pytest.approx(0.8)  # the discarded rows are not read
    assert c.ngom_rotation_sum is None  # no rotation column
    both = CaseCounts.total([c, case_counts(np.ones(5, bool), Y)])
    assert (both.drawn, both.executed, both.successes, both.drops) == (10, 8, 5, 2)
    assert both.ngom_sum == pytest.approx(0.8 + 10.0)
    with pytest.raises(InvalidConfigError, match="at least one"):
        CaseCounts.total([])


def test_summary_pools_seeds_with_exact_intervals():
    a = case_counts(np.ones(10, bool), np.tile([1.0, 0.0, 0.1], (10, 1)))
    b = case_counts(np.r_[np.ones(5, bool), np.zeros(5, bool)], np.tile([0.0, 1.0, 0.3], (10, 1)))
    s = summarise_case([a, b], 0.95)
    assert (s.drawn, s.executed, s.discarded) == (20, 15, 5)
    assert s.success_pct == pytest.approx(100 * 10 / 15)
    assert s.discarded_pct == pytest.approx(25.0)
    assert s.ngom_mean == pytest.approx((1.0 + 1.5) / 15)
    lo, hi = s.success_ci.lo, s.success_ci.hi
    assert lo < s.success_pct < hi
    assert [p.success_pct for p in s.per_seed or ()] == [100.0, 0.0]
    # Clopper-Pearson: 0 of 10 -> [0, 1 - 0.025^(1/10)]
    lo0, hi0 = binomial_interval(0, 10, 0.95)
    assert lo0 == 0.0 and hi0 == pytest.approx(1 - 0.025 ** 0.1)
    assert binomial_interval(0, 0, 0.95) == (None, None)
    empty = summarise_case([case_counts(np.zeros(4, bool), np.zeros((4, 3)))], 0.95)
    assert empty.success_pct is None and empty.discarded_pct == 100.0


def test_ngom_interval_honours_the_confidence():
    Y = np.column_stack([np.ones(8), np.zeros(8), np.array([0.1, 0.3, 0.2, 0.5, 0.0, 0.4, 0.1, 0.2])])
    counts = [case_counts(np.ones(8, bool), Y)]
    sd = float(np.std(Y[:, 2], ddof=1))
    for confidence, z in ((0.95, 1.959964), (0.5, 0.674490), (0.99, 2.575829)):
        half = summarise_case(counts, confidence).ngom_ci_half
        assert half == pytest.approx(z * sd / np.sqrt(8), rel=1e-5)


def test_ngom_rotation_is_pooled_like_the_translation():
    """A fourth outcome column, NGOM's rotation part, gets its own mean and interval; outcomes
    without it (older files, the cross-task replay) give None, not a made-up zero."""
    rot = np.array([0.2, 0.6, 0.4, 1.0, 0.0, 0.8, 0.2, 0.4])
    Y = np.column_stack([np.ones(8), np.zeros(8), np.full(8, 0.1), rot])
    a = case_counts(np.ones(8, bool), Y)
    b = case_counts(np.r_[np.ones(4, bool), np.zeros(4, bool)], Y[::-1])
    s = summarise_case([a, b], 0.95)
    both = np.r_[rot, rot[::-1][:4]]
    assert s.ngom_rotation_mean == pytest.approx(both.mean())
    assert s.ngom_rotation_ci_half == pytest.approx(1.959964 * np.std(both, ddof=1) / np.sqrt(12), rel=1e-5)
    assert s.ngom_mean == pytest.approx(0.1)
    old = summarise_case([case_counts(np.ones(8, bool), Y[:, :3])], 0.95)
    assert old.ngom_rotation_mean is None and old.ngom_rotation_ci_half is None
    mixed = summarise_case([a, case_counts(np.ones(8, bool), Y[:, :3])], 0.95)
    assert mixed.ngom_rotation_mean is None  # not the mean of only some of the episodes


def test_evaluation_reports_the_rotation_its_episodes_realised():
    """Each case's NGOM rotation is the mean of the saved episodes' rotations (an independent
    recomputation from outcomes-<policy>.npz), the hooks do rotate, and labels keep only the
    0/1 flags beside the three measurements."""
    _root, summary = tiny_run()
    folder = summary.folder
    results = json.loads((folder.evaluation / "results.json").read_text())
    for policy in ("SLM", "RandomCM"):
        z = np.load(folder.evaluation / f"outcomes-{policy}.npz")
        case = next(c for c in results["cases"] if c["name"] == policy)
        rot = z["extras.ngom_rotation"]
        assert rot.shape == (case["executed"],)
        assert case["ngom_rotation_mean"] == pytest.approx(float(rot.mean()))
    assert any(c["ngom_rotation_mean"] for c in results["cases"] if c["ngom_rotation_mean"] is not None)
    labels = AffordanceDataset.load(folder.label_file("RandomCM"))
    assert sorted(k for k in labels.extras if k.startswith("rate_")) == ["rate_out_of_workspace", "rate_unstable"]


def test_pipeline_cases_are_consistent_and_on_test_scenes_only():
    _root, summary = tiny_run()
    folder = summary.folder
    config = RunConfig.load(folder.config)
    results = json.loads((folder.evaluation / "results.json").read_text())
    n_seeds = len(results["seeds"])
    for c in results["cases"]:
        assert c["executed"] + c["discarded"] == c["drawn"] == results["n_test_tags"] * n_seeds
        assert c["successes"] <= c["executed"] and c["drops"] <= c["executed"]
        if c["intent"] is None:
            assert c["discarded"] == 0
            # unfiltered: every drawn TAG runs; the counts are the recorded fresh outcomes'
            realised = AffordanceDataset.load(folder.evaluation / f"outcomes-{c['policy']}.npz")
            assert c["successes"] == round(float(realised.Y[:, 0].sum()))
            assert c["drops"] == round(float(realised.Y[:, 1].sum()))
    names = [c["name"] for c in results["cases"]]
    expected = [n for p in config.label.policies for n in
                (p, *(f"{p}-{lab}" for lab in config.evaluate.intents.get(p, ())),
                 *(f"{p}-G:{t:g}" for t in (config.evaluate.guarantees if p in config.evaluate.intents else ())))]
    assert names == expected
    tags = TAGDataset.open(folder.tags)
    for p in config.label.policies:
        realised = AffordanceDataset.load(folder.evaluation / f"outcomes-{p}.npz")
        assert set(tags.split_of_scenes(realised.groups)) == {"test"}
        assert set(realised.Y[:, 0]) <= {0.0, 1.0}  # single fresh rollouts
    assert results["checks"]["SLM_fresh_equals_label"] == 1.0


def test_fresh_outcomes_are_not_the_label_rollouts():
    _root, summary = tiny_run()
    folder = summary.folder
    labels = AffordanceDataset.load(folder.label_file("RandomCM"))
    realised = AffordanceDataset.load(folder.evaluation / "outcomes-RandomCM.npz")
    assert labels.metadata["seed"] not in json.loads((folder.evaluation / "results.json").read_text())["seeds"]
    by_row = {int(r): i for i, r in enumerate(labels.extras["row"])}
    lab_ngom = labels.Y[[by_row[int(r)] for r in realised.extras["row"]], 2]
    assert not np.allclose(lab_ngom, realised.Y[:, 2])


def test_intent_labels():
    assert parse_intent("IV:0.8-0.2").measurement_names == ("success", "ngom")
    assert parse_intent("I:0.5").measurement_names == ("success",)
    with pytest.raises(InvalidConfigError, match=r"'V:0\.1' is not"):
        parse_intent("V:0.1")
    with pytest.raises(InvalidConfigError, match=r"'I:1\.5'"):
        parse_intent("I:1.5")


def test_guarantee_threshold_counts_every_label_rollout_of_the_validation_scenes():
    from affordance import Measurement
    from affordance.calibration import choose_threshold
    from domains.hooks.experiments.evaluation import guaranteed_threshold
    from domains.hooks.grasping.split import SPLITS

    rng = np.random.default_rng(0)
    n, r = 400, 3
    X = rng.normal(size=(n, 2))
    p = 1 / (1 + np.exp(-3 * X[:, 0]))
    wins = rng.binomial(r, p)  # successes among r rollouts per TAG
    split = np.where(np.arange(n) % 4 == 0, SPLITS.index("test"), SPLITS.index("validation"))
    ms = [Measurement("success", kind="probability"), Measurement("drop", kind="probability"),
          Measurement("ngom", kind="value", unit="m")]
    labels = AffordanceDataset(X, np.column_stack([wins / r, np.zeros(n), np.zeros(n)]), ms,
                               extras={"split": split, "row": np.arange(n)})

    class Oracle:  # predicts the true success probability
        measurements = ms

        def predict(self, Z):
            return np.column_stack([1 / (1 + np.exp(-3 * Z[:, 0])), np.zeros(len(Z)), np.zeros(len(Z))])

    g = guaranteed_threshold(labels, Oracle(), 0.8, 0.9, r, 30)
    val = split == SPLITS.index("validation")
    assert g.n_heldout == r * val.sum()
    # the same answer as the chooser on the episodes spelled out by hand
    scores = np.repeat(Oracle().predict(X[val])[:, 0], r)
    outcomes = np.concatenate([[1.0] * w + [0.0] * (r - w) for w in wins[val]])
    ref = choose_threshold(scores, outcomes, 0.8, confidence=0.9, min_accepted=30, thresholds=np.linspace(0, 1, 1001))
    assert g.threshold == ref.threshold and g.n_accepted == ref.n_accepted and g.n_events == ref.n_events
    assert g.threshold is not None and g.bound >= 0.8
    # and on the held-out rows the accepted TAGs' true rate clears the target
    test = ~val
    acc = g.accept(Oracle().predict(X[test])[:, 0])
    assert acc.any() and p[test][acc].mean() >= 0.8


def test_pipeline_reports_the_guarantee_cases():
    _root, summary = tiny_run()
    results = json.loads((summary.folder.evaluation / "results.json").read_text())
    g_cases = [c for c in results["cases"] if "guarantee" in c]
    assert {c["name"] for c in g_cases} == {f"{p}-G:{t:g}" for p in ("RandomCM", "SLM", "CM") for t in (0.8, 0.9)}
    for c in g_cases:
        g = c["guarantee"]
        if g["threshold"] is None:  # nothing passed on the tiny validation split: nothing accepted
            assert c["executed"] == 0 and g["met_on_test"] is None
        else:
            assert g["validation_lower_bound"] >= g["target"]
    assert "## Guarantee mode" in (summary.folder.report / "report.md").read_text()


@pytest.mark.slow
def test_a_deterministic_policy_counts_each_test_tag_once_over_seeds(tmp_path):
    import shutil

    from domains.hooks.experiments.pipeline import run_pipeline
    from tests.hooks.tiny_run import tiny_config

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    data = tiny_config().model_dump(mode="json")
    data["evaluate"]["n_seeds"] = 2
    data["seeds"]["evaluate"] = [13, 14]
    out = run_pipeline(RunConfig(**data), runs_dir=tmp_path, force=True, progress=False, log=lambda _: None)
    assert out.stages["evaluate"] == "ran" and out.stages["map"] == "skipped"
    results = json.loads((out.folder.evaluation / "results.json").read_text())
    n = results["n_test_tags"]
    for c in results["cases"]:
        if c["policy"] == "RandomCM":  # fresh random rollouts on each seed: 2 n episodes
            assert c["drawn"] == 2 * n and c["pooled_over"] == "seeds"
        else:  # SLM and the greedy agents repeat their episode on both seeds: n distinct ones
            assert c["drawn"] == n and c["pooled_over"] == "distinct TAGs"
            a, b = c["per_seed"]
            assert a == b and a["executed"] == c["executed"]
    for p in ("SLM", "CM"):
        assert len(AffordanceDataset.load(out.folder.evaluation / f"outcomes-{p}.npz")) == n


def test_scene_bootstrap_widens_the_interval_when_outcomes_cluster_by_scene():
    from domains.hooks.experiments.evaluation import scene_bootstrap_interval

    rng = np.random.default_rng(0)
    scenes = np.repeat(np.arange(20), 10)  # 20 scenes x 10 TAGs
    clustered = np.repeat(rng.random(20) < 0.6, 10).astype(float)  # a scene's TAGs share their fate
    independent = (rng.random(200) < 0.6).astype(float)
    every = np.ones(200, dtype=bool)
    for y, wider in ((clustered, True), (independent, False)):
        lo, hi = scene_bootstrap_interval(scenes, every, y, 0.95)
        cp_lo, cp_hi = binomial_interval(int(y.sum()), 200, 0.95)
        assert lo <= 100 * y.mean() <= hi
        ratio = (hi - lo) / (100 * (cp_hi - cp_lo))
        assert ratio > 2.0 if wider else 0.7 < ratio < 1.4
    assert scene_bootstrap_interval(scenes, np.zeros(200, dtype=bool), independent, 0.95) == [None, None]


def test_every_case_carries_a_scene_bootstrap_interval_around_its_rate():
    _root, summary = tiny_run()
    results = json.loads((summary.folder.evaluation / "results.json").read_text())
    for c in results["cases"]:
        lo, hi = c["success_ci_scenes"]
        if c["success_pct"] is None:
            assert lo is None and hi is None
        else:
            assert lo <= c["success_pct"] + 1e-9 and c["success_pct"] - 1e-9 <= hi


def test_paired_scene_bootstrap_centres_on_the_mean_difference_and_widens_with_clustering():
    from domains.hooks.errors import InvalidConfigError
    from domains.hooks.experiments.evaluation import paired_scene_bootstrap

    scenes = np.repeat(np.arange(20), 10)  # 20 scenes x 10 TAGs
    assert paired_scene_bootstrap(scenes, np.full(200, 0.1), 0.95) == pytest.approx([10.0, 10.0])
    rng = np.random.default_rng(0)
    spread = rng.choice([-1.0, 1.0], size=200) * 0.5 + 0.05  # TAG-level noise, mean +5 points
    clustered = np.repeat(rng.choice([-1.0, 1.0], size=20) * 0.5, 10) + 0.05  # the same, by scene
    lo_s, hi_s = paired_scene_bootstrap(scenes, spread, 0.95)
    lo_c, hi_c = paired_scene_bootstrap(scenes, clustered, 0.95)
    assert lo_s < 100 * spread.mean() < hi_s and lo_c < 100 * clustered.mean() < hi_c
    assert (hi_c - lo_c) > 2.0 * (hi_s - lo_s)  # whole scenes moving together: far less evidence
    with pytest.raises(InvalidConfigError, match="equal, non-empty"):
        paired_scene_bootstrap(scenes, spread[:-1], 0.95)


def test_a_pooled_guarantee_is_bounded_by_its_weakest_accepting_agent():
    """Pooled over agents, each with its own threshold: the validation rate counts every
    accepted episode; the bound is the smallest bound among the agents that accept anything,
    holding jointly with 1 - k (1 - confidence) over those k agents."""
    from domains.hooks.experiments.evaluation import pooled_guarantee_bound
    from domains.hooks.experiments.results import Guarantee

    def agent(threshold, accepted, rate, bound):
        return Guarantee(target=0.8, confidence=0.95, threshold=threshold, validation_episodes=200,
                         validation_accepted=accepted, validation_rate=rate, validation_lower_bound=bound,
                         met_on_test=None)

    got = pooled_guarantee_bound([agent(0.7, 100, 0.90, 0.84), agent(None, 0, None, None),
                                  agent(0.6, 50, 0.86, 0.78)], 0.95)
    assert got["validation_rate"] == pytest.approx((90 + 43) / 150)
    assert got["validation_lower_bound"] == 0.78  # the weaker of the two accepting agents
    assert got["joint_confidence"] == pytest.approx(0.90)  # two agents, 5 % each
    nothing = pooled_guarantee_bound([agent(None, 0, None, None)] * 3, 0.95)
    assert nothing == {"validation_rate": None, "validation_lower_bound": None, "joint_confidence": None}
    many = pooled_guarantee_bound([agent(0.5, 10, 1.0, 0.7)] * 30, 0.95)  # 30 x 5 % > 1: no joint claim
    assert many["joint_confidence"] == 0.0
