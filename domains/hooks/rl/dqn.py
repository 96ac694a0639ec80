"""Double DQN (van Hasselt, Guez & Silver 2016) for any gymnasium env with a ``Discrete`` action
space and a ``Box`` observation; the paper's manipulation policy (docs/reference.md, RL).

Read top to bottom: the configuration and its presets, the Q network, the schedule, the target,
the n-step returns, the learner (:class:`DoubleDQN`) and its callbacks, and :func:`train_dqn`, the
function form every caller uses.

**The target.** For a stored transition (s, a, R, s', terminated, m), with online parameters
theta and target parameters theta^-,

    a*  = argmax_a' Q(s', a'; theta)                       (the online network chooses)
    y   = clip(R + gamma^m (1 - terminated) Q(s', a*; theta^-), [y_lo, y_hi])   (the target values)
    L   = Huber(Q(s, a; theta) - y)                        (delta = 1)

With ``n_step = 1`` (the default) R is the step's reward and m = 1: the one-step target. With
``n_step = n`` a transition spans n steps, R = r_t + gamma r_{t+1} + ... + gamma^(n-1)
r_{t+n-1} and s' is the state after them; near the end of an episode the return is cut at the
end (m < n steps) and a termination there does not bootstrap, a time-limit truncation
bootstraps from the final observation with gamma^m. The clip of the target to [-50, 50] is the
paper's. (The authors' code used the min of two networks instead, and never decayed epsilon:
docs/reference.md, "defects of the authors' code".)

**The network.** ``action_features = 0`` (the default): an MLP from the observation to the
n_actions Q values. ``action_features = k > 0``: the observation ends with n_actions blocks of
k numbers, one per action (action-major, e.g. the ``egocentric-sweep`` observation's sweep
features), and one MLP shared over the actions gives Q(s, a) = MLP([scaled base, scaled block
a, one_hot(a)]) (:func:`make_per_action_q_network`): what the network learns about a block's
meaning it learns from every action's transitions. Its updates evaluate the rows they need: the
taken action's for the trained value, every action's of s' for the online network's choice,
and the chosen action's for the target network's value.

**The loop.** ``n_envs`` copies of the environment step together (gymnasium's
``SyncVectorEnv`` for one, ``AsyncVectorEnv`` worker processes for more, both in the
same-step autoreset mode); every transition counts as one environment step t. Per round: the
actions are chosen, then the gradient updates of those n steps run (with worker processes
they run while the workers step: the learner overlaps the environments), then the n new
transitions are stored; so an update sees the transitions stored before its round. Action selection
is epsilon-greedy with epsilon falling linearly from ``epsilon_start`` to ``epsilon_end`` over
``epsilon_decay_steps``; before ``learning_starts`` actions are uniform. With ``explore_hold``
p > 0, exploration is temporally extended (after Dabney, Ostrovski & Barreto 2021, "Temporally-
extended epsilon-greedy exploration", whose durations are drawn; here the duration is the rest
of the episode): an exploratory action taken while no action is held is, with probability p,
held, i.e. repeated at every later step of that episode whatever the greedy action is, so a
short episode explores whole constant sequences (the hook task's 3-action episodes: the 12
repeated CM actions). The default 0 is plain epsilon-greedy, and draws nothing more. Once
``learning_starts`` transitions are stored, environment step t runs ``floor(t u) - floor((t - 1) u)`` gradient
updates with u = ``updates_per_step / train_frequency`` (exact fractions; the default one per
step). Every ``target_update_interval`` updates the target network moves to
``tau theta + (1 - tau) theta^-`` (``tau = 1``, the default: a hard copy). Every
``eval_interval`` steps, ``eval_episodes`` greedy episodes run on a separate evaluation
environment, from the same reset seeds every time, and a row goes into ``curve.csv``; when the
run ends between two of them, one more evaluation of the final network closes the curve (so a
short run has a curve too); it reads no training generator, and the checkpoint does not hold
its row, so a continued run's curve is the longer run's.

**Reproducibility.** Every random choice comes from ``config.seed``: the network initialisation
(a ``torch.Generator``), exploration and minibatch indices (one ``numpy`` Generator), and episode
k of environment copy i, which is reset with ``SeedSequence([seed, 3, i, k])``. Two runs with the
same configuration are bitwise identical (one torch thread by default).

**Checkpoints and resume.** Every ``checkpoint_interval`` steps (and at the end)
``checkpoint.npz`` is written atomically in the core's checksummed, pickle-free archive:
networks, Adam state, the replay buffer, the generator state, the learning curve so far, all
the state its next rows read (the losses since the last evaluation, the recent training
returns, the update, episode and per-copy return counters, each copy's held exploratory
action, the n-step transitions not yet stored), and per environment copy the index of the
running episode and the actions taken in it. A resumed run rebuilds the environments and *replays* each running episode (reset with its
seed, then its actions), checks that the observation equals the recorded one, and continues: a
run killed and resumed ends bitwise equal to an uninterrupted one (networks, optimiser, replay,
and ``curve.csv`` byte for byte). Asking an existing folder for more steps continues it (the
schedule does not depend on the total), which equals a longer run from the start. The policy
and the checkpoint record the network's shape (:class:`NetworkSpec`) in their manifests.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from pydantic import Field, model_validator

from affordance.archive import read_archive, write_archive
from affordance.errors import DatasetError
from domains.hooks.config import FrozenConfig
from domains.hooks.errors import HookDomainError, InvalidConfigError
from domains.hooks.rl.dqn_files import (
    CHECKPOINT_FORMAT,
    POLICY_FORMAT,
    DQNTrainingError,
    NetworkSpec,
)
from domains.hooks.rl.replay import Batch, ReplayBuffer

__all__ = [
    "CHECKPOINT_FORMAT",
    "PAPER_HYPERPARAMETERS",
    "POLICY_FORMAT",
    "PRESETS",
    "Callback",
    "DQNConfig",
    "DQNTrainingError",
    "DoubleDQN",
    "EpisodeSeeding",
    "NStepBuffer",
    "NetworkSpec",
    "ObservationScaling",
    "TrainProgress",
    "TrainResult",
    "double_q_targets",
    "linear_schedule",
    "make_per_action_q_network",
    "make_q_network",
    "soft_update",
    "train_dqn",
]

_VERSION = 1
_SEED_INIT, _SEED_RNG, _SEED_EPISODE = 1, 2, 3


class DQNConfig(FrozenConfig):
    """Double-DQN hyperparameters; the defaults are the paper's (docs/reference.md, RL), and
    the options added for short sparse-reward episodes (``n_step``, ``updates_per_step``,
    ``tau``) default to the paper's behaviour. Named sets: :meth:`from_preset`."""

    total_steps: int = Field(2_000_000, ge=1, description="environment steps (the paper: 2e6)")
    buffer_size: int = Field(1_000_000, ge=1, description="replay capacity (transitions)")
    learning_starts: int = Field(2_000, ge=0, description="uniform random warm-up steps")
    learning_rate: float = Field(1e-4, gt=0.0, description="Adam step size")
    batch_size: int = Field(128, ge=1)
    gamma: float = Field(0.99, ge=0.0, le=1.0)
    target_clip: tuple[float, float] | None = Field((-50.0, 50.0), description="clip of the TD target")
    target_update_interval: int = Field(1_000, ge=1, description="gradient updates between target updates")
    epsilon_start: float = Field(1.0, ge=0.0, le=1.0)
    epsilon_end: float = Field(0.05, ge=0.0, le=1.0)
    epsilon_decay_steps: int = Field(50_000, ge=1)
    train_frequency: int = Field(1, ge=1, description="environment steps per gradient update")
    hidden_sizes: tuple[int, ...] = Field((256, 256, 256), description="Q network ReLU layers")
    huber_delta: float = Field(1.0, gt=0.0)
    eval_interval: int = Field(10_000, ge=1, description="steps between greedy evaluations")
    eval_episodes: int = Field(30, ge=1)
    eval_seed: int = Field(0, ge=0, description="reset seeds of the evaluation episodes (fixed)")
    checkpoint_interval: int = Field(10_000, ge=1)
    n_envs: int = Field(1, ge=1, description="environment copies (worker processes when > 1)")
    seed: int = Field(0, ge=0)
    torch_threads: int = Field(1, ge=1)
    n_step: int = Field(1, ge=1, description="steps per return before bootstrapping (cut at the episode's end)")
    updates_per_step: float = Field(1.0, gt=0.0, le=64.0,
                                    description="gradient updates per train_frequency environment steps "
                                                "(0.25: one every 4 steps; 2: two per step)")
    tau: float = Field(1.0, gt=0.0, le=1.0,
                       description="target update theta- <- tau theta + (1 - tau) theta- every "
                                   "target_update_interval updates (1: a hard copy)")
    explore_hold: float = Field(0.0, ge=0.0, le=1.0,
                                description="probability that an exploratory action, taken while none is held, is "
                                            "repeated for the rest of its episode (0: plain epsilon-greedy)")
    action_features: int = Field(0, ge=0,
                                 description="0: the Q network is an MLP obs -> n_actions; k > 0: the observation "
                                             "ends with n_actions blocks of k numbers (action-major) and one MLP "
                                             "shared over the actions maps [base, block a, one_hot(a)] -> Q(s, a)")

    @model_validator(mode="after")
    def _check(self) -> DQNConfig:
        if self.target_clip is not None and not self.target_clip[0] < self.target_clip[1]:
            raise ValueError(f"target_clip must be (low, high) with low < high, got {self.target_clip}")
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ValueError(f"hidden_sizes must be positive ints, got {list(self.hidden_sizes)}")
        return self

    def without_total(self) -> dict[str, Any]:
        """Everything but ``total_steps``: what must match to continue a run."""
        return self.model_dump(mode="json", exclude={"total_steps"})

    @property
    def update_ratio(self) -> Fraction:
        """Gradient updates per environment step, ``updates_per_step / train_frequency``, as an
        exact fraction (``updates_per_step`` to the nearest fraction with a denominator <= 1000)."""
        return Fraction(self.updates_per_step).limit_denominator(1000) / self.train_frequency

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> DQNConfig:
        """The configuration of preset ``name`` (:data:`PRESETS`), ``overrides`` applied on top."""
        if name not in PRESETS:
            raise InvalidConfigError(f"unknown DQN preset {name!r}; expected one of {', '.join(sorted(PRESETS))}")
        return cls(**{**PRESETS[name], **overrides})


