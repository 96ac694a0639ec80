"""The Q network shared over the actions (``DQNConfig.action_features`` k > 0, network kind
``"per-action-mlp"``): Q(s, a) = MLP([scaled base, scaled block a, one_hot(a)]).

What is checked: a block reaches only its own action's value; the first layer applied in its
three parts equals the MLP on the concatenated rows; the policy file records the kind and its
sizes and the numpy policy computes the torch network's values; the fast update equals the
reference update bit for bit; a resumed run equals an uninterrupted one; the learner
solves a chain whose advancing action is told per action in its observation; bad settings are
typed errors."""

from __future__ import annotations

import zipfile
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from chain_env import Chain

from affordance.archive import read_archive
from domains.hooks.errors import InvalidConfigError
from domains.hooks.rl.agent import DQNPolicy
from domains.hooks.rl.dqn import (
    DoubleDQN,
    DQNConfig,
    DQNTrainingError,
    NetworkSpec,
    ObservationScaling,
    make_q_network,
    save_policy,
    train_dqn,
)
from domains.hooks.rl.dqn import _init_network as init_network

BASE, N_ACTIONS, K = 4, 3, 2
OBS_DIM = BASE + N_ACTIONS * K


@pytest.fixture(autouse=True)
def _one_torch_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _scaling(obs_dim: int = OBS_DIM, base: int = BASE, k: int = K, n_actions: int = N_ACTIONS) -> ObservationScaling:
    """An affine scaling whose block part is the same for every action (as a per-action
    observation's bounds are: one feature's bounds tiled over the actions)."""
    shift = np.concatenate([np.linspace(-0.5, 0.5, base), np.tile(np.linspace(0.1, 0.3, k), n_actions)])
    scale = np.concatenate([np.linspace(0.5, 2.0, base), np.tile(np.linspace(1.0, 3.0, k), n_actions)])
    assert shift.size == obs_dim
    return ObservationScaling(shift.astype(np.float32), scale.astype(np.float32))


def _net(hidden=(16, 16), seed: int = 0):
    net = make_q_network(OBS_DIM, N_ACTIONS, hidden, _scaling(), K)
    init_network(net, torch.Generator().manual_seed(seed))
    return net


def _obs(n: int, seed: int = 0) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).standard_normal((n, OBS_DIM)).astype(np.float32))


def _block(a: int) -> slice:
    return slice(BASE + K * a, BASE + K * (a + 1))


# -- the network ----------------------------------------------------------------------------------
def test_a_block_reaches_its_own_action_only_and_permuting_blocks_permutes_values():
    net = _net()
    x = _obs(32)
    with torch.no_grad():
        q = net(x)
        for a in range(N_ACTIONS):
            y = x.clone()
            y[:, _block(a)] = _obs(32, seed=1)[:, _block(a)]  # another block a
            q2 = net(y)
            others = [b for b in range(N_ACTIONS) if b != a]
            torch.testing.assert_close(q2[:, others], q[:, others], rtol=0, atol=1e-6)  # the others' values stay
            assert (q2[:, a] - q[:, a]).abs().min() > 0  # its own value moves, for every state
        # with the one-hot columns of the first layer zeroed the network treats the actions alike,
        # so permuting the blocks permutes the values
        net.mlp[0].weight[:, BASE + K:] = 0.0
        perm = [2, 0, 1]
        y = x.clone()
        for a, b in enumerate(perm):
            y[:, _block(a)] = x[:, _block(b)]
        torch.testing.assert_close(net(y), net(x)[:, perm], rtol=0, atol=1e-5)


def test_the_split_first_layer_equals_the_mlp_on_the_concatenated_rows():
    net = _net(hidden=(8, 8, 8))
    x = _obs(20, seed=3)
    with torch.no_grad():
        s = (x - net.shift) / net.scale
        rows = torch.cat([s[:, None, :BASE].expand(20, N_ACTIONS, BASE), s[:, BASE:].reshape(20, N_ACTIONS, K),
                          torch.eye(N_ACTIONS).expand(20, N_ACTIONS, N_ACTIONS)], dim=2)
        expected = net.mlp(rows.reshape(20 * N_ACTIONS, -1)).reshape(20, N_ACTIONS)
        torch.testing.assert_close(net(x), expected, rtol=0, atol=1e-5)
        actions = torch.tensor([i % N_ACTIONS for i in range(20)])
        torch.testing.assert_close(net.q_taken(x, actions), expected[torch.arange(20), actions], rtol=0, atol=1e-5)


