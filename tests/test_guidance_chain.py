"""Guidance exploration where the right answer is known: the chain of agent/env/chain.py.

On the chain only "right" (action 0) leads to states never seen; everything else stays or
goes back. Guidance must find that out from its domain network and mixture and walk right,
with pixels (Kestrel/ImageChain-v0) as with a low-dimensional state (Kestrel/VectorChain-v0).
A random policy moves right with probability 1/8 and needs 18 more right than left moves in
40 steps: it does not get there. The diagnostics must show it: guidance's exploration choices
are mostly "right" while it walks out, and it reaches the goal within the budget.
"""
from __future__ import annotations

import csv

import numpy as np
import pytest

from agent.env.chain import ChainEnv
from agent.learn.config import TrainConfig, apply_overrides
from agent.learn.diagnostics import parse_counts
from agent.learn.trainer import GymEnvSource, RunStatus, Trainer


def _cfg(env_id: str, explore: str, steps: int) -> TrainConfig:
    return apply_overrides(TrainConfig(), {
        "env_id": env_id, "explore.kind": explore, "episodes": None, "total_steps": steps,
        "seed": 0, "d3qn.learning_rate": 2.5e-4, "d3qn.hidden": 64, "d3qn.mlp_hidden": 64,
        "d3qn.learning_starts_steps": 300, "replay.capacity": 3000,
        "explore.epsilon_decay_steps": 1500, "eval_every_episodes": 0,
        "checkpoint_every_episodes": 1000, "explore.guide_after_domain_updates": 50})


def _rows(run) -> list[dict]:
    with open(run / "episodes.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_a_random_walk_does_not_reach_the_goal():
    env = ChainEnv()
    rng = np.random.default_rng(0)
    for _ in range(300):
        env.reset()
        while True:
            _, r, term, trunc, _ = env.step(int(rng.integers(8)))
            assert r < 1.0
            if term or trunc:
                break


@pytest.mark.parametrize("env_id, steps", [("Kestrel/ImageChain-v0", 2000),
                                           ("Kestrel/VectorChain-v0", 1600)])
def test_guidance_walks_to_the_unseen_states_and_finds_the_goal(tmp_path, env_id, steps):
    cfg = _cfg(env_id, "guidance", steps)
    t = Trainer(cfg, tmp_path, GymEnvSource(env_id), progress=False, tensorboard=False)
    assert t.run().status is RunStatus.COMPLETED
    rows = _rows(tmp_path)
    goals = [r for r in rows if float(r["reward"]) >= 1.0]
    assert goals, "guidance never reached the goal"
    # the exploration choices of the goal episodes: mostly "right", by the mixture
    counts = sum(parse_counts(r["explore_counts"]) for r in goals)
    assert counts[0] / counts.sum() > 0.5, counts
    assert sum(int(r["guided"]) for r in goals) > 0
