"""What a DQN policy or checkpoint file is, shared by the learner and the reader of its files.

The archive formats (``format`` in the manifest), the network shape the manifests record
(:class:`NetworkSpec`) and :class:`DQNTrainingError`. The learner (:mod:`domains.hooks.rl.dqn`,
which re-exports all of them) writes the files and :mod:`domains.hooks.rl.agent` reads them;
both import this module, so neither imports the other to learn the format.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from domains.hooks.errors import HookDomainError

__all__ = ["CHECKPOINT_FORMAT", "NETWORK_KINDS", "POLICY_FORMAT", "DQNTrainingError", "NetworkSpec"]

CHECKPOINT_FORMAT = "gam-dqn-checkpoint"
POLICY_FORMAT = "gam-dqn-policy"


class DQNTrainingError(HookDomainError, RuntimeError):
    """Training cannot start or resume (incompatible folder, non-deterministic environment)."""


NETWORK_KINDS = ("mlp", "per-action-mlp")
"""The Q networks a manifest may name (:attr:`NetworkSpec.kind`)."""


@dataclass(frozen=True)
class NetworkSpec:
    """The Q network's shape as the policy and checkpoint manifests record it (``network``):
    observation and action dimensions, hidden widths, activation, and the archive names of each
    layer's weight and bias (``mlp.0``, ``mlp.2``, ...: Linear, ReLU, Linear, ...) and of the
    observation scaling. A reader builds the network from it, not from the arrays' names.

    Two kinds. ``"mlp"``: (obs_dim,) -> (n_actions,) Q values. ``"per-action-mlp"``
    (``action_features`` k > 0): the observation is ``base_size`` numbers followed by n_actions
    blocks of k (action-major), and one MLP shared over the actions maps the row
    [scaled base, scaled block a, one_hot(a)] (``base_size + k + n_actions`` numbers) to
    Q(s, a); its manifest records ``base_size`` and ``action_features`` explicitly."""

    obs_dim: int
    n_actions: int
    hidden_sizes: tuple[int, ...]
    activation: str = "relu"
    kind: str = "mlp"
    action_features: int = 0

    def __post_init__(self) -> None:
        if self.kind not in NETWORK_KINDS:
            raise DQNTrainingError(f"network kind {self.kind!r} is not supported (expected one of "
                                   f"{', '.join(map(repr, NETWORK_KINDS))})")
        if self.activation != "relu":
            raise DQNTrainingError(f"network activation {self.activation!r} is not supported (expected 'relu')")
        if self.obs_dim < 1 or self.n_actions < 1 or any(h < 1 for h in self.hidden_sizes):
            raise DQNTrainingError(f"network spec with obs_dim {self.obs_dim}, n_actions {self.n_actions}, "
                                   f"hidden_sizes {list(self.hidden_sizes)}: every size must be >= 1")
        if self.kind == "mlp" and self.action_features != 0:
            raise DQNTrainingError(f"an 'mlp' network has no per-action features (action_features "
                                   f"{self.action_features}; use kind 'per-action-mlp')")
        if self.kind == "per-action-mlp":
            if self.action_features < 1:
                raise DQNTrainingError("a 'per-action-mlp' network needs action_features >= 1, "
                                       f"got {self.action_features}")
            if self.base_size < 0:
                raise DQNTrainingError(
                    f"observations of {self.obs_dim} numbers cannot end with {self.n_actions} per-action blocks "
                    f"of {self.action_features} ({self.n_actions * self.action_features} numbers)")

    @classmethod
    def for_observation(cls, obs_dim: int, n_actions: int, hidden_sizes: tuple[int, ...],
                        action_features: int = 0) -> NetworkSpec:
        """The spec of :class:`~domains.hooks.rl.dqn.DQNConfig`'s network on an environment:
        ``"mlp"`` when ``action_features`` is 0, else ``"per-action-mlp"``."""
        kind = "per-action-mlp" if action_features else "mlp"
        return cls(int(obs_dim), int(n_actions), tuple(int(h) for h in hidden_sizes), "relu", kind,
                   int(action_features))

    @property
    def base_size(self) -> int:
        """Numbers of the observation before the per-action blocks (all of it for an ``"mlp"``)."""
        return self.obs_dim - self.n_actions * self.action_features

    @property
    def input_size(self) -> int:
        """Width of the first layer's input: the observation, or one per-action row."""
        if self.kind == "mlp":
            return self.obs_dim
        return self.base_size + self.action_features + self.n_actions

    @property
    def output_size(self) -> int:
        """Width of the last layer's output: every action's Q value, or one (per row)."""
        return self.n_actions if self.kind == "mlp" else 1

    @property
    def layers(self) -> list[tuple[str, str]]:
        """(weight, bias) state-dict names of the Linear layers, input first."""
        return [(f"mlp.{2 * k}.weight", f"mlp.{2 * k}.bias") for k in range(len(self.hidden_sizes) + 1)]

    @property
    def shapes(self) -> list[tuple[int, int]]:
        """(out, in) of each Linear layer, input first."""
        widths = [self.input_size, *self.hidden_sizes, self.output_size]
        return [(widths[k + 1], widths[k]) for k in range(len(widths) - 1)]

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "obs_dim": self.obs_dim, "n_actions": self.n_actions,
                               "hidden_sizes": list(self.hidden_sizes), "activation": self.activation}
        if self.kind == "per-action-mlp":
            out.update({"base_size": self.base_size, "action_features": self.action_features,
                        "row": ["scaled base", "scaled block of the action", "one-hot action"]})
        return {**out, "layers": [list(names) for names in self.layers], "scaling": ["shift", "scale"]}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> NetworkSpec:
        """The spec of a manifest's ``network`` entry; an unknown kind or activation, or a
        per-action entry whose recorded sizes do not add up, raises :class:`DQNTrainingError`."""
        try:
            kind, activation = str(data.get("kind", "mlp")), str(data.get("activation", "relu"))
            if kind not in NETWORK_KINDS or activation != "relu":
                raise DQNTrainingError(f"network kind {kind!r} with activation {activation!r} is not supported "
                                       f"(expected one of {', '.join(map(repr, NETWORK_KINDS))} with 'relu')")
            k = int(data["action_features"]) if kind == "per-action-mlp" else 0
            spec = cls(int(data["obs_dim"]), int(data["n_actions"]), tuple(int(h) for h in data["hidden_sizes"]),
                       activation, kind, k)
            if kind == "per-action-mlp" and int(data["base_size"]) != spec.base_size:
                raise DQNTrainingError(f"the per-action network spec says base_size {data['base_size']}, but "
                                       f"obs_dim {spec.obs_dim} - {spec.n_actions} x {k} is {spec.base_size}")
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise DQNTrainingError(f"the network spec {dict(data) if isinstance(data, Mapping) else data!r} "
                                   f"is unreadable: {err}") from err
        return spec