PAPER_HYPERPARAMETERS: dict[str, Any] = {
    "hidden_sizes": (256, 256, 256), "learning_rate": 1e-4, "batch_size": 128, "gamma": 0.99,
    "buffer_size": 1_000_000, "learning_starts": 2_000, "target_update_interval": 1_000, "tau": 1.0,
    "epsilon_start": 1.0, "epsilon_end": 0.05, "epsilon_decay_steps": 50_000, "target_clip": (-50.0, 50.0),
    "n_step": 1, "updates_per_step": 1.0, "train_frequency": 1, "huber_delta": 1.0,
}
"""The paper's double-DQN hyperparameters (docs/reference.md, RL: 3 x 256 ReLU, Adam 1e-4, batch
128, discount 0.99, replay 1e6, 2e3 warm-up steps, a hard target copy every 1e3, epsilon 1.0 ->
0.05 over 5e4 steps, targets clipped to [-50, 50], one update per step, one-step targets)."""

PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper": PAPER_HYPERPARAMETERS,
}
"""Named sets of :class:`DQNConfig` fields: ``default`` is the class's defaults (today the
paper's; a measured study is to choose them, docs/hooks.md), ``paper`` pins the paper's values
whatever the defaults become."""


def linear_schedule(start: float, end: float, duration: int, t: int) -> float:
    """``start + (end - start) * min(t / duration, 1)``: epsilon at environment step t."""
    return start + (end - start) * min(max(t, 0) / duration, 1.0)
# -- the Q network ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObservationScaling:
    """Affine observation normalisation inside the network: ``(obs - shift) / scale``."""

    shift: np.ndarray  # (d,)
    scale: np.ndarray  # (d,) > 0

    @classmethod
    def identity(cls, dim: int) -> ObservationScaling:
        return cls(np.zeros(dim, np.float32), np.ones(dim, np.float32))

    @classmethod
    def from_box(cls, space: gymnasium.spaces.Box, limit: float = 1e3) -> ObservationScaling:
        """Map finite bounds to [-1, 1]; dimensions with bounds beyond ``limit`` pass through."""
        lo, hi = (np.asarray(b, np.float64).ravel() for b in (space.low, space.high))
        ok = np.isfinite(lo) & np.isfinite(hi) & (hi - lo < 2 * limit) & (hi > lo)
        shift = np.zeros_like(lo)
        scale = np.ones_like(lo)
        shift[ok] = (lo[ok] + hi[ok]) / 2.0
        scale[ok] = (hi[ok] - lo[ok]) / 2.0
        return cls(shift.astype(np.float32), scale.astype(np.float32))

    @classmethod
    def from_samples(cls, obs: np.ndarray, floor: float = 1e-3,
                     unscaled: Sequence[int] = ()) -> ObservationScaling:
        """Mean and standard deviation of sample observations (n, d), std floored at ``floor``;
        the columns ``unscaled`` (constant in the samples though not in use, e.g. a step counter
        sampled at episode starts) pass as they are: shift 0, scale 1."""
        obs = np.asarray(obs, np.float64)
        shift = obs.mean(axis=0).astype(np.float32)
        scale = np.maximum(obs.std(axis=0), floor).astype(np.float32)
        if len(unscaled):
            shift[list(unscaled)], scale[list(unscaled)] = 0.0, 1.0
        return cls(shift, scale)


def make_q_network(obs_dim: int, n_actions: int, hidden_sizes: Sequence[int], scaling: ObservationScaling,
                   action_features: int = 0) -> Any:
    """``torch.nn.Module``: (B, obs_dim) -> (B, n_actions) Q values, ReLU MLP, scaling as buffers.

    ``action_features`` k > 0: the network shared over the actions
    (:func:`make_per_action_q_network`)."""
    import torch
    from torch import nn

    if action_features:
        return make_per_action_q_network(obs_dim, n_actions, hidden_sizes, scaling, action_features)

    class QNetwork(nn.Module):
        shift: torch.Tensor  # buffers (register_buffer)
        scale: torch.Tensor

        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("shift", torch.as_tensor(scaling.shift, dtype=torch.float32))
            self.register_buffer("scale", torch.as_tensor(scaling.scale, dtype=torch.float32))
            layers: list[nn.Module] = []
            width = obs_dim
            for h in hidden_sizes:
                layers += [nn.Linear(width, h), nn.ReLU()]
                width = h
            layers.append(nn.Linear(width, n_actions))
            self.mlp = nn.Sequential(*layers)

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return self.mlp((obs - self.shift) / self.scale)

    return QNetwork()


