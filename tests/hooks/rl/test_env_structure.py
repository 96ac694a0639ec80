"""The environment in dm_control's shape: physics, tasks and observation builders by name, one
EnvConfig, and one episode outcome record shared with the rollout simulator (issue 23 item 2).
Trajectories themselves are pinned by test_env_digests.py and test_drive_bitwise.py."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import domains.hooks  # noqa: F401 (registers the ids)
from domains.hooks.errors import InvalidConfigError, UnknownTaskError
from domains.hooks.experiments.rollouts import HookRolloutSimulator, SceneState, TAGAction
from domains.hooks.rl.baselines import FinalLift
from domains.hooks.rl.end_to_end import EndToEndHookEnv, EndToEndTask
from domains.hooks.rl.env import HookDisentangleEnv, SeparationTask
from domains.hooks.rl.env_config import (
    EndToEndTaskConfig,
    EnvConfig,
    PhysicsSpec,
    SeparationTaskConfig,
    StartsConfig,
    env_config,
)
from domains.hooks.rl.observations import OBSERVATIONS, WorldObservation, register_observation
from domains.hooks.rl.physics import HookPhysics
from domains.hooks.rl.registration import end_to_end_env_id, env_id
from domains.hooks.rl.tasks import TASKS, EpisodeOutcome, make_task
from domains.hooks.sim.gripper import GripperConfig

CFG_2C = EnvConfig(physics=PhysicsSpec(hooks="2C", gripper=GripperConfig(grip_force=3.0)),
                   task=SeparationTaskConfig(max_actions=2, sigma=-0.5))


def _trace(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs.tobytes(), repr(sorted(info.items()))]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out += [obs.tobytes(), repr((r, term, trunc, sorted(info.items())))]
        if term:
            break
    return out


def test_the_keyword_form_builds_the_config_and_the_same_episode():
    by_keywords = HookDisentangleEnv("2C", max_actions=2, sigma=-0.5, gripper=GripperConfig(grip_force=3.0))
    by_config = HookDisentangleEnv(config=CFG_2C)
    try:
        assert by_keywords.config == CFG_2C
        assert _trace(by_keywords, 4, [4, 10]) == _trace(by_config, 4, [4, 10])
        assert isinstance(by_config.physics, HookPhysics) and isinstance(by_config.episode_task, SeparationTask)
        assert by_config.gripper_config.grip_force == 3.0 and by_config.sigma == -0.5
    finally:
        by_keywords.close()
        by_config.close()


def test_config_round_trips_through_json_and_reaches_gymnasium_make():
    for cfg in (CFG_2C, EnvConfig(physics=PhysicsSpec(hooks="3S", action_space="HM"),
                                  task=EndToEndTaskConfig(grasp_reward=0.2), starts=StartsConfig(max_start_attempts=5))):
        assert EnvConfig.model_validate_json(cfg.model_dump_json()) == cfg
    env = gymnasium.make(env_id("2C"), config=CFG_2C)
    try:
        assert env.unwrapped.config == CFG_2C and env.unwrapped.max_actions == 2
    finally:
        env.close()
    with pytest.raises(InvalidConfigError, match=r"task='3C' contradicts config.physics.hooks='2C'"):
        gymnasium.make(env_id("3C"), config=CFG_2C)
    e2e = EnvConfig(physics=PhysicsSpec(hooks="3C"), task=EndToEndTaskConfig(max_actions=5))
    env = gymnasium.make(end_to_end_env_id("3C"), config=e2e)
    try:
        assert isinstance(env.unwrapped.episode_task, EndToEndTask) and env.unwrapped.max_actions == 5
        assert env.unwrapped.task.name == "3C" and env.action_space.n == 14
    finally:
        env.close()


def test_bad_configuration_is_refused_with_the_field_named():
    with pytest.raises(InvalidConfigError, match=r"max_actions = True: expected a valid integer"):
        HookDisentangleEnv("2C", max_actions=True)
    with pytest.raises(InvalidConfigError, match=r"max_actions = 2.0"):
        HookDisentangleEnv("2C", max_actions=2.0)
    with pytest.raises(InvalidConfigError, match=r"grasp_reward = 0.2: unknown field"):
        env_config(task="2C", grasp_reward=0.2)  # an end-to-end keyword for the separation task
    with pytest.raises(UnknownTaskError, match="unknown task '5C'"):
        EnvConfig(physics=PhysicsSpec(hooks="5C"))
    with pytest.raises(InvalidConfigError, match="unknown action space 'XM'"):
        PhysicsSpec(action_space="XM")
    with pytest.raises(InvalidConfigError, match="unknown environment keywords"):
        env_config(max_action=3)
    with pytest.raises(InvalidConfigError, match="EndToEndHookEnv runs the 'end_to_end' task"):
        EndToEndHookEnv(config=CFG_2C)
    with pytest.raises(InvalidConfigError, match="no grasped hook"):
        EndToEndHookEnv(config=EnvConfig(physics=PhysicsSpec(hooks="2C"), task=EndToEndTaskConfig(),
                                         observation="egocentric"))


def test_max_actions_stays_settable_and_validated():
    env = HookDisentangleEnv("2C")
    try:
        env.max_actions = 5
        assert env.max_actions == 5 == env.config.task.max_actions == env.episode_task.max_actions
        with pytest.raises(InvalidConfigError, match="max_actions"):
            env.max_actions = 0
        assert env.max_actions == 5
    finally:
        env.close()


def test_registries_name_the_parts_and_take_new_ones():
    assert {"separation", "end_to_end"} <= set(TASKS) and {"world", "egocentric"} <= set(OBSERVATIONS)

    class TipOnly(WorldObservation):
        """Only the tip pose and finger width: the last 8 numbers of the world observation."""

        def __init__(self, physics, with_grasp):
            super().__init__(physics, with_grasp=False)
            self.low, self.high = self.low[-8:], self.high[-8:]
            self._full = WorldObservation(physics, with_grasp=False)

        def __call__(self, grasped):
            return self._full(grasped)[-8:].copy()

    if "test-tip-only" not in OBSERVATIONS:
        register_observation("test-tip-only", TipOnly)
    with pytest.raises(InvalidConfigError, match="already registered"):
        register_observation("test-tip-only", TipOnly)
    tip = HookDisentangleEnv("2C", observation="test-tip-only")  # type: ignore[arg-type]
    world = HookDisentangleEnv("2C")
    try:
        a, _ = tip.reset(seed=1)
        b, _ = world.reset(seed=1)
        assert tip.observation_space.shape == (8,) and tip.observation_space.contains(a)
        np.testing.assert_array_equal(a, b[-8 - 2:-2])  # world: ..., tip pose, width, one-hot (2)
    finally:
        tip.close()
        world.close()
    with pytest.raises(InvalidConfigError, match="unknown task 'sort'"):
        make_task("sort", tip.physics, SeparationTaskConfig(), StartsConfig(), None)
    with pytest.raises(InvalidConfigError, match="needs a SeparationTaskConfig"):
        make_task("separation", tip.physics, EndToEndTaskConfig(), StartsConfig(), None)


def test_episode_outcome_is_the_record_the_env_and_the_simulator_share():
    env = HookDisentangleEnv("2C", max_actions=2)
    try:
        env.reset(seed=2)
        assert env.episode_outcome == EpisodeOutcome()
        infos = []
        for a in (4, 10):
            *_, term, _, info = env.step(a)
            infos.append(info)
            if term:
                break
        o = env.episode_outcome
        assert o.success == infos[-1]["success"] and o.unstable == infos[-1]["unstable"]
        assert o.ngom == pytest.approx(sum(i["ngom_translation"] + i["lift_ngom_translation"] for i in infos))
        assert o.ngom_rotation == pytest.approx(sum(i["ngom_rotation"] + i["lift_ngom_rotation"] for i in infos))
        start = env.current_start
        sim = HookRolloutSimulator(env)
        sim.reset_to(SceneState(1, np.asarray(start.state)), np.random.default_rng(0))
        sim.step(TAGAction(0, 1, start))
        sim.step(4)
        _, done = sim.step(FinalLift(0.1))
        m = sim.measure()
        assert done and m == sim._outcome.measurements() and list(m) == [
            "success", "drop", "ngom", "ngom_rotation", "unstable", "out_of_workspace"]
        assert m["ngom"] >= env.episode_outcome.ngom >= 0.0  # the SLM lift adds its own movement
    finally:
        env.close()
    e2e = EndToEndHookEnv()
    try:
        with pytest.raises(InvalidConfigError, match="running 'end_to_end'"):
            HookRolloutSimulator(e2e)
    finally:
        e2e.close()


def test_after_lift_of_an_unstable_lift_sets_only_the_flag():
    o = EpisodeOutcome(ngom=0.5)
    assert o.after_lift(unstable=True, success=True) == EpisodeOutcome(ngom=0.5, unstable=True)
    from domains.hooks.sim.measurements import Movement
    got = o.after_lift(unstable=False, success=True, dropped=False, moved=Movement(0.25, 0.1, 0.3))
    assert got == EpisodeOutcome(success=True, ngom=0.75, ngom_rotation=0.1)


def test_the_observation_name_is_looked_up_when_the_env_is_built():
    # EnvConfig imports no builder: an unknown name is a valid record, refused by the env
    config = EnvConfig(physics=PhysicsSpec(hooks="2C"), observation="not-registered")
    assert config.observation == "not-registered"
    with pytest.raises(InvalidConfigError, match=r"observation must be one of .*got 'not-registered'"):
        HookDisentangleEnv(config=config)


def test_importing_the_env_registers_both_built_in_tasks():
    # the end-to-end task is registered by its own module, which rl/env.py imports: an env built
    # from an end-to-end config works without rl/end_to_end.py (EndToEndHookEnv) being imported
    import subprocess
    import sys

    code = ("import sys\n"
            "from domains.hooks.rl.env import HookDisentangleEnv\n"
            "from domains.hooks.rl.env_config import EndToEndTaskConfig, EnvConfig, PhysicsSpec\n"
            "env = HookDisentangleEnv(config=EnvConfig(physics=PhysicsSpec(hooks='2C'), task=EndToEndTaskConfig()))\n"
            "print(type(env.episode_task).__name__, 'domains.hooks.rl.end_to_end' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["EndToEndTask", "False"]
