"""Exploration strategies: convergence re-picks, guidance's least familiar action."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.learn.config import (D3QNConfig, ExploreConfig, ExploreKind,
                                FamiliarStates)
from agent.learn.d3qn import D3QN
from agent.learn.explore import (ConvergenceExploration, EpsilonGreedy, GuidanceExploration,
                                 make_explorer)
from agent.learn.familiarity import FamiliarityConfig
from agent.learn.replay import FrameReplay, ReplayConfig


def test_epsilon_greedy_explores_at_rate_and_exploits_otherwise():
    torch.manual_seed(0)
    agent = D3QN((4,), 5, D3QNConfig())
    obs = np.ones(4, np.float32)
    greedy = agent.greedy(obs)
    ex = EpsilonGreedy(ExploreConfig(kind=ExploreKind.EPSILON, epsilon_start=0.3,
                                     epsilon_end=0.3), agent, seed=1)
    choices = [ex.act(obs, 0, 1) for _ in range(4000)]
    share = np.mean([c.explored for c in choices])
    assert share == pytest.approx(0.3, abs=0.03)
    assert all(c.action == greedy for c in choices if not c.explored)


class _FakeQ:
    """Stands in for D3QN where the test needs chosen Q-values (n_actions, greedy, both)."""

    def __init__(self, q, q_tar):
        self.q, self.q_tar, self.n_actions = np.asarray(q, float), np.asarray(q_tar, float), len(q)
        self.device = torch.device("cpu")

    def both_q_values(self, obs):
        return self.q, self.q_tar

    def greedy(self, obs):
        return int(np.argmax(self.q))


def test_convergence_skips_converged_actions():
    # actions 0..3 have converged ((Q_tar − Q)² = 0 < ζ), only action 4 has not
    q = [1.0, 2.0, 3.0, 4.0, 0.0]
    q_tar = [1.0, 2.0, 3.0, 4.0, 1.0]
    cfg = ExploreConfig(kind=ExploreKind.CONVERGENCE, tau_explore_steps=10, zeta=0.01)
    ex = ConvergenceExploration(cfg, _FakeQ(q, q_tar), seed=0)
    picks = [ex.act(None, 0, 1) for _ in range(200)]
    assert all(c.action == 4 and c.explored for c in picks)
    assert ex.stats["repicks"] > 0
    # after τ: greedy (argmax Q = 3), no exploration
    c = ex.act(None, 10, 5)
    assert c.action == 3 and not c.explored
    assert ex.rate(9, 1) == 1.0 and ex.rate(10, 1) == 0.0


def test_convergence_all_converged_re_picks_at_random_as_algorithm_1():
    """Every action converged → a uniformly random action, never a fixed one. Before the
    first update the online and target networks are equal, every error is 0, and the old
    fallback (argmax error) took action 0 on every exploration step."""
    for q_tar in ([1.0] * 5, [1.001, 1.003, 1.002, 1.0, 1.0]):  # equal errors; all < ζ
        ex = ConvergenceExploration(ExploreConfig(kind=ExploreKind.CONVERGENCE, zeta=1.0),
                                    _FakeQ([1.0] * 5, q_tar), seed=0)
        choices = [ex.act(None, 0, 1) for _ in range(2000)]
        counts = np.bincount([c.action for c in choices], minlength=5)
        assert counts.min() > 320, counts  # ~400 each
        assert all(c.explored and c.all_converged and c.repicks == 5 for c in choices)
        assert ex.stats["all_converged"] == 2000


def test_convergence_with_a_fresh_d3qn_explores_every_action():
    """The real networks before any update: online == target, so every action has
    converged; exploration must still spread over the actions."""
    torch.manual_seed(0)
    agent = D3QN((4,), 6, D3QNConfig())
    ex = ConvergenceExploration(ExploreConfig(kind=ExploreKind.CONVERGENCE), agent, seed=3)
    obs = np.ones(4, np.float32)
    counts = np.bincount([ex.act(obs, 0, 1).action for _ in range(600)], minlength=6)
    assert counts.min() > 60, counts


def test_convergence_unconverged_actions_are_uniform():
    q, q_tar = [0.0] * 4, [5.0] * 4  # nothing converged: the first random pick stands
    ex = ConvergenceExploration(ExploreConfig(kind=ExploreKind.CONVERGENCE), _FakeQ(q, q_tar), 0)
    counts = np.bincount([ex.act(None, 0, 1).action for _ in range(4000)], minlength=4)
    assert counts.min() > 850


def _guidance(tmp_feature_rows):
    torch.manual_seed(0)
    agent = D3QN((4,), 3, D3QNConfig())
    replay = FrameReplay(ReplayConfig(capacity=500, prioritized=True, storage="float32"), (4,), 1,
                         frame_low=-1e6, frame_high=1e6, seed=0)
    replay.start_episode(tmp_feature_rows[0])
    for row in tmp_feature_rows[1:]:
        replay.add(0, 0.0, row, False)
    fam = FamiliarityConfig(n_components=2, window=256, samples_per_explore=32, refit_every=1,
                            min_points=64, seed=0)
    cfg = ExploreConfig(kind=ExploreKind.GUIDANCE, epsilon_start=1.0, epsilon_end=1.0,
                        familiarity=fam)
    cfg.guide_after_domain_updates = 0
    return GuidanceExploration(cfg, agent, seed=0, replay=replay, obs_shape=(4,)), agent


def test_guidance_takes_the_action_whose_predicted_state_is_least_familiar():
    rng = np.random.default_rng(0)
    # the replay's states cluster around (0,0,0,0) and (1,1,1,1)
    centres = np.array([[0, 0, 0, 0], [1, 1, 1, 1]], np.float32)
    rows = centres[rng.integers(0, 2, 400)] + 0.05 * rng.standard_normal((400, 4)).astype(np.float32)
    ex, _ = _guidance(rows)

    class Domain:  # D(s, a): action 2 leads far from anything seen
        def predict_all_actions(self, obs):
            return np.array([[0, 0, 0, 0], [1, 1, 1, 1], [4, -3, 4, -3]], float)
    ex.domain = Domain()
    obs = np.zeros(4, np.float32)
    first = [ex.act(obs, 0, 1) for _ in range(3)]  # window fills: random until the first fit
    assert all(c.explored for c in first)
    assert ex.stats["random_fallback"] >= 1
    later = [ex.act(obs, 0, 1) for _ in range(5)]
    assert all(c.action == 2 and c.explored for c in later)
    assert ex.stats["guided"] >= 5  # every call once the window held min_points
    assert np.isfinite(ex.stats["bgmm_fit_ms"])


@pytest.mark.parametrize("kind", list(FamiliarStates))
def test_guidance_s_v_holds_visited_states_or_the_domain_networks_predictions(kind):
    rng = np.random.default_rng(3)
    ex, _ = _guidance(rng.standard_normal((300, 4)).astype(np.float32))
    ex.cfg.familiar_states = kind
    idx = ex.replay.sample_indices(8)
    visited = ex.features(ex.replay.newest_frames_at(idx))
    predicted = ex.domain.predict(ex.replay.obs_at(idx), ex.replay.actions_at(idx))
    assert not np.allclose(visited, predicted)
    want = {FamiliarStates.VISITED: visited, FamiliarStates.PREDICTED: predicted,
            FamiliarStates.BOTH: np.concatenate([visited, predicted])}[kind]
    np.testing.assert_allclose(ex.familiar_rows(idx), want, rtol=1e-6)
    # until D is ready (guide_after_domain_updates) every reading holds the visited states
    ex.cfg.guide_after_domain_updates = 1
    np.testing.assert_allclose(ex.familiar_rows(idx), visited, rtol=1e-6)
    # D(s_i, a_i) is the prediction for the transition's own action
    one = ex.domain.predict_all_actions(ex.replay.obs_at(idx[:1])[0])
    np.testing.assert_allclose(predicted[0], one[ex.replay.actions_at(idx[:1])[0]], rtol=1e-5)


def test_guidance_exploits_when_not_exploring_and_learns_the_domain():
    rng = np.random.default_rng(1)
    ex, agent = _guidance(rng.standard_normal((200, 4)).astype(np.float32))
    ex.cfg.epsilon_start = ex.cfg.epsilon_end = 0.0
    obs = np.ones(4, np.float32)
    c = ex.act(obs, 0, 1)
    assert not c.explored and c.action == agent.greedy(obs)
    b = ex.replay.sample(16)
    t = agent.tensors(b)
    out = ex.learn(0, t)
    assert "domain" in out and np.isfinite(out["domain"])


def test_explorer_state_round_trip():
    rows = np.random.default_rng(2).standard_normal((300, 4)).astype(np.float32)
    ex, agent = _guidance(rows)
    for _ in range(5):
        ex.act(np.zeros(4, np.float32), 0, 1)
    st, replay_st = ex.state_dict(), ex.replay.state_dict()
    ex2, _ = _guidance(rows[::-1].copy())
    ex2.replay.load_state_dict(replay_st)
    ex2.load_state_dict(st)
    a = [ex.act(np.zeros(4, np.float32), 0, 1).action for _ in range(5)]
    b = [ex2.act(np.zeros(4, np.float32), 0, 1).action for _ in range(5)]
    assert a == b
    with pytest.raises(ValueError):
        EpsilonGreedy(ExploreConfig(), agent, 0).load_state_dict(st)


def test_make_explorer_by_kind():
    agent = D3QN((4,), 2, D3QNConfig())
    replay = FrameReplay(ReplayConfig(storage="float32"), (4,), 1, frame_low=-10, frame_high=10)
    for kind, cls in ((ExploreKind.EPSILON, EpsilonGreedy),
                      (ExploreKind.CONVERGENCE, ConvergenceExploration),
                      (ExploreKind.GUIDANCE, GuidanceExploration)):
        assert isinstance(make_explorer(ExploreConfig(kind=kind), agent, 0, replay, (4,)), cls)
