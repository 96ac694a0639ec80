"""Gymnasium adapters: a rollout simulator, a decision-rule wrapper and an action mask.

:class:`GymSimulator` turns any Gymnasium environment whose state can be saved and restored
into a :class:`~affordance.RolloutSimulator` for :func:`~affordance.estimate_consequences` and
:func:`~affordance.evaluation.evaluate`. The state is read and written on ``env.unwrapped``:

=================  ============================================  ==========================
family             saved state                                   restored by
=================  ============================================  ==========================
MuJoCo             ``mj_getState(model, data, mjSTATE_INTEGRATION)``  ``mj_setState``, then
                   (time, qpos, qvel, act, warm start, controls,      ``mj_forward`` (as
                   mocap, user data)                                  ``MujocoEnv.set_state``)
toy text           ``unwrapped.s`` (FrozenLake, CliffWalking, Taxi)  assignment
classic control    a copy of ``unwrapped.state`` (CartPole,          assignment of a copy
                   Pendulum, Acrobot, MountainCar)
=================  ============================================  ==========================

(what each holds: docs/reference.md, *Gymnasium and MuJoCo state*), or a pair
``get_state(unwrapped) -> value`` / ``set_state(unwrapped, value)`` of your own for any other
environment. Python-side state outside these (a counter of the env's own) is not
saved: pass your own pair when the env has any.

A state is a :class:`GymState`: the saved value, the observation the agent saw there, and
where it came from (the episode's reset seed as ``group``, the step). ``reset_to(state, rng)``
first calls ``env.reset(seed=...)`` with a seed drawn from ``rng`` (so the env's own randomness,
slippery ice for instance, is reseeded from the rollout's generator and wrappers such as
``TimeLimit`` start counting afresh), then writes the saved value; it returns the saved
observation. A rollout ends when the env terminates or truncates, or after ``horizon`` actions
(the first action included; default: the env's ``max_episode_steps``). ``measure()`` hands the
finished :class:`Episode` to your measurement function, ``measure(episode) -> {name: value}``.

:class:`AffordanceWrapper` applies a decision rule (``rule.choose(X) -> Choice``,
:mod:`affordance.selection`) in an agent's loop; :func:`action_mask` returns a
``mask_fn(env) -> (n,) bool`` in the form sb3-contrib's ``ActionMasker(env, mask_fn)`` expects.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np

from affordance.errors import InvalidInputError
from affordance.rollouts import PolicyLike, as_policy

__all__ = ["AffordanceWrapper", "Episode", "GymSimulator", "GymState", "action_mask", "state_accessors"]

StateGetter = Callable[[Any], Any]
StateSetter = Callable[[Any, Any], None]
Features = Callable[[Any, Any], Any]


@dataclass(frozen=True, eq=False)
class GymState:
    """A saved environment state: ``physics`` (what the getter returned), the ``observation``
    the agent saw in it, the reset seed of the episode it came from (``group``, None if
    unknown) and the number of actions taken in that episode before it (``step``).

    States compare and hash by identity (their arrays have no single truth value), so they
    can key a cache or a set."""

    observation: Any
    physics: Any
    group: int | None = None
    step: int = 0


@dataclass(frozen=True, eq=False)
class Episode:
    """One rollout from ``start``: T actions, T + 1 observations (the start's first), T rewards
    and infos; ``terminated`` / ``truncated`` as the env reported its last step (``truncated``
    is also True when the simulator's horizon ended the episode)."""

    start: GymState
    observations: tuple[Any, ...]
    actions: tuple[Any, ...]
    rewards: np.ndarray  # (T,)
    terminated: bool
    truncated: bool
    infos: tuple[Mapping[str, Any], ...]

    @property
    def length(self) -> int:
        """T, the number of actions taken."""
        return len(self.actions)

    @property
    def total_reward(self) -> float:
        """The undiscounted return, the sum of the rewards."""
        return float(self.rewards.sum())

    @property
    def final_observation(self) -> Any:
        return self.observations[-1]

    @property
    def final_info(self) -> Mapping[str, Any]:
        return self.infos[-1] if self.infos else {}


def _is_mujoco(unwrapped: Any) -> bool:
    model, data = getattr(unwrapped, "model", None), getattr(unwrapped, "data", None)
    if model is None or data is None:
        return False
    try:
        import mujoco
    except ImportError:  # pragma: no cover - mujoco is a dependency of the project
        return False
    return isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData)


def _mujoco_get(unwrapped: Any) -> np.ndarray:
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    buf = np.empty(mujoco.mj_stateSize(unwrapped.model, spec))  # (size,)
    mujoco.mj_getState(unwrapped.model, unwrapped.data, buf, spec)
    buf.setflags(write=False)  # a saved state is never changed in place
    return buf


def _mujoco_set(unwrapped: Any, value: np.ndarray) -> None:
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    mujoco.mj_setState(unwrapped.model, unwrapped.data, np.asarray(value, dtype=np.float64), spec)
    mujoco.mj_forward(unwrapped.model, unwrapped.data)


def _toy_get(unwrapped: Any) -> int:
    return int(unwrapped.s)


def _toy_set(unwrapped: Any, value: Any) -> None:
    unwrapped.s = int(value)


def _classic_get(unwrapped: Any) -> Any:
    return copy.deepcopy(unwrapped.state)


def _classic_set(unwrapped: Any, value: Any) -> None:
    unwrapped.state = copy.deepcopy(value)


def state_accessors(env: Any) -> tuple[StateGetter, StateSetter]:
    """The automatic ``(get_state, set_state)`` pair for ``env`` (module docstring), both on
    ``env.unwrapped``. Raises :class:`~affordance.errors.InvalidInputError` naming the env when
    none applies. ``state`` is only readable after ``env.reset()`` on classic-control envs."""
    unwrapped = getattr(env, "unwrapped", env)
    if _is_mujoco(unwrapped):
        return _mujoco_get, _mujoco_set
    if hasattr(unwrapped, "s"):
        return _toy_get, _toy_set
    if hasattr(unwrapped, "state"):
        return _classic_get, _classic_set
    raise InvalidInputError(
        f"cannot save and restore the state of {type(unwrapped).__name__}: it is not a MuJoCo env "
        "(model/data), has no toy-text 's' and no classic-control 'state' (after reset); pass "
        "get_state(unwrapped) -> value and set_state(unwrapped, value)")


def _current_observation(unwrapped: Any) -> Any:
    """The observation of ``unwrapped``'s current state, as its ``step`` would return it (for the
    action mask, which sees the env but not the last observation). Observation wrappers are not
    applied."""
    for name in ("_get_obs", "_get_ob"):
        fn = getattr(unwrapped, name, None)
        if callable(fn):
            return fn()
    if hasattr(unwrapped, "s"):
        return int(unwrapped.s)
    if hasattr(unwrapped, "state"):
        return np.array(unwrapped.state, dtype=np.float32)
    raise InvalidInputError(f"cannot read the current observation of {type(unwrapped).__name__}")


def _seed_from(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31 - 1))


