"""Where the answer is known, the mixture's density must order states by how often they were
seen: on the image chain, Algorithm 2's argmin over the TRUE next states (a perfect domain
network) is the least-visited next cell on nearly every visited cell with 10 components, and
on far fewer with 5 (docs/results/2026-12-25-image-chain-k10: 91 % against 59 %). A Bayesian
mixture's K is an upper bound — it empties the components it does not need — so K must exceed
the number of distinct state clusters the window holds (9–12 cells here)."""
from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from agent.env.chain import ChainEnv
from agent.learn.domain import state_features
from agent.learn.familiarity import Familiarity, FamiliarityConfig


def _agreement(n_components: int, seeds=range(5)) -> float:
    env = ChainEnv(20, "image")

    def obs_at(cell: int) -> np.ndarray:
        env.pos = cell
        return env._obs()

    def feat(x: np.ndarray) -> np.ndarray:
        return state_features(torch.as_tensor(x, dtype=torch.float32), (16, 16)).double().numpy()

    agree = total = 0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        env.reset()
        cells = []
        for _ in range(900):  # random play: what the replay holds when guidance starts
            cells.append(env.pos)
            _, _, term, trunc, _ = env.step(int(rng.integers(8)))
            if term or trunc:
                env.reset()
        cells = np.array(cells)
        counts = np.bincount(cells, minlength=20)
        fam = Familiarity(FamiliarityConfig(seed=seed, n_components=n_components), 256)
        fam.add(np.concatenate([feat(obs_at(c)[None]) for c in cells[rng.integers(len(cells), size=512)]]))
        fam.step()
        assert fam.ready
        for c in range(cells.max() + 1):
            nxt = [min(c + 1, 19), max(c - 1, 0), c]  # right, left, stay (actions 2…7 stay too)
            loglik, _ = fam.score(np.concatenate([feat(obs_at(n)[None]) for n in nxt]))
            least = {i for i in range(3) if counts[nxt[i]] == min(counts[n] for n in nxt)}
            agree += int(np.argmin(loglik)) in least
            total += 1
    return agree / total


@pytest.mark.timeout(120)
def test_ten_components_order_chain_cells_by_visits_and_five_do_not():
    logging.getLogger("agent.learn.familiarity").setLevel(logging.ERROR)
    k10, k5 = _agreement(10), _agreement(5)
    assert k10 >= 0.85, k10
    assert k5 < k10 - 0.15, (k5, k10)
