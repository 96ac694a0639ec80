"""The hook-disentangling domain: GAM's reference implementation in MuJoCo.

Importing this package registers the gymnasium ids ``gam/Hooks-2C-v0``, ``gam/Hooks-3C-v0``,
``gam/Hooks-4C-v0``, ``gam/Hooks-3Cplus-v0`` and ``gam/Hooks-3S-v0``, and their end-to-end
variants ``gam/HooksEndToEnd-2C-v0`` ... (cheap: no MuJoCo import).
``gymnasium.make("domains.hooks:gam/Hooks-3C-v0")`` imports it for you.
"""

import os

# Headless rendering by default (software EGL works on a machine without a screen); must be set
# before mujoco is first imported. A user's own MUJOCO_GL wins; without GL the domain falls back
# to ray-cast depth (mujoco.mj_multiRay), so rendering never blocks a run.
os.environ.setdefault("MUJOCO_GL", "egl")

from domains.hooks.rl.registration import register_envs

register_envs()