def make_per_action_q_network(obs_dim: int, n_actions: int, hidden_sizes: Sequence[int],
                              scaling: ObservationScaling, action_features: int) -> Any:
    """``torch.nn.Module``: (B, obs_dim) -> (B, n_actions) Q values of one ReLU MLP shared over
    the actions, ``Q(s, a) = MLP([scaled base, scaled block a, one_hot(a)])`` with one output
    (:class:`NetworkSpec` kind ``"per-action-mlp"``): the observation is ``base`` numbers
    followed by ``n_actions`` blocks of ``action_features`` (action-major). The B x n_actions
    rows go through the layers as one batch; the first layer is applied in its three parts
    (the base's product once per state, the block's and the one-hot's per row), which is the
    same linear map as on the concatenated rows. ``q_taken(obs, actions)`` computes the rows of
    the given actions alone (what a gradient update trains)."""
    import torch
    from torch import nn

    spec = NetworkSpec.for_observation(obs_dim, n_actions, tuple(hidden_sizes), action_features)

    class PerActionQNetwork(nn.Module):
        shift: torch.Tensor  # buffers (register_buffer)
        scale: torch.Tensor

        def __init__(self) -> None:
            super().__init__()
            self.spec = spec
            self.register_buffer("shift", torch.as_tensor(scaling.shift, dtype=torch.float32))
            self.register_buffer("scale", torch.as_tensor(scaling.scale, dtype=torch.float32))
            layers: list[nn.Module] = []
            width = spec.input_size
            for h in hidden_sizes:
                layers += [nn.Linear(width, h), nn.ReLU()]
                width = h
            layers.append(nn.Linear(width, 1))
            self.mlp = nn.Sequential(*layers)

        def _layers(self) -> list[tuple[Any, Any]]:
            return [(m.weight, m.bias) for m in self.mlp if isinstance(m, nn.Linear)]

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return _per_action_forward(spec, self._layers(), (obs - self.shift) / self.scale, inplace=False)

        def q_taken(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            """(B,) Q(s_i, a_i) of observations (B, obs_dim) and actions (B,)."""
            return _per_action_forward(spec, self._layers(), (obs - self.shift) / self.scale, inplace=False,
                                       actions=actions)

    return PerActionQNetwork()


def _per_action_forward(spec: NetworkSpec, layers: Sequence[tuple[Any, Any]], x: Any, inplace: bool,
                        actions: Any = None) -> Any:
    """The shared network on scaled observations ``x`` (B, obs_dim): (B, n_actions) Q values,
    or (B,) those of ``actions`` (B,) when given. The first layer's weight is split into its
    base, block and one-hot columns; ``inplace`` as in :func:`_mlp_forward`."""
    import torch
    from torch.nn import functional

    b, k, n_a = spec.base_size, spec.action_features, spec.n_actions
    rows = x.shape[0]
    w, bias = layers[0]
    h_base = functional.linear(x[:, :b], w[:, :b], bias)  # (B, H): once per state
    blocks = x[:, b:].reshape(rows, n_a, k)
    w_block, w_action = w[:, b:b + k], w[:, b + k:]
    if actions is None:
        h = functional.linear(blocks, w_block) + h_base[:, None, :] + w_action.t()[None]  # (B, A, H)
        h = h.reshape(rows * n_a, -1)
    else:
        idx = actions.reshape(-1)
        picked = blocks[torch.arange(rows), idx]  # (B, k)
        h = functional.linear(picked, w_block) + h_base + w_action.t()[idx]
    if len(layers) > 1:
        h = _mlp_forward(layers[1:], torch.relu_(h) if inplace else torch.relu(h), inplace)
    return h.reshape(rows, n_a) if actions is None else h.reshape(rows)


def _init_network(net: Any, generator: Any) -> None:
    """Kaiming-uniform weights like ``nn.Linear``'s default, drawn from ``generator``."""
    import torch
    from torch import nn

    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.Linear):
                bound = 1.0 / math.sqrt(m.in_features)
                m.weight.uniform_(-bound, bound, generator=generator)
                m.bias.uniform_(-bound, bound, generator=generator)


# -- the target ---------------------------------------------------------------------------------
def double_q_targets(rewards: Any, terminated: Any, next_q_online: Any, next_q_target: Any,
                     gamma: Any, clip: tuple[float, float] | None) -> Any:
    """The double-Q target (module docstring): (B,) from (B,), (B,), (B, A), (B, A) tensors;
    ``gamma`` is the discount (a float) or each row's gamma^m (a (B,) tensor, n-step returns)."""
    best = next_q_online.argmax(dim=1, keepdim=True)  # (B, 1): the online network chooses
    value = next_q_target.gather(1, best).squeeze(1)  # (B,): the target network values
    return _bootstrapped(rewards, terminated, value, gamma, clip)


def _bootstrapped(rewards: Any, terminated: Any, value: Any, gamma: Any, clip: tuple[float, float] | None) -> Any:
    """``clip(R + gamma (1 - terminated) value)``: the target from the target network's value of
    the chosen next action (:func:`double_q_targets`; the shared network computes that value's
    row alone)."""
    import torch

    y = rewards + gamma * (1.0 - terminated) * value
    if clip is not None:
        y = torch.clamp(y, clip[0], clip[1])
    return y




def soft_update(target: Any, online: Any, tau: float) -> None:
    """``theta^- <- tau theta + (1 - tau) theta^-`` for every parameter (in place; ``tau = 1``:
    a copy). Buffers (the observation scaling) are the same in both networks and stay."""
    import torch

    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters(), strict=True):
            t.mul_(1.0 - tau).add_(o, alpha=tau)


# -- n-step returns -----------------------------------------------------------------------------
@dataclass
class NStepBuffer:
    """The last steps of each environment copy's running episode that do not yet make an
    n-step transition (module docstring): ``push`` returns the transitions complete after a
    step, ``(obs, action, R, next_obs, terminated, m)`` with ``R`` the discounted reward sum
    of its m <= n steps; an episode's end flushes every pending step."""

    n: int
    gamma: float
    pending: dict[int, list[tuple[np.ndarray, int, float]]] = field(default_factory=dict)

    def push(self, env: int, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray,
             terminated: bool, done: bool) -> list[tuple[np.ndarray, int, float, np.ndarray, bool, int]]:
        steps = self.pending.setdefault(env, [])
        steps.append((obs, int(action), float(reward)))
        out = []
        if done:
            for j in range(len(steps)):
                out.append(self._transition(steps[j:], next_obs, terminated))
            steps.clear()
        elif len(steps) == self.n:
            out.append(self._transition(steps, next_obs, False))
            steps.pop(0)
        return out

    def _transition(self, steps: Sequence[tuple[np.ndarray, int, float]], next_obs: np.ndarray,
                    terminated: bool) -> tuple[np.ndarray, int, float, np.ndarray, bool, int]:
        ret, discount = 0.0, 1.0
        for _, _, r in steps:
            ret += discount * r
            discount *= self.gamma
        return steps[0][0], steps[0][1], ret, next_obs, terminated, len(steps)

    def state_arrays(self, obs_dim: int) -> dict[str, np.ndarray]:
        rows = [(e, o, a, r) for e in sorted(self.pending) for o, a, r in self.pending[e]]
        return {"env": np.array([e for e, *_ in rows], np.int64),
                "obs": np.array([o for _, o, _, _ in rows], np.float32).reshape(len(rows), obs_dim),
                "actions": np.array([a for *_, a, _ in rows], np.int64),
                "rewards": np.array([r for *_, r in rows], np.float64)}

    def load_state_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        self.pending = {}
        for e, o, a, r in zip(arrays["env"], arrays["obs"], arrays["actions"], arrays["rewards"], strict=True):
            self.pending.setdefault(int(e), []).append((np.array(o, np.float32), int(a), float(r)))
