"""D3QN: dueling aggregation, double-DQN targets, the update and its NaN guard."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.learn.config import D3QNConfig, TargetUpdate
from agent.learn.d3qn import D3QN, Diverged, td_targets
from agent.learn.networks import QNetwork, dueling_combine
from agent.learn.replay import Batch


def test_dueling_subtracts_the_mean_over_actions_per_sample():
    v = torch.tensor([[1.0], [10.0]])
    a = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 6.0]])
    q = dueling_combine(v, a)
    # sample 0: mean A = 2 → 1 + (−1, 0, 1); sample 1: mean A = 2 → 10 + (−2, −2, 4)
    assert torch.allclose(q, torch.tensor([[0.0, 1.0, 2.0], [8.0, 8.0, 14.0]]))
    # a batch-mean implementation would give sample 0 the mean of all six A values (2.0)
    # and sample 1 the same: here the per-sample means are equal by construction, so check
    # one where they differ
    a2 = torch.tensor([[0.0, 0.0], [4.0, 8.0]])
    q2 = dueling_combine(torch.zeros(2, 1), a2)
    assert torch.allclose(q2, torch.tensor([[0.0, 0.0], [-2.0, 2.0]]))


def test_network_forward_is_per_sample():
    torch.manual_seed(0)
    net = QNetwork((4, 84, 84), 10)
    x = torch.rand(3, 4, 84, 84)
    q_batch = net(x)
    q_one = torch.cat([net(x[i:i + 1]) for i in range(3)])
    assert q_batch.shape == (3, 10)
    assert torch.allclose(q_batch, q_one, atol=1e-5)
    # the mean over actions of Q equals V for each sample (dueling identity)
    h = net.torso(x)
    assert torch.allclose(q_batch.mean(dim=1), net.value(h).squeeze(1), atol=1e-5)


def test_vector_and_frame_torsos():
    assert QNetwork((4,), 2)(torch.zeros(5, 4)).shape == (5, 2)
    assert QNetwork((84, 84), 3)(torch.zeros(2, 84, 84)).shape == (2, 3)
    with pytest.raises(ValueError):
        QNetwork((2, 3, 4, 5), 2)


def test_double_dqn_target_with_terminal_masking():
    q_online_next = torch.tensor([[1.0, 5.0, 2.0], [9.0, 0.0, 1.0], [0.0, 3.0, 4.0]])
    q_target_next = torch.tensor([[10.0, 20.0, 30.0], [7.0, 8.0, 9.0], [1.0, 2.0, 3.0]])
    rewards = torch.tensor([1.0, -10.0, 0.5])
    terminated = torch.tensor([0.0, 1.0, 0.0])
    y = td_targets(q_online_next, q_target_next, rewards, terminated, gamma=0.9, double_q=True)
    # online argmax: 1, 0, 2 → target values 20, (masked), 3
    assert torch.allclose(y, torch.tensor([1.0 + 0.9 * 20.0, -10.0, 0.5 + 0.9 * 3.0]))
    y_dqn = td_targets(q_online_next, q_target_next, rewards, terminated, 0.9, double_q=False)
    assert torch.allclose(y_dqn, torch.tensor([1.0 + 0.9 * 30.0, -10.0, 0.5 + 0.9 * 3.0]))


def _batch(n=8, obs_shape=(4,), seed=0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(obs=rng.standard_normal((n, *obs_shape)).astype(np.float32),
                 actions=rng.integers(0, 2, n).astype(np.int64),
                 rewards=rng.standard_normal(n).astype(np.float32),
                 next_obs=rng.standard_normal((n, *obs_shape)).astype(np.float32),
                 terminated=(rng.random(n) < 0.3).astype(np.float32),
                 weights=np.ones(n, np.float32), indices=np.arange(n))


def test_update_moves_q_toward_the_target_and_soft_updates_the_target():
    torch.manual_seed(0)
    # γ = 0: the target is the reward alone, so Q must regress onto it
    cfg = D3QNConfig(learning_rate=1e-2, tau_target=0.5, huber_delta=0.0, gamma=0.0)
    agent = D3QN((4,), 2, cfg)
    b = _batch()
    t0 = [p.clone() for p in agent.target.parameters()]
    first = agent.update(b).td_loss
    for _ in range(200):
        last = agent.update(b).td_loss
    assert last < first * 0.05
    assert any(not torch.equal(a, p) for a, p in zip(t0, agent.target.parameters()))
    st = agent.update(b)
    assert st.td_errors.shape == (8,) and np.isfinite(st.td_errors).all()


def test_hard_target_mode_leaves_target_until_copied():
    torch.manual_seed(0)
    agent = D3QN((4,), 2, D3QNConfig(target_update=TargetUpdate.HARD))
    before = [p.clone() for p in agent.target.parameters()]
    agent.update(_batch())
    assert all(torch.equal(a, p) for a, p in zip(before, agent.target.parameters()))
    agent.hard_update()
    assert all(torch.equal(a, p) for a, p in zip(agent.online.parameters(),
                                                 agent.target.parameters()))


def test_importance_weights_scale_the_loss():
    torch.manual_seed(0)
    agent = D3QN((4,), 2, D3QNConfig())
    b = _batch()
    full = agent.update(b, agent.tensors(b)).td_loss
    torch.manual_seed(0)
    agent3 = D3QN((4,), 2, D3QNConfig())
    b.weights[:] = 0.5
    half = agent3.update(b).td_loss
    assert half == pytest.approx(full * 0.5, rel=1e-5)


def test_nan_in_batch_raises_before_the_step():
    torch.manual_seed(0)
    agent = D3QN((4,), 2, D3QNConfig())
    b = _batch()
    b.rewards[3] = np.nan
    before = [p.clone() for p in agent.online.parameters()]
    with pytest.raises(Diverged):
        agent.update(b)
    assert all(torch.equal(a, p) for a, p in zip(before, agent.online.parameters()))


def test_state_dict_round_trip():
    torch.manual_seed(0)
    a = D3QN((4,), 2, D3QNConfig())
    a.update(_batch())
    b = D3QN((4,), 2, D3QNConfig())
    b.load_state_dict(a.state_dict())
    x = np.ones(4, np.float32)
    assert np.array_equal(a.q_values(x), b.q_values(x))
    assert b.updates == 1
    with pytest.raises(ValueError):
        D3QN((5,), 2, D3QNConfig()).load_state_dict(a.state_dict())


def test_set_learning_rate_sets_every_group():
    from agent.learn.config import D3QNConfig
    from agent.learn.schedules import learning_rate_at
    cfg = D3QNConfig(learning_rate=1e-3, learning_rate_end=1e-4, learning_rate_decay_steps=1000)
    q = D3QN((4,), 2, cfg)
    q.set_learning_rate(learning_rate_at(cfg, 500))
    assert q.optimizer.param_groups[0]["lr"] == pytest.approx(5.5e-4)


def _grads_at_step(max_grad_norm: float, b: Batch) -> tuple[list[torch.Tensor], float]:
    """The gradients the optimiser is handed (after clipping) and the reported norm."""
    torch.manual_seed(0)
    agent = D3QN((4,), 2, D3QNConfig(max_grad_norm=max_grad_norm))
    seen: list[torch.Tensor] = []
    agent.optimizer.step = lambda: seen.extend(p.grad.clone() for p in agent.online.parameters())
    stats = agent.update(b)
    return seen, stats.grad_norm


def test_gradient_clip_matches_clip_grad_norm_and_skips_only_a_scale_of_one():
    b = _batch()
    raw, norm = _grads_at_step(0.0, b)  # 0: no clipping at all
    assert norm > 0
    for max_norm in (norm / 4, norm * 4):  # one clips, one does not
        params = [torch.nn.Parameter(torch.zeros_like(g)) for g in raw]
        for p, g in zip(params, raw):
            p.grad = g.clone()
        reported = torch.nn.utils.clip_grad_norm_(params, max_norm)
        got, got_norm = _grads_at_step(max_norm, b)
        assert got_norm == pytest.approx(float(reported), rel=1e-6)
        for p, g in zip(params, got):
            assert torch.equal(p.grad, g)  # bit for bit, clipped or not
        clipped = torch.sqrt(sum((g.double() ** 2).sum() for g in got)).item()
        assert clipped == pytest.approx(min(norm, max_norm), rel=1e-4)


def test_image_batches_come_channels_last_with_the_same_values():
    agent = D3QN((4, 36, 36), 3, D3QNConfig())
    b = _batch(4, (4, 36, 36))
    t = agent.tensors(b)
    for key in ("obs", "next_obs"):
        assert t[key].is_contiguous(memory_format=torch.channels_last)
        assert torch.equal(t[key], torch.as_tensor(getattr(b, key)))
    vec = D3QN((4,), 2, D3QNConfig()).tensors(_batch())
    assert vec["obs"].is_contiguous()
