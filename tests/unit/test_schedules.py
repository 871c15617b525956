"""Every schedule of a run (agent/learn/schedules.py): ε, τ, β, learning rate, when to learn,
hard target copies — values at known steps, and the trainer reading them from there."""
from __future__ import annotations

import inspect

import pytest

from agent.learn import schedules, trainer
from agent.learn.config import D3QNConfig, EpsilonSchedule, ExploreConfig, TargetUpdate
from agent.learn.schedules import Schedules, epsilon_at, learning_rate_at


def test_linear_and_inverse_episode_epsilon():
    lin = ExploreConfig(epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_steps=100)
    assert epsilon_at(lin, 0, 1) == 1.0
    assert epsilon_at(lin, 50, 3) == pytest.approx(0.55)
    assert epsilon_at(lin, 1000, 9) == pytest.approx(0.1)
    inv = ExploreConfig(epsilon_start=1.0, epsilon_end=0.1,
                        epsilon_schedule=EpsilonSchedule.INVERSE_EPISODE)
    assert epsilon_at(inv, 12345, 1) == pytest.approx(1.0)
    assert epsilon_at(inv, 0, 4) == pytest.approx(0.1 + 0.9 / 4)


def test_convergence_explores_until_tau():
    cfg = ExploreConfig(tau_explore_steps=300)
    assert schedules.convergence_explores(cfg, 299)
    assert not schedules.convergence_explores(cfg, 300)


def test_linear_learning_rate():
    cfg = D3QNConfig(learning_rate=1e-3, learning_rate_end=1e-4, learning_rate_decay_steps=1000)
    assert learning_rate_at(cfg, 0) == pytest.approx(1e-3)
    assert learning_rate_at(cfg, 500) == pytest.approx(5.5e-4)
    assert learning_rate_at(cfg, 1000) == pytest.approx(1e-4)
    assert learning_rate_at(cfg, 10**6) == pytest.approx(1e-4)
    assert learning_rate_at(D3QNConfig(learning_rate=3e-4), 10**6) == pytest.approx(3e-4)
    assert Schedules(D3QNConfig(learning_rate=3e-4), ExploreConfig(), 0.4).learning_rate(5) is None


def test_beta_anneals_to_one():
    s = Schedules(D3QNConfig(beta_anneal_steps=1000), ExploreConfig(), 0.4)
    assert s.beta(0) == pytest.approx(0.4)
    assert s.beta(500) == pytest.approx(0.7)
    assert s.beta(5000) == pytest.approx(1.0)


def test_learn_due_and_hard_target_due():
    d = D3QNConfig(learning_starts_steps=100, train_every_steps=4, batch_size=32,
                   target_update=TargetUpdate.HARD, target_period_steps=250)
    s = Schedules(d, ExploreConfig(), 0.4)
    due = [step for step in range(1, 121) if s.learn_due(step, 1000)]
    assert due == [104, 108, 112, 116, 120]
    assert not s.learn_due(200, 31)  # the replay holds less than a batch
    assert [step for step in range(1, 1001) if s.hard_target_due(step)] == [250, 500, 750, 1000]
    soft = Schedules(D3QNConfig(), ExploreConfig(), 0.4)
    assert not any(soft.hard_target_due(step) for step in range(1, 5001))
    assert not s.updates_possible(103) and s.updates_possible(104)


def test_the_trainer_keeps_no_schedule_of_its_own():
    """The loop asks Schedules; none of the formulas is written again in the trainer."""
    src = inspect.getsource(trainer)
    for formula in ("beta_anneal_steps", "learning_rate_decay_steps", "target_period_steps",
                    "epsilon_decay_steps", "tau_explore_steps", "train_every_steps"):
        assert formula not in src, formula