# -- environments -------------------------------------------------------------------------------
def episode_seed(seed: int, env_index: int, episode: int) -> int:
    """Reset seed of episode ``episode`` of environment copy ``env_index``."""
    return int(np.random.SeedSequence([seed, _SEED_EPISODE, env_index, episode]).generate_state(1)[0])


class EpisodeSeeding(gymnasium.Wrapper):
    """Resets episode k with :func:`episode_seed` (seed, index, k) and records the actions of the
    running episode, so the episode can be replayed exactly (:meth:`replay`) after a restart."""

    def __init__(self, env: gymnasium.Env, seed: int, index: int) -> None:
        super().__init__(env)
        self._seed, self._index = int(seed), int(index)
        self.episode = -1
        self.actions: list[int] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self.episode += 1
        self.actions = []
        return self.env.reset(seed=episode_seed(self._seed, self._index, self.episode), options=options)

    def step(self, action: Any) -> Any:
        self.actions.append(int(action))
        return self.env.step(action)

    def position(self) -> tuple[int, list[int]]:
        return self.episode, list(self.actions)

    def replay(self, positions: Mapping[int, tuple[int, Sequence[int]]]) -> np.ndarray:
        """Re-enter the running episode recorded for this copy: reset episode k, redo its actions."""
        episode, actions = positions[self._index]
        self.episode = int(episode) - 1
        obs, _ = self.reset()
        for a in actions:
            obs, _, terminated, truncated, _ = self.step(int(a))
            if terminated or truncated:
                raise DQNTrainingError(
                    f"replaying episode {episode} of environment {self._index} ended early: the "
                    "environment is not deterministic given its reset seed; cannot resume exactly")
        return np.asarray(obs)


EnvFactory = Callable[[], gymnasium.Env]


def _seeded(factory: EnvFactory, seed: int, index: int) -> gymnasium.Env:
    return EpisodeSeeding(factory(), seed, index)


def _make_vector(factory: EnvFactory, config: DQNConfig) -> Any:
    import functools

    from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

    fns = [functools.partial(_seeded, factory, config.seed, i) for i in range(config.n_envs)]
    if config.n_envs == 1:
        return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP, context="spawn")


def _check_spaces(env: Any) -> tuple[int, int]:
    obs_space, act_space = env.single_observation_space, env.single_action_space
    if not isinstance(act_space, gymnasium.spaces.Discrete):
        raise InvalidConfigError(f"double DQN needs a Discrete action space, got {act_space}")
    if not isinstance(obs_space, gymnasium.spaces.Box) or len(obs_space.shape) != 1:
        raise InvalidConfigError(f"double DQN needs a flat Box observation space, got {obs_space}")
    return int(obs_space.shape[0]), int(act_space.n)


# -- evaluation ---------------------------------------------------------------------------------
EpisodeMetrics = Callable[[Sequence[Mapping[str, Any]]], Mapping[str, float]]
"""Per-episode extra metrics from the infos of its steps (e.g. success, drop)."""


def greedy_episodes(env: gymnasium.Env, act: Callable[[np.ndarray], int], episodes: int, seed: int,
                    metrics: EpisodeMetrics | None = None) -> dict[str, float]:
    """Run ``episodes`` greedy episodes (episode k reset with ``SeedSequence([seed, k])``) and
    return the mean return, mean length and the mean of each extra metric."""
    totals: dict[str, float] = {}
    for k in range(episodes):
        obs, _ = env.reset(seed=int(np.random.SeedSequence([seed, k]).generate_state(1)[0]))
        ret, length, infos = 0.0, 0, []
        while True:
            obs, reward, terminated, truncated, info = env.step(act(np.asarray(obs)))
            ret += float(reward)
            length += 1
            infos.append(info)
            if terminated or truncated:
                break
        row = {"return": ret, "length": float(length), **(metrics(infos) if metrics else {})}
        for key, v in row.items():
            totals[key] = totals.get(key, 0.0) + float(v)
    return {k: v / episodes for k, v in totals.items()}


# -- checkpoints --------------------------------------------------------------------------------
def _tensors_to_arrays(prefix: str, state: Mapping[str, Any]) -> dict[str, np.ndarray]:
    return {f"{prefix}.{k}": v.detach().cpu().numpy() for k, v in state.items()}


def _arrays_to_tensors(prefix: str, arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    import torch

    p = prefix + "."
    return {k[len(p):]: torch.from_numpy(np.array(v)) for k, v in arrays.items() if k.startswith(p)}


def _optimizer_arrays(opt: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    sd = opt.state_dict()
    arrays: dict[str, np.ndarray] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            arrays[f"adam.{pid}.{k}"] = v.detach().cpu().numpy()
    return {"param_groups": sd["param_groups"]}, arrays


def _load_optimizer(opt: Any, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
    import torch

    state: dict[int, dict[str, Any]] = {}
    for key, v in arrays.items():
        if key.startswith("adam."):
            _, pid, name = key.split(".", 2)
            state.setdefault(int(pid), {})[name] = torch.from_numpy(np.array(v))
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})




def save_policy(path: Path, net: Any, obs_dim: int, n_actions: int, hidden_sizes: Sequence[int],
                meta: Mapping[str, Any], config: DQNConfig | None = None, action_features: int = 0) -> Path:
    """The greedy policy alone (network + scaling): what :class:`DQNPolicy` loads; the manifest
    records the network (:class:`NetworkSpec`, ``network``; ``action_features`` > 0: the shared
    per-action network) and ``config`` (the training run's, recorded as ``dqn_config``), which
    lets a reader check which run made it."""
    spec = NetworkSpec.for_observation(int(obs_dim), int(n_actions), tuple(int(h) for h in hidden_sizes),
                                       int(action_features))
    manifest = {"format": POLICY_FORMAT, "format_version": _VERSION, "obs_dim": obs_dim,
                "n_actions": n_actions, "hidden_sizes": list(hidden_sizes), "network": spec.to_json(),
                "meta": dict(meta), **({"dqn_config": config.model_dump(mode="json")} if config is not None else {})}
    return write_archive(path, manifest, _tensors_to_arrays("q", net.state_dict()))

@dataclass
class TrainResult:
    """What :meth:`DoubleDQN.learn` (:func:`train_dqn`) produced: the folder, the final step,
    the curve rows (the final evaluation's included), seconds."""

    out: Path
    steps: int
    curve: list[dict[str, float | None]]
    seconds: float
    resumed_from: int
    timing: dict[str, float]
    """Seconds of this call spent in learner updates (incl. evaluations) and waiting for the
    environments (with worker processes the two overlap)."""


@dataclass(frozen=True)
class TrainProgress:
    """Where a training run stands (reported about once a second): the step reached, the
    steps per second since this call started, epsilon now, and the last greedy evaluation's
    success rate and mean return (None before the first)."""

    step: int
    total_steps: int
    steps_per_s: float
    epsilon: float
    success: float | None
    greedy_return: float | None

    def text(self, steps: bool = True) -> str:
        """One line: ``1200/10000 31/s eps 0.77 success 0.40`` (without the steps: from eps)."""
        parts = [f"{self.step}/{self.total_steps}", f"{self.steps_per_s:.0f}/s"] if steps else []
        parts.append(f"eps {self.epsilon:.2f}")
        if self.success is not None:
            parts.append(f"success {self.success:.2f}")
        elif self.greedy_return is not None:
            parts.append(f"return {self.greedy_return:.2f}")
        return " ".join(parts)


def _curve_csv(rows: list[dict[str, float | None]]) -> str:
    rest = sorted({k for r in rows for k in r} - {"step", "return"})
    keys = ["step", "return", *rest]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else repr(float(v)) if k not in ("step", "episodes") else int(v))
                    for k, v in r.items()})
    return buf.getvalue()




