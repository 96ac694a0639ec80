"""A picture strip of one episode: the grasped start, then the scene after every action
(the last frame follows the scripted lift), each frame labelled with the action and outcome.

Frames come from :meth:`HookDisentangleEnv.render` (side camera; a shaded raycast depth image
where OpenGL is unavailable). The strip is written atomically with
:func:`domains.hooks.figures.save_png`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from PIL import Image, ImageDraw

from domains.hooks.errors import InvalidConfigError
from domains.hooks.figures import save_png

__all__ = ["EpisodeStrip", "render_episode"]


@dataclass(frozen=True)
class EpisodeStrip:
    """What :func:`render_episode` did: the PNG path, the actions taken, the outcome."""

    path: Path
    actions: tuple[str, ...]
    success: bool
    dropped: bool
    out_of_workspace: bool
    total_reward: float
    ngom_translation: float
    """summed over the actions (m)"""


def _label(frame: np.ndarray | None, text: str) -> np.ndarray:
    if frame is None:
        raise InvalidConfigError("the environment rendered no frame (render_mode is None)")
    image = Image.fromarray(np.ascontiguousarray(frame))
    draw = ImageDraw.Draw(image)
    draw.rectangle((0, 0, image.width, 14), fill=(0, 0, 0))
    draw.text((3, 1), text, fill=(255, 255, 255))
    return np.asarray(image)


def render_episode(task: str, seed: int, out: Path | str, *, actions: list[str] | None = None,
                   action_space: Literal["CM", "HM"] = "CM", max_actions: int = 3,
                   width: int = 320, height: int = 240) -> EpisodeStrip:
    """Run one episode of ``task`` (start: fresh tangle and scripted grasp from ``seed``) with
    the named ``actions`` (default: uniformly random ones from ``seed``) and save the strip.

    Raises :class:`InvalidConfigError` for an unknown action name.
    """
    from domains.hooks.rl.env import HookDisentangleEnv

    env = HookDisentangleEnv(task, action_space=action_space, max_actions=max_actions,
                             render_mode="rgb_array", render_size=(width, height))
    try:
        names = env.actions.names
        if actions is not None:
            unknown = [a for a in actions if a not in names]
            if unknown:
                raise InvalidConfigError(
                    f"unknown {action_space} action(s) {unknown}; expected names from {list(names)}")
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        frames = [_label(env.render(), f"{task} seed {seed}: start")]
        taken: list[str] = []
        total = ngom = 0.0
        info: dict[str, object] = {}
        for t in range(max_actions):
            name = actions[t] if actions is not None and t < len(actions) else names[
                int(rng.integers(len(names)))]
            _, reward, terminated, _, info = env.step(names.index(name))
            taken.append(name)
            total += reward
            ngom += float(info["ngom_translation"])  # type: ignore[arg-type]
            tag = ("lift: success" if info["success"] else "lift: fail") if info["lifted"] else (
                "dropped" if info["dropped"] else "out" if info["out_of_workspace"] else "")
            frames.append(_label(env.render(), f"{t + 1}: {name} r={reward:+.2f} {tag}"))
            if terminated:
                break
        path = save_png(np.concatenate(frames, axis=1), Path(out))
        return EpisodeStrip(path, tuple(taken), bool(info.get("success")), bool(info.get("dropped")),
                            bool(info.get("out_of_workspace")), total, ngom)
    finally:
        env.close()