def test_the_policy_file_records_the_kind_and_numpy_computes_the_torch_values(tmp_path):
    net = _net(hidden=(32, 32, 32), seed=5)
    path = save_policy(tmp_path / "policy.npz", net, OBS_DIM, N_ACTIONS, (32, 32, 32), {"policy_name": "PA"},
                       action_features=K)
    manifest, _ = read_archive(path, expected_format="gam-dqn-policy", supported_versions=(1,))
    spec = manifest["network"]
    assert (spec["kind"], spec["base_size"], spec["action_features"]) == ("per-action-mlp", BASE, K)
    assert spec["layers"][0] == ["mlp.0.weight", "mlp.0.bias"]
    pol = DQNPolicy.load(path)
    assert (pol.obs_dim, pol.n_actions, pol.hidden_sizes) == (OBS_DIM, N_ACTIONS, (32, 32, 32))
    x = (3.0 * _obs(256, seed=7)).numpy()
    with torch.no_grad():
        expected = net(torch.from_numpy(x)).numpy()
    q = pol.q_values(x)
    assert q.shape == (256, N_ACTIONS) and np.abs(q - expected).max() < 1e-5
    rng = np.random.default_rng(0)
    assert [pol.act(o, rng) for o in x] == expected.argmax(axis=1).tolist()
    assert pol.q_values(x[0]).shape == (N_ACTIONS,)


def test_spec_json_reads_both_kinds_and_refuses_others():
    plain = NetworkSpec.for_observation(OBS_DIM, N_ACTIONS, (8,))
    shared = NetworkSpec.for_observation(OBS_DIM, N_ACTIONS, (8,), K)
    assert NetworkSpec.from_json(plain.to_json()) == plain and plain.kind == "mlp"
    assert NetworkSpec.from_json(shared.to_json()) == shared and shared.shapes == [(8, BASE + K + N_ACTIONS), (1, 8)]
    with pytest.raises(DQNTrainingError, match="'conv'"):
        NetworkSpec.from_json({**plain.to_json(), "kind": "conv"})
    with pytest.raises(DQNTrainingError, match="base_size"):
        NetworkSpec.from_json({**shared.to_json(), "base_size": BASE + 1})
    with pytest.raises(DQNTrainingError, match="unreadable"):
        NetworkSpec.from_json({k: v for k, v in shared.to_json().items() if k != "action_features"})
    with pytest.raises(DQNTrainingError, match="cannot end with"):
        NetworkSpec.for_observation(5, 3, (8,), 2)


def test_bad_settings_are_typed_errors(tmp_path):
    with pytest.raises(InvalidConfigError):
        DQNConfig(action_features=-1)
    # the chain's observation (5 numbers) cannot hold 2 blocks of 3
    with pytest.raises(InvalidConfigError, match="action_features 3"):
        train_dqn(Chain, DQNConfig(total_steps=5, action_features=3, hidden_sizes=(8,)), tmp_path / "x",
                  progress=False)


class _ChainOddBounds(Chain):
    """The chain with bounds that differ number by number: no per-action blocks."""

    def __init__(self) -> None:
        super().__init__()
        self.observation_space = gymnasium.spaces.Box(0.0, np.arange(1.0, 6.0, dtype=np.float32), (5,), np.float32)


def test_an_observation_without_per_action_blocks_is_refused(tmp_path):
    with pytest.raises(InvalidConfigError, match="not per-action blocks"):
        train_dqn(_ChainOddBounds, DQNConfig(total_steps=5, action_features=2, hidden_sizes=(8,)), tmp_path / "x",
                  progress=False)


def test_train_dqn_action_features_is_a_run_setting():
    """``--set train.dqn.action_features=10`` reaches the learner's configuration."""
    from domains.hooks.experiments.config import DQNOverrides, apply_settings

    data = apply_settings({}, ["train.dqn.action_features=10", "train.observation=egocentric-sweep"])
    over = DQNOverrides(**data["train"]["dqn"])
    assert DQNConfig(**over.keywords()).action_features == 10
    assert DQNOverrides().model_dump() == {}  # not given: not in the run's fingerprinted JSON


# -- the update -----------------------------------------------------------------------------------
def _learner(tmp_path: Path, **kw) -> DoubleDQN:
    cfg = DQNConfig(**{"batch_size": 16, "hidden_sizes": (32, 32), "learning_rate": 1e-2, "gamma": 0.9,
                       "target_update_interval": 7, "buffer_size": 1000, "seed": 3, "action_features": K, **kw})
    learner = DoubleDQN(cfg, Chain, tmp_path)  # no environment is made
    learner.scaling = _scaling()
    learner._build(OBS_DIM, N_ACTIONS)
    rng = np.random.default_rng(11)
    for _ in range(60):
        obs = rng.standard_normal(OBS_DIM).astype(np.float32)
        for t in range(3):
            nxt = rng.standard_normal(OBS_DIM).astype(np.float32)
            last = t == 2
            r = float(rng.choice([-1.0, 1.0, 0.0])) if last else float(rng.normal(0, 0.1))
            learner._store(0, obs, int(rng.integers(N_ACTIONS)), r, nxt, last, last)
            obs = nxt
    return learner


