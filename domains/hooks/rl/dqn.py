"""Double DQN (van Hasselt, Guez & Silver 2016) for any gymnasium env with a ``Discrete`` action
space and a ``Box`` observation; the paper's manipulation policy (docs/reference.md, RL).

Read top to bottom: the configuration, the Q network, the schedule, the target, the loop.

**The target.** For a transition (s, a, r, s', terminated), with online parameters theta and
target parameters theta^-,

    a*  = argmax_a' Q(s', a'; theta)                       (the online network chooses)
    y   = clip(r + gamma (1 - terminated) Q(s', a*; theta^-), [y_lo, y_hi])   (the target values)
    L   = Huber(Q(s, a; theta) - y)                        (delta = 1)

A truncated episode (time limit) is not terminal: it bootstraps. The clip of the target to
[-50, 50] is the paper's. (The authors' code used the min of two networks instead, and never
decayed epsilon: docs/reference.md, "defects of the authors' code".)

**The loop.** ``n_envs`` copies of the environment step together (gymnasium's
``SyncVectorEnv`` for one, ``AsyncVectorEnv`` worker processes for more, both in the
same-step autoreset mode); every transition counts as one environment step t. Per round: the
actions are chosen, then the n gradient updates of those n steps run (with worker processes
they run while the workers step: the learner overlaps the environments), then the n new
transitions are stored; so an update sees the transitions stored before its round. Action selection
is epsilon-greedy with epsilon falling linearly from ``epsilon_start`` to ``epsilon_end`` over
``epsilon_decay_steps``; before ``learning_starts`` actions are uniform. One gradient update per
environment step once ``learning_starts`` transitions are stored; the target network is a hard
copy of the online one every ``target_update_interval`` updates. Every ``eval_interval`` steps,
``eval_episodes`` greedy episodes run on a separate evaluation environment, from the same reset
seeds every time, and a row goes into ``curve.csv``.

**Reproducibility.** Every random choice comes from ``config.seed``: the network initialisation
(a ``torch.Generator``), exploration and minibatch indices (one ``numpy`` Generator), and episode
k of environment copy i, which is reset with ``SeedSequence([seed, 3, i, k])``. Two runs with the
same configuration are bitwise identical (one torch thread by default).

**Checkpoints and resume.** Every ``checkpoint_interval`` steps (and at the end)
``checkpoint.npz`` is written atomically in the core's checksummed, pickle-free archive:
networks, Adam state, the replay buffer, the generator state, the learning curve so far, all
the state its next rows read (the losses since the last evaluation, the recent training
returns, the update, episode and per-copy return counters), and per environment copy the index
of the running episode and the actions taken in it. A resumed run rebuilds the environments and
*replays* each running episode (reset with its seed, then its actions), checks that the
observation equals the recorded one, and continues: a run killed and resumed ends bitwise equal
to an uninterrupted one (networks, optimiser, replay, and ``curve.csv`` byte for byte). Asking an existing folder for more steps
continues it (the schedule does not depend on the total), which equals a longer run from the
start.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from pydantic import Field, model_validator

from affordance.archive import read_archive, write_archive
from affordance.errors import DatasetError
from domains.hooks.config import FrozenConfig
from domains.hooks.errors import HookDomainError, InvalidConfigError
from domains.hooks.rl.replay import ReplayBuffer

__all__ = [
    "CHECKPOINT_FORMAT",
    "POLICY_FORMAT",
    "DQNConfig",
    "DQNTrainingError",
    "EpisodeSeeding",
    "ObservationScaling",
    "TrainProgress",
    "TrainResult",
    "double_q_targets",
    "linear_schedule",
    "make_q_network",
    "train_dqn",
]

CHECKPOINT_FORMAT = "gam-dqn-checkpoint"
POLICY_FORMAT = "gam-dqn-policy"
_VERSION = 1
_SEED_INIT, _SEED_RNG, _SEED_EPISODE = 1, 2, 3


class DQNTrainingError(HookDomainError, RuntimeError):
    """Training cannot start or resume (incompatible folder, non-deterministic environment)."""


class DQNConfig(FrozenConfig):
    """Double-DQN hyperparameters; the defaults are the paper's (docs/reference.md, RL)."""

    total_steps: int = Field(2_000_000, ge=1, description="environment steps (the paper: 2e6)")
    buffer_size: int = Field(1_000_000, ge=1, description="replay capacity (transitions)")
    learning_starts: int = Field(2_000, ge=0, description="uniform random warm-up steps")
    learning_rate: float = Field(1e-4, gt=0.0, description="Adam step size")
    batch_size: int = Field(128, ge=1)
    gamma: float = Field(0.99, ge=0.0, le=1.0)
    target_clip: tuple[float, float] | None = Field((-50.0, 50.0), description="clip of the TD target")
    target_update_interval: int = Field(1_000, ge=1, description="gradient updates between hard copies")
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
    def from_samples(cls, obs: np.ndarray, floor: float = 1e-3) -> ObservationScaling:
        """Mean and standard deviation of sample observations (n, d), std floored at ``floor``."""
        obs = np.asarray(obs, np.float64)
        return cls(obs.mean(axis=0).astype(np.float32), np.maximum(obs.std(axis=0), floor).astype(np.float32))


