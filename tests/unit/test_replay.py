"""FrameReplay (agent/learn/replay.py): stacks equal gymnasium's FrameStackObservation's, rank-based
prioritized sampling and IS weights against hand-computed values, checkpoints, errors, memory."""
from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.wrappers import FrameStackObservation

from agent.learn.replay import Batch, FrameReplay, ReplayConfig, StorageDtype

EPISODE_LENGTHS = (1, 1, 1, 2, 3, 5, 8, 13)  # many short episodes: padding and the start ring


class RandomFrames(gym.Env):
    """Random (8, 8) float32 frames in [0, 1]; episodes of random length ending at random in
    terminated or truncated; reward random."""

    observation_space = gym.spaces.Box(0.0, 1.0, (8, 8), np.float32)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._left = int(self.np_random.choice(EPISODE_LENGTHS))
        return self._frame(), {}

    def step(self, action):
        self._left -= 1
        done = self._left == 0
        terminated = done and bool(self.np_random.random() < 0.5)
        truncated = done and not terminated
        return self._frame(), float(self.np_random.normal()), terminated, truncated, {}

    def _frame(self):
        return self.np_random.random((8, 8), dtype=np.float32)


def run_against_naive(replay: FrameReplay, stack: int, steps: int, check_every: int, tol: float):
    """Fill ``replay`` from a FrameStackObservation-wrapped RandomFrames while keeping the full
    stacks naively; every ``check_every`` steps compare the stacks of every sampleable
    transition (obs_at, next_obs_at), every ``5 * check_every`` steps also a sampled batch."""
    env = FrameStackObservation(RandomFrames(), stack, padding_type="reset")
    naive = {}  # id -> (obs, action, reward, next_obs, terminated)
    obs, _ = env.reset(seed=11)
    replay.start_episode(obs[-1])
    rng = np.random.default_rng(5)
    n_checks = 0
    for step in range(1, steps + 1):
        action = int(rng.integers(3))
        next_obs, reward, terminated, truncated, _ = env.step(action)
        tid = replay.add(action, reward, next_obs[-1], terminated, truncated)
        naive[tid] = (obs.reshape(replay.obs_shape), action, reward,
                      next_obs.reshape(replay.obs_shape), terminated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            replay.start_episode(obs[-1])
        if step % check_every == 0 or step == steps:
            n_checks += 1
            ids = np.arange(tid + 1 - len(replay), tid + 1)
            assert len(ids) == min(step, replay.config.capacity)
            want_obs = np.stack([naive[i][0] for i in ids])
            want_next = np.stack([naive[i][3] for i in ids])
            got_obs, got_next = replay.obs_at(ids), replay.next_obs_at(ids)
            assert got_obs.dtype == got_next.dtype == np.float32
            assert got_obs.shape == (len(ids), *replay.obs_shape)
            np.testing.assert_allclose(got_obs, want_obs, rtol=0, atol=tol)
            np.testing.assert_allclose(got_next, want_next, rtol=0, atol=tol)
            if n_checks % 5:
                continue
            batch = replay.sample(16)
            for j, i in enumerate(batch.indices):
                o, a, r, no, term = naive[int(i)]
                np.testing.assert_allclose(batch.obs[j], o, rtol=0, atol=tol)
                np.testing.assert_allclose(batch.next_obs[j], no, rtol=0, atol=tol)
                assert batch.actions[j] == a
                assert batch.rewards[j] == np.float32(r)
                assert batch.terminated[j] == float(term)
    return naive, n_checks


UINT8_TOL = 1 / 255 / 2 + 1e-6  # half a quantisation step


@pytest.mark.parametrize("storage, tol, stack, prioritized", [
    (StorageDtype.FLOAT32, 0.0, 4, False), (StorageDtype.FLOAT32, 0.0, 1, True),
    (StorageDtype.UINT8, UINT8_TOL, 4, True), (StorageDtype.UINT8, UINT8_TOL, 1, False),
    (StorageDtype.UINT8, UINT8_TOL, 3, False)])
def test_stacks_match_gymnasium_frame_stack_after_wrapping(storage, tol, stack, prioritized):
    cfg = ReplayConfig(capacity=40, storage=storage, prioritized=prioritized)
    replay = FrameReplay(cfg, (8, 8), stack, seed=0)
    assert replay.obs_shape == ((stack, 8, 8) if stack > 1 else (8, 8))
    naive, n_checks = run_against_naive(replay, stack, steps=240, check_every=1, tol=tol)
    assert len(naive) == 240 and len(replay) == 40  # the ring wrapped 5 times
    assert n_checks == 240


def test_float16_storage_and_vector_frames():
    replay = FrameReplay(ReplayConfig(capacity=10, storage="float32"), (4,), 1, seed=0)
    assert replay.obs_shape == (4,)
    replay.start_episode(np.array([0.1, -2.0, 3.5, 40.0]))
    tid = replay.add(1, 0.5, np.array([1.0, 2.0, -3.0, 1e5]), False)
    np.testing.assert_array_equal(replay.obs_at([tid]), np.float32([[0.1, -2.0, 3.5, 40.0]]))
    np.testing.assert_array_equal(replay.next_obs_at([tid]), np.float32([[1.0, 2.0, -3.0, 1e5]]))
    half = FrameReplay(ReplayConfig(capacity=10, storage="float16"), (3,), 2, seed=0)
    half.start_episode(np.array([0.1, 0.2, 0.3]))
    tid = half.add(0, 0.0, np.array([0.4, 0.5, 0.6]), False)
    np.testing.assert_allclose(half.next_obs_at([tid]), [[[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]],
                               rtol=1e-3)


def test_uint8_quantises_over_frame_range():
    replay = FrameReplay(ReplayConfig(capacity=4), (3,), 1, frame_low=-1.0, frame_high=3.0)
    replay.start_episode(np.array([-1.0, 3.0, 1.0]))
    tid = replay.add(0, 0.0, np.array([-5.0, 9.0, 0.0]), False)  # outside the range: clipped
    np.testing.assert_allclose(replay.obs_at([tid]), [[-1.0, 3.0, 1.0]], atol=2 / 255 + 1e-6)
    np.testing.assert_allclose(replay.next_obs_at([tid]), [[-1.0, 3.0, 0.0]],
                               atol=2 / 255 + 1e-6)


def test_terminated_only_for_terminated_transitions():
    replay = FrameReplay(ReplayConfig(capacity=10), (2,), 2, seed=0)
    f = np.zeros(2)
    replay.start_episode(f)
    a = replay.add(0, 1.0, f, terminated=False)
    b = replay.add(0, 1.0, f, terminated=False, truncated=True)
    replay.start_episode(f)
    c = replay.add(0, 1.0, f, terminated=True)
    replay.start_episode(f)
    d = replay.add(0, 1.0, f, terminated=True, truncated=True)
    flags = {}
    for _ in range(20):
        batch = replay.sample(8)
        assert batch.terminated.dtype == np.float32
        flags.update(zip(batch.indices.tolist(), batch.terminated.tolist()))
    assert flags == {a: 0.0, b: 0.0, c: 1.0, d: 1.0}


def test_batch_dtypes_and_shapes():
    replay = FrameReplay(ReplayConfig(capacity=10, prioritized=True), (5, 6), 3, seed=1)
    replay.start_episode(np.zeros((5, 6)))
    for i in range(7):
        replay.add(i % 3, float(i), np.full((5, 6), i / 7), False)
    batch = replay.sample(4, beta=0.5)
    assert isinstance(batch, Batch)
    assert batch.obs.shape == batch.next_obs.shape == (4, 3, 5, 6)
    assert batch.obs.dtype == batch.next_obs.dtype == np.float32
    for name, dtype in [("actions", np.int64), ("rewards", np.float32),
                        ("terminated", np.float32), ("weights", np.float32),
                        ("indices", np.int64)]:
        arr = getattr(batch, name)
        assert arr.shape == (4,) and arr.dtype == dtype, name
    assert replay.sample_indices(6).dtype == np.int64 and replay.sample_indices(6).shape == (6,)


# ---- priorities ----------------------------------------------------------------------------

def filled(n: int, capacity: int | None = None, alpha: float = 0.7, seed: int = 0) -> FrameReplay:
    """A prioritized replay with ``n`` transitions of (1,) frames (ids 0..n-1, one episode)."""
    replay = FrameReplay(ReplayConfig(capacity=capacity or n, prioritized=True, alpha=alpha,
                                      storage="float32"), (1,), 1, seed=seed)
    replay.start_episode(np.zeros(1))
    for i in range(n):
        replay.add(0, 0.0, np.full(1, float(i)), False)
    return replay


def test_prioritized_frequencies_follow_rank_distribution():
    replay = filled(8, alpha=0.7)
    ids = np.arange(8)
    prio = np.array([0.3, 5.0, 0.01, 2.0, 0.7, 9.0, 0.05, 1.1])
    replay.update_priorities(ids, prio)
    ranks = np.empty(8, int)
    ranks[np.argsort(-prio)] = np.arange(1, 9)  # id -> rank (1 = highest priority)
    want = (1.0 / ranks) ** 0.7
    want /= want.sum()
    draws = np.concatenate([replay.sample_indices(4) for _ in range(5000)])
    freq = np.bincount(draws, minlength=8) / draws.size
    np.testing.assert_allclose(freq, want, atol=0.012)
    assert freq[5] > freq[1] > freq[3] > freq[7] > freq[4] > freq[0] > freq[6] > freq[2]


def test_stratified_one_sample_per_segment():
    # alpha 1, N 4: P = (1, 1/2, 1/3, 1/4) / (25/12) = (.48, .24, .16, .12), CDF .48 .72 .88 1
    replay = filled(4, alpha=1.0)
    replay.update_priorities(np.arange(4), np.array([4.0, 3.0, 2.0, 1.0]))  # id i has rank i+1
    first, second = np.zeros(4), np.zeros(4)
    for _ in range(4000):
        a, b = replay.sample(2).indices
        first[a] += 1
        second[b] += 1
    # segment [0, .5): rank 1 w.p. .48/.5, rank 2 w.p. .02/.5; segment [.5, 1): .22 .16 .12 / .5
    np.testing.assert_allclose(first / 4000, [0.96, 0.04, 0.0, 0.0], atol=0.015)
    np.testing.assert_allclose(second / 4000, [0.0, 0.44, 0.32, 0.24], atol=0.03)
    assert first[2:].sum() == 0 and second[0] == 0

    n, batch_size = 50, 7
    big = filled(n, alpha=0.7, seed=3)
    prio = np.random.default_rng(0).permutation(n) + 1.0
    big.update_priorities(np.arange(n), prio)
    rank_of = np.empty(n, int)
    rank_of[np.argsort(-prio)] = np.arange(n)  # 0-based
    p = (1.0 / np.arange(1, n + 1)) ** 0.7
    cdf_hi = np.cumsum(p / p.sum())
    cdf_lo = cdf_hi - p / p.sum()
    for _ in range(300):
        r = rank_of[big.sample(batch_size).indices]
        seg = np.arange(batch_size)
        assert np.all(cdf_lo[r] < (seg + 1) / batch_size + 1e-12)
        assert np.all(cdf_hi[r] > seg / batch_size - 1e-12)
        assert np.all(np.diff(r) >= 0)


def test_importance_weights_hand_computed():
    replay = filled(4, alpha=1.0)
    replay.update_priorities(np.array([2, 0, 3, 1]), np.array([4.0, 3.0, 2.0, 1.0]))
    rank_of_id = {2: 1, 0: 2, 3: 3, 1: 4}
    p = {1: 12 / 25, 2: 6 / 25, 3: 4 / 25, 4: 3 / 25}
    for beta in (0.0, 0.6, 1.0):
        want = {i: (4 * p[r]) ** -beta / (4 * p[4]) ** -beta for i, r in rank_of_id.items()}
        seen = set()
        for _ in range(200):
            batch = replay.sample(3, beta=beta)
            for i, w in zip(batch.indices.tolist(), batch.weights.tolist()):
                assert w == pytest.approx(want[i], rel=1e-6)
                seen.add(i)
        assert seen == {0, 1, 2, 3}
    # by hand for beta 0.6: (N P / N P_min)^-0.6 = 4^-0.6, 2^-0.6, (4/3)^-0.6, 1
    by_id = {}
    for _ in range(50):
        batch = replay.sample(4, beta=0.6)
        by_id.update(zip(batch.indices.tolist(), batch.weights.tolist()))
    assert by_id == pytest.approx({2: 0.435275, 0: 0.659754, 3: 0.841466, 1: 1.0}, rel=1e-5)


def test_uniform_weights_are_one_and_ids_uniform():
    replay = FrameReplay(ReplayConfig(capacity=5), (1,), 1, seed=2)
    replay.start_episode(np.zeros(1))
    for i in range(9):  # ids 4..8 sampleable
        replay.add(0, 0.0, np.zeros(1), False)
    replay.update_priorities(np.array([8]), np.array([100.0]))  # ignored by uniform sampling
    draws = np.concatenate([replay.sample(10, beta=0.4).indices for _ in range(1000)])
    assert set(draws.tolist()) == {4, 5, 6, 7, 8}
    np.testing.assert_allclose(np.bincount(draws - 4) / draws.size, 0.2, atol=0.015)
    assert np.all(replay.sample(10, beta=0.4).weights == 1.0)


def test_new_transitions_get_max_priority_and_updates_change_distribution():
    replay = filled(6, capacity=10, alpha=1.0)
    assert np.all(replay.state_dict()["priorities"][:6] == 1.0)  # max priority starts at 1
    replay.update_priorities(np.arange(6), np.array([0.5, 5.0, 0.1, 0.2, 0.3, 0.4]))
    replay.update_priorities(np.array([1]), np.array([0.05]))  # max seen so far stays 5
    tid = replay.add(0, 0.0, np.zeros(1), False)
    state = replay.state_dict()
    assert state["priorities"][tid] == pytest.approx(5.0 + 1e-6)
    assert state["max_priority"] == pytest.approx(5.0 + 1e-6)
    # the new transition is now rank 1: P = 1 / H_7
    h7 = sum(1 / r for r in range(1, 8))
    draws = np.concatenate([replay.sample_indices(5) for _ in range(3000)])
    assert np.mean(draws == tid) == pytest.approx(1 / h7, abs=0.01)
    # lowering it to the smallest priority makes it rank 7
    replay.update_priorities(np.array([tid]), np.array([0.0]))
    draws = np.concatenate([replay.sample_indices(5) for _ in range(3000)])
    assert np.mean(draws == tid) == pytest.approx(1 / 7 / h7, abs=0.01)
    assert np.mean(draws == 0) == pytest.approx(1 / h7, abs=0.01)  # 0.5 is the highest now


def test_update_priorities_ignores_overwritten_and_rejects_nan():
    replay = filled(6, capacity=4)  # ids 2..5 sampleable
    before = replay.state_dict()["priorities"].copy()
    replay.update_priorities(np.array([0, 1]), np.array([50.0, 60.0]))
    np.testing.assert_array_equal(replay.state_dict()["priorities"], before)
    assert replay.state_dict()["max_priority"] == 1.0
    replay.update_priorities(np.array([1, 5]), np.array([70.0, -2.0]))
    assert replay.state_dict()["priorities"][5 % 4] == pytest.approx(2.0 + 1e-6)
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="finite"):
            replay.update_priorities(np.array([3]), np.array([bad]))
    with pytest.raises(ValueError):
        replay.update_priorities(np.array([3, 4]), np.array([1.0]))
    with pytest.raises(ValueError):
        replay.obs_at(np.array([1]))  # overwritten


def test_sampling_is_deterministic_given_seed():
    def draws(seed):
        replay = filled(30, alpha=0.7, seed=seed)
        replay.update_priorities(np.arange(30), np.linspace(0.1, 3.0, 30))
        return np.concatenate([replay.sample(8, beta=0.5).indices for _ in range(5)])
    np.testing.assert_array_equal(draws(4), draws(4))
    assert not np.array_equal(draws(4), draws(5))


# ---- checkpoints ---------------------------------------------------------------------------

def to_tensors(obj):
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(obj)
    if isinstance(obj, dict):
        return {k: to_tensors(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_tensors(v) for v in obj]
    return obj


def assert_same_batch(a: Batch, b: Batch):
    for name in ("obs", "actions", "rewards", "next_obs", "terminated", "weights", "indices"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("prioritized", [False, True])
def test_state_dict_round_trip_through_torch_save(prioritized):
    cfg = ReplayConfig(capacity=30, prioritized=prioritized)
    original = FrameReplay(cfg, (8, 8), 4, seed=9)
    run_against_naive(original, 4, steps=100, check_every=1000, tol=UINT8_TOL)  # many short eps
    original.update_priorities(original.sample(8).indices, np.linspace(-2, 3, 8))
    buf = io.BytesIO()
    torch.save(to_tensors(original.state_dict()), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    restored = FrameReplay(ReplayConfig(capacity=30, prioritized=prioritized), (8, 8), 4)
    restored.load_state_dict(state)
    assert len(restored) == len(original) and restored.nbytes == original.nbytes
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, b = original.sample(8, beta=0.7), restored.sample(8, beta=0.7)
        assert_same_batch(a, b)
        td = rng.normal(size=8)
        original.update_priorities(a.indices, td)
        restored.update_priorities(b.indices, td)
        frame = rng.random((8, 8))
        assert original.add(1, 0.5, frame, False) == restored.add(1, 0.5, frame, False)
    np.testing.assert_array_equal(original.sample_indices(20), restored.sample_indices(20))


def test_load_state_dict_rejects_mismatches():
    replay = FrameReplay(ReplayConfig(capacity=10), (4, 4), 2, seed=0)
    replay.start_episode(np.zeros((4, 4)))
    replay.add(0, 0.0, np.zeros((4, 4)), False)
    state = replay.state_dict()
    for other, match in [
        (FrameReplay(ReplayConfig(capacity=11), (4, 4), 2), "capacity"),
        (FrameReplay(ReplayConfig(capacity=10, storage="float32"), (4, 4), 2), "storage"),
        (FrameReplay(ReplayConfig(capacity=10, prioritized=True), (4, 4), 2), "prioritized"),
        (FrameReplay(ReplayConfig(capacity=10), (4, 5), 2), "frame_shape"),
        (FrameReplay(ReplayConfig(capacity=10), (4, 4), 3), "stack"),
    ]:
        with pytest.raises(ValueError, match=match):
            other.load_state_dict(state)
    broken = dict(state, frames=state["frames"][:-1])
    fresh = FrameReplay(ReplayConfig(capacity=10), (4, 4), 2)
    with pytest.raises(ValueError, match="frames"):
        fresh.load_state_dict(broken)
    assert len(fresh) == 0  # unchanged
    with pytest.raises(ValueError, match="lacks"):
        fresh.load_state_dict({k: v for k, v in state.items() if k != "rng"})


# ---- errors --------------------------------------------------------------------------------

def test_add_requires_start_episode():
    replay = FrameReplay(ReplayConfig(capacity=5), (2,), 2)
    with pytest.raises(RuntimeError, match="start_episode"):
        replay.add(0, 0.0, np.zeros(2), False)
    replay.start_episode(np.zeros(2))
    replay.add(0, 0.0, np.zeros(2), terminated=True)
    with pytest.raises(RuntimeError, match="start_episode"):
        replay.add(0, 0.0, np.zeros(2), False)
    replay.start_episode(np.zeros(2))
    replay.add(0, 0.0, np.zeros(2), False, truncated=True)
    with pytest.raises(RuntimeError, match="start_episode"):
        replay.add(0, 0.0, np.zeros(2), False)
    with pytest.raises(ValueError, match="shape"):
        replay.start_episode(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        replay.start_episode(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="empty"):
        FrameReplay(ReplayConfig(capacity=5), (2,), 2).sample(4)


@pytest.mark.parametrize("field, value", [
    ("capacity", 0), ("capacity", 2.5), ("capacity", True), ("alpha", -0.1),
    ("alpha", float("nan")), ("beta0", 1.5), ("beta0", -0.1), ("priority_eps", 0.0),
    ("storage", "int8"), ("storage", 3), ("prioritized", "yes"),
])
def test_bad_config_raises_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ReplayConfig(**{field: value})


def test_config_accepts_storage_strings():
    assert ReplayConfig(storage="float16").storage is StorageDtype.FLOAT16
    assert ReplayConfig(storage="UINT8").storage is StorageDtype.UINT8
    with pytest.raises(ValueError, match="stack"):
        FrameReplay(ReplayConfig(), (84, 84), 0)
    with pytest.raises(ValueError, match="frame_high"):
        FrameReplay(ReplayConfig(), (84, 84), 4, frame_low=1.0, frame_high=1.0)


# ---- memory --------------------------------------------------------------------------------

FULL = 50_000 * 84 * 84  # bytes of 50,000 uint8 84x84 frames, each stored once (0.35 GB)


def fill(replay: FrameReplay, n: int, episode_length: int, frame: np.ndarray) -> None:
    for t in range(n):
        if t % episode_length == 0:
            replay.start_episode(frame)
        replay.add(0, 0.0, frame, False, truncated=t % episode_length == episode_length - 1)


def test_50k_uint8_84x84_replay_holds_each_frame_once():
    replay = FrameReplay(ReplayConfig(capacity=50_000), (84, 84), 4, seed=0)
    assert replay.nbytes == pytest.approx(FULL, rel=0.02) and replay.nbytes < 0.5e9
    frame = np.random.default_rng(0).random((84, 84), dtype=np.float32)
    fill(replay, 3000, 20, frame)  # 150 episodes: the start-frame ring grows to 256 slots
    assert replay.nbytes == pytest.approx(FULL, rel=0.02) and replay.nbytes < 0.5e9
    np.testing.assert_allclose(replay.sample(32).obs, np.broadcast_to(frame, (32, 4, 84, 84)),
                               atol=UINT8_TOL)


@pytest.mark.slow
def test_50k_uint8_84x84_transitions_filled_under_half_a_gigabyte():
    replay = FrameReplay(ReplayConfig(capacity=50_000, prioritized=True), (84, 84), 4, seed=0)
    frame = np.random.default_rng(0).random((84, 84), dtype=np.float32)
    fill(replay, 50_300, 500, frame)
    assert len(replay) == 50_000
    assert replay.nbytes == pytest.approx(FULL, rel=0.02) and replay.nbytes < 0.5e9
    batch = replay.sample(32)
    np.testing.assert_allclose(batch.obs, np.broadcast_to(frame, (32, 4, 84, 84)),
                               atol=UINT8_TOL)
    replay.update_priorities(batch.indices, np.ones(32))


def test_newest_frames_at_is_the_last_frame_of_obs_at():
    r = FrameReplay(ReplayConfig(capacity=50, storage="float32"), (3, 3), 4, seed=0)
    rng = np.random.default_rng(0)
    r.start_episode(rng.random((3, 3)))
    for i in range(30):
        r.add(0, 0.0, rng.random((3, 3)), False, truncated=(i % 7 == 6))
        if i % 7 == 6:
            r.start_episode(rng.random((3, 3)))
    ids = r.sample_indices(10)
    assert np.array_equal(r.newest_frames_at(ids), r.obs_at(ids)[:, -1])