# -- the learner --------------------------------------------------------------------------------
class Callback:
    """What :meth:`DoubleDQN.learn` tells as it trains; every method is a no-op here (subclass
    and override the ones you need). A callback observes: nothing it is told changes the
    training, and the rows and results it receives are the learner's (do not modify them)."""

    def on_progress(self, progress: TrainProgress) -> None:
        """About once a second and at the end of the loop."""

    def on_evaluation(self, row: Mapping[str, float | None]) -> None:
        """After each greedy evaluation (the scheduled ones and the final one), with its row."""

    def on_curve(self, rows: Sequence[Mapping[str, float | None]], path: Path) -> None:
        """After ``curve.csv`` (``path``) and ``curve.png`` were rewritten with ``rows``."""

    def on_checkpoint(self, step: int, path: Path) -> None:
        """After ``checkpoint.npz`` (``path``) was written at environment step ``step``."""

    def on_training_end(self, result: TrainResult) -> None:
        """Once the policy is saved and the final evaluation is in the curve."""


class _Calls(Callback):
    """:func:`train_dqn`'s ``report`` and ``on_checkpoint`` functions as a callback."""

    def __init__(self, report: Callable[[TrainProgress], None] | None,
                 on_checkpoint: Callable[[int], None] | None) -> None:
        self._report, self._checkpoint = report, on_checkpoint

    def on_progress(self, progress: TrainProgress) -> None:
        if self._report is not None:
            self._report(progress)

    def on_checkpoint(self, step: int, path: Path) -> None:
        if self._checkpoint is not None:
            self._checkpoint(step)


def _mlp_forward(layers: Sequence[tuple[Any, Any]], x: Any, inplace: bool) -> Any:
    """The Q network's ReLU MLP on scaled observations ``x``: ``functional.linear`` and ReLU,
    the operations its modules call (``inplace``: the ReLUs overwrite their input, outside
    autograd only)."""
    import torch
    from torch.nn import functional

    last = len(layers) - 1
    for k, (w, b) in enumerate(layers):
        x = functional.linear(x, w, b)
        if k < last:
            x = torch.relu_(x) if inplace else torch.relu(x)
    return x


class _UpdateScratch:
    """What :meth:`DoubleDQN._update` reuses every update: the minibatch arrays (the s rows
    and then the s' rows of one (2B, d) array, so both are scaled in one pass), torch views of
    them, the scaled observations, and the networks' (weight, bias) pairs in layer order (the
    parameters themselves: loading a state dict or a soft update writes into them in place)."""

    def __init__(self, learner: DoubleDQN) -> None:
        import torch
        from torch import nn

        c, buf = learner.config, learner.buffer
        n, d = c.batch_size, buf.obs_dim
        self.online, self.target, self.multi_step, self.size = learner.online, learner.target, buf.multi_step, (n, d)
        both = np.empty((2 * n, d), np.float32)
        self.batch = Batch(both[:n], np.empty(n, np.int64), np.empty(n, np.float32), both[n:],
                           np.empty(n, np.float32), np.empty(n, np.int64) if buf.multi_step else None)
        self.obs = torch.from_numpy(both)
        self.actions = torch.from_numpy(self.batch.actions)[:, None]
        self.rewards = torch.from_numpy(self.batch.rewards)
        self.terminated = torch.from_numpy(self.batch.terminated)
        self.scaled = torch.empty((2 * n, d), dtype=torch.float32)

        def layers(net: Any) -> list[tuple[Any, Any]]:
            mods = list(net.mlp)
            if not all(isinstance(m, nn.Linear) for m in mods[0::2]) or not all(
                    isinstance(m, nn.ReLU) for m in mods[1::2]) or len(mods) % 2 == 0:
                raise DQNTrainingError("DoubleDQN._update: the Q network is not the Linear/ReLU MLP of make_q_network")
            return [(m.weight, m.bias) for m in mods[0::2]]

        self.online_layers, self.target_layers = layers(learner.online), layers(learner.target)
        self.spec = learner.spec
        self.shared = learner.spec is not None and learner.spec.kind == "per-action-mlp"

    def forward(self, layers: Sequence[tuple[Any, Any]], x: Any, inplace: bool, actions: Any = None) -> Any:
        """The Q network's values on scaled observations: (B, n_actions), or (B,) of ``actions``
        (the taken actions' values, computed alone by the shared network)."""
        if self.shared:
            assert self.spec is not None
            return _per_action_forward(self.spec, layers, x, inplace, actions)
        q = _mlp_forward(layers, x, inplace)
        return q if actions is None else q.gather(1, actions).squeeze(1)

    def fits(self, learner: DoubleDQN) -> bool:
        """Whether this scratch is the learner's now (same networks, batch, observation size)."""
        buf = learner.buffer
        return (self.online is learner.online and self.target is learner.target and self.multi_step == buf.multi_step
                and self.size == (learner.config.batch_size, buf.obs_dim))


