"""ConvAffordancePredictor: the MAP with a small CNN encoder of an image part of the input.

Many affordance inputs are a vector (an action's pose, a state summary) plus an image around
the action (a height map, a depth patch, an occupancy grid). Flattening the image into an MLP
ignores that neighbouring pixels are neighbours. This sibling of
:class:`~affordance.mlp.MLPAffordancePredictor` splits each input row ``x`` (n, d) into

    x = [v (d - C H W), image (C H W: channel after channel, each row-major)]

and computes, trained end to end with the heads (the same losses, training loop, early stopping
and persistence as the MLP):

    e = flatten(pool(relu(conv_L( ... pool(relu(conv_1(BN2d(image)))) ...))))   # the encoder
    z = heads(MLP([BN1d(v), e]))                                                  # (m,)

each conv ``kernel_size`` x ``kernel_size`` with ``channels[l]`` outputs, padding keeping the
size, and 2 x 2 max pooling after each (while the map is at least 2 x 2). ``image_shape`` is
(H, W) for one channel or (C, H, W) for C channels of the same size (e.g. maps of one place at
several scales). Domain-free: any vector + image input works; the hook domain's MAP input is the
12-d grasp pose and its grasp-aligned height maps, a 16 x 16 local map and a 16 x 16 context
(docs/reference.md, *MAP*).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from affordance._persist import json_list
from affordance.errors import InvalidInputError, ShapeError
from affordance.measurements import Measurement
from affordance.mlp import MLPAffordancePredictor

__all__ = ["CONV_PREDICTOR_FORMAT", "ConvAffordancePredictor", "ConvMAPNetwork"]

CONV_PREDICTOR_FORMAT = "gam.conv_affordance_predictor"


def _chw(shape: Sequence[int]) -> tuple[int, int, int]:
    """(C, H, W) of an image shape given as (H, W) (one channel) or (C, H, W)."""
    dims = tuple(int(x) for x in shape)
    return (1, *dims) if len(dims) == 2 else (dims[0], dims[1], dims[2])


class ConvMAPNetwork(nn.Module):
    """[BN1d(vector), CNN(BN2d(image))] -> [Linear -> ReLU] * len(hidden) -> Linear(m)."""

    def __init__(self, n_vector: int, image_shape: Sequence[int], channels: Sequence[int], kernel_size: int,
                 hidden_sizes: Sequence[int], n_outputs: int) -> None:
        super().__init__()
        self.n_vector = int(n_vector)
        self.image_shape = _chw(image_shape)
        self.vector_norm = nn.BatchNorm1d(self.n_vector) if self.n_vector else None
        self.image_norm = nn.BatchNorm2d(self.image_shape[0])
        layers: list[nn.Module] = []
        c_in, h, w = self.image_shape
        for c in channels:
            layers += [nn.Conv2d(c_in, int(c), int(kernel_size), padding=int(kernel_size) // 2), nn.ReLU()]
            if h >= 2 and w >= 2:
                layers.append(nn.MaxPool2d(2))
                h, w = h // 2, w // 2
            c_in = int(c)
        self.encoder = nn.Sequential(*layers)
        width = self.n_vector + c_in * h * w
        trunk: list[nn.Module] = []
        for hs in hidden_sizes:
            trunk += [nn.Linear(width, int(hs)), nn.ReLU()]
            width = int(hs)
        self.trunk = nn.Sequential(*trunk)
        self.heads = nn.Linear(width, n_outputs)

    def reset_parameters(self, generator: torch.Generator) -> None:
        """U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for every conv and linear weight and bias, from
        ``generator`` (PyTorch's default bound), and fresh BatchNorm statistics."""
        for module in [*self.encoder, *self.trunk, self.heads]:
            if isinstance(module, nn.Linear | nn.Conv2d):
                fan_in = module.weight[0].numel()
                bound = 1.0 / math.sqrt(fan_in)
                with torch.no_grad():
                    module.weight.uniform_(-bound, bound, generator=generator)
                    assert module.bias is not None
                    module.bias.uniform_(-bound, bound, generator=generator)
        self.image_norm.reset_parameters()
        if self.vector_norm is not None:
            self.vector_norm.reset_parameters()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        image = x[:, self.n_vector:].reshape(-1, *self.image_shape)
        parts = [self.encoder(self.image_norm(image)).flatten(1)]
        if self.vector_norm is not None:
            parts.insert(0, self.vector_norm(x[:, :self.n_vector]))
        return self.heads(self.trunk(torch.cat(parts, dim=1)))


class ConvAffordancePredictor(MLPAffordancePredictor):
    """The MAP with a CNN encoder of the last ``C * H * W`` input columns (module docstring).

    Args (beyond :class:`~affordance.mlp.MLPAffordancePredictor`'s, which all apply):
        image_shape: (H, W) or (C, H, W) of the image part, the last C * H * W columns of X
            (channel after channel, each row-major).
        channels: output channels of each conv layer (each followed by ReLU and 2 x 2 pooling).
        kernel_size: odd conv kernel size.

    The hidden sizes default smaller than the MLP's (the encoder does the early work). With only
    ``max_steps`` given, evaluations come every 100 steps unless ``eval_every`` says otherwise
    (its earlier default; the MLP's is 200).
    """

    _FORMAT = CONV_PREDICTOR_FORMAT
    _STEP_MODE_EVAL_EVERY = 100  # its earlier default eval_every, kept for fits given only max_steps

    def __init__(
        self,
        measurements: Sequence[Measurement],
        image_shape: Sequence[int] = (16, 16),
        channels: Sequence[int] = (16, 32),
        kernel_size: int = 3,
        hidden_sizes: Sequence[int] = (128, 128),
        learning_rate: float = 1e-3,
        batch_size: int = 256,
        max_steps: int | None = None,
        max_epochs: int | None = None,
        weight_decay: float = 0.0,
        validation_fraction: float = 0.1,
        early_stopping: bool = True,
        patience: int = 10,
        eval_every: int | None = None,
        value_loss_beta: float = 1.0,
        standardize_values: bool = True,
        n_threads: int | None = None,
        random_state: int | None = None,
        device: str = "cpu",
        verbose: bool = False,
    ) -> None:
        super().__init__(measurements, hidden_sizes=hidden_sizes, learning_rate=learning_rate,
                         batch_size=batch_size, max_steps=max_steps, max_epochs=max_epochs,
                         weight_decay=weight_decay,
                         validation_fraction=validation_fraction, early_stopping=early_stopping,
                         patience=patience, eval_every=eval_every, value_loss_beta=value_loss_beta,
                         standardize_values=standardize_values, n_threads=n_threads,
                         random_state=random_state, device=device, verbose=verbose)
        self.image_shape = image_shape
        self.channels = channels
        self.kernel_size = kernel_size

    def _validate_params(self) -> tuple[Measurement, ...]:
        ms = super()._validate_params()

        def ints(v: Any) -> bool:
            return all(not isinstance(x, bool) and isinstance(x, int | np.integer) and x >= 1 for x in v)

        shape = self.image_shape
        if not isinstance(shape, Sequence) or isinstance(shape, str) or len(shape) not in (2, 3) or not ints(shape):
            raise InvalidInputError(f"image_shape must be two or three positive ints, (H, W) or (C, H, W), "
                                    f"got {shape!r}")
        if not isinstance(self.channels, Sequence) or not self.channels or not ints(self.channels):
            raise InvalidInputError(f"channels must be a non-empty sequence of positive ints, got {self.channels!r}")
        k = self.kernel_size
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1 or k % 2 == 0:
            raise InvalidInputError(f"kernel_size must be an odd positive int, got {k!r}")
        return ms

    def _network(self, n_features: int, n_outputs: int) -> Any:
        c, h, w = _chw(self.image_shape)
        if n_features < c * h * w:
            raise ShapeError(f"X has {n_features} columns, fewer than the image's {c} x {h} x {w} = {c * h * w} "
                             "(the image must be the last C * H * W columns)")
        return ConvMAPNetwork(n_features - c * h * w, (c, h, w), [int(k) for k in self.channels],
                              int(self.kernel_size), [int(x) for x in self.hidden_sizes], n_outputs)

    def _cpu_forward(self, Xa: np.ndarray) -> np.ndarray:
        return self._torch_forward(Xa, len(self.measurements))

    def _params_json(self) -> dict[str, Any]:
        params = super()._params_json()
        params["image_shape"] = [int(x) for x in self.image_shape]
        params["channels"] = [int(x) for x in self.channels]
        return params

    @classmethod
    def _from_params_json(cls, params: Any) -> ConvAffordancePredictor:
        p = dict(params) if isinstance(params, dict) else params
        if isinstance(p, dict):
            for name in ("image_shape", "channels"):
                if name in p:
                    p[name] = tuple(json_list(p[name], name))
        est = super()._from_params_json(p)
        assert isinstance(est, ConvAffordancePredictor)
        return est
