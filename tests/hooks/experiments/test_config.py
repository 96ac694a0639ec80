"""RunConfig: every domain config reports a bad value as one line naming the field, the value
given and what is expected (no pydantic multi-line text, no web link); the typed sections (DQN
and gripper overrides, one section per MAP learner, intents as labels or the core's JSON) read
every older form; seeds derive before validation; fingerprints have versioned layouts; and
``--set SECTION.FIELD=VALUE`` reaches any field."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments import config as config_module
from domains.hooks.experiments.config import (
    FIELD_VERSIONS,
    LAYOUT_1_FIELDS,
    UNHASHED_FIELDS,
    DQNOverrides,
    GripperOverrides,
    IntentCase,
    MapSection,
    RunConfig,
    TrainSection,
    apply_settings,
    derive_seed,
    field_paths,
    fingerprinted,
)
from domains.hooks.experiments.stages import STAGES
from domains.hooks.rl.dqn import DQNConfig
from domains.hooks.sim.config import PhysicsConfig
from domains.hooks.sim.gripper import GripperConfig
from tests.hooks.experiments.older_defaults import BEFORE_FIXED_DEFAULT, before_fixed_default


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda: RunConfig(grasps=0), "invalid RunConfig: grasps = 0: expected >= 1"),
        (lambda: RunConfig(grasps="many"), "invalid RunConfig: grasps = 'many': expected a valid integer"),
        (lambda: RunConfig(colect={}), "invalid RunConfig: colect = {}: unknown field"),
        (lambda: RunConfig(collect={"camera_backend": "x"}),
         "invalid RunConfig: collect: camera_backend = 'x': expected 'auto', 'gl' or 'raycast'"),
        (lambda: RunConfig(collect={"train": 0.9}),
         "invalid RunConfig: collect: train 0.9 + validation 0.2 must leave test scenes"),
        (lambda: PhysicsConfig(iterations=0, impratio=-1.0),
         "invalid PhysicsConfig: impratio = -1.0: expected > 0; iterations = 0: expected >= 1"),
    ],
)
def test_bad_values_are_one_line(make, expected) -> None:
    with pytest.raises(InvalidConfigError) as info:
        make()
    text = str(info.value)
    assert text.startswith(expected), text
    assert "\n" not in text and "https://" not in text and "errors.pydantic" not in text


# -- typed sections: the DQN and gripper overrides, the MAP learners, the intents --------------


def test_dqn_overrides_are_the_dqn_configs_fields_but_those_the_run_sets() -> None:
    assert set(DQNOverrides.model_fields) == set(DQNConfig.model_fields) - {"total_steps", "seed", "n_envs"}
    assert set(GripperOverrides.model_fields) == set(GripperConfig.model_fields)


def test_a_dqn_override_that_is_no_field_is_refused_naming_it_and_the_allowed_ones() -> None:
    with pytest.raises(InvalidConfigError, match=r"train: dqn: unknown field 'lr' \(the DQNConfig fields it may "
                                                 r"set: buffer_size, .*learning_rate"):
        RunConfig(train={"dqn": {"lr": 1e-3}})
    with pytest.raises(InvalidConfigError, match=r"cannot set 'seed' \(the run's seeds set it\)"):
        RunConfig(train={"dqn": {"seed": 3}})
    with pytest.raises(InvalidConfigError, match=r"train: dqn: epsilon_end = 2.0: expected <= 1"):
        RunConfig(train={"dqn": {"epsilon_end": 2.0}})


def test_dqn_overrides_keep_the_learners_defaults_and_older_files_load() -> None:
    c = RunConfig.model_validate_json(json.dumps({"train": {"steps": 50, "dqn": {
        "batch_size": 8, "hidden_sizes": [16], "target_clip": None}}}))
    assert c.train.dqn == DQNOverrides(batch_size=8, hidden_sizes=(16,), target_clip="off")
    dqn = c.train.dqn_config(7)
    assert (dqn.batch_size, dqn.hidden_sizes, dqn.target_clip, dqn.total_steps, dqn.seed) == (8, (16,), None, 50, 7)
    assert dqn.learning_rate == DQNConfig().learning_rate  # not given: the learner's default
    assert c.model_dump(mode="json")["train"]["dqn"] == {"batch_size": 8, "hidden_sizes": [16], "target_clip": "off"}
    assert {**c.train.dqn} == {"batch_size": 8, "hidden_sizes": (16,), "target_clip": None}  # DQNConfig keywords
    assert RunConfig.model_validate_json(c.model_dump_json()) == c


def test_every_older_form_of_the_gripper_is_read_into_the_one_form() -> None:
    one = RunConfig(gripper={"grip_force": 10, "pad_friction": [0.3, 0.005, 0.0001]})
    forms = [[["grip_force", 10.0], ["pad_friction", [0.3, 0.005, 0.0001]]],
             GripperConfig(grip_force=10.0, pad_friction=(0.3, 0.005, 0.0001)),
             GripperOverrides(grip_force=10.0, pad_friction=(0.3, 0.005, 0.0001))]
    for form in forms:
        assert RunConfig(gripper=form) == one
    assert one.model_dump(mode="json")["gripper"] == {"grip_force": 10.0, "pad_friction": [0.3, 0.005, 0.0001]}
    assert one.gripper_items() == (("grip_force", 10.0), ("pad_friction", (0.3, 0.005, 0.0001)))
    assert one.gripper.config() == GripperConfig(grip_force=10.0, pad_friction=(0.3, 0.005, 0.0001))
    assert dict(one.gripper) == {"grip_force": 10.0, "pad_friction": (0.3, 0.005, 0.0001)}
    default = RunConfig(gripper=None, hold="firm")
    assert not default.gripper and default.gripper.config() is None and default.gripper_items() == ()
    with pytest.raises(InvalidConfigError, match=r"gripper: unknown field 'grip' \(the GripperConfig fields"):
        RunConfig(gripper={"grip": 1.0})
    with pytest.raises(InvalidConfigError, match=r"gripper: a list of gripper overrides must hold \[field, value\]"):
        RunConfig(gripper=[1, 2])


def test_the_flat_map_keys_of_older_files_are_read_into_each_learners_section() -> None:
    flat = MapSection(hidden_sizes=[8], steps_grid=[5, 20], batch_size=8, gb_iter_grid=[3, 9], gb_max_leaf_nodes=7)
    nested = MapSection(mlp={"hidden_sizes": [8], "steps_grid": [5, 20], "batch_size": 8},
                        gb={"iter_grid": [3, 9], "max_leaf_nodes": 7})
    assert flat == nested and flat.mlp.hidden_sizes == (8,) and flat.gb.iter_grid == (3, 9)
    assert flat.gb.learning_rate == 0.1 and flat.mlp.learning_rate == 1e-3  # the others at their defaults
    with pytest.raises(InvalidConfigError, match=r"map: gb: iter_grid: must be a non-empty tuple of positive ints"):
        RunConfig(map={"gb_iter_grid": [0]})
    # and a whole older config.json: the same configuration and fingerprints as its nested form
    old = {"name": "old", "map": {"hidden_sizes": [8], "batch_size": 8, "gb_min_samples_leaf": 5},
           "gripper": [["grip_force", 5.0]], "train": {"dqn": {"learning_starts": 10}}}
    new = {"name": "old", "map": {"mlp": {"hidden_sizes": [8], "batch_size": 8}, "gb": {"min_samples_leaf": 5}},
           "gripper": {"grip_force": 5.0}, "train": {"dqn": {"learning_starts": 10}}}
    assert RunConfig(**old) == RunConfig(**new)
    assert [RunConfig(**old).fingerprint(s) for s in STAGES] == [RunConfig(**new).fingerprint(s) for s in STAGES]


USER_INTENTS = '''
from typing import Literal
from affordance.intents import Intent


class Steady(Intent):
    type: Literal["steady_cfg_test"] = "steady_cfg_test"
    max_ngom: float

    def boxes(self):
        return ({"ngom": (0.0, self.max_ngom)},)
'''


def test_intents_are_labels_or_the_cores_json_and_a_users_anyof_is_configured() -> None:
    from affordance.intents import AllOf, AnyOf, AtLeast, AtMost

    any_of = AnyOf([AtLeast("success", 0.9), AllOf([AtLeast("success", 0.7), AtMost("ngom", 0.05)])])
    named = {"name": "sure-or-gentle", "intent": AtMost("drop", 0.1).model_dump(mode="json")}
    ev = RunConfig(evaluate={"intents": {"CM": ["I:0.8", any_of.model_dump(mode="json"), named]}}).evaluate
    cases = ev.cases("CM")
    assert list(cases) == ["I:0.8", "success>=0.9 | (success>=0.7 & ngom<=0.05)", "sure-or-gentle"]
    assert cases["I:0.8"] == AtLeast("success", 0.8)
    assert cases["success>=0.9 | (success>=0.7 & ngom<=0.05)"] == any_of
    assert cases["sure-or-gentle"] == AtMost("drop", 0.1) and ev.cases("HM") == {}
    # the labels stay strings in the JSON, the others are {"name", "intent"}: it round-trips
    dumped = ev.model_dump(mode="json")["intents"]["CM"]
    assert dumped[0] == "I:0.8" and dumped[2] == named and dumped[1]["intent"]["type"] == "any_of"
    assert type(ev).model_validate_json(ev.model_dump_json()) == ev
    assert isinstance(ev.intents["CM"][1], IntentCase)


def test_a_bad_intent_object_names_the_policy_and_the_entry() -> None:
    with pytest.raises(InvalidConfigError, match=r"intents\['CM'\]\[1\]: intent .*unknown intent type 'nope'"):
        RunConfig(evaluate={"intents": {"CM": ["I:0.8", {"type": "nope"}]}})
    with pytest.raises(InvalidConfigError, match=r"intents\['CM'\]\[0\]: .*'steps'"):  # not a hook measurement
        RunConfig(evaluate={"intents": {"CM": [{"type": "at_most", "measurement": "steps", "threshold": 3}]}})
    with pytest.raises(InvalidConfigError, match=r"intents\['CM'\]\[0\]: an intent object is the core's intent JSON"):
        RunConfig(evaluate={"intents": {"CM": [{"threshold": 3}]}})
    with pytest.raises(InvalidConfigError, match=r"intents\['CM'\] names a case twice"):
        RunConfig(evaluate={"intents": {"CM": ["I:0.8", {"name": "I:0.8", "intent": {
            "type": "at_least", "measurement": "success", "threshold": 0.9}}]}})


def test_a_users_intent_loads_from_its_module_only_when_the_config_allows_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "gam_cfg_user_intents.py").write_text(USER_INTENTS)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "gam_cfg_user_intents", raising=False)
    data = {"type": "steady_cfg_test", "module": "gam_cfg_user_intents", "max_ngom": 0.05}
    with pytest.raises(InvalidConfigError, match="gam_cfg_user_intents"):
        RunConfig(evaluate={"intents": {"CM": [data]}})
    ev = RunConfig(evaluate={"intents": {"CM": [data]}, "intent_modules": ["gam_cfg_user_intents"]}).evaluate
    (name, intent), = ev.cases("CM").items()
    assert type(intent).__name__ == "Steady" and intent.max_ngom == 0.05 and name.startswith("steady_cfg_test#")
    assert ev.intents["CM"][0].intent["module"] == "gam_cfg_user_intents"  # type: ignore[union-attr]
    # the allowance changes no result: not in the fingerprints nor in what a folder is compared on
    base = RunConfig(evaluate={"intents": {"CM": [data]}, "intent_modules": ["gam_cfg_user_intents"]})
    again = RunConfig(evaluate={"intents": {"CM": [data]}, "intent_modules": ["gam_cfg_user_intents", "x"]})
    assert base.fingerprint("report") == again.fingerprint("report") and base.comparable() == again.comparable()


# -- seeds filled in before validation ------------------------------------------------------------
def test_the_seeds_are_derived_before_validation() -> None:
    c = RunConfig.model_validate({"seed": 5, "train": {"seeds": 3}, "evaluate": {"n_seeds": 2}})
    s = c.resolved_seeds
    assert (s.collect, s.split, s.train, s.labels, s.map) == (5, 5, derive_seed(5, "train"), derive_seed(5, "labels"),
                                                              derive_seed(5, "map"))
    assert s.agents == (derive_seed(5, "train", 1), derive_seed(5, "train", 2))
    assert s.evaluate == (derive_seed(5, "evaluate", 0), derive_seed(5, "evaluate", 1))
    # recorded seeds are kept; the agents' seeds a larger train.seeds asks are derived, fewer keep the first
    given = {**s.model_dump(), "agents": [99]}
    assert RunConfig(seed=5, train={"seeds": 3}, evaluate={"n_seeds": 2}, seeds=given).resolved_seeds.agents == (
        99, derive_seed(5, "train", 2))
    assert RunConfig(seed=5, train={"seeds": 1}, evaluate={"n_seeds": 2}, seeds=given).resolved_seeds.agents == ()
    with pytest.raises(InvalidConfigError, match=r"seeds\.evaluate has 2 seeds, evaluate\.n_seeds is 3"):
        RunConfig(seed=5, seeds=given)
    with pytest.raises(InvalidConfigError, match="seed = -1"):  # a bad root seed is reported, not derived from
        RunConfig(seed=-1)
    # a value the field accepts (pydantic's lax int) derives the seeds the int does
    assert RunConfig(seed="5", train={"seeds": "2"}).resolved_seeds == RunConfig(seed=5, train={"seeds": 2}).resolved_seeds


# -- versioned fingerprints ---------------------------------------------------------------------
def test_every_field_is_in_a_fingerprint_layout_or_changes_no_result() -> None:
    paths = set(field_paths(RunConfig))
    known = LAYOUT_1_FIELDS | set(FIELD_VERSIONS) | UNHASHED_FIELDS
    assert paths <= known, f"add {sorted(paths - known)} to FIELD_VERSIONS (the next layout) or UNHASHED_FIELDS"
    assert not LAYOUT_1_FIELDS & set(FIELD_VERSIONS) and not LAYOUT_1_FIELDS & UNHASHED_FIELDS
    assert all(2 <= v <= config_module.FINGERPRINT_VERSION for v, _ in FIELD_VERSIONS.values())


def test_a_field_added_later_keeps_the_older_fingerprints_at_its_implied_value(monkeypatch: pytest.MonkeyPatch) -> None:
    base = RunConfig()
    before = {s: base.fingerprint(s) for s in STAGES}
    # as if label.chunk_rows had been added in a new layout, the older layouts implying 32 (its default)
    new = config_module.FINGERPRINT_VERSION + 1
    monkeypatch.setitem(FIELD_VERSIONS, "label.chunk_rows", (new, 32))
    monkeypatch.setattr(config_module, "FINGERPRINT_VERSION", new)
    assert {s: base.fingerprint(s) for s in STAGES} != before  # layout 1 no longer hashes chunk_rows ...
    assert "chunk_rows" not in fingerprinted(base, "label")["label"] and base.fingerprint_version("label") == 1
    changed = RunConfig(label={"chunk_rows": 64})
    content = fingerprinted(changed, "label")
    assert changed.fingerprint_version("label") == new and content["fingerprint_version"] == new
    assert content["label"]["chunk_rows"] == 64 and content["seeds.labels"] == changed.resolved_seeds.labels
    assert changed.fingerprint("train") == base.fingerprint("train")  # the stages before it are unchanged
    assert changed.fingerprint("label") != base.fingerprint("label")
    with pytest.raises(InvalidConfigError, match="fingerprint layout 1 cannot express the label stage"):
        fingerprinted(changed, "label", version=1)
    # ... so a field added later holds, at its implied value, what every older layout hashed
    monkeypatch.undo()
    assert {s: base.fingerprint(s) for s in STAGES} == before


# the train and label fingerprints of RunConfig() before the hold existed (commit 23ad497)
_FIRM_DEFAULT_TRAIN = "0b8525d6b76cc6d83b8fc842fc3096fafba8f6b620b22c94fd6f46aaa384fa09"
_FIRM_DEFAULT_LABEL = "aa371f1eecc6743c77ee4261f105fa98255b139b9d036ed17f9283c7464ca0a4"


def test_the_default_hold_is_the_authors_and_the_firm_hold_keeps_every_older_fingerprint() -> None:
    from typing import get_args

    from domains.hooks.sim.gripper import DEFAULT_HOLD, HOLDS, hold_config

    assert set(get_args(RunConfig.model_fields["hold"].annotation)) == set(HOLDS)
    # the sections as they were before FixedCM was a default (its search hashes at layout 2)
    default, firm = before_fixed_default(), before_fixed_default(hold="firm")
    assert default.hold == DEFAULT_HOLD == "authors" and RunConfig().hold == "authors"
    assert default.gripper_items() == (("grip_force", 9.0), ("pad_friction", (0.3, 0.005, 0.0001)))
    assert firm.gripper_items() == () and hold_config("firm") == GripperConfig()
    authors = hold_config("authors")
    assert 2 * authors.grip_force * authors.pad_friction[0] == pytest.approx(5.4)
    assert authors.pad_friction[1:] == GripperConfig().pad_friction[1:]  # only the sliding friction changes
    # the firm hold hashes as every folder made before the field did; the authors' at the new layout
    assert firm.fingerprint_version("train") == 1 and default.fingerprint_version("train") == 3
    assert (firm.fingerprint("train"), firm.fingerprint("label")) == (_FIRM_DEFAULT_TRAIN, _FIRM_DEFAULT_LABEL)
    assert fingerprinted(default, "train")["hold"] == "authors" and "hold" not in fingerprinted(firm, "train")
    assert default.fingerprint("collect") == firm.fingerprint("collect")  # the TAGs are grasped with the firm hold
    for stage in ("train", "label", "map", "evaluate", "report"):
        assert default.fingerprint(stage) != firm.fingerprint(stage)
    # gripper overrides apply on top of the hold
    both = RunConfig(gripper={"grip_force": 10.0})
    assert dict(both.episode_gripper()) == {"grip_force": 10.0, "pad_friction": (0.3, 0.005, 0.0001)}
    assert dict(RunConfig(hold="firm", gripper={"grip_force": 10.0}).episode_gripper()) == {"grip_force": 10.0}
    with pytest.raises(InvalidConfigError, match="hold"):
        RunConfig(hold="soft")
    with pytest.raises(InvalidConfigError, match="unknown hold 'soft'; expected one of authors, firm"):
        hold_config("soft")


def test_a_config_json_without_the_hold_means_the_firm_one(tmp_path: Path) -> None:
    data = before_fixed_default(hold="firm", gripper={"grip_force": 10.0}).model_dump(mode="json")
    del data["hold"]  # as every run folder made before the field wrote it
    path = tmp_path / "config.json"
    path.write_text(json.dumps(data))
    old = RunConfig.load(path)
    assert old.hold == "firm" and old.gripper_items() == (("grip_force", 10.0),)
    assert old.fingerprint_version("train") == 1  # so its stages keep the fingerprints status.json records
    assert RunConfig(**data).hold == "authors"  # in code (and on the command line) the default is the authors'
    path.write_text(json.dumps({**data, "hold": "authors"}))
    assert RunConfig.load(path).hold == "authors"  # a file that names it keeps it


def test_the_fixed_search_overrides_hash_at_layout_2_only_when_given() -> None:
    base = before_fixed_default(hold="firm")  # the authors' hold alone hashes at layout 3
    assert base.fingerprint_version("train") == 1 and "fixed" not in fingerprinted(base, "train")["train"]
    fixed = before_fixed_default(hold="firm", train={"agents": ["CM", "HM"], "fixed": {"rounds": 1}})
    assert fixed.fingerprint_version("train") == 2 and fingerprinted(fixed, "train")["train"]["fixed"] == {"rounds": 1}
    assert fixed.fingerprint("collect") == base.fingerprint("collect") != "" and \
        fixed.fingerprint("train") != base.fingerprint("train")


# the fingerprints of RunConfig() just before FixedCM became a default (commit f1cf5b8; the authors' hold)
_BEFORE_FIXED_DEFAULT = {
    "collect": "272b1fa851309bbab8a7d932e716a4b039c572a78c7cd586acaf19f422c6f942",
    "train": "081368fe986d4093a7d02c4d357f85c5edae464853166df9d314ae307d192bb7",
    "label": "0557dead28eee9a5ab986d6b55adb64bf94f4f8bcc909f85cf8635ab58331f7a",
    "map": "3928807e871528d4df5cbd5f665aea735a92964196299765f23fa37d6b14c767",
    "evaluate": "81f63d678270c0f46d916a86ff2bbb923430e7dc267cb3eed082bd1647a2a4b6",
    "report": "55a754bc5c5989dd10c1487b932a75cb1247269e4a147cac00d8d6c46eff591b",
}


def test_fixed_cm_is_a_default_policy_filtered_as_random_cm_is() -> None:
    from domains.hooks.experiments.fixed_search import search_config
    from domains.hooks.rl.fixed_sequence import FixedSearchConfig

    c = RunConfig()
    assert c.train.agents == ("CM", "HM", "FixedCM") and c.label.policies == ("SLM", "RandomCM", "CM", "HM", "FixedCM")
    assert c.label.rollouts == {"SLM": 1, "RandomCM": 1, "CM": 1, "HM": 1, "FixedCM": 1}
    # RandomCM keeps its cases in their order, with strategy II after I:0.8; FixedCM gets the same ones
    assert c.evaluate.intents["RandomCM"] == c.evaluate.intents["FixedCM"] == ("I:0.8", "II:0.1", "IV:0.8-0.2", "I:0.5")
    assert c.evaluate.intents["CM"] == tuple(BEFORE_FIXED_DEFAULT["evaluate"]["intents"]["CM"])
    assert c.evaluate.intents["SLM"] == tuple(BEFORE_FIXED_DEFAULT["evaluate"]["intents"]["SLM"])
    # the search: the run's settings over FixedSearchConfig's, when FixedCM is trained and none are given
    cfg = search_config(c)
    assert c.train.fixed == config_module.DEFAULT_FIXED_SEARCH and cfg != FixedSearchConfig()
    assert cfg.tags * (12 + 33 * cfg.rounds) + cfg.finalists * cfg.confirm_tags == 1_728
    assert TrainSection(agents=("FixedCM",)).fixed == config_module.DEFAULT_FIXED_SEARCH
    assert TrainSection(agents=("FixedCM",), fixed={}).fixed == {}  # given: kept
    assert RunConfig(**apply_settings({}, ["train.fixed.tags=48"])).train.fixed == {
        **config_module.DEFAULT_FIXED_SEARCH, "tags": 48}  # --set starts from the run's settings
    # without FixedCM, no search settings (as before), and the default cases of the labelled policies alone
    old = RunConfig(train={"agents": ["CM", "HM"]}, label={"policies": ["SLM", "RandomCM", "CM", "HM"]})
    assert old.train.fixed == {} and sorted(old.evaluate.intents) == ["CM", "RandomCM", "SLM"]
    assert sorted(RunConfig(train={"agents": []}, label={"policies": ["SLM"]}).evaluate.intents) == ["SLM"]
    with pytest.raises(InvalidConfigError, match=r"evaluate\.intents names policy 'FixedCM', which label\.policies"):
        RunConfig(label={"policies": ["SLM", "CM"]}, evaluate={"intents": {"FixedCM": ["I:0.8"]}})


def test_a_folder_made_before_fixed_cm_was_a_default_reads_as_it_was_and_keeps_its_fingerprints(
        tmp_path: Path) -> None:
    old = before_fixed_default()
    assert {s: old.fingerprint(s) for s in STAGES} == _BEFORE_FIXED_DEFAULT
    new = RunConfig()
    assert new.fingerprint("collect") == old.fingerprint("collect")
    assert all(new.fingerprint(s) != old.fingerprint(s) for s in ("train", "label", "map", "evaluate", "report"))
    # a run writes config.json whole (every section, every field), so an older folder names the older defaults
    data = old.model_dump(mode="json")
    assert data["train"]["agents"] == ["CM", "HM"] and data["train"]["fixed"] == {}
    assert set(data["label"]) == set(new.label.model_dump()) and set(data["evaluate"]) == set(new.evaluate.model_dump())
    path = tmp_path / "config.json"
    path.write_text(json.dumps(data))
    loaded = RunConfig.load(path)
    assert loaded == old and {s: loaded.fingerprint(s) for s in STAGES} == _BEFORE_FIXED_DEFAULT
    # a file from before train.fixed and the hold existed (it lacks both): the firm hold, no search settings
    older = {**data, "train": {k: v for k, v in data["train"].items() if k not in ("fixed", "affordance")}}
    del older["hold"]
    path.write_text(json.dumps(older))
    loaded = RunConfig.load(path)
    assert loaded.train.fixed == {} and loaded.hold == "firm" and loaded.fingerprint_version("train") == 1
    assert (loaded.fingerprint("train"), loaded.fingerprint("label")) == (_FIRM_DEFAULT_TRAIN, _FIRM_DEFAULT_LABEL)


# -- --set SECTION.FIELD=VALUE -------------------------------------------------------------------
def test_settings_reach_any_field_and_parse_json_else_text() -> None:
    data = apply_settings({}, ["task=2C", "grasps=40", "map.mlp.hidden_sizes=[8,8]", "map.gb_iter_grid=[5]",
                               "train.dqn.learning_rate=3e-4", "gripper.grip_force=10", "label.rollouts.SLM=2",
                               'evaluate.intents.CM=["I:0.9", {"type": "at_most", "measurement": "drop", '
                               '"threshold": 0.1}]', "train.observation=world"])
    c = RunConfig(**data)
    assert (c.task, c.grasps, c.map.mlp.hidden_sizes, c.map.gb.iter_grid) == ("2C", 40, (8, 8), (5,))
    assert c.train.dqn == DQNOverrides(epsilon_decay_steps=5_000, eval_interval=5_000, checkpoint_interval=2_000,
                                       learning_rate=3e-4)  # into the default overrides, not instead of them
    assert c.label.rollouts == {"SLM": 2, "RandomCM": 1, "CM": 1, "HM": 1, "FixedCM": 1} and c.gripper.overrides() == {
        "grip_force": 10.0}
    assert list(c.evaluate.cases("CM")) == ["I:0.9", "drop<=0.1"] and c.train.observation == "world"
    assert list(c.evaluate.cases("SLM")) == ["I:0.8", "IV:0.8-0.2", "I:0.5"]  # the other policies keep theirs


def test_settings_start_from_the_data_given_and_a_new_root_seed_derives_the_seeds_again() -> None:
    first = RunConfig(seed=1, train={"dqn": {"batch_size": 8}})
    data = apply_settings(first.model_dump(mode="json"), ["train.dqn.gamma=0.9", "seed=2"])
    second = RunConfig(**data)
    assert second.train.dqn == DQNOverrides(batch_size=8, gamma=0.9)
    assert second.resolved_seeds == RunConfig(seed=2).resolved_seeds
    kept = RunConfig(**apply_settings(first.model_dump(mode="json"), ["grasps=7"]))
    assert kept.resolved_seeds == first.resolved_seeds


@pytest.mark.parametrize(("setting", "says"), [
    ("train.steps", "expected SECTION.FIELD=VALUE"),
    ("=3", "expected SECTION.FIELD=VALUE"),
    ("train..steps=3", "expected a dotted path"),
    ("trian.steps=3", "the configuration has no field 'trian' (its fields: name, task"),
    ("map.mlp.depth=3", "map.mlp has no field 'depth' (its fields: hidden_sizes"),
    ("gripper.grip=3", "gripper has no field 'grip' (its fields: pad_half_size"),
    ("task.x=3", "task is a value, not a section"),
    ("label.rollouts.SLM.x=3", "label.rollouts.SLM is a value, not a section"),
])
def test_a_bad_setting_is_one_line_naming_it(setting: str, says: str) -> None:
    with pytest.raises(InvalidConfigError) as info:
        apply_settings({}, [setting])
    assert says in str(info.value) and "\n" not in str(info.value) and setting.partition("=")[0] in str(info.value)


@pytest.mark.slow
def test_status_json_records_the_layout_each_fingerprint_hashed() -> None:
    from tests.hooks.tiny_run import tiny_run

    _root, summary = tiny_run()
    status = summary.folder.read_status()
    assert {s: (r["fingerprint"], r["fingerprint_version"]) for s, r in status.items()} == {
        s: (summary.config.fingerprint(s), 1) for s in STAGES}


def _older_form(data: dict) -> dict:
    """A config.json as the code before the typed sections wrote it: the map flat (gb_ keys)."""
    m = data["map"]
    flat = {k: v for k, v in m.items() if k not in ("mlp", "gb")}
    flat.update(m["mlp"])
    flat.update({f"gb_{k}": v for k, v in m["gb"].items()})
    return {**data, "map": flat}


@pytest.mark.slow
def test_a_folder_whose_config_json_has_the_older_form_is_recognised_as_done(tmp_path: Path) -> None:
    import shutil

    from domains.hooks.experiments.pipeline import run_pipeline
    from tests.hooks.tiny_run import tiny_config, tiny_run

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    path = tmp_path / "tiny" / "config.json"
    older = _older_form(json.loads(path.read_text()))
    assert "gb_iter_grid" in older["map"] and "mlp" not in older["map"]
    path.write_text(json.dumps(older))
    assert RunConfig.load(path) == tiny_config()
    out = run_pipeline(tiny_config(), runs_dir=tmp_path, progress=False, log=lambda _: None)
    assert set(out.stages.values()) == {"skipped"}


@pytest.mark.slow
def test_a_folder_made_before_the_hold_stays_done_as_firm_and_is_not_taken_as_done_under_the_default(
        tmp_path: Path) -> None:
    import shutil

    from domains.hooks.experiments.config import RunConfigMismatchError
    from domains.hooks.experiments.pipeline import run_pipeline
    from domains.hooks.experiments.run_folder import RunFolder
    from tests.hooks.tiny_run import tiny_config, tiny_run

    _root, summary = tiny_run()  # the tiny run names the firm hold
    run = tmp_path / "tiny"
    shutil.copytree(summary.folder.root, run)
    path = run / "config.json"
    data = json.loads(path.read_text())
    assert data.pop("hold") == "firm"
    path.write_text(json.dumps(data))  # config.json as written before the field existed
    status = RunFolder(run).read_status()
    old = RunConfig.load(path)
    assert old == tiny_config() and {s: status[s]["fingerprint"] for s in STAGES} == {
        s: old.fingerprint(s) for s in STAGES}
    out = run_pipeline(tiny_config(), runs_dir=tmp_path, progress=False, log=lambda _: None)
    assert set(out.stages.values()) == {"skipped"}  # its meaning (the firm hold) is done
    authors = tiny_config(hold="authors")
    with pytest.raises(RunConfigMismatchError, match="fields differ: hold"):
        run_pipeline(authors, runs_dir=tmp_path, progress=False, log=lambda _: None)
    out = run_pipeline(authors, runs_dir=tmp_path, stages=["collect"], force=True, progress=False, log=lambda _: None)
    assert out.stages == {"collect": "skipped"}  # the TAGs are the same (grasped with the firm hold) ...
    assert json.loads(path.read_text())["hold"] == "authors"
    for stage in ("train", "label", "map", "evaluate", "report"):  # ... nothing after them is taken as done
        assert status[stage]["fingerprint"] != authors.fingerprint(stage)


@pytest.mark.slow
def test_an_intent_given_as_the_cores_json_is_evaluated_as_its_label_is(tmp_path: Path) -> None:
    import shutil

    from affordance.intents import AnyOf, AtLeast, AtMost
    from domains.hooks.experiments.pipeline import run_pipeline
    from tests.hooks.tiny_run import tiny_config, tiny_run

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny")
    same = {"name": "same-as-I:0.5", "intent": AtLeast("success", 0.5).model_dump(mode="json")}
    either = AnyOf([AtLeast("success", 0.5), AtMost("ngom", 0.1)]).model_dump(mode="json")
    intents = {"RandomCM": ["I:0.5", "III:0.1", same, either], "SLM": ["I:0.5"], "CM": ["I:0.5"]}
    changed = tiny_config(evaluate={"n_seeds": 1, "intents": intents})
    out = run_pipeline(changed, runs_dir=tmp_path, force=True, progress=False, log=lambda _: None)
    assert out.stages["map"] == "skipped" and out.stages["evaluate"] == "ran"
    cases = {c["name"]: c for c in json.loads((tmp_path / "tiny" / "evaluation" / "results.json").read_text())["cases"]}
    label, json_case = cases["RandomCM-I:0.5"], cases["RandomCM-same-as-I:0.5"]
    assert json_case["intent"] == "same-as-I:0.5"  # the case's name; its figures are the label's
    assert {k: v for k, v in label.items() if k not in ("name", "intent")} == {
        k: v for k, v in json_case.items() if k not in ("name", "intent")}
    union = cases["RandomCM-success>=0.5 | ngom<=0.1"]
    executed = {n: cases[n]["executed"] for n in ("RandomCM-I:0.5", "RandomCM-III:0.1")}
    assert max(executed.values()) <= union["executed"] <= sum(executed.values()), (executed, union["executed"])
