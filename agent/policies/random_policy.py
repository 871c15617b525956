"""Uniformly random actions (seeded)."""
from __future__ import annotations

import numpy as np


class RandomPolicy:
    """Uniform over ``n_actions`` (default 10) from a seeded numpy Generator."""

    def __init__(self, n_actions: int = 10, seed: int | None = None) -> None:
        self.n_actions = int(n_actions)
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, info: dict) -> int:
        return int(self.rng.integers(self.n_actions))
