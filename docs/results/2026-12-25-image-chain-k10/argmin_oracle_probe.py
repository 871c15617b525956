"""Algorithm 2's argmin with a perfect domain network on the image chain: does the mixture's
log-density pick the least-visited next cell?

For 5 seeds: 900 uniformly random actions from the chain's start (what the replay holds when
guidance starts, ~env step 900 of docs/results/2026-12-22-image-chain), S_V = 512 of those
states drawn uniformly, the mixture fitted as guidance fits it (FamiliarityConfig below), and on
every visited cell the candidates are the TRUE next states of right, left and stay (the other 5
actions stay too). "Count oracle": the candidate whose cell was visited least (ties: any of
them counts). Printed: agreement of the argmin with it, and how often the argmin is "right"
on the cells where right IS the least-visited next cell."""
import sys
import numpy as np, torch
sys.path.insert(0, ".")  # from a checkout: python docs/results/2026-12-25-image-chain-k10/argmin_oracle_probe.py
from agent.env.chain import ChainEnv
from agent.learn.domain import state_features
from agent.learn.familiarity import Familiarity, FamiliarityConfig
import logging; logging.disable(logging.WARNING)

env = ChainEnv(20, "image")
def obs_at(c):
    env.pos = c; return env._obs()
feat = lambda x: state_features(torch.as_tensor(x, dtype=torch.float32), (16, 16)).double().numpy()
def visits(seed, n=900):
    rng = np.random.default_rng(seed); env.reset(); cells = []
    for t in range(n):
        cells.append(env.pos); _, _, te, tr, _ = env.step(int(rng.integers(8)))
        if te or tr: env.reset()
    return np.array(cells), rng
readings = {"default (pca, 16 dims, K=5, diag)": {}, "K=10": dict(n_components=10),
            "standardize": dict(scaling="standardize"), "raw pixels": dict(scaling="none"),
            "raw pixels, spherical": dict(scaling="none", covariance="spherical")}
for name, kw in readings.items():
    agree = total = right_ok = right_n = 0
    for seed in range(5):
        cells, rng = visits(seed)
        counts = np.bincount(cells, minlength=20)
        fam = Familiarity(FamiliarityConfig(seed=seed, **kw), 256)
        idx = rng.integers(len(cells), size=512)
        fam.add(np.concatenate([feat(obs_at(c)[None]) for c in cells[idx]])); fam.step()
        for c in range(cells.max() + 1):
            nxt = [min(c + 1, 19), max(c - 1, 0), c]
            cand = np.stack([feat(obs_at(n)[None])[0] for n in nxt])
            ll, _ = fam.score(cand); pick = int(np.argmin(ll))
            least = {i for i in range(3) if counts[nxt[i]] == min(counts[n] for n in nxt)}
            agree += pick in least; total += 1
            if least == {0}:
                right_n += 1; right_ok += pick == 0
    print(f"{name:36s} argmin = least-visited next cell on {agree}/{total} visited cells "
          f"({agree/total:.0%}); 'right' picked on {right_ok}/{right_n} cells where it is the answer")
