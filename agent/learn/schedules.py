"""Every schedule of a training run, as a function of the env step: one place to read them.

A run has five things that change with time, all driven by ``step`` — global env steps taken
so far (from 0) — and, for the paper's ε, by ``episode`` (from 1):

- **ε**, the exploration probability (ε-greedy and guidance): linear from ``epsilon_start``
  to ``epsilon_end`` over ``epsilon_decay_steps`` env steps, or the paper's
  ε₁ + (ε₀ − ε₁) / episode (``explore.epsilon_schedule``); convergence explores while
  step < τ (``explore.tau_explore_steps``), then never;
- **β**, prioritized replay's importance-sampling exponent: linear from ``replay.beta0`` to 1
  over ``d3qn.beta_anneal_steps``;
- **the learning rate**: constant, or linear from ``d3qn.learning_rate`` to
  ``d3qn.learning_rate_end`` over ``d3qn.learning_rate_decay_steps``;
- **when to learn**: a training call every ``d3qn.train_every_steps`` steps once step exceeds
  ``d3qn.learning_starts_steps`` and the replay holds a batch;
- **target updates**: soft (Polyak, ``d3qn.tau_target`` per gradient update, inside
  :meth:`agent.learn.d3qn.D3QN.update`) or a hard copy every ``d3qn.target_period_steps``.

Each is a pure function of its arguments (nothing to checkpoint): a resumed run recomputes it
from its counters.
"""
from __future__ import annotations

from dataclasses import dataclass

from .config import D3QNConfig, EpsilonSchedule, ExploreConfig, TargetUpdate


def epsilon_at(cfg: ExploreConfig, step: int, episode: int) -> float:
    """ε after ``step`` env steps in ``episode`` (from 1), for either ε schedule."""
    e0, e1 = cfg.epsilon_start, cfg.epsilon_end
    if cfg.epsilon_schedule is EpsilonSchedule.INVERSE_EPISODE:
        return e1 + (e0 - e1) / max(int(episode), 1)
    frac = min(max(step, 0) / cfg.epsilon_decay_steps, 1.0)
    return e0 + frac * (e1 - e0)


def convergence_explores(cfg: ExploreConfig, step: int) -> bool:
    """Algorithm 1's temporal threshold: convergence explores while step < τ."""
    return step < cfg.tau_explore_steps


def learning_rate_at(cfg: D3QNConfig, step: int) -> float:
    """The Adam step size at env step ``step`` (constant, or the linear schedule)."""
    if cfg.learning_rate_end is None:
        return cfg.learning_rate
    frac = min(max(step, 0) / cfg.learning_rate_decay_steps, 1.0)
    return cfg.learning_rate + frac * (cfg.learning_rate_end - cfg.learning_rate)


def beta_at(cfg: D3QNConfig, beta0: float, step: int) -> float:
    """Prioritized replay's importance-sampling exponent at env step ``step``."""
    frac = min(step / cfg.beta_anneal_steps, 1.0)
    return beta0 + frac * (1 - beta0)


@dataclass(frozen=True)
class Schedules:
    """A run's schedules (see the module docstring), bound to its config sections."""

    d3qn: D3QNConfig
    """The update rule's settings: learning rate, β annealing, when to learn, targets."""
    explore: ExploreConfig
    """The exploration's settings: ε and convergence's τ."""
    beta0: float
    """``replay.beta0``: β at step 0."""

    def epsilon(self, step: int, episode: int) -> float:
        """ε at env step ``step`` of episode ``episode`` (from 1)."""
        return epsilon_at(self.explore, step, episode)

    def beta(self, step: int) -> float:
        """β at env step ``step``."""
        return beta_at(self.d3qn, self.beta0, step)

    def learning_rate(self, step: int) -> float | None:
        """The step size at env step ``step``; None when it is constant (nothing to set)."""
        return None if self.d3qn.learning_rate_end is None else learning_rate_at(self.d3qn, step)

    def learn_due(self, step: int, replay_size: int) -> bool:
        """Whether a training call runs after env step ``step`` (counted from 1)."""
        d = self.d3qn
        return (step > d.learning_starts_steps and step % d.train_every_steps == 0
                and replay_size >= d.batch_size)

    def hard_target_due(self, step: int) -> bool:
        """Whether the target network is copied from the online one after env step ``step``."""
        d = self.d3qn
        return d.target_update is TargetUpdate.HARD and step % d.target_period_steps == 0

    def updates_possible(self, step: int) -> bool:
        """Whether ``step`` env steps were enough for at least one update."""
        d = self.d3qn
        return step >= max(d.learning_starts_steps + d.train_every_steps,
                           d.batch_size + d.train_every_steps)