class DoubleDQN:
    """Double DQN on copies of ``env_fn()``, training into the folder ``out`` (module docstring).

    >>> learner = DoubleDQN(DQNConfig.from_preset("paper", total_steps=20_000), make_env, "runs/x")  # doctest: +SKIP
    >>> result = learner.learn(callbacks=[MyCallback()])  # doctest: +SKIP

    ``env_fn`` must be picklable when ``config.n_envs > 1`` (a module-level function or a
    ``functools.partial`` of one); ``eval_env_fn`` makes the evaluation environment (default
    ``env_fn``); ``episode_metrics`` turns an evaluation episode's infos into extra curve
    columns (success, drop...); ``scaling`` defaults to :meth:`ObservationScaling.from_box`;
    ``meta`` (JSON) is stored with the checkpoint and the policy (task, action space...).
    :meth:`learn` writes ``config.json``, ``checkpoint.npz``, ``policy.npz``, ``curve.csv`` and
    ``curve.png``, and resumes from ``checkpoint.npz`` when ``out`` holds one of this
    configuration. After :meth:`learn`, :meth:`policy` is the greedy policy.
    """

    def __init__(self, config: DQNConfig, env_fn: EnvFactory, out: str | Path, *,
                 eval_env_fn: EnvFactory | None = None, episode_metrics: EpisodeMetrics | None = None,
                 scaling: ObservationScaling | None = None, meta: Mapping[str, Any] | None = None) -> None:
        if not isinstance(config, DQNConfig):
            raise InvalidConfigError(f"DoubleDQN needs a DQNConfig, got {type(config).__name__}")
        self.config = config
        self.env_fn = env_fn
        self.eval_env_fn = eval_env_fn
        self.episode_metrics = episode_metrics
        self.scaling = scaling
        self.meta = dict(meta or {})
        self.out = Path(out)
        self.spec: NetworkSpec | None = None
        self.online: Any = None
        self.target: Any = None

    # -- state ----------------------------------------------------------------------------------
    def _build(self, obs_dim: int, n_actions: int, space: gymnasium.spaces.Box | None = None) -> None:
        """Networks, optimiser, generator, replay and counters of a fresh run (scaling: the
        given one, else from ``space``'s bounds, else the identity)."""
        import torch

        c = self.config
        if c.action_features and obs_dim < n_actions * c.action_features:
            raise InvalidConfigError(
                f"action_features {c.action_features} needs observations ending with {n_actions} blocks of "
                f"{c.action_features} ({n_actions * c.action_features} numbers), but the environment's have "
                f"{obs_dim} (train with a per-action observation such as 'egocentric-sweep', or action_features 0)")
        self.spec = NetworkSpec.for_observation(obs_dim, n_actions, tuple(c.hidden_sizes), c.action_features)
        if c.action_features and space is not None:
            k, base = c.action_features, self.spec.base_size
            for name, bound in (("low", space.low), ("high", space.high)):
                blocks = np.asarray(bound, np.float64).ravel()[base:].reshape(n_actions, k)
                if not np.array_equal(blocks, np.broadcast_to(blocks[0], blocks.shape), equal_nan=True):
                    raise InvalidConfigError(
                        f"action_features {k}: the observation's last {n_actions} x {k} numbers are not per-action "
                        f"blocks of the same features (their {name} bounds differ from block to block); the shared "
                        "network needs an observation such as 'egocentric-sweep'")
        if self.scaling is None:
            self.scaling = (ObservationScaling.from_box(space) if space is not None
                            else ObservationScaling.identity(obs_dim))
        gen = torch.Generator().manual_seed(int(np.random.SeedSequence([c.seed, _SEED_INIT]).generate_state(1)[0]))
        self.online = make_q_network(obs_dim, n_actions, c.hidden_sizes, self.scaling, c.action_features)
        _init_network(self.online, gen)
        self.target = make_q_network(obs_dim, n_actions, c.hidden_sizes, self.scaling, c.action_features)
        self.target.load_state_dict(self.online.state_dict())
        self.opt = torch.optim.Adam(self.online.parameters(), lr=c.learning_rate)
        self.rng = np.random.default_rng(np.random.SeedSequence([c.seed, _SEED_RNG]))
        self.buffer = ReplayBuffer(c.buffer_size, obs_dim, multi_step=c.n_step > 1)
        self.nstep = NStepBuffer(c.n_step, c.gamma) if c.n_step > 1 else None
        self.step, self.n_updates, self.episodes = 0, 0, 0
        self.curve: list[dict[str, float | None]] = []
        self.recent_returns: list[float] = []
        self.losses: list[float] = []
        self.ep_return = np.zeros(c.n_envs)
        self.held = np.full(c.n_envs, -1, np.int64)  # per copy: the exploratory action held, -1 for none

    def _restore(self, envs: Any, ckpt_path: Path) -> np.ndarray:
        """Load ``ckpt_path`` into the built state, replay the running episodes; their observations."""
        manifest, arrays = _read_checkpoint(ckpt_path, self.config)
        self.online.load_state_dict(_arrays_to_tensors("online", arrays))
        self.target.load_state_dict(_arrays_to_tensors("target", arrays))
        _load_optimizer(self.opt, manifest["optimizer"], arrays)
        self.buffer = ReplayBuffer.from_state_arrays(self.config.buffer_size, {
            k[len("replay."):]: v for k, v in arrays.items() if k.startswith("replay.")})
        if self.nstep is not None:
            self.nstep.load_state_arrays({k[len("nstep."):]: v for k, v in arrays.items() if k.startswith("nstep.")})
        self.rng.bit_generator.state = manifest["rng"]
        self.step, self.n_updates, self.episodes = manifest["step"], manifest["updates"], manifest["episodes"]
        self.curve = manifest["curve"]
        self.recent_returns = [float(r) for r in manifest["recent_returns"]]
        # the losses since the last evaluation (older checkpoints lack them: their next
        # curve row averages the losses after the resume only)
        self.losses = [float(v) for v in arrays.get("losses", ())]
        self.ep_return = np.asarray(manifest["episode_return"], np.float64)
        self.held = np.asarray(manifest.get("held_actions", [-1] * self.config.n_envs), np.int64)
        positions = {i: (int(e), [int(a) for a in acts]) for i, (e, acts) in enumerate(manifest["positions"])}
        obs = np.stack(envs.call("replay", positions)).astype(np.float32)
        if not np.array_equal(obs, arrays["obs"]):
            raise DQNTrainingError(
                f"{ckpt_path}: the replayed observations differ from the recorded ones; the "
                "environment is not deterministic given its reset seed (cannot resume exactly)")
        return obs

    def _save_checkpoint(self, envs: Any, obs: np.ndarray, path: Path) -> None:
        assert self.spec is not None
        opt_meta, opt_arrays = _optimizer_arrays(self.opt)
        positions = envs.call("position")
        manifest = {"format": CHECKPOINT_FORMAT, "format_version": _VERSION,
                    "config": self.config.model_dump(mode="json"), "meta": self.meta, "step": self.step,
                    "updates": self.n_updates, "episodes": self.episodes, "rng": self.rng.bit_generator.state,
                    "curve": self.curve, "recent_returns": self.recent_returns[-100:],
                    "episode_return": self.ep_return.tolist(), "held_actions": self.held.tolist(),
                    "optimizer": opt_meta,
                    "positions": [[int(e), list(a)] for e, a in positions],
                    "obs_dim": self.spec.obs_dim, "n_actions": self.spec.n_actions, "network": self.spec.to_json()}
        arrays = {**_tensors_to_arrays("online", self.online.state_dict()),
                  **_tensors_to_arrays("target", self.target.state_dict()), **opt_arrays,
                  **{f"replay.{k}": v for k, v in self.buffer.state_arrays().items()}, "obs": obs,
                  "losses": np.asarray(self.losses, np.float64),
                  **({f"nstep.{k}": v for k, v in self.nstep.state_arrays(self.spec.obs_dim).items()}
                     if self.nstep is not None else {})}
        write_archive(path, manifest, arrays)

    # -- one gradient update --------------------------------------------------------------------
    def _update(self) -> None:
        """One double-DQN gradient update on a minibatch of the replay (module docstring).

        It computes what :meth:`_update_reference` computes, bit for bit (the same generator
        draw, the same floating-point operations on the same operands), with less work around
        them: the minibatch is drawn into arrays allocated once (:class:`_UpdateScratch`), s and
        s' are scaled in one elementwise pass, the layers are called without the module
        machinery, and a minibatch whose transitions all terminate skips the two next-state
        forward passes. That last case is every minibatch when ``n_step`` reaches the episodes'
        length in an environment whose episodes always terminate (the hook task with
        ``n_step >= max_actions``); its targets are then the returns: ``R + gamma^m * 0 *
        value`` is ``R`` for any finite value (a return of -0.0 takes the full path, the only
        case where the sign of that zero would show). A target network whose values are not
        finite made the reference's loss NaN; this path would not see them."""
        import torch
        from torch.nn import functional

        c = self.config
        s: _UpdateScratch | None = getattr(self, "_scratch", None)
        if s is None or not s.fits(self):
            s = self._scratch = _UpdateScratch(self)
        self.buffer.sample_into(s.batch, self.rng)
        online, target, n = self.online, self.target, c.batch_size
        torch.sub(s.obs, online.shift, out=s.scaled)  # (obs - shift) / scale, s rows then s' rows
        s.scaled.div_(online.scale)
        rewards = s.rewards
        if s.batch.terminated.all() and not bool(np.any(np.signbit(s.batch.rewards) & (s.batch.rewards == 0))):
            y = rewards.clone() if c.target_clip is None else torch.clamp(rewards, c.target_clip[0], c.target_clip[1])
        else:
            steps = s.batch.steps
            gamma: Any = c.gamma if steps is None else torch.from_numpy(np.power(c.gamma, steps).astype(np.float32))
            with torch.no_grad():
                same = torch.equal(target.shift, online.shift) and torch.equal(target.scale, online.scale)
                # (the target's buffers are always the online's in a run; kept exact anyway)
                target_in = s.scaled[n:] if same else (s.obs[n:] - target.shift) / target.scale
                if s.shared:  # the online network chooses over all rows, the target values the chosen rows
                    best = s.forward(s.online_layers, s.scaled[n:], inplace=True).argmax(dim=1, keepdim=True)
                    value = s.forward(s.target_layers, target_in, inplace=True, actions=best)
                    y = _bootstrapped(rewards, s.terminated, value, gamma, c.target_clip)
                else:
                    next_target = s.forward(s.target_layers, target_in, inplace=True)
                    next_online = s.forward(s.online_layers, s.scaled[n:], inplace=True)
                    y = double_q_targets(rewards, s.terminated, next_online, next_target, gamma, c.target_clip)
        q = s.forward(s.online_layers, s.scaled[:n], inplace=False, actions=s.actions)
        loss = functional.huber_loss(q, y, delta=c.huber_delta)
        self._apply(loss)

    def _apply(self, loss: Any) -> None:
        """One optimiser step on ``loss``, its value kept for the curve, and the target
        network's update when one is due (hard copy at ``tau == 1``, else Polyak)."""
        c = self.config
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.losses.append(float(loss.detach()))
        self.n_updates += 1
        if self.n_updates % c.target_update_interval == 0:
            if c.tau == 1.0:
                self.target.load_state_dict(self.online.state_dict())
            else:
                soft_update(self.target, self.online, c.tau)

    def _update_reference(self) -> None:
        """:meth:`_update` written plainly (fresh arrays and tensors, the networks called as
        modules, every target computed): kept as its reference; tests/hooks/rl/test_dqn_update.py
        checks the two bit for bit and ``gam bench rl`` times both."""
        import torch

        c = self.config
        b = self.buffer.sample(c.batch_size, self.rng)
        o, nx = torch.as_tensor(b.obs), torch.as_tensor(b.next_obs)
        r, d = torch.as_tensor(b.rewards), torch.as_tensor(b.terminated)
        gamma: Any = c.gamma if b.steps is None else torch.as_tensor(np.power(c.gamma, b.steps).astype(np.float32))
        taken = torch.as_tensor(b.actions)[:, None]
        if self.spec is not None and self.spec.kind == "per-action-mlp":  # the rows needed alone
            with torch.no_grad():
                best = self.online(nx).argmax(dim=1, keepdim=True)
                y = _bootstrapped(r, d, self.target.q_taken(nx, best), gamma, c.target_clip)
            q = self.online.q_taken(o, taken)
        else:
            with torch.no_grad():
                y = double_q_targets(r, d, self.online(nx), self.target(nx), gamma, c.target_clip)
            q = self.online(o).gather(1, taken).squeeze(1)
        loss = torch.nn.functional.huber_loss(q, y, delta=c.huber_delta)
        self._apply(loss)

    def updates_at(self, step: int) -> int:
        """Gradient updates environment step ``step`` runs once learning has started:
        ``floor(step u) - floor((step - 1) u)``, u = :attr:`DQNConfig.update_ratio`."""
        u = self.config.update_ratio
        return (step * u.numerator) // u.denominator - ((step - 1) * u.numerator) // u.denominator

    def _store(self, i: int, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray,
               terminated: bool, done: bool) -> None:
        if self.nstep is None:
            self.buffer.add(obs, action, reward, next_obs, terminated)
            return
        for o, a, ret, nx, term, m in self.nstep.push(i, obs, action, reward, next_obs, terminated, done):
            self.buffer.add(o, a, ret, nx, term, m)

    # -- evaluation -----------------------------------------------------------------------------
    def _greedy(self, o: np.ndarray) -> int:
        import torch

        with torch.no_grad():
            return int(self.online(torch.as_tensor(o, dtype=torch.float32)[None]).argmax(dim=1)[0])

    def _evaluation_row(self, eval_env: Any) -> dict[str, float | None]:
        """A curve row of the network now (greedy episodes from the fixed evaluation seeds; no
        training generator is read)."""
        c = self.config
        self.online.eval()
        row: dict[str, float | None] = {"step": float(self.step), **greedy_episodes(
            eval_env, self._greedy, c.eval_episodes, c.eval_seed, self.episode_metrics)}
        self.online.train()
        row["epsilon"] = linear_schedule(c.epsilon_start, c.epsilon_end, c.epsilon_decay_steps, self.step)
        row["train_return_recent"] = float(np.mean(self.recent_returns[-100:])) if self.recent_returns else None
        row["loss_recent"] = float(np.mean(self.losses)) if self.losses else None
        row["episodes"] = float(self.episodes)
        return row

    def _write_curve(self, rows: list[dict[str, float | None]], callbacks: Sequence[Callback]) -> None:
        from affordance.atomic import write_text_atomic
        from domains.hooks.rl.learning_curve import plot_curve

        path = self.out / "curve.csv"
        write_text_atomic(path, _curve_csv(rows))
        plot_curve(rows, self.out / "curve.png", title=str(self.meta.get("title", "double DQN")))  # type: ignore[arg-type]
        for cb in callbacks:
            cb.on_curve(rows, path)

    # -- the loop -------------------------------------------------------------------------------
    def learn(self, total_steps: int | None = None, callbacks: Sequence[Callback] = (),
              progress: bool = True) -> TrainResult:
        """Train to ``total_steps`` environment steps (default ``config.total_steps``; another
        value replaces the config's total), resuming from ``out/checkpoint.npz`` when there is
        one of this configuration, and end with a greedy evaluation (module docstring)."""
        import torch
        from tqdm.auto import tqdm

        from affordance.atomic import write_text_atomic as write_text

        if total_steps is not None and total_steps != self.config.total_steps:
            self.config = DQNConfig(**{**self.config.model_dump(), "total_steps": total_steps})
        config, out, meta = self.config, self.out, self.meta
        callbacks = list(callbacks)
        t_start = time.perf_counter()
        ckpt_path = out / "checkpoint.npz"
        old_threads = torch.get_num_threads()
        torch.set_num_threads(config.torch_threads)
        envs = _make_vector(self.env_fn, config)
        eval_env = (self.eval_env_fn or self.env_fn)()
        try:
            self._build(*_check_spaces(envs), envs.single_observation_space)
            if ckpt_path.exists():
                obs = self._restore(envs, ckpt_path)
            else:
                out.mkdir(parents=True, exist_ok=True)
                obs, _ = envs.reset()
                obs = np.asarray(obs, np.float32)
            resumed_from = self.step
            write_text(out / "config.json", json.dumps({"dqn": config.model_dump(mode="json"), "meta": meta},
                                                       indent=2, sort_keys=True) + "\n")
            n_actions = self.spec.n_actions if self.spec is not None else 0

            def evaluate() -> None:
                row = self._evaluation_row(eval_env)
                self.losses.clear()
                self.curve.append(row)
                for cb in callbacks:
                    cb.on_evaluation(row)
                self._write_curve(self.curve, callbacks)

            overlap = hasattr(envs, "step_async")  # AsyncVectorEnv: workers step while we learn
            timing = {"learner": 0.0, "env_wait": 0.0}
            desc = f"train {meta['policy_name']}" if "policy_name" in meta else "train"
            bar = tqdm(total=config.total_steps, initial=self.step, unit="step", desc=desc, disable=not progress,
                       dynamic_ncols=True)
            n = config.n_envs
            t_loop, step_loop, next_report = time.monotonic(), self.step, 0.0
            telling = progress or bool(callbacks)

            def tell() -> None:
                last = self.curve[-1] if self.curve else {}
                now = time.monotonic()
                info = TrainProgress(self.step, config.total_steps,
                                     (self.step - step_loop) / max(now - t_loop, 1e-9),
                                     linear_schedule(config.epsilon_start, config.epsilon_end,
                                                     config.epsilon_decay_steps, self.step),
                                     last.get("success"), last.get("return"))
                bar.set_postfix_str(info.text(steps=False), refresh=False)
                for cb in callbacks:
                    cb.on_progress(info)

            while self.step < config.total_steps:
                # -- act: epsilon-greedy (uniform during warm-up)
                eps = linear_schedule(config.epsilon_start, config.epsilon_end, config.epsilon_decay_steps, self.step)
                explore = self.rng.random(n) < (1.0 if self.step < config.learning_starts else eps)
                random_actions = self.rng.integers(0, n_actions, size=n)
                with torch.no_grad():
                    greedy_actions = self.online(torch.as_tensor(obs)).argmax(dim=1).numpy()
                actions = np.where(explore, random_actions, greedy_actions)
                if config.explore_hold > 0.0:  # temporally extended: hold a new exploratory action
                    holding = self.held >= 0
                    start = explore & ~holding & (self.rng.random(n) < config.explore_hold)
                    actions = np.where(holding, self.held, actions)
                    self.held = np.where(start, actions, self.held)
                # -- the environments step in their workers while the learner updates (overlap);
                #    the updates of these n steps see the transitions stored before them
                if overlap:
                    envs.step_async(actions)
                t0 = time.perf_counter()
                for _ in range(n):
                    self.step += 1
                    if self.step > config.learning_starts and len(self.buffer):
                        for _ in range(self.updates_at(self.step)):
                            self._update()
                    if self.step % config.eval_interval == 0:
                        evaluate()
                t1 = time.perf_counter()
                next_obs, rewards, terminated, truncated, infos = envs.step_wait() if overlap else envs.step(actions)
                timing["learner"] += t1 - t0
                timing["env_wait"] += time.perf_counter() - t1
                next_obs = np.asarray(next_obs, np.float32)
                # -- store: the true next observation of a finished episode is in final_obs
                for i in range(n):
                    done = bool(terminated[i] or truncated[i])
                    real_next = np.asarray(infos["final_obs"][i], np.float32) if done else next_obs[i]
                    self._store(i, obs[i], int(actions[i]), float(rewards[i]), real_next, bool(terminated[i]), done)
                    self.ep_return[i] += float(rewards[i])
                    if done:
                        self.recent_returns = [*self.recent_returns[-99:], float(self.ep_return[i])]
                        self.ep_return[i] = 0.0
                        self.held[i] = -1
                        self.episodes += 1
                obs = next_obs
                bar.update(n)
                if self.step % config.checkpoint_interval < n or self.step >= config.total_steps:
                    self._save_checkpoint(envs, obs, ckpt_path)
                    for cb in callbacks:
                        cb.on_checkpoint(self.step, ckpt_path)
                if telling and time.monotonic() >= next_report:
                    tell()
                    next_report = time.monotonic() + 1.0
            if telling:
                tell()
            bar.close()
            assert self.spec is not None
            save_policy(out / "policy.npz", self.online, self.spec.obs_dim, self.spec.n_actions, config.hidden_sizes,
                        {**meta, "steps": self.step, "seed": config.seed}, config, self.spec.action_features)
            rows = list(self.curve)
            if not rows or rows[-1]["step"] != float(self.step):
                # the final evaluation: its row is in curve.csv and the result, not in the
                # checkpoint (a continued run evaluates on its own schedule)
                final = self._evaluation_row(eval_env)
                rows.append(final)
                for cb in callbacks:
                    cb.on_evaluation(final)
                self._write_curve(rows, callbacks)
            result = TrainResult(out, self.step, rows, time.perf_counter() - t_start, resumed_from, timing)
            for cb in callbacks:
                cb.on_training_end(result)
            return result
        finally:
            envs.close()
            eval_env.close()
            torch.set_num_threads(old_threads)

    def policy(self, name: str | None = None) -> Any:
        """The greedy :class:`~domains.hooks.rl.agent.DQNPolicy` of the online network now."""
        from domains.hooks.rl.agent import DQNPolicy

        if self.online is None or self.spec is None:
            raise DQNTrainingError("DoubleDQN.policy(): nothing learned yet (call learn() first)")
        state = {k: v.detach().cpu().numpy() for k, v in self.online.state_dict().items()}
        layers = [(state[w], state[b]) for w, b in self.spec.layers]
        return DQNPolicy(layers, state["shift"], state["scale"], name=name or str(self.meta.get("policy_name", "DQN")),
                         meta=self.meta, training_config=self.config.model_dump(mode="json"), spec=self.spec)


