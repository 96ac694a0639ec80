"""Reinforcement learning on the hook domain: the gymnasium environment (``env``: physics in
``physics``, tasks in ``tasks``, observation builders in ``observations``, its configuration in
``env_config``) and its ids (``registration``). ``HookDisentangleEnv``, ``GraspStart`` and
``EnvConfig`` are imported lazily so that registering the ids does not import MuJoCo."""

from __future__ import annotations

from typing import Any

__all__ = ["EnvConfig", "GraspStart", "HookDisentangleEnv"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from domains.hooks.rl import env

        return getattr(env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
