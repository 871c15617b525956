"""A small task where exploration decides everything: a chain seen as an image.

``Kestrel/ImageChain-v0`` (and ``Kestrel/VectorChain-v0``, the same task with the position
as a one-hot vector) check an exploration strategy where the right answer is known. The agent
stands on one of ``length`` cells in a row; it starts on cell 1. Actions: 0 steps right, 1
steps left, 2…7 stay. Reaching the last cell gives +1 and ends the episode; every step on
cell 0 gives +0.001 (a small, easy distractor); an episode ends after ``2 × length`` steps.
A uniformly random policy moves right with probability 1/8 and left with 1/8, so it never
reaches the far end within the time limit in practice (it needs ``length − 2`` more right
than left moves), and ε-greedy DQN finds the goal only when its untrained greedy action
happens to be "right" for long enough. An exploration that seeks
unfamiliar states finds the goal by going right, because right is where the unseen states
are — exactly what guidance exploration's domain network + density are for.

The image observation is (1, 42, 42) float32 in [0, 1]: black, with a white vertical bar two
pixels wide at column 2·cell (42 × 42 as ICM's input, the conv torsos' smallest comfortable
size). Deterministic: ``reset(seed)`` only seeds the (unused) RNG.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np

IMAGE_HW = 42
"""Height and width of the image observation, px."""
GOAL_REWARD = 1.0
"""Reward on reaching the last cell (the episode ends)."""
DISTRACTOR_REWARD = 0.001
"""Reward of each step spent on cell 0."""
N_ACTIONS = 8
"""0 right, 1 left, 2…7 stay."""


class ChainEnv(gym.Env):
    """The chain (see module docstring); ``obs = "image" | "vector"``."""

    metadata = {"render_modes": []}

    def __init__(self, length: int = 20, obs: str = "image") -> None:
        if not isinstance(length, int) or not 4 <= length <= IMAGE_HW // 2:
            raise ValueError(f"length must be an int in [4, {IMAGE_HW // 2}], got {length!r}")
        if obs not in ("image", "vector"):
            raise ValueError(f"obs must be 'image' or 'vector', got {obs!r}")
        self.length = length
        self.obs_kind = obs
        self.max_steps = 2 * length
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        if obs == "image":
            self.observation_space = gym.spaces.Box(0.0, 1.0, (1, IMAGE_HW, IMAGE_HW), np.float32)
        else:
            self.observation_space = gym.spaces.Box(0.0, 1.0, (length,), np.float32)
        self.pos = 1
        self.t = 0

    def _obs(self) -> np.ndarray:
        if self.obs_kind == "vector":
            v = np.zeros(self.length, np.float32)
            v[self.pos] = 1.0
            return v
        img = np.zeros((1, IMAGE_HW, IMAGE_HW), np.float32)
        img[0, :, 2 * self.pos:2 * self.pos + 2] = 1.0
        return img

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.pos, self.t = 1, 0
        return self._obs(), {"position": self.pos}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}: expected 0..{N_ACTIONS - 1}")
        a = int(action)
        if a == 0:
            self.pos = min(self.pos + 1, self.length - 1)
        elif a == 1:
            self.pos = max(self.pos - 1, 0)
        self.t += 1
        goal = self.pos == self.length - 1
        reward = GOAL_REWARD if goal else (DISTRACTOR_REWARD if self.pos == 0 else 0.0)
        truncated = not goal and self.t >= self.max_steps
        return self._obs(), reward, goal, truncated, {"position": self.pos, "goal": goal}


def register() -> None:
    """Register ``Kestrel/ImageChain-v0`` and ``Kestrel/VectorChain-v0`` (idempotent)."""
    for name, obs in (("Kestrel/ImageChain-v0", "image"), ("Kestrel/VectorChain-v0", "vector")):
        if name not in gym.registry:
            gym.register(id=name, entry_point="agent.env.chain:ChainEnv", kwargs={"obs": obs})