def train_dqn(
    make_env: EnvFactory,
    config: DQNConfig,
    out: str | Path,
    *,
    make_eval_env: EnvFactory | None = None,
    episode_metrics: EpisodeMetrics | None = None,
    scaling: ObservationScaling | None = None,
    meta: Mapping[str, Any] | None = None,
    progress: bool = True,
    on_checkpoint: Callable[[int], None] | None = None,
    report: Callable[[TrainProgress], None] | None = None,
    callbacks: Sequence[Callback] = (),
) -> TrainResult:
    """Train double DQN on ``make_env()`` copies into folder ``out``: :class:`DoubleDQN` ``(config,
    make_env, out, ...).learn()`` (see there for the arguments and the files written).

    ``report`` hears a :class:`TrainProgress` about once a second and at the end (the bar of
    ``progress`` shows the same), ``on_checkpoint`` the step of each checkpoint written; like
    ``callbacks`` (:class:`Callback`), they change nothing in the training.
    """
    learner = DoubleDQN(config, make_env, out, eval_env_fn=make_eval_env, episode_metrics=episode_metrics,
                        scaling=scaling, meta=meta)
    extra = [_Calls(report, on_checkpoint)] if report is not None or on_checkpoint is not None else []
    return learner.learn(callbacks=[*extra, *callbacks], progress=progress)


def _read_checkpoint(path: Path, config: DQNConfig) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    try:
        manifest, arrays = read_archive(path, expected_format=CHECKPOINT_FORMAT, supported_versions=(_VERSION,))
    except DatasetError as err:
        raise DQNTrainingError(f"cannot resume from {path}: {err}; delete it to start afresh") from err
    try:
        old = DQNConfig(**manifest["config"])
    except (KeyError, TypeError, HookDomainError) as err:
        raise DQNTrainingError(f"{path}: the checkpoint's config is unreadable: {err}") from err
    if old.without_total() != config.without_total():
        a, b = old.without_total(), config.without_total()
        diff = sorted(k for k in a if a[k] != b.get(k))
        raise DQNTrainingError(
            f"{path} holds a run with a different configuration (fields differ: {', '.join(diff)}); "
            "use another output folder")
    if manifest["step"] > config.total_steps:
        raise DQNTrainingError(
            f"{path} is already at step {manifest['step']} > total_steps {config.total_steps}; "
            "ask for at least that many steps or use another folder")
    return manifest, arrays
