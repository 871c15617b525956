"""How many updates does Kestrel's Q learner need to turn a *perfect* replay of the image chain
into a greedy policy that reaches the goal? (issue 19, 2026-12-25)

The replay here is the best any exploration could give: every (cell, action) transition of
``Kestrel/ImageChain-v0`` (19 cells × 8 actions, the goal's +1 and the distractor's +0.001
included), sampled uniformly. The learner is the trials' own: ``agent.learn.d3qn.D3QN`` with the
chain config's settings (conv torso, dueling heads of 128, double-Q targets, Huber loss, Adam at
2.5e-4, gradient clip 10, γ = 0.99, batches of 32) and its soft target, or hard copies every
``period`` updates. After every ``check_every`` updates the greedy policy is flown from the
start cell; the probe reports the first update after which it reaches the goal at every later
check.

    python chain_learnability_probe.py > chain_learnability_probe.txt
"""
from __future__ import annotations

import sys

import numpy as np
import torch

from agent.env.chain import ChainEnv
from agent.learn.config import D3QNConfig, TargetUpdate
from agent.learn.d3qn import D3QN
from agent.learn.replay import Batch

BATCH = 32


def dataset(env: ChainEnv) -> dict[str, np.ndarray]:
    """All (s, a, r, s', terminal) of the chain (s: (N, 1, 42, 42) float32)."""
    cols: dict[str, list] = {"obs": [], "actions": [], "rewards": [], "next_obs": [],
                             "terminated": []}
    for cell in range(env.length - 1):              # the goal cell is terminal: no transitions
        for act in range(8):
            env.reset()
            env.pos = cell
            obs = env._obs()
            nxt, rew, term, _trunc, _ = env.step(act)
            for k, v in zip(cols, (obs, act, rew, nxt, float(term))):
                cols[k].append(v)
    types = {"actions": np.int64}
    return {k: np.asarray(v, dtype=types.get(k, np.float32)) for k, v in cols.items()}


def greedy_reaches_goal(agent: D3QN, env: ChainEnv) -> bool:
    obs, _ = env.reset()
    for _ in range(env.max_steps):
        obs, _r, term, trunc, _ = env.step(agent.greedy(obs))
        if term:
            return True
        if trunc:
            return False
    return False


def run(seed: int, target: TargetUpdate, period: int, updates: int,
        check_every: int) -> int | None:
    torch.manual_seed(seed)
    env = ChainEnv()
    data = dataset(env)
    agent = D3QN((1, 42, 42), 8, D3QNConfig(learning_rate=2.5e-4, gamma=0.99, batch_size=BATCH,
                                           hidden=128, target_update=target))
    rng = np.random.default_rng(seed)
    first_ok: int | None = None
    for u in range(1, updates + 1):
        i = rng.integers(len(data["actions"]), size=BATCH)
        agent.update(Batch(**{k: v[i] for k, v in data.items()},
                           weights=np.ones(BATCH, np.float32), indices=i.astype(np.int64)))
        if target is TargetUpdate.HARD and u % period == 0:
            agent.hard_update()
        if u % check_every == 0:
            ok = greedy_reaches_goal(agent, env)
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
    for target, period in ((TargetUpdate.SOFT, 0), (TargetUpdate.HARD, 25),
                           (TargetUpdate.HARD, 250)):
        for seed in range(3):
            got = run(seed, target, period, updates, 250)
            name = ("soft τ=0.005" if target is TargetUpdate.SOFT
                    else f"hard every {period} updates")
            print(f"{name} | {seed} | {got if got is not None else 'never'}", flush=True)
