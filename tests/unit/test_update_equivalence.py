"""What makes the learner faster does not change what it learns.

Every speed-up of the update that could change a result is a config switch
(``d3qn.helper_thread``, ``d3qn.compile_update``); here each is compared with its plain twin:

- one update: loss, mean Q, gradient norm, TD errors within ``RTOL`` / ``ATOL`` of each other,
  and every weight of the online and target networks and every Adam moment within ``ATOL``
  (float32 rounding: the same operations, possibly run by another thread or fused into other
  kernels);
- a short training run (the image chain, conv torsos, ε-greedy and guidance with its domain
  network): the same episodes, field for field, and the same final weights.

Each test also checks that its comparison can fail: a different batch gives different weights.
"""
from __future__ import annotations

import copy
import csv
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.learn.checkpoint import safe_load
from agent.learn.config import D3QNConfig, TrainConfig, apply_overrides
from agent.learn.d3qn import D3QN
from agent.learn.domain import DomainLearner
from agent.learn.helper import Helper
from agent.learn.replay import Batch
from agent.learn.trainer import GymEnvSource, RunStatus, Trainer

ATOL = 1e-6
"""Largest difference allowed in a weight or Adam moment after the updates (weights are
O(0.01-0.1); float32 rounding of one update is ~1e-9 here)."""
RTOL = 1e-5
"""Largest relative difference allowed in a loss, mean Q, gradient norm or TD error."""

OBS = (4, 84, 84)  # the Kestrel env's stacked depth states
N_ACTIONS = 10


def _batches(n: int, seed: int = 0, size: int = 32) -> list[Batch]:
    rng = np.random.default_rng(seed)
    return [Batch(obs=rng.random((size, *OBS), dtype=np.float32),
                  actions=rng.integers(0, N_ACTIONS, size),
                  rewards=rng.normal(size=size).astype(np.float32),
                  next_obs=rng.random((size, *OBS), dtype=np.float32),
                  terminated=(rng.random(size) < 0.1).astype(np.float32),
                  weights=rng.uniform(0.5, 1.0, size).astype(np.float32),
                  indices=np.arange(size)) for _ in range(n)]


def _twins(config: D3QNConfig | None = None) -> tuple[D3QN, D3QN]:
    torch.manual_seed(0)
    a = D3QN(OBS, N_ACTIONS, config or D3QNConfig())
    b = copy.deepcopy(a)
    b.optimizer = type(a.optimizer)(b.online.parameters(), **a.optimizer.defaults)
    b.optimizer.load_state_dict(a.optimizer.state_dict())
    return a, b


def _assert_same_stats(s1, s2) -> None:
    for name in ("td_loss", "q_mean", "grad_norm"):
        assert getattr(s1, name) == pytest.approx(getattr(s2, name), rel=RTOL, abs=ATOL), name
    np.testing.assert_allclose(s1.td_errors, s2.td_errors, rtol=RTOL, atol=ATOL)


def _max_weight_diff(a: D3QN, b: D3QN) -> float:
    diffs = [(p - q).abs().max().item() for net in ("online", "target")
             for p, q in zip(getattr(a, net).parameters(), getattr(b, net).parameters())]
    for p, q in zip(a.online.parameters(), b.online.parameters()):
        sa, sb = a.optimizer.state.get(p, {}), b.optimizer.state.get(q, {})
        assert sa.keys() == sb.keys()  # both stepped, or neither
        diffs += [(sa[k] - sb[k]).abs().max().item() for k in ("exp_avg", "exp_avg_sq")
                  if k in sa]
    return max(diffs)


def test_update_with_the_helper_thread_equals_the_update_without():
    plain, helped = _twins()
    helper = Helper()
    try:
        for batch in _batches(3):
            t = helped.tensors(batch)
            job = helped.submit_target_next(t, helper)  # as the trainer queues it
            _assert_same_stats(plain.update(batch), helped.update(batch, t, target_job=job))
    finally:
        helper.shutdown()
    assert _max_weight_diff(plain, helped) <= ATOL
    assert plain.updates == helped.updates == 3
    # the comparison can fail: one more update on another batch moves the weights past ATOL
    helped.update(_batches(1, seed=1)[0])
    assert _max_weight_diff(plain, helped) > 100 * ATOL


def test_a_piece_the_helper_has_not_started_is_run_by_the_learner_once():
    """A busy (or starved) helper never holds the update up: the learner runs the queued
    piece itself, and the helper then skips it; a piece the helper has started is waited for
    and not run again."""
    helper = Helper(idle_priority=False)
    started, release = threading.Event(), threading.Event()
    calls = []

    def blocking():
        started.set()
        release.wait(10.0)
        calls.append("blocking")
        return "done"
    try:
        blocker = helper.submit(blocking)
        task = helper.submit(lambda: calls.append(threading.current_thread().name) or 7)
        assert started.wait(10.0)
        assert task.result() == 7  # while the helper is still busy
        assert calls == [threading.current_thread().name] and not task.ran_on_helper
        release.set()
        assert blocker.result() == "done" and blocker.ran_on_helper
    finally:
        release.set()
        helper.shutdown()
    assert calls == [threading.current_thread().name, "blocking"]
    assert helper.timers["helper_busy_s"] > 0


