"""How many updates does Kestrel's Q learner need to turn a *perfect* replay of the image chain
into a greedy policy that reaches the goal? (issue 19, 2026-12-25)

The replay here is the best any exploration could give: every (cell, action) transition of
``Kestrel/ImageChain-v0`` (20 cells × 8 actions, the goal's +1 and the distractor's +0.001
included), sampled uniformly. The learner is the one the chain trials use: the Nature-DQN conv
torso with dueling heads (agent.learn.networks.QNetwork, hidden 128), double-Q targets,
Huber loss, Adam at 2.5e-4, gradient clip 10, γ = 0.99, batches of 32. After every
``check_every`` updates the greedy policy is flown from the start cell; the probe reports the
first update after which it reaches the goal at every later check.

    python chain_learnability_probe.py > chain_learnability_probe.txt
"""
from __future__ import annotations

import sys

import numpy as np
import torch
import torch.nn.functional as F

from agent.env.chain import ChainEnv
from agent.learn.networks import QNetwork

GAMMA, LR, BATCH, CLIP = 0.99, 2.5e-4, 32, 10.0


def dataset(env: ChainEnv):
    """All (s, a, r, s', terminal) of the chain, as tensors (s: (N, 1, 42, 42))."""
    s, a, r, s2, d = [], [], [], [], []
    for cell in range(env.length - 1):              # the goal cell is terminal: no transitions
        for act in range(8):
            env.reset()
            env.pos = cell
            o = env._obs()
            o2, rew, term, _trunc, _ = env.step(act)
            s.append(o); a.append(act); r.append(rew); s2.append(o2); d.append(float(term))
    t = lambda x, dt=torch.float32: torch.as_tensor(np.asarray(x), dtype=dt)  # noqa: E731
    return t(s), t(a, torch.int64), t(r), t(s2), t(d)


def greedy_reaches_goal(q: QNetwork, env: ChainEnv) -> bool:
    obs, _ = env.reset()
    for _ in range(env.max_steps):
        with torch.no_grad():
            act = int(q(torch.as_tensor(obs)[None]).argmax(1))
        obs, _r, term, trunc, _ = env.step(act)
        if term:
            return True
        if trunc:
            return False
    return False


def run(seed: int, target: str, period: int, updates: int, check_every: int) -> int | None:
    torch.manual_seed(seed)
    env = ChainEnv()
    s, a, r, s2, d = dataset(env)
    q = QNetwork((1, 42, 42), 8, hidden=128)
    qt = QNetwork((1, 42, 42), 8, hidden=128)
    qt.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), lr=LR)
    gen = torch.Generator().manual_seed(seed)
    first_ok: int | None = None
    for u in range(1, updates + 1):
        i = torch.randint(len(a), (BATCH,), generator=gen)
        with torch.no_grad():
            a2 = q(s2[i]).argmax(1, keepdim=True)
            y = r[i] + GAMMA * (1 - d[i]) * qt(s2[i]).gather(1, a2).squeeze(1)
        loss = F.huber_loss(q(s[i]).gather(1, a[i, None]).squeeze(1), y)
        opt.zero_grad(); loss.backward()
        torch.nn.utils.clip_grad_norm_(q.parameters(), CLIP); opt.step()
        with torch.no_grad():
            if target == "soft":
                for p, pt in zip(q.parameters(), qt.parameters()):
                    pt.lerp_(p, 0.005)
            elif u % period == 0:
                qt.load_state_dict(q.state_dict())
        if u % check_every == 0:
            ok = greedy_reaches_goal(q, env)
            if ok and first_ok is None:
                first_ok = u
            elif not ok:
                first_ok = None
    return first_ok


if __name__ == "__main__":
    torch.set_num_threads(1)
    updates = int(sys.argv[1]) if len(sys.argv) > 1 else 6000
    print(f"# updates per run: {updates}; greedy checked every 250 updates")
    print("target | seed | first update after which greedy reaches the goal at every check")
    for target, period in (("soft", 0), ("hard", 25), ("hard", 250)):
        for seed in range(3):
            got = run(seed, target, period, updates, 250)
            name = "soft τ=0.005" if target == "soft" else f"hard every {period} updates"
            print(f"{name} | {seed} | {got if got is not None else 'never'}", flush=True)
