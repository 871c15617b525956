"""``gymnasium.make("Kestrel/Avoid-v0", seed=S)``: the first reset without a seed is seeded
with S, an explicit reset(seed=) wins, later unseeded resets follow the env's own RNG
(mission/gym_avoid.py ``FirstResetSeed``; the env itself has no seed setting of its own)."""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from mission.gym_avoid import FirstResetSeed


def _obs(env, **kw):
    return env.reset(**kw)[0]


def test_the_first_unseeded_reset_gets_the_seed():
    a = FirstResetSeed(gym.make("CartPole-v1"), 7)
    ref = gym.make("CartPole-v1")
    np.testing.assert_array_equal(_obs(a), _obs(ref, seed=7))
    np.testing.assert_array_equal(_obs(a), _obs(ref))  # then the env's RNG carries on


def test_an_explicit_seed_wins_and_none_is_gymnasiums_rule():
    a = FirstResetSeed(gym.make("CartPole-v1"), 7)
    ref = gym.make("CartPole-v1")
    np.testing.assert_array_equal(_obs(a, seed=3), _obs(ref, seed=3))
    assert not np.array_equal(_obs(FirstResetSeed(gym.make("CartPole-v1"), 7)),
                              _obs(gym.make("CartPole-v1"), seed=8))