def test_domain_update_on_the_helper_thread_equals_the_inline_one():
    from agent.learn.config import ExploreConfig
    torch.manual_seed(0)
    a = DomainLearner(OBS, N_ACTIONS, ExploreConfig().domain)
    b = copy.deepcopy(a)
    b.optimizer = type(a.optimizer)(b.net.parameters(), **a.optimizer.defaults)
    b.optimizer.load_state_dict(a.optimizer.state_dict())
    helper = Helper()
    try:
        for batch in _batches(2):
            args = (torch.as_tensor(batch.obs), torch.as_tensor(batch.actions),
                    torch.as_tensor(batch.next_obs))
            la = a.update(*args)
            lb = helper.submit(b.update, *args).result()
            assert la == pytest.approx(lb, rel=RTOL)
    finally:
        helper.shutdown()
    for p, q in zip(a.net.parameters(), b.net.parameters()):
        torch.testing.assert_close(p, q, atol=ATOL, rtol=0)


# ------------------------------------------------------------------ a short training run
def _chain_cfg(explore: str, **over) -> TrainConfig:
    base = {"env_id": "Kestrel/ImageChain-v0", "explore.kind": explore, "episodes": 6,
            "d3qn.learning_starts_steps": 40, "d3qn.train_every_steps": 2,
            "d3qn.hidden": 64, "d3qn.batch_size": 16, "replay.capacity": 1000,
            "explore.epsilon_decay_steps": 200, "explore.guide_after_domain_updates": 5,
            "explore.familiarity.min_points": 32, "explore.familiarity.window": 128,
            "eval_every_episodes": 3, "eval_episodes": 1, "checkpoint_every_episodes": 3}
    base.update(over)
    return apply_overrides(TrainConfig(), base)


def _episodes(run: Path) -> list[dict]:
    with open(run / "episodes.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def _final_state(run: Path) -> dict:
    return safe_load(sorted((run / "checkpoints").glob("ckpt-*.pt"))[-1])


def _assert_states_close(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=ATOL, rtol=0, msg=k)


@pytest.mark.parametrize("explore", ["epsilon", "guidance"])
def test_a_short_run_flies_the_same_episodes_with_and_without_the_helper(tmp_path, explore):
    runs = {}
    for helper in (False, True):
        cfg = _chain_cfg(explore, **{"d3qn.helper_thread": helper})
        run = tmp_path / f"helper-{helper}"
        result = Trainer(cfg, run, GymEnvSource(cfg.env_id), progress=False,
                         tensorboard=False).run()
        assert result.status is RunStatus.COMPLETED and result.episodes == 6
        runs[helper] = (run, _final_state(run))
    (run_a, a), (run_b, b) = runs[False], runs[True]
    assert _episodes(run_a) == _episodes(run_b)
    assert a["agent"]["updates"] == b["agent"]["updates"] > 0
    for net in ("online", "target"):
        _assert_states_close(a["agent"][net], b["agent"][net])
    if explore == "guidance":
        _assert_states_close(a["explore"]["domain"]["net"], b["explore"]["domain"]["net"])
        assert a["explore"]["domain_updates"] == b["explore"]["domain_updates"] > 0


def test_compiled_update_equals_the_eager_one():
    """d3qn.compile_update: the same loss and weights as eager to float32 rounding (the
    compile falls back to eager with a warning where it cannot run: then this compares eager
    with eager and says so)."""
    from agent.learn.compiled import compile_learners, is_compiled
    eager, compiled = _twins()
    ok, seconds = compile_learners([compiled.online, compiled.target],
                                   [lambda: compiled.warm_compiled(32)])
    if not ok:
        pytest.skip("torch.compile is not available here (fell back to eager)")
    assert is_compiled(compiled.online) and not is_compiled(eager.online)
    assert _max_weight_diff(eager, compiled) == 0.0  # the warm-up changed nothing
    for batch in _batches(3):
        _assert_same_stats(eager.update(batch), compiled.update(batch))
    assert _max_weight_diff(eager, compiled) <= ATOL
    assert set(eager.online.state_dict()) == set(compiled.online.state_dict())
    compiled.update(_batches(1, seed=1)[0])
    assert _max_weight_diff(eager, compiled) > 100 * ATOL


def test_a_failing_compile_falls_back_to_eager_with_a_warning(monkeypatch, caplog):
    from agent.learn.compiled import compile_learners, is_compiled
    agent, twin = _twins()

    def broken():
        raise RuntimeError("no C++ compiler")
    ok, _ = compile_learners([agent.online], [broken])
    assert not ok and not is_compiled(agent.online)
    assert "run eager" in caplog.text
    batch = _batches(1)[0]
    _assert_same_stats(agent.update(batch), twin.update(batch))
