"""Gymnasium ids for the hook tasks: ``gam/Hooks-2C-v0`` ... ``gam/Hooks-3S-v0``, and for
their end-to-end variant (grasp and separate): ``gam/HooksEndToEnd-2C-v0`` ... ``-3S-v0``.

Registered when ``domains.hooks`` is imported; ``gymnasium.make("domains.hooks:gam/Hooks-3C-v0")``
does that import itself. String entry points keep registration from importing MuJoCo.
"""

from __future__ import annotations

TASK_IDS = ("2C", "3C", "4C", "3C+", "3S")


def env_id(task: str) -> str:
    """``"3C+"`` -> ``"gam/Hooks-3Cplus-v0"`` (gymnasium ids cannot contain '+')."""
    return f"gam/Hooks-{task.replace('+', 'plus')}-v0"


def end_to_end_env_id(task: str) -> str:
    """``"2C"`` -> ``"gam/HooksEndToEnd-2C-v0"`` (:class:`~domains.hooks.rl.end_to_end.EndToEndHookEnv`)."""
    return f"gam/HooksEndToEnd-{task.replace('+', 'plus')}-v0"


def register_envs() -> None:
    import gymnasium

    entries = ((env_id, "domains.hooks.rl.env:HookDisentangleEnv"),
               (end_to_end_env_id, "domains.hooks.rl.end_to_end:EndToEndHookEnv"))
    for task in TASK_IDS:
        for make_id, entry_point in entries:
            if make_id(task) not in gymnasium.registry:
                gymnasium.register(id=make_id(task), entry_point=entry_point, kwargs={"task": task})
