"""Adapters from other libraries' environments to :mod:`affordance`'s protocols.

:mod:`affordance.adapters.gym`: a :class:`~affordance.RolloutSimulator` for any Gymnasium
environment whose state can be saved and restored, a Gymnasium wrapper that applies a decision
rule in an agent's loop, and an action mask for sb3-contrib's ``ActionMasker``. Gymnasium is
imported when that module is.
"""