class GymSimulator:
    """A :class:`~affordance.RolloutSimulator` for a Gymnasium env (module docstring).

    Args:
        env: a ``gymnasium.Env``, or a function of no arguments that makes one (then the
            simulator pickles without its env, for worker processes, and makes it on first use).
        measure: ``measure(episode: Episode) -> {name: value}``, the outcome of a rollout.
        horizon: at most this many actions per rollout (default the env's
            ``spec.max_episode_steps``; required when the env has none).
        get_state, set_state: your own ``get_state(unwrapped) -> value`` and
            ``set_state(unwrapped, value)``; both or neither (default :func:`state_accessors`).
    """

    def __init__(self, env: Any, measure: Callable[[Episode], Mapping[str, float]], horizon: int | None = None,
                 get_state: StateGetter | None = None, set_state: StateSetter | None = None) -> None:
        if not callable(measure):
            raise InvalidInputError(f"measure must be a function episode -> dict, got {type(measure).__name__}")
        if (get_state is None) != (set_state is None):
            raise InvalidInputError("pass both get_state and set_state, or neither")
        if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int | np.integer)
                                    or horizon < 1):
            raise InvalidInputError(f"horizon must be an integer >= 1 or None, got {horizon!r}")
        is_env = hasattr(env, "step") and hasattr(env, "reset")
        if not is_env and not callable(env):
            raise InvalidInputError(f"env must be a gymnasium.Env or a function making one, got {type(env).__name__}")
        self._factory: Callable[[], Any] | None = None if is_env else env
        self._env: Any = env if is_env else None
        self._measure = measure
        self._horizon = None if horizon is None else int(horizon)
        self._accessors: tuple[StateGetter, StateSetter] | None = (
            None if get_state is None else (get_state, set_state))  # type: ignore[assignment]
        self._episode: dict[str, Any] | None = None

    # -- the env and its state ------------------------------------------------------------
    @property
    def env(self) -> gymnasium.Env:
        """The environment (made on first use when a factory was given)."""
        if self._env is None:
            assert self._factory is not None
            self._env = self._factory()
        return self._env

    @property
    def horizon(self) -> int:
        if self._horizon is not None:
            return self._horizon
        spec = getattr(self.env, "spec", None)
        steps = getattr(spec, "max_episode_steps", None)
        if steps is None:
            raise InvalidInputError(f"{type(self.env.unwrapped).__name__} has no max_episode_steps; "
                                    "pass GymSimulator(..., horizon=N)")
        return int(steps)

    def _access(self) -> tuple[StateGetter, StateSetter]:
        if self._accessors is None:
            self._accessors = state_accessors(self.env)
        return self._accessors

    def capture(self, observation: Any, group: int | None = None, step: int = 0) -> GymState:
        """The env's current state as a :class:`GymState`, with the observation the agent saw."""
        return GymState(observation=observation, physics=self._access()[0](self.env.unwrapped), group=group,
                        step=step)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_episode"] = None
        if self._factory is not None:  # remade on first use in the worker
            state["_env"] = None
        return state

    # -- RolloutSimulator ---------------------------------------------------------------------
    def reset_to(self, state: GymState, rng: np.random.Generator) -> Any:
        """Restore ``state`` (the env reseeded from ``rng`` first); return its observation."""
        if not isinstance(state, GymState):
            raise InvalidInputError(f"GymSimulator.reset_to expects a GymState (from capture or sample_states), "
                                    f"got {type(state).__name__}")
        env = self.env
        env.reset(seed=_seed_from(rng))
        self._access()[1](env.unwrapped, state.physics)
        self._episode = {"start": state, "observations": [state.observation], "actions": [], "rewards": [],
                         "infos": [], "terminated": False, "truncated": False}
        return state.observation

    def step(self, action: Any) -> tuple[Any, bool]:
        ep = self._episode
        if ep is None:
            raise InvalidInputError("GymSimulator.step before reset_to")
        if ep["terminated"] or ep["truncated"]:
            raise InvalidInputError("GymSimulator.step after the episode ended; call reset_to first")
        obs, reward, terminated, truncated, info = self.env.step(action)
        ep["observations"].append(obs)
        ep["actions"].append(action)
        ep["rewards"].append(float(reward))
        ep["infos"].append(info)
        ep["terminated"] = bool(terminated)
        ep["truncated"] = bool(truncated) or (not terminated and len(ep["actions"]) >= self.horizon)
        return obs, ep["terminated"] or ep["truncated"]

    def episode(self) -> Episode:
        """The rollout since the last ``reset_to``."""
        ep = self._episode
        if ep is None:
            raise InvalidInputError("GymSimulator.episode before reset_to")
        return Episode(start=ep["start"], observations=tuple(ep["observations"]), actions=tuple(ep["actions"]),
                       rewards=np.asarray(ep["rewards"], dtype=np.float64), terminated=ep["terminated"],
                       truncated=ep["truncated"], infos=tuple(ep["infos"]))

    def measure(self) -> Mapping[str, float]:
        return self._measure(self.episode())

    # -- states to decide in ------------------------------------------------------------------
    def sample_states(self, policy: PolicyLike, n_episodes: int, seed: int, every: int = 1,
                      skip: int = 0) -> list[GymState]:
        """States visited by ``policy`` (a :class:`~affordance.BaselinePolicy` or a callable) in
        ``n_episodes`` fresh episodes: episode e is reset with the seed
        ``SeedSequence(seed, spawn_key=(e,))`` draws (its ``group``) and acts with a generator
        from the same sequence; the states after ``skip``, ``skip + every``, ... actions are kept
        until the episode ends or ``horizon`` actions were taken."""
        for name, value, low in (("n_episodes", n_episodes, 1), ("every", every, 1), ("skip", skip, 0)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise InvalidInputError(f"{name} must be an integer >= {low}, got {value!r}")
        pi = as_policy(policy)
        env, horizon, states = self.env, self.horizon, []
        for e in range(int(n_episodes)):
            ss = np.random.SeedSequence(seed, spawn_key=(e,))
            reset_seed = int(ss.generate_state(1)[0] & 0x7FFFFFFF)
            rng = np.random.default_rng(ss)
            obs, _ = env.reset(seed=reset_seed)
            start = getattr(pi, "start_episode", None)
            if callable(start):  # a policy with memory (affordance.policies) starts its episode
                start()
            for t in range(horizon):
                if t >= skip and (t - skip) % every == 0:
                    states.append(self.capture(obs, group=reset_seed, step=t))
                obs, _, terminated, truncated, _ = env.step(pi.act(obs, rng))
                if terminated or truncated:
                    break
        return states

    def __repr__(self) -> str:
        what = repr(self._env) if self._env is not None else f"factory={self._factory!r}"
        return f"GymSimulator({what}, horizon={self._horizon})"


def _candidate_rows(features: Features, state: Any, actions: Sequence[Any]) -> np.ndarray:
    rows = [np.asarray(features(state, a), dtype=np.float64).reshape(-1) for a in actions]
    return np.stack(rows)  # (k, d)


class AffordanceWrapper(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Apply a decision rule in an agent's loop.

    Every ``step(action)``: the candidates are the agent's ``action`` followed by the
    proposals (``proposals(state, rng) -> actions``, e.g.
    :class:`~affordance.evaluation.Proposals`; default: ``k - 1`` actions drawn from the action
    space), their feature rows are ``features(state, a)`` with ``state`` the current
    :class:`GymState`, and the env executes the candidate ``rule.choose(X)`` picks. When the
    rule abstains (no candidate accepted and no fallback), the agent's own action is executed.
    ``info["affordance"]`` reports ``chosen`` (the candidate index, 0 = the agent's action, None
    if the rule abstained), ``accepted`` (the choice passed the rule's test, not a fallback),
    ``n_drawn`` (candidates the rule examined), ``replaced`` (an action other than the agent's
    was executed) and ``action`` (the executed action).

    The proposals' generator is reseeded by ``reset(seed=s)`` from ``SeedSequence(s,
    spawn_key=(1,))`` (not the env's own stream), else drawn once from fresh entropy.
    """

    def __init__(self, env: gymnasium.Env, rule: Any, features: Features,
                 proposals: Callable[[Any, np.random.Generator], Sequence[Any]] | None = None, k: int = 8,
                 get_state: StateGetter | None = None) -> None:
        gymnasium.utils.RecordConstructorArgs.__init__(self, rule=rule, features=features, proposals=proposals, k=k,
                                                       get_state=get_state)
        gymnasium.Wrapper.__init__(self, env)
        if not callable(getattr(rule, "choose", None)):
            raise InvalidInputError(f"rule must have choose(X) -> Choice, got {type(rule).__name__}")
        if not callable(features):
            raise InvalidInputError(f"features must be a function (state, action) -> row, got {type(features).__name__}")
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise InvalidInputError(f"k must be an integer >= 1, got {k!r}")
        self.rule, self.features, self.proposals, self.k = rule, features, proposals, k
        self._get = get_state
        self._rng = np.random.default_rng()
        self._obs: Any = None
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
        self._obs, self._t = obs, 0
        return obs, info

    def _candidates(self, state: GymState, action: Any) -> list[Any]:
        if self.proposals is not None:
            return [action, *self.proposals(state, self._rng)]
        space = self.env.action_space
        space.seed(_seed_from(self._rng))
        return [action, *(space.sample() for _ in range(self.k - 1))]

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise InvalidInputError("AffordanceWrapper.step before reset")
        if self._get is None:
            self._get = state_accessors(self.env)[0]
        state = GymState(observation=self._obs, physics=self._get(self.env.unwrapped), step=self._t)
        candidates = self._candidates(state, action)
        choice = self.rule.choose(_candidate_rows(self.features, state, candidates))
        index = None if choice.index is None else int(choice.index)
        executed = action if index is None else candidates[index]
        obs, reward, terminated, truncated, info = self.env.step(executed)
        info = dict(info)
        info["affordance"] = {"chosen": index, "accepted": bool(choice.accepted), "n_drawn": int(choice.n_drawn),
                              "replaced": index not in (None, 0), "action": executed}
        self._obs, self._t = obs, self._t + 1
        return obs, reward, terminated, truncated, info


def action_mask(rule: Any, features: Features, get_state: StateGetter | None = None) -> Callable[[Any], np.ndarray]:
    """``mask_fn(env) -> (n,) bool`` for a ``Discrete(n)`` action space, as sb3-contrib's
    ``ActionMasker(env, mask_fn)`` and ``MaskablePPO`` expect.

    ``rule`` is a filter (``accept(X) -> (n,) bool``, e.g.
    :class:`~affordance.filters.IntentFilter`): action a is allowed when its row
    ``features(state, start + a)`` is accepted; or a decision rule (``choose(X)``): only its
    choice is allowed. ``state`` is the env's current :class:`GymState`, its observation read
    from the unwrapped env (``_get_obs()``, toy-text ``s``, classic-control ``state``; no
    observation wrapper applied). When nothing is allowed every action is (a mask with no True
    entry cannot be sampled from); the rule is then no help in this state.
    """
    accept = getattr(rule, "accept", None)
    choose = getattr(rule, "choose", None)
    if not callable(accept) and not callable(choose):
        raise InvalidInputError(f"action_mask needs a filter (accept) or a rule (choose), got {type(rule).__name__}")

    def mask_fn(env: Any) -> np.ndarray:
        space = env.action_space
        n, start = getattr(space, "n", None), int(getattr(space, "start", 0))
        if n is None or getattr(space, "shape", None) != ():
            raise InvalidInputError(f"action_mask needs a Discrete action space, got {space!r}")
        unwrapped = env.unwrapped
        getter = get_state if get_state is not None else state_accessors(env)[0]
        state = GymState(observation=_current_observation(unwrapped), physics=getter(unwrapped))
        X = _candidate_rows(features, state, [start + a for a in range(int(n))])  # (n, d)
        if callable(accept):
            mask = np.asarray(accept(X), dtype=bool).reshape(-1)
        else:
            mask = np.zeros(int(n), dtype=bool)
            index = rule.choose(X).index
            if index is not None:
                mask[int(index)] = True
        return mask if mask.any() else np.ones(int(n), dtype=bool)

    return mask_fn
