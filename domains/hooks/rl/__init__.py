"""Reinforcement learning on the hook domain: the gymnasium environment (``env``) and its ids
(``registration``). ``HookDisentangleEnv`` and ``GraspStart`` are imported lazily so that
registering the ids does not import MuJoCo."""

from __future__ import annotations

from typing import Any

__all__ = ["GraspStart", "HookDisentangleEnv"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from domains.hooks.rl import env

        return getattr(env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
