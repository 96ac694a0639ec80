"""DoubleDQN._update (the fast path: preallocated minibatch, one scaling pass, no next-state
forward passes for an all-terminal minibatch) equals DoubleDQN._update_reference bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from chain_env import Chain

from domains.hooks.rl.dqn import DoubleDQN, DQNConfig, ObservationScaling
from domains.hooks.rl.replay import Batch, ReplayBuffer

OBS_DIM, N_ACTIONS = 7, 5


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The learner's default (DQNConfig.torch_threads); also what keeps these tests quick."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _learner(tmp_path, scaling: ObservationScaling, rewards_zero: float = 0.0, length: int = 3,
             **kw) -> DoubleDQN:
    """A built learner whose replay holds 60 episodes of ``length`` steps, each ending in a
    termination (the hook task's shape), stored through the learner's own n-step path; an
    episode's last reward is -1, +1 or a zero (``rewards_zero``: +0.0 or -0.0), the others
    small movement terms or that zero, as in a sparse task."""
    cfg = DQNConfig(**{"batch_size": 16, "hidden_sizes": (32, 32), "learning_rate": 1e-2, "gamma": 0.9,
                       "target_update_interval": 7, "buffer_size": 1000, "seed": 3, **kw})
    learner = DoubleDQN(cfg, Chain, tmp_path)  # no environment is made
    learner.scaling = scaling
    learner._build(OBS_DIM, N_ACTIONS)
    rng = np.random.default_rng(11)
    for _ in range(60):
        obs = rng.standard_normal(OBS_DIM).astype(np.float32)
        for t in range(length):
            nxt = rng.standard_normal(OBS_DIM).astype(np.float32)
            last = t == length - 1
            r = ((-1.0, 1.0, rewards_zero)[int(rng.integers(3))] if last else
                 float(rng.normal(0, 0.1)) if rng.random() < 0.5 else rewards_zero)
            learner._store(0, obs, int(rng.integers(N_ACTIONS)), r, nxt, last, last)
            obs = nxt
    return learner


def _state(learner: DoubleDQN) -> dict[str, np.ndarray]:
    out = {f"online.{k}": v.numpy().copy() for k, v in learner.online.state_dict().items()}
    out.update({f"target.{k}": v.numpy().copy() for k, v in learner.target.state_dict().items()})
    for pid, st in learner.opt.state_dict()["state"].items():
        out.update({f"adam.{pid}.{k}": np.asarray(v).copy() for k, v in st.items()})
    out["losses"] = np.asarray(learner.losses, np.float64)
    out["rng"] = np.asarray(learner.rng.integers(0, 2**62, size=4))
    return out


def _assert_bitwise(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k


SCALINGS = {
    "identity": ObservationScaling.identity(OBS_DIM),
    "affine": ObservationScaling(np.linspace(-0.5, 0.5, OBS_DIM).astype(np.float32),
                                 np.linspace(0.5, 3.0, OBS_DIM).astype(np.float32)),
}


@pytest.mark.parametrize("scaling", SCALINGS)
@pytest.mark.parametrize("options", [
    {},  # one-step targets: about a third of each minibatch terminates (the full path)
    {"n_step": 3},  # every transition ends its episode: every minibatch skips the next-state passes
    {"n_step": 2, "tau": 0.3, "target_update_interval": 2, "target_clip": None},  # mixed, soft targets
    {"n_step": 3, "target_clip": (-0.5, 0.5)},  # the clip applies to the returns themselves
])
def test_the_fast_update_equals_the_reference_bit_for_bit(tmp_path, scaling, options):
    fast, ref = (_learner(tmp_path / name, SCALINGS[scaling], **options) for name in ("fast", "ref"))
    _assert_bitwise(_state(fast), _state(ref))
    for _ in range(40):
        fast._update()
        ref._update_reference()
    assert fast.n_updates == ref.n_updates == 40
    assert len(set(fast.losses)) > 10  # it learned something: the losses move
    _assert_bitwise(_state(fast), _state(ref))


@pytest.mark.parametrize("zero, passes", [(0.0, 1), (-0.0, 3)])
def test_an_all_terminal_minibatch_skips_the_next_state_passes_unless_a_return_is_minus_zero(
        tmp_path, monkeypatch, zero, passes):
    """One-step episodes (every transition terminates): the update makes one forward pass, the
    trained one, when its returns hold no -0.0; with one (-0.0 + (+0.0 * value) is +0.0, the
    one case where the skipped zero shows) it makes all three. Either way it is the reference's."""
    from domains.hooks.rl import dqn

    calls: list[int] = []
    real = dqn._mlp_forward
    monkeypatch.setattr(dqn, "_mlp_forward", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    fast, ref = (_learner(tmp_path / n, SCALINGS["identity"], rewards_zero=zero, length=1) for n in ("f", "r"))
    for _ in range(10):
        fast._update()
        ref._update_reference()
    assert len(calls) == 10 * passes  # with -0.0 a third of the returns: every minibatch of 16 holds one
    _assert_bitwise(_state(fast), _state(ref))


def test_the_papers_network_and_batch_match_too(tmp_path):
    """3 x 256, batch 128 (the kernels of other matrix sizes): 12 updates, one-step and 3-step."""
    for options in ({}, {"n_step": 3}):
        kw = {"batch_size": 128, "hidden_sizes": (256, 256, 256), "learning_rate": 1e-4, **options}
        fast, ref = (_learner(tmp_path / n, SCALINGS["affine"], **kw) for n in ("f", "r"))
        for _ in range(12):
            fast._update()
            ref._update_reference()
        _assert_bitwise(_state(fast), _state(ref))


def test_sample_into_draws_what_sample_draws():
    rng_data = np.random.default_rng(0)
    for multi in (False, True):
        buf = ReplayBuffer(50, 3, multi_step=multi)
        for _ in range(37):
            buf.add(rng_data.standard_normal(3), int(rng_data.integers(4)), float(rng_data.standard_normal()),
                    rng_data.standard_normal(3), bool(rng_data.random() < 0.3), int(rng_data.integers(1, 4)) if multi else 1)
        a, b = np.random.default_rng(5), np.random.default_rng(5)
        ref = buf.sample(9, a)
        both = np.empty((18, 3), np.float32)
        out = Batch(both[:9], np.empty(9, np.int64), np.empty(9, np.float32), both[9:], np.empty(9, np.float32),
                    np.empty(9, np.int64) if multi else None)
        buf.sample_into(out, b)
        for x, y in zip(ref, out, strict=True):
            assert (x is None and y is None) or np.array_equal(x, y)
        assert a.integers(1 << 30) == b.integers(1 << 30)  # the same draws consumed