def make_q_network(obs_dim: int, n_actions: int, hidden_sizes: Sequence[int], scaling: ObservationScaling) -> Any:
    """``torch.nn.Module``: (B, obs_dim) -> (B, n_actions) Q values, ReLU MLP, scaling as buffers."""
    import torch
    from torch import nn

    class QNetwork(nn.Module):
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
                     gamma: float, clip: tuple[float, float] | None) -> Any:
    """The double-Q target (module docstring): (B,) from (B,), (B,), (B, A), (B, A) tensors."""
    import torch

    best = next_q_online.argmax(dim=1, keepdim=True)  # (B, 1): the online network chooses
    value = next_q_target.gather(1, best).squeeze(1)  # (B,): the target network values
    y = rewards + gamma * (1.0 - terminated) * value
    if clip is not None:
        y = torch.clamp(y, clip[0], clip[1])
    return y


# -- environments -------------------------------------------------------------------------------
def episode_seed(seed: int, env_index: int, episode: int) -> int:
    """Reset seed of episode ``episode`` of environment copy ``env_index``."""
    return int(np.random.SeedSequence([seed, _SEED_EPISODE, env_index, episode]).generate_state(1)[0])


class EpisodeSeeding(gymnasium.Wrapper):  # type: ignore[type-arg]
    """Resets episode k with :func:`episode_seed` (seed, index, k) and records the actions of the
    running episode, so the episode can be replayed exactly (:meth:`replay`) after a restart."""

    def __init__(self, env: gymnasium.Env, seed: int, index: int) -> None:  # type: ignore[type-arg]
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


EnvFactory = Callable[[], gymnasium.Env]  # type: ignore[type-arg]


def _seeded(factory: EnvFactory, seed: int, index: int) -> gymnasium.Env:  # type: ignore[type-arg]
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


def greedy_episodes(env: gymnasium.Env, act: Callable[[np.ndarray], int], episodes: int, seed: int,  # type: ignore[type-arg]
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
                meta: Mapping[str, Any], config: DQNConfig | None = None) -> Path:
    """The greedy policy alone (network + scaling): what :class:`DQNPolicy` loads; ``config``
    (the training run's, recorded as ``dqn_config``) lets a reader check which run made it."""
    manifest = {"format": POLICY_FORMAT, "format_version": _VERSION, "obs_dim": obs_dim,
                "n_actions": n_actions, "hidden_sizes": list(hidden_sizes), "meta": dict(meta),
                **({"dqn_config": config.model_dump(mode="json")} if config is not None else {})}
    return write_archive(path, manifest, _tensors_to_arrays("q", net.state_dict()))


@dataclass
class TrainResult:
    """What :func:`train_dqn` produced: the folder, the final step, the curve rows, seconds."""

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


