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

__all__ = ["CHECKPOINT_FORMAT", "POLICY_FORMAT", "DQNTrainingError", "NetworkSpec"]

CHECKPOINT_FORMAT = "gam-dqn-checkpoint"
POLICY_FORMAT = "gam-dqn-policy"


class DQNTrainingError(HookDomainError, RuntimeError):
    """Training cannot start or resume (incompatible folder, non-deterministic environment)."""


@dataclass(frozen=True)
class NetworkSpec:
    """The Q network's shape as the policy and checkpoint manifests record it (``network``):
    observation and action dimensions, hidden widths, activation, and the archive names of each
    layer's weight and bias (``mlp.0``, ``mlp.2``, ...: Linear, ReLU, Linear, ...) and of the
    observation scaling. A reader builds the network from it, not from the arrays' names."""

    obs_dim: int
    n_actions: int
    hidden_sizes: tuple[int, ...]
    activation: str = "relu"

    @property
    def layers(self) -> list[tuple[str, str]]:
        """(weight, bias) state-dict names of the Linear layers, input first."""
        return [(f"mlp.{2 * k}.weight", f"mlp.{2 * k}.bias") for k in range(len(self.hidden_sizes) + 1)]

    @property
    def shapes(self) -> list[tuple[int, int]]:
        """(out, in) of each Linear layer, input first."""
        widths = [self.obs_dim, *self.hidden_sizes, self.n_actions]
        return [(widths[k + 1], widths[k]) for k in range(len(widths) - 1)]

    def to_json(self) -> dict[str, Any]:
        return {"kind": "mlp", "obs_dim": self.obs_dim, "n_actions": self.n_actions,
                "hidden_sizes": list(self.hidden_sizes), "activation": self.activation,
                "layers": [list(names) for names in self.layers], "scaling": ["shift", "scale"]}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> NetworkSpec:
        """The spec of a manifest's ``network`` entry; an unknown kind or activation raises
        :class:`DQNTrainingError`."""
        try:
            kind, activation = data.get("kind", "mlp"), str(data.get("activation", "relu"))
            spec = cls(int(data["obs_dim"]), int(data["n_actions"]), tuple(int(h) for h in data["hidden_sizes"]),
                       activation)
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise DQNTrainingError(f"the network spec {dict(data) if isinstance(data, Mapping) else data!r} "
                                   f"is unreadable: {err}") from err
        if kind != "mlp" or activation != "relu":
            raise DQNTrainingError(f"network kind {kind!r} with activation {activation!r} is not supported "
                                   "(expected an 'mlp' with 'relu')")
        return spec
