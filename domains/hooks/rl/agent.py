"""``DQNPolicy``: a trained double-DQN agent as an :class:`affordance.policies.BaselinePolicy`.

Loaded from the ``policy.npz`` (or ``checkpoint.npz``) that :func:`domains.hooks.rl.dqn.train_dqn`
writes (the core's checksummed, pickle-free archive). The network is built from the spec the
manifest records (:class:`~domains.hooks.rl.dqn_files.NetworkSpec`: layer names and shapes); a file
written before the spec was recorded is read by its state-dict names (``mlp.0``, ``mlp.2``...). ``act(observation, rng)`` is the greedy
action ``argmax_a Q(observation, a)`` (ties to the lowest index); the generator is not read, so
the policy is deterministic and one rollout per TAG labels it. The forward pass runs in numpy
(float32, the same affine observation scaling and ReLU layers as the torch network), so labelling
workers need no torch threads; it equals the torch network's output to float32 rounding. A
network shared over the actions (spec kind ``"per-action-mlp"``) is evaluated on the rows
[scaled base, scaled block a, one_hot(a)] of every action, as the torch network is.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from affordance.archive import read_archive
from affordance.errors import DatasetError
from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.dqn_files import (
    CHECKPOINT_FORMAT,
    POLICY_FORMAT,
    DQNTrainingError,
    NetworkSpec,
)

__all__ = ["DQNPolicy"]


class DQNPolicy:
    """Greedy policy of a trained Q network (module docstring)."""

    deterministic = True

    def __init__(self, weights: list[tuple[np.ndarray, np.ndarray]], shift: np.ndarray, scale: np.ndarray,
                 name: str = "DQN", meta: Mapping[str, Any] | None = None,
                 training_config: Mapping[str, Any] | None = None, spec: NetworkSpec | None = None) -> None:
        if not weights:
            raise InvalidConfigError("DQNPolicy needs at least one layer")
        self._layers = [(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in weights]
        self._shift = np.asarray(shift, np.float32)
        self._scale = np.asarray(scale, np.float32)
        self.spec = spec if spec is not None and spec.kind != "mlp" else None
        """The shared network's spec (kind ``"per-action-mlp"``); None for a plain MLP."""
        if self.spec is not None:
            shapes = [w.shape for w, _ in self._layers]
            if shapes != self.spec.shapes or self._shift.shape != (self.spec.obs_dim,):
                raise InvalidConfigError(f"DQNPolicy: layers {shapes} and scaling {self._shift.shape} do not "
                                         f"fit the network spec (layers {self.spec.shapes}, obs_dim {self.spec.obs_dim})")
            self.obs_dim, self.n_actions = self.spec.obs_dim, self.spec.n_actions
            b, k = self.spec.base_size, self.spec.action_features
            self._eye = np.eye(self.n_actions, dtype=np.float32)
            self._split = (b, k)
        else:
            self.obs_dim = int(self._layers[0][0].shape[1])
            self.n_actions = int(self._layers[-1][0].shape[0])
        self._name = str(name)
        self.meta = dict(meta or {})
        self.training_config = None if training_config is None else dict(training_config)
        """The :class:`~domains.hooks.rl.dqn.DQNConfig` (as JSON) of the run that trained it;
        None for a policy file written before it was recorded."""

    @property
    def name(self) -> str:
        return self._name

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        """Widths of the hidden ReLU layers."""
        return tuple(int(w.shape[0]) for w, _ in self._layers[:-1])

    @classmethod
    def load(cls, path: str | os.PathLike[str], name: str | None = None) -> DQNPolicy:
        """Read a ``policy.npz`` (or the online network of a ``checkpoint.npz``)."""
        p = Path(path)
        try:
            manifest, arrays = read_archive(p, expected_format=POLICY_FORMAT, supported_versions=(1,))
            prefix = "q."
        except DatasetError as err:
            try:
                manifest, arrays = read_archive(p, expected_format=CHECKPOINT_FORMAT, supported_versions=(1,))
                prefix = "online."
            except DatasetError:
                raise DQNTrainingError(f"cannot load a DQN policy from {str(p)!r}: {err}") from err
        network = manifest.get("network")
        if network is not None:  # the recorded spec names every layer and its shape
            layers = cls._spec_layers(p, NetworkSpec.from_json(network), arrays, prefix)
        else:  # a file written before the spec was recorded: the layers by their state-dict names
            layers = []
            k = 0
            while f"{prefix}mlp.{k}.weight" in arrays:
                layers.append((arrays[f"{prefix}mlp.{k}.weight"], arrays[f"{prefix}mlp.{k}.bias"]))
                k += 2  # Linear, ReLU, Linear, ...
        try:
            shift, scale = arrays[f"{prefix}shift"], arrays[f"{prefix}scale"]
        except KeyError:
            raise DQNTrainingError(f"{str(p)!r} holds no observation scaling (not a DQN policy)") from None
        if not layers:
            raise DQNTrainingError(f"{str(p)!r} holds no network layers")
        for (w1, _), (w2, _) in itertools.pairwise(layers):
            if w2.shape[1] != w1.shape[0]:
                raise DQNTrainingError(f"{str(p)!r}: layer shapes do not chain ({w1.shape} then {w2.shape})")
        meta = manifest.get("meta", {})
        label = name or str(meta.get("policy_name", "DQN"))
        trained = manifest.get("dqn_config" if prefix == "q." else "config")
        return cls(layers, shift, scale, name=label, meta=meta,
                   training_config=trained if isinstance(trained, dict) else None,
                   spec=NetworkSpec.from_json(network) if network is not None else None)

    @staticmethod
    def _spec_layers(path: Path, spec: NetworkSpec, arrays: Mapping[str, np.ndarray],
                     prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
        layers = []
        for (w_name, b_name), (rows, cols) in zip(spec.layers, spec.shapes, strict=True):
            try:
                w, b = arrays[prefix + w_name], arrays[prefix + b_name]
            except KeyError as err:
                raise DQNTrainingError(f"{str(path)!r}: the network spec names {err.args[0]!r}, "
                                       "which the file does not hold") from None
            if w.shape != (rows, cols) or b.shape != (rows,):
                raise DQNTrainingError(f"{str(path)!r}: layer {w_name} is {w.shape} with bias {b.shape}, "
                                       f"the network spec says ({rows}, {cols})")
            layers.append((w, b))
        return layers

    def q_values(self, observations: Any) -> np.ndarray:
        """Q values (B, n_actions) of observations (B, obs_dim) or (obs_dim,) -> (n_actions,)."""
        x = np.asarray(observations, np.float32)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.shape[1] != self.obs_dim:
            raise InvalidConfigError(f"DQNPolicy expects observations of {self.obs_dim} numbers, got {x.shape[1]}")
        h = (x - self._shift) / self._scale
        if self.spec is not None:  # the shared network: one row per (state, action)
            base, k = self._split
            n, a = h.shape[0], self.n_actions
            rows = np.concatenate([np.broadcast_to(h[:, None, :base], (n, a, base)),
                                   h[:, base:].reshape(n, a, k), np.broadcast_to(self._eye, (n, a, a))], axis=2)
            h = rows.reshape(n * a, base + k + a)
        last = len(self._layers) - 1
        for i, (w, b) in enumerate(self._layers):
            h = h @ w.T + b
            if i < last:
                h = np.maximum(h, 0.0)
        if self.spec is not None:
            h = h.reshape(-1, self.n_actions)
        return h[0] if single else h

    def act(self, observation: Any, rng: np.random.Generator) -> int:
        return int(np.argmax(self.q_values(observation)))

    def __repr__(self) -> str:
        kind = "" if self.spec is None else f", kind={self.spec.kind!r}, action_features={self.spec.action_features}"
        return (f"DQNPolicy(name={self._name!r}, obs_dim={self.obs_dim}, hidden={list(self.hidden_sizes)}, "
                f"n_actions={self.n_actions}{kind})")
