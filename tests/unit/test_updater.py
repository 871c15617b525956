"""The updater (agent/learn/updater.py): where the updates run does not change the run.

With ``d3qn.overlap`` the updates are handed over to acting one training call late. Running
them on the learner thread (``learner_thread = true``, the default) or on the acting thread
at submission (``false``) must give the same run bit for bit — the same episodes, the same
choices, the same final weights — for every exploration, since nothing acting reads may be
written by the learner thread between hand-overs. And the comparison can fail: the inline
loop without overlap (acting on the newest weights) flies other episodes.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.learn.checkpoint import safe_load
from agent.learn.config import D3QNConfig, ExploreConfig, TrainConfig, apply_overrides
from agent.learn.d3qn import D3QN
from agent.learn.explore import GuidanceExploration
from agent.learn.familiarity import FamiliarityConfig
from agent.learn.replay import FrameReplay, ReplayConfig
from agent.learn.trainer import GymEnvSource, RunStatus, Trainer


def _cfg(explore: str, **over) -> TrainConfig:
    base = {"env_id": "Kestrel/ImageChain-v0", "explore.kind": explore, "episodes": 6,
            "d3qn.learning_starts_steps": 40, "d3qn.train_every_steps": 2,
            "d3qn.hidden": 64, "d3qn.batch_size": 16, "replay.capacity": 1000,
            "explore.epsilon_decay_steps": 200, "explore.guide_after_domain_updates": 5,
            "explore.tau_explore_steps": 150,
            "explore.familiarity.min_points": 32, "explore.familiarity.window": 128,
            "eval_every_episodes": 3, "eval_episodes": 1, "checkpoint_every_episodes": 3}
    base.update(over)
    return apply_overrides(TrainConfig(), base)


def _run(tmp_path: Path, name: str, cfg: TrainConfig) -> tuple[Path, dict]:
    run = tmp_path / name
    result = Trainer(cfg, run, GymEnvSource(cfg.env_id), progress=False,
                     tensorboard=False).run()
    assert result.status is RunStatus.COMPLETED and result.episodes == 6
    return run, safe_load(sorted((run / "checkpoints").glob("ckpt-*.pt"))[-1])


def _csv(path: Path, drop: tuple[str, ...] = ("wall_s",)) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("explore", ["epsilon", "convergence", "guidance"])
def test_the_learner_thread_and_inline_hand_overs_give_the_same_run(tmp_path, explore):
    (ra, a), (rb, b) = (_run(tmp_path, f"thread-{t}", _cfg(explore, **{"d3qn.learner_thread": t}))
                        for t in (True, False))
    for name in ("episodes.csv", "choices.csv", "eval.csv"):
        assert _csv(ra / name) == _csv(rb / name), name
    assert a["agent"]["updates"] == b["agent"]["updates"] > 0
    for net in ("online", "target"):
        assert _same(a["agent"][net], b["agent"][net]), net  # bit for bit
    if explore == "guidance":
        assert _same(a["explore"]["domain"]["net"], b["explore"]["domain"]["net"])
        assert a["explore"]["domain_updates"] == b["explore"]["domain_updates"] > 5


def test_acting_on_the_newest_weights_is_another_run(tmp_path):
    """The comparison above can fail: without overlap the same seed flies other episodes."""
    (ra, a), (rb, b) = (_run(tmp_path, f"overlap-{o}", _cfg("epsilon", **{"d3qn.overlap": o}))
                        for o in (True, False))
    assert a["agent"]["updates"] == b["agent"]["updates"] > 0
    assert not _same(a["agent"]["online"], b["agent"]["online"])


def test_guidance_sees_the_domain_updates_only_at_a_hand_over():
    """Acting's "is D trained enough" reads the count as of the last hand-over, not the
    learner thread's running one (which would make the run depend on thread timing)."""
    obs_shape = (4,)
    agent = D3QN(obs_shape, 3, D3QNConfig(hidden=16), "cpu")
    replay = FrameReplay(ReplayConfig(capacity=64), obs_shape, 1, seed=0)
    g = GuidanceExploration(ExploreConfig(guide_after_domain_updates=2,
                                          familiarity=FamiliarityConfig(min_points=8)),
                            agent, 0, replay, obs_shape)
    rng = np.random.default_rng(0)
    t = {"obs": torch.as_tensor(rng.random((8, *obs_shape), dtype=np.float32)),
         "actions": torch.as_tensor(rng.integers(0, 3, 8)),
         "next_obs": torch.as_tensor(rng.random((8, *obs_shape), dtype=np.float32))}
    g.enable_acting_copies()
    g.learn(0, t)
    g.learn(0, t)
    assert g.domain_updates == 2 and not g.domain_ready
    g.sync_acting()
    assert g.domain_ready


def test_where_checkpoints_fall_does_not_change_the_run(tmp_path):
    """Every episode end hands the updates over, so a checkpoint (which must hand over to save
    a consistent state) adds no hand-over of its own: a checkpoint after every episode and one
    only at the end give the same run. Before, each checkpoint refreshed acting's copies
    early, and guidance on the image chain diverged after its first checkpoint (2026-12-25;
    this test failed then). Guidance, because its prioritized replay and domain network make
    it the exploration that a changed hand-over moves."""
    (ra, a), (rb, b) = (_run(tmp_path, f"ckpt-{n}", _cfg("guidance", **{
        "checkpoint_every_episodes": n, "episodes": 6, "eval_every_episodes": 0}))
        for n in (1, 6))
    for name in ("episodes.csv", "choices.csv"):
        assert _csv(ra / name) == _csv(rb / name), name
    assert a["agent"]["updates"] == b["agent"]["updates"] > 0
    for net in ("online", "target"):
        assert _same(a["agent"][net], b["agent"][net]), net
    assert _same(a["explore"]["domain"]["net"], b["explore"]["domain"]["net"])
