"""Domain network D(s, a) and its learner (agent/learn/domain.py)."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from agent.learn.domain import DomainConfig, DomainLearner, DomainNetwork, state_features


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Small networks on a shared 2-core machine: one thread is faster than oversubscription."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_state_features_pools_the_newest_frame():
    frames = torch.zeros(2, 4, 4)
    frames[0] = torch.rand(4, 4)  # older frame: must be ignored
    frames[1] = torch.arange(16.0).reshape(4, 4)
    features = state_features(frames, (2, 2))
    # 2x2 block means of [[0..3], [4..7], [8..11], [12..15]], row-major
    assert torch.equal(features, torch.tensor([[2.5, 4.5, 10.5, 12.5]]))
    batch = torch.stack([frames, frames.flip(0)])  # second: the random frame is the newest
    pooled = state_features(batch, (2, 2))
    assert pooled.shape == (2, 4)
    assert torch.equal(pooled[0], features[0])
    assert torch.allclose(pooled[1], frames[0].reshape(2, 2, 2, 2).mean(dim=(1, 3)).flatten())
    assert state_features(torch.zeros(4, 84, 84)).shape == (1, 256)


def test_state_features_of_vectors_are_the_vectors():
    obs = torch.randn(3, 4)
    assert torch.equal(state_features(obs), obs)
    assert torch.equal(state_features(obs[0]), obs[:1])
    assert torch.equal(state_features(np.ones(4, dtype=np.float32)), torch.ones(1, 4))
    with pytest.raises(ValueError):
        state_features(torch.zeros(1, 1, 2, 3, 3))


@pytest.mark.parametrize("obs_shape, feature_dim", [((4, 84, 84), 256), ((4,), 4)])
def test_output_shapes(obs_shape, feature_dim):
    learner = DomainLearner(obs_shape, 5, DomainConfig())
    assert learner.net.feature_dim == feature_dim
    obs = torch.rand(3, *obs_shape)
    with torch.no_grad():
        out = learner.net(obs, torch.tensor([0, 4, 2]))
    assert out.shape == (3, feature_dim)
    if len(obs_shape) == 3:
        assert learner.net.encoding_dim == 32 * 3 * 3  # pooled to ICM's 42x42 input
        full = DomainLearner(obs_shape, 5, DomainConfig(input_hw=None))
        assert full.net.encoding_dim == 32 * 6 * 6
        assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0  # sigmoid
    pred = learner.predict_all_actions(obs[0].numpy())
    assert pred.shape == (5, feature_dim) and pred.dtype == np.float64


@pytest.mark.parametrize("obs_shape", [(4, 20, 20), (6,)])
def test_predict_all_actions_equals_forward_per_action(obs_shape):
    torch.manual_seed(0)
    net = DomainNetwork(obs_shape, 5, DomainConfig(feature_hw=(4, 4), hidden=32))
    obs = torch.rand(*obs_shape)
    with torch.no_grad():
        all_actions = net.predict_all_actions(obs)
        assert torch.equal(net.predict_all_actions(obs[None]), all_actions)
        for a in range(5):
            single = net(obs[None], torch.tensor([a]))
            assert torch.allclose(all_actions[a], single[0], atol=1e-6)


def vector_batch(gen: torch.Generator, n: int):
    """Deterministic dynamics: next = obs + a shift chosen by the action."""
    shifts = torch.tensor([[0.5, 0.0, 0.0, 0.0], [0.0, -0.5, 0.0, 0.0], [0.0, 0.0, 0.5, -0.5]])
    obs = torch.rand(n, 4, generator=gen) * 2 - 1
    actions = torch.randint(0, 3, (n,), generator=gen)
    return obs, actions, obs + shifts[actions]


def test_learns_vector_dynamics():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    learner = DomainLearner((4,), 3, DomainConfig(hidden=64))
    losses = [learner.update(*vector_batch(gen, 64)) for _ in range(300)]
    assert np.mean(losses[-10:]) < np.mean(losses[:5]) / 10
    obs, actions, next_obs = vector_batch(gen, 1)
    pred = learner.predict_all_actions(obs[0])
    assert int(np.argmin(np.abs(pred - next_obs.numpy()).sum(1))) == int(actions[0])


def image_batch(gen: torch.Generator, n: int):
    """Stack-2 16x16 frames with a bright 4x4 square; the action moves it (left, right, down)
    by 2 pixels in the next frame."""
    moves = [(0, -2), (0, 2), (2, 0)]
    obs = torch.zeros(n, 2, 16, 16)
    next_obs = torch.zeros(n, 2, 16, 16)
    actions = torch.randint(0, 3, (n,), generator=gen)
    pos = torch.randint(2, 10, (n, 2), generator=gen)
    for i in range(n):
        r, c = (int(v) for v in pos[i])
        dr, dc = moves[int(actions[i])]
        obs[i, 0, r - 1:r + 3, c + 1:c + 5] = 1.0  # older frame (ignored by the target)
        obs[i, 1, r:r + 4, c:c + 4] = 1.0
        next_obs[i, 0] = obs[i, 1]
        next_obs[i, 1, r + dr:r + dr + 4, c + dc:c + dc + 4] = 1.0
    return obs, actions, next_obs


def test_learns_tiny_image_dynamics():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(2)
    learner = DomainLearner((2, 16, 16), 3, DomainConfig(feature_hw=(8, 8), hidden=128))
    losses = [learner.update(*image_batch(gen, 32)) for _ in range(150)]
    assert np.mean(losses[-10:]) < np.mean(losses[:5]) / 4


def test_state_dict_round_trip():
    gen = torch.Generator().manual_seed(3)
    torch.manual_seed(0)
    original = DomainLearner((4,), 3, DomainConfig(hidden=32))
    for _ in range(5):
        original.update(*vector_batch(gen, 16))
    state = copy.deepcopy(original.state_dict())
    torch.manual_seed(1)  # different initial weights
    restored = DomainLearner((4,), 3, DomainConfig(hidden=32))
    restored.load_state_dict(state)
    probe = torch.rand(4)
    np.testing.assert_array_equal(restored.predict_all_actions(probe),
                                  original.predict_all_actions(probe))
    adam_a = original.optimizer.state_dict()["state"]
    adam_b = restored.optimizer.state_dict()["state"]
    assert adam_a.keys() == adam_b.keys()
    for key in adam_a:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(adam_a[key][name], adam_b[key][name])
    batch = vector_batch(gen, 16)
    assert original.update(*batch) == restored.update(*batch)
    np.testing.assert_array_equal(restored.predict_all_actions(probe),
                                  original.predict_all_actions(probe))
    with pytest.raises(ValueError, match="n_actions"):
        DomainLearner((4,), 4, DomainConfig(hidden=32)).load_state_dict(state)
    with pytest.raises(ValueError, match="obs_shape"):
        DomainLearner((5,), 3, DomainConfig(hidden=32)).load_state_dict(state)


def test_non_finite_loss_raises_before_stepping():
    learner = DomainLearner((4,), 3, DomainConfig(hidden=16))
    before = copy.deepcopy(learner.net.state_dict())
    obs = torch.zeros(8, 4)
    obs[3, 1] = float("nan")
    with pytest.raises(FloatingPointError):
        learner.update(obs, torch.zeros(8, dtype=torch.int64), torch.zeros(8, 4))
    for name, value in learner.net.state_dict().items():
        assert torch.equal(value, before[name])
    assert not learner.optimizer.state_dict()["state"]  # Adam never stepped


@pytest.mark.parametrize("kwargs", [
    {"feature_hw": (16,)}, {"feature_hw": (0, 16)}, {"feature_hw": (16.0, 16)}, {"hidden": 0},
    {"learning_rate": 0.0}, {"learning_rate": float("inf")},
])
def test_bad_config_raises(kwargs):
    with pytest.raises(ValueError):
        DomainConfig(**kwargs)


def test_bad_shapes_raise():
    net = DomainNetwork((4,), 3, DomainConfig(hidden=16))
    with pytest.raises(ValueError):
        net(torch.zeros(2, 5), torch.zeros(2, dtype=torch.int64))
    with pytest.raises(ValueError):
        net(torch.zeros(2, 4), torch.zeros(3, dtype=torch.int64))
    with pytest.raises(ValueError):
        net.predict_all_actions(torch.zeros(2, 4))
    with pytest.raises(ValueError):
        DomainNetwork((4, 4), 3, DomainConfig())
