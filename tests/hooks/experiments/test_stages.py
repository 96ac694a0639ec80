"""The stage registry: the one list of stages from which fingerprints, validation and dispatch derive."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest

from domains.hooks.errors import InvalidConfigError
from domains.hooks.experiments import config as config_module
from domains.hooks.experiments import pipeline
from domains.hooks.experiments.config import RunConfig
from domains.hooks.experiments.stages import REGISTRY, STAGES, Stage, StageRecord, StageRegistry
from tests.hooks.experiments.older_defaults import before_fixed_default
from tests.hooks.tiny_run import tiny_config, tiny_run

RECORDED = {  # computed with the code of commit d1398e0 (RunConfig.fingerprint before the registry)
    "tiny": {
        "collect": "5a9cb6141eab929a499fee9e4bd1cbb3877f71e22c89ccfb3498039c8dfc6f53",
        "train": "cf8f0e26a341e2c38ebcf958df41ac1551ff3e35b7ca4caebe0509e00ff0fe7c",
        "label": "221986f85087f932399a9edf582400a06ca49c99412a8f1a9ced4664a5ef9fb2",
        "map": "7724e87129b3f5b25027d0284ab8ecd7cb77281f28132b149f5cd62149603c14",
        "evaluate": "c1ae2139f2573e9bb40a0661f4e9f9249b7e2ec0e37067635b1b81c1d4a40929",
        "report": "84afd966ae48331541322b6a7b6ab2fef87d36ddf1ca696093f77dff6b510d9e",
    },
    "tiny_grip": {
        "collect": "5a9cb6141eab929a499fee9e4bd1cbb3877f71e22c89ccfb3498039c8dfc6f53",
        "train": "6f8e1966ef22bb2ec9635868e0b14a43ca8cb59e3769fc17a96412b27c47bc87",
        "label": "13bcc1e61724f2029e67b5259cac51175c4b01312e7a9f5460e354450b08f6bf",
        "map": "0f3647f7eeaebdb90fa2cf5a17a5ded19281958a0853ce558feed9312d39da86",
        "evaluate": "c31137a824ccd636b3ccfeeb3dc311145192f581e626bdbfed6e72768838f621",
        "report": "aaf5dcd4fb7c2c3324415b43af228d4b931e86c6380f7d4b504b87e84733324b",
    },
    "tiny_seeds2": {
        "collect": "5a9cb6141eab929a499fee9e4bd1cbb3877f71e22c89ccfb3498039c8dfc6f53",
        "train": "da1ac770ecce3117b6503a0ac98b6b317588bf436185ea572523e7ed90993db0",
        "label": "79893529be4e8c4cd513fa41befad433f05a66f8675e0f3ed28371a5a0b87fb9",
        "map": "ad7f796fba353c819db5e0235fa044bd4fd42d0aaca3c738f20c933fcba40a13",
        "evaluate": "dc052002bc24f030fcae6a79107cb963b7afcd2886853096d5edf9b0ac263ce5",
        "report": "0643b2bd7d38b9a1781d31d24082cbf7cf13fad552c481ea5f64a546bfeaf0c5",
    },
    "default": {
        "collect": "272b1fa851309bbab8a7d932e716a4b039c572a78c7cd586acaf19f422c6f942",
        "train": "0b8525d6b76cc6d83b8fc842fc3096fafba8f6b620b22c94fd6f46aaa384fa09",
        "label": "aa371f1eecc6743c77ee4261f105fa98255b139b9d036ed17f9283c7464ca0a4",
        "map": "80a9529d2934574335f95ac2ce68df69c2605d1f222777c9bc5a627be13eec76",
        "evaluate": "072fb5c43767f87207a4fe8c871a722d899565b12335e7cee1236f1b9458e9d4",
        "report": "91e174ca5f983ff50017831d8e6b54f20f2b07b465843d68257683547d382e80",
    },
    "paper": {
        "collect": "0734f3449d7ab4f2c748371e30db15616075ad240c7daf6d1299d95fda0f957e",
        "train": "fea8ca7a071dac226121392d8af50c18dde296a81ede8108e64715455ba4fd90",
        "label": "018283485e7bad29123701077bbf11f756db830f17dee3ac1e5c16be74911449",
        "map": "e2fd1a37e8e7a3732852578acb23f2d743898b0ca158e12db9ad99ceeeed3d73",
        "evaluate": "60cd928138a509424453f7f67b470eece59957791cf49f84e16cb82e8e0c43d2",
        "report": "3cefae89b9aa9911dd59239bcb0b32fc4c04b3ddcf9877c5be8913bbb4718953",
    },
}


def _configs() -> dict[str, RunConfig]:
    return {"tiny": tiny_config(), "tiny_grip": tiny_config(gripper={"grip_force": 5.0}),
            "tiny_seeds2": tiny_config(train={**tiny_config().train.model_dump(mode="json"), "seeds": 2}),
            # the default and paper configs as every folder made before the hold field reads them (firm),
            # with the sections they name (before FixedCM was a default policy)
            "default": before_fixed_default(hold="firm"), "paper": before_fixed_default("paper", hold="firm")}


@pytest.mark.parametrize("name", sorted(RECORDED))
def test_every_fingerprint_is_the_one_recorded_before_the_registry(name: str) -> None:
    # runs made before the registry are still recognised as done: same hash for every stage
    config = _configs()[name]
    assert {s: config.fingerprint(s) for s in STAGES} == RECORDED[name]


def test_the_stage_list_of_config_pipeline_and_cli_is_the_registrys() -> None:
    assert STAGES == REGISTRY.names == config_module.STAGES == ("collect", "train", "label", "map", "evaluate",
                                                                "report")
    for stage in REGISTRY:
        assert isinstance(stage, Stage)
        assert callable(stage.run) and callable(stage.validate) and stage.outputs
    assert REGISTRY.upstream("map") == ("collect", "train", "label")
    assert REGISTRY.downstream("label") == ("label", "map", "evaluate", "report")
    assert REGISTRY.upstream("collect") == () and REGISTRY.downstream("report") == ("report",)


def test_a_stage_depends_on_its_sections_and_its_upstream() -> None:
    base = tiny_config()
    changed = tiny_config(map={**base.map.model_dump(mode="json"), "batch_size": 16})
    same = [s for s in STAGES if base.fingerprint(s) == changed.fingerprint(s)]
    assert same == ["collect", "train", "label"]  # map changed, and what depends on it
    assert "map" in REGISTRY["map"].sections


def test_registering_refuses_duplicates_unknown_needs_and_non_stages() -> None:
    reg = StageRegistry()
    first = StageRecord("a", (), (), lambda c: {}, "x:y", "x:y", ("a",))
    reg.register(first)
    with pytest.raises(InvalidConfigError, match="registered already"):
        reg.register(first)
    with pytest.raises(InvalidConfigError, match=r"needs \['zzz'\], which are not registered"):
        reg.register(StageRecord("b", (), ("zzz",), lambda c: {}, "x:y", "x:y", ("b",)))
    with pytest.raises(InvalidConfigError, match="is not a Stage"):
        reg.register(object())  # type: ignore[arg-type]
    with pytest.raises(InvalidConfigError, match="unknown stage 'nope'; expected one of a"):
        reg["nope"]


def test_every_output_of_a_finished_run_exists_and_validates(tmp_path: Path) -> None:
    _root, summary = tiny_run()
    for stage in REGISTRY:
        for out in stage.outputs:
            assert (summary.folder.root / out).exists(), (stage.name, out)
        assert stage.validate(summary.folder, summary.config)
    # an empty folder: every validator says False (a missing file is not an error)
    empty = pipeline.RunFolder(tmp_path / "empty")
    assert [s.validate(empty, summary.config) for s in REGISTRY] == [False] * len(STAGES)


def test_the_pipeline_runs_the_function_the_registry_names(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    _root, summary = tiny_run()
    shutil.copytree(summary.folder.root, tmp_path / "tiny", symlinks=True)
    calls: list[Any] = []
    monkeypatch.setattr(pipeline, "_stage_report_probe", lambda *args: calls.append(args), raising=False)
    record = REGISTRY["report"]
    assert isinstance(record, StageRecord)
    monkeypatch.setitem(REGISTRY._stages, "report",
                        dataclasses.replace(record, run_entry="domains.hooks.experiments.pipeline:_stage_report_probe"))
    done = pipeline.run_pipeline(tiny_config(), runs_dir=tmp_path, redo=["report"], workers=1, progress=False,
                                 log=lambda _: None)
    assert done.stages == {**dict.fromkeys(STAGES[:-1], "skipped"), "report": "ran"}
    assert len(calls) == 1 and calls[0][0].root == tmp_path / "tiny"
