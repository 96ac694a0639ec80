"""The hook-disentangling domain: GAM's reference implementation in MuJoCo.

Importing this package registers the gymnasium ids ``gam/Hooks-2C-v0``, ``gam/Hooks-3C-v0``,
``gam/Hooks-4C-v0``, ``gam/Hooks-3Cplus-v0`` and ``gam/Hooks-3S-v0`` (cheap: no MuJoCo import).
``gymnasium.make("domains.hooks:gam/Hooks-3C-v0")`` imports it for you.
"""

from domains.hooks.rl.registration import register_envs

register_envs()
