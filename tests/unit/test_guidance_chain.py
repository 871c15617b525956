"""Guidance exploration where the right answer is known: the chain of agent/env/chain.py.

On the chain only "right" (action 0) leads to states never seen; every other action stays or
goes back. After the walk has seen cells 0…k only, guidance — its domain network trained on
those transitions, its mixture fitted to states drawn from the prioritized replay — must
choose "right" at the frontier cell k, where that is the one action with an unseen outcome,
with pixels (the (1, 42, 42) image) as with a low-dimensional state (a one-hot vector).
A random walk never reaches the goal (the first test): exploration has to know where the
unseen is. The training runs over seeds are in docs/results/2026-12-22-image-chain.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.env.chain import N_ACTIONS, ChainEnv
from agent.learn.config import D3QNConfig, ExploreConfig, ExploreKind
from agent.learn.d3qn import D3QN
from agent.learn.explore import GuidanceExploration
from agent.learn.familiarity import FamiliarityConfig
from agent.learn.replay import FrameReplay, ReplayConfig

FRONTIER = 7
"""The walk has seen cells 0…FRONTIER only."""


def test_a_random_walk_does_not_reach_the_goal():
    env = ChainEnv()
    rng = np.random.default_rng(0)
    for _ in range(300):
        env.reset()
        while True:
            _, r, term, trunc, _ = env.step(int(rng.integers(N_ACTIONS)))
            assert r < 1.0
            if term or trunc:
                break


def _seen_walk(obs: str, steps: int, seed: int = 0):
    """A replay of random-walk transitions confined to cells 0…FRONTIER (right from the
    frontier is never taken), and the env."""
    env = ChainEnv(obs=obs)
    rng = np.random.default_rng(seed)
    shape = env.observation_space.shape
    replay = FrameReplay(ReplayConfig(capacity=5000, prioritized=True, storage="float32"),
                         shape, 1, seed=seed)
    o, _ = env.reset()
    replay.start_episode(o)
    for t in range(steps):
        a = int(rng.integers(N_ACTIONS))
        if a == 0 and env.pos >= FRONTIER:
            a = 2  # stay: cell FRONTIER + 1 is never seen
        o, r, term, trunc, _ = env.step(a)
        end = term or trunc or (t + 1) % 40 == 0
        replay.add(a, float(r), o, bool(term), bool(trunc or end))
        if end:
            o, _ = env.reset()
            replay.start_episode(o)
    return env, replay


@pytest.mark.parametrize("obs", ["image", "vector"])
def test_guidance_chooses_the_action_whose_outcome_is_unseen(obs):
    torch.manual_seed(0)
    env, replay = _seen_walk(obs, 3000)
    shape = env.observation_space.shape
    agent = D3QN(shape, N_ACTIONS, D3QNConfig(hidden=64, mlp_hidden=64))
    cfg = ExploreConfig(kind=ExploreKind.GUIDANCE, epsilon_start=1.0, epsilon_end=1.0,
                        guide_after_domain_updates=0,
                        familiarity=FamiliarityConfig(refit_every=1, seed=0))
    ex = GuidanceExploration(cfg, agent, seed=0, replay=replay, obs_shape=shape)
    for _ in range(400):  # the domain network learns the walk's dynamics
        ex.learn(0, agent.tensors(replay.sample(32)))
    env.reset()
    env.pos = FRONTIER
    frontier = env._obs()
    choices = [ex.act(frontier, 0, 1) for _ in range(20)]
    assert all(c.explored and c.guided for c in choices[2:])
    rights = sum(c.action == 0 for c in choices[2:])
    assert rights >= 16, [c.action for c in choices]  # "right", nearly every time
    assert min(c.loglik_range for c in choices[2:]) > 1.0  # decisively
