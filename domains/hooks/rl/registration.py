"""Gymnasium ids for the hook tasks: ``gam/Hooks-2C-v0`` ... ``gam/Hooks-3S-v0``.

Registered when ``domains.hooks`` is imported; ``gymnasium.make("domains.hooks:gam/Hooks-3C-v0")``
does that import itself. String entry points keep registration from importing MuJoCo.
"""

from __future__ import annotations

TASK_IDS = ("2C", "3C", "4C", "3C+", "3S")


def env_id(task: str) -> str:
    """``"3C+"`` -> ``"gam/Hooks-3Cplus-v0"`` (gymnasium ids cannot contain '+')."""
    return f"gam/Hooks-{task.replace('+', 'plus')}-v0"


def register_envs() -> None:
    import gymnasium

    for task in TASK_IDS:
        if env_id(task) in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id(task),
            entry_point="domains.hooks.rl.env:HookDisentangleEnv",
            kwargs={"task": task},
        )
