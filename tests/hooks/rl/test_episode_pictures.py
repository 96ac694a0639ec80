"""The episode strip behind ``gam render --episode``."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from domains.hooks.cli import main
from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.episode_pictures import render_episode


def test_strip_has_one_frame_per_action_and_the_start(tmp_path):
    strip = render_episode("2C", 0, tmp_path / "ep.png", actions=["+z", "-rz", "+y"],
                           width=64, height=48)
    assert strip.actions[0] == "+z"
    picture = np.asarray(Image.open(strip.path))
    assert picture.shape == (48, 64 * (1 + len(strip.actions)), 3)
    # the strip's bookkeeping is the episode's: replay it directly in the environment
    from domains.hooks.rl.env import HookDisentangleEnv

    env = HookDisentangleEnv("2C", action_space="CM", max_actions=3)
    try:
        env.reset(seed=0)
        rewards, ngom, info = [], [], {}
        for name in strip.actions:
            _, reward, terminated, _, info = env.step(env.actions.names.index(name))
            rewards.append(reward)
            ngom.append(float(info["ngom_translation"]))
            if terminated:
                break
    finally:
        env.close()
    assert strip.total_reward == pytest.approx(sum(rewards), abs=1e-12)
    assert strip.ngom_translation == pytest.approx(sum(ngom), abs=1e-12)
    assert (strip.success, strip.dropped) == (bool(info["success"]), bool(info["dropped"]))


def test_unknown_action_names_are_listed(tmp_path):
    with pytest.raises(InvalidConfigError, match=r"unknown CM action\(s\) \['\+q'\]"):
        render_episode("2C", 0, tmp_path / "ep.png", actions=["+q"], width=32, height=24)


def test_cli_episode_option(tmp_path, capsys):
    out = tmp_path / "strip.png"
    assert main(["render", "--task", "2C", "--seed", "1", "--episode", str(out),
                 "--actions", "+z,+z,+z", "--width", "48", "--height", "32"]) == 0
    assert out.exists() and "actions +z,+z,+z" in capsys.readouterr().out