# -- the loop -----------------------------------------------------------------------------------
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
) -> TrainResult:
    """Train double DQN on ``make_env()`` copies into folder ``out`` (module docstring).

    ``make_env`` must be picklable when ``config.n_envs > 1`` (a module-level function or a
    ``functools.partial`` of one). ``scaling`` defaults to :meth:`ObservationScaling.from_box`.
    ``meta`` (JSON) is stored with the checkpoint and the policy (task, action space...).
    Writes ``config.json``, ``checkpoint.npz``, ``policy.npz``, ``curve.csv``, ``curve.png``.
    ``report`` hears a :class:`TrainProgress` about once a second and at the end (the bar of
    ``progress`` shows the same); it changes nothing in the training.
    """
    import torch
    from tqdm.auto import tqdm

    from affordance.atomic import write_text_atomic as write_text
    from domains.hooks.rl.learning_curve import plot_curve

    out = Path(out)
    t_start = time.perf_counter()
    ckpt_path = out / "checkpoint.npz"
    meta = dict(meta or {})
    old_threads = torch.get_num_threads()
    torch.set_num_threads(config.torch_threads)
    envs = _make_vector(make_env, config)
    eval_env = (make_eval_env or make_env)()
    try:
        obs_dim, n_actions = _check_spaces(envs)
        if scaling is None:
            scaling = ObservationScaling.from_box(envs.single_observation_space)
        gen = torch.Generator().manual_seed(int(np.random.SeedSequence([config.seed, _SEED_INIT]).generate_state(1)[0]))
        online = make_q_network(obs_dim, n_actions, config.hidden_sizes, scaling)
        _init_network(online, gen)
        target = make_q_network(obs_dim, n_actions, config.hidden_sizes, scaling)
        target.load_state_dict(online.state_dict())
        opt = torch.optim.Adam(online.parameters(), lr=config.learning_rate)
        rng = np.random.default_rng(np.random.SeedSequence([config.seed, _SEED_RNG]))
        buffer = ReplayBuffer(config.buffer_size, obs_dim)
        step, n_updates, episodes = 0, 0, 0
        curve: list[dict[str, float | None]] = []
        recent_returns: list[float] = []
        losses: list[float] = []
        ep_return = np.zeros(config.n_envs)

        if ckpt_path.exists():
            manifest, arrays = _read_checkpoint(ckpt_path, config)
            online.load_state_dict(_arrays_to_tensors("online", arrays))
            target.load_state_dict(_arrays_to_tensors("target", arrays))
            _load_optimizer(opt, manifest["optimizer"], arrays)
            buffer = ReplayBuffer.from_state_arrays(config.buffer_size, {
                k[len("replay."):]: v for k, v in arrays.items() if k.startswith("replay.")})
            rng.bit_generator.state = manifest["rng"]
            step, n_updates, episodes = manifest["step"], manifest["updates"], manifest["episodes"]
            curve = manifest["curve"]
            recent_returns = [float(r) for r in manifest["recent_returns"]]
            # the losses since the last evaluation (older checkpoints lack them: their next
            # curve row averages the losses after the resume only)
            losses = [float(v) for v in arrays.get("losses", ())]
            ep_return = np.asarray(manifest["episode_return"], np.float64)
            positions = {i: (int(e), [int(a) for a in acts]) for i, (e, acts) in enumerate(manifest["positions"])}
            obs = np.stack(envs.call("replay", positions)).astype(np.float32)
            if not np.array_equal(obs, arrays["obs"]):
                raise DQNTrainingError(
                    f"{ckpt_path}: the replayed observations differ from the recorded ones; the "
                    "environment is not deterministic given its reset seed (cannot resume exactly)")
        else:
            out.mkdir(parents=True, exist_ok=True)
            obs, _ = envs.reset()
            obs = np.asarray(obs, np.float32)
        resumed_from = step
        write_text(out / "config.json", json.dumps({"dqn": config.model_dump(mode="json"), "meta": meta},
                                                   indent=2, sort_keys=True) + "\n")

        def save_checkpoint() -> None:
            opt_meta, opt_arrays = _optimizer_arrays(opt)
            positions = envs.call("position")
            manifest = {"format": CHECKPOINT_FORMAT, "format_version": _VERSION,
                        "config": config.model_dump(mode="json"), "meta": meta, "step": step,
                        "updates": n_updates, "episodes": episodes, "rng": rng.bit_generator.state,
                        "curve": curve, "recent_returns": recent_returns[-100:],
                        "episode_return": ep_return.tolist(), "optimizer": opt_meta,
                        "positions": [[int(e), list(a)] for e, a in positions],
                        "obs_dim": obs_dim, "n_actions": n_actions}
            arrays = {**_tensors_to_arrays("online", online.state_dict()),
                      **_tensors_to_arrays("target", target.state_dict()), **opt_arrays,
                      **{f"replay.{k}": v for k, v in buffer.state_arrays().items()}, "obs": obs,
                      "losses": np.asarray(losses, np.float64)}
            write_archive(ckpt_path, manifest, arrays)
            if on_checkpoint is not None:
                on_checkpoint(step)

        def greedy(o: np.ndarray) -> int:
            with torch.no_grad():
                return int(online(torch.as_tensor(o, dtype=torch.float32)[None]).argmax(dim=1)[0])

        def evaluate() -> None:
            online.eval()
            row = {"step": float(step), **greedy_episodes(eval_env, greedy, config.eval_episodes,
                                                           config.eval_seed, episode_metrics)}
            online.train()
            row["epsilon"] = linear_schedule(config.epsilon_start, config.epsilon_end, config.epsilon_decay_steps, step)
            row["train_return_recent"] = float(np.mean(recent_returns[-100:])) if recent_returns else None
            row["loss_recent"] = float(np.mean(losses)) if losses else None
            row["episodes"] = float(episodes)
            losses.clear()
            curve.append(row)
            write_text(out / "curve.csv", _curve_csv(curve))
            plot_curve(curve, out / "curve.png", title=str(meta.get("title", "double DQN")))

        overlap = hasattr(envs, "step_async")  # AsyncVectorEnv: workers step while we learn
        timing = {"learner": 0.0, "env_wait": 0.0}
        desc = f"train {meta['policy_name']}" if "policy_name" in meta else "train"
        bar = tqdm(total=config.total_steps, initial=step, unit="step", desc=desc, disable=not progress,
                   dynamic_ncols=True)
        n = config.n_envs
        t_loop, step_loop, next_report = time.monotonic(), step, 0.0

        def tell() -> None:
            last = curve[-1] if curve else {}
            now = time.monotonic()
            info = TrainProgress(step, config.total_steps, (step - step_loop) / max(now - t_loop, 1e-9),
                                 linear_schedule(config.epsilon_start, config.epsilon_end, config.epsilon_decay_steps,
                                                 step), last.get("success"), last.get("return"))
            bar.set_postfix_str(info.text(steps=False), refresh=False)
            if report is not None:
                report(info)

        while step < config.total_steps:
            # -- act: epsilon-greedy (uniform during warm-up)
            eps = linear_schedule(config.epsilon_start, config.epsilon_end, config.epsilon_decay_steps, step)
            explore = rng.random(n) < (1.0 if step < config.learning_starts else eps)
            random_actions = rng.integers(0, n_actions, size=n)
            with torch.no_grad():
                greedy_actions = online(torch.as_tensor(obs)).argmax(dim=1).numpy()
            actions = np.where(explore, random_actions, greedy_actions)
            # -- the environments step in their workers while the learner updates (overlap);
            #    the updates of these n steps see the transitions stored before them
            if overlap:
                envs.step_async(actions)
            t0 = time.perf_counter()
            for _ in range(n):
                step += 1
                if step > config.learning_starts and step % config.train_frequency == 0 and len(buffer):
                    b = buffer.sample(config.batch_size, rng)
                    o, nx = torch.as_tensor(b.obs), torch.as_tensor(b.next_obs)
                    r, d = torch.as_tensor(b.rewards), torch.as_tensor(b.terminated)
                    with torch.no_grad():
                        y = double_q_targets(r, d, online(nx), target(nx), config.gamma, config.target_clip)
                    q = online(o).gather(1, torch.as_tensor(b.actions)[:, None]).squeeze(1)
                    loss = torch.nn.functional.huber_loss(q, y, delta=config.huber_delta)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    losses.append(float(loss.detach()))
                    n_updates += 1
                    if n_updates % config.target_update_interval == 0:
                        target.load_state_dict(online.state_dict())
                if step % config.eval_interval == 0:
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
                buffer.add(obs[i], int(actions[i]), float(rewards[i]), real_next, bool(terminated[i]))
                ep_return[i] += float(rewards[i])
                if done:
                    recent_returns = [*recent_returns[-99:], float(ep_return[i])]
                    ep_return[i] = 0.0
                    episodes += 1
            obs = next_obs
            bar.update(n)
            if step % config.checkpoint_interval < n or step >= config.total_steps:
                save_checkpoint()
            if (progress or report is not None) and time.monotonic() >= next_report:
                tell()
                next_report = time.monotonic() + 1.0
        if progress or report is not None:
            tell()
        bar.close()
        save_policy(out / "policy.npz", online, obs_dim, n_actions, config.hidden_sizes,
                    {**meta, "steps": step, "seed": config.seed}, config)
        return TrainResult(out, step, curve, time.perf_counter() - t_start, resumed_from, timing)
    finally:
        envs.close()
        eval_env.close()
        torch.set_num_threads(old_threads)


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