def _state(learner: DoubleDQN) -> list[bytes]:
    out = [v.numpy().tobytes() for net in (learner.online, learner.target) for v in net.state_dict().values()]
    out += [np.asarray(v).tobytes() for st in learner.opt.state_dict()["state"].values() for v in st.values()]
    return [*out, np.asarray(learner.losses, np.float64).tobytes()]


@pytest.mark.parametrize("options", [{}, {"n_step": 3}, {"n_step": 2, "tau": 0.3, "target_update_interval": 2}])
def test_the_fast_update_equals_the_reference_bit_for_bit(tmp_path, options):
    fast, ref = (_learner(tmp_path / n, **options) for n in ("fast", "ref"))
    assert _state(fast) == _state(ref)
    for _ in range(30):
        fast._update()
        ref._update_reference()
    assert len(set(fast.losses)) > 10
    assert _state(fast) == _state(ref)


# -- training -------------------------------------------------------------------------------------
class ChainChoice(gymnasium.Env):
    """A 5-state chain with 3 actions: at each step one action, drawn afresh from the episode's
    generator, moves right and the others move left (or stay at 0); reaching state 4 pays +1 and
    terminates; at most 20 steps. The observation is the state one-hot, then per action a block
    [1 if it moves right else 0, 1 if it moves left else 0]: the shared network reads which
    action advances from each action's own block. The optimal episode takes 4 steps."""

    N, A = 5, 3

    def __init__(self) -> None:
        self.observation_space = gymnasium.spaces.Box(0.0, 1.0, (self.N + 2 * self.A,), np.float32)
        self.action_space = gymnasium.spaces.Discrete(self.A)
        self.s = self.t = self.right = 0

    def _obs(self) -> np.ndarray:
        o = np.zeros(self.N + 2 * self.A, np.float32)
        o[self.s] = 1.0
        for a in range(self.A):
            o[self.N + 2 * a + (0 if a == self.right else 1)] = 1.0
        return o

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.t = 0, 0
        self.right = int(self.np_random.integers(self.A))
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        self.s = min(self.s + 1, self.N - 1) if int(action) == self.right else max(self.s - 1, 0)
        self.right = int(self.np_random.integers(self.A))
        done = self.s == self.N - 1
        return self._obs(), 1.0 if done else 0.0, done, self.t >= 20 and not done, {}


def _choice_config(**kw) -> DQNConfig:
    base = {"total_steps": 1500, "learning_starts": 200, "buffer_size": 5000, "batch_size": 32,
            "learning_rate": 1e-3, "gamma": 0.9, "target_update_interval": 50, "epsilon_decay_steps": 600,
            "hidden_sizes": (32, 32), "eval_interval": 500, "eval_episodes": 5, "checkpoint_interval": 500,
            "seed": 0, "action_features": 2}
    return DQNConfig(**{**base, **kw})


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with zipfile.ZipFile(path) as z:
        return {n: np.lib.format.read_array(z.open(n)) for n in z.namelist() if n.endswith(".npy")}


@pytest.mark.slow
def test_the_shared_network_solves_a_chain_told_per_action(tmp_path):
    res = train_dqn(ChainChoice, _choice_config(), tmp_path / "c", progress=False)
    assert res.curve[-1]["return"] == 1.0 and res.curve[-1]["length"] == 4.0  # every greedy episode optimal
    pol = DQNPolicy.load(tmp_path / "c" / "policy.npz")
    assert pol.spec is not None and pol.spec.kind == "per-action-mlp"
    env = ChainChoice()
    obs, _ = env.reset(seed=123)
    for _ in range(4):  # the saved policy follows the advancing action too
        assert pol.act(obs, np.random.default_rng(0)) == env.right
        obs, *_ = env.step(pol.act(obs, np.random.default_rng(0)))


@pytest.mark.slow
def test_resume_of_the_shared_network_is_bitwise(tmp_path):
    """Interrupted at a checkpoint between two evaluations and resumed: the same curve bytes,
    policy and checkpoint as one uninterrupted run (n-step returns and soft targets too)."""
    kw = {"checkpoint_interval": 300, "eval_interval": 400, "n_step": 2, "tau": 0.5, "target_update_interval": 10}
    train_dqn(ChainChoice, _choice_config(total_steps=900, **kw), tmp_path / "straight", progress=False)
    for total in (600, 900):
        res = train_dqn(ChainChoice, _choice_config(total_steps=total, **kw), tmp_path / "parts", progress=False)
    assert res.resumed_from == 600
    straight, parts = tmp_path / "straight", tmp_path / "parts"
    assert (parts / "curve.csv").read_bytes() == (straight / "curve.csv").read_bytes()
    for name in ("policy.npz", "checkpoint.npz"):
        a, b = _arrays(parts / name), _arrays(straight / name)
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a), name
    with pytest.raises(DQNTrainingError, match="action_features"):  # the plain network's run is another run
        train_dqn(ChainChoice, _choice_config(total_steps=1200, **{**kw, "action_features": 0}), parts,
                  progress=False)
