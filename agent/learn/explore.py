"""Exploration strategies behind one small interface.

Each strategy answers ``act(obs, step, episode) → Choice(action, explored)`` for the current
training step (global env steps so far, from 0) and episode (from 1), may learn from replay
batches (``learn``), and can save and restore its whole state (``state_dict``).

- ``EpsilonGreedy`` — the D3QN baseline: a uniform random action with probability ε.
- ``ConvergenceExploration`` — Algorithm 1: explore while step < τ; an explored action whose
  value has converged, (y − Q(s, a))² < ζ, is re-picked (at most |A| times: a random order of
  the actions is walked and the first unconverged one taken; if all have converged, a random
  action, as Algorithm 1 re-picks at random — before 2026-12-22 it took the one of largest
  error, which is action 0 whenever all errors are equal, e.g. before the first update). y is not known before acting, so y = Q_tar(s, a), the target
  network's value of the same pair: the error is how far the online network has moved from
  the slowly following target for this state and action. After τ: greedy.
- ``GuidanceExploration`` — Algorithm 2: explore with probability ε; then V states are drawn
  from the prioritized replay into the sliding window S_V, the Bayesian Gaussian mixture is
  refitted on its schedule, and the action whose predicted next state D(s, a) is least likely
  under the mixture is taken (a random action until the mixture has its first fit and the
  domain network its first ``guide_after_domain_updates`` updates: an untrained D predicts
  the same blur for every action, and the argmin of its noise is no guidance). The
  domain network learns from the same replay batches as the Q network. The mixture is
  fitted in a standardised, PCA-whitened feature space (agent/learn/familiarity.py).

Every :class:`Choice` says what it was based on (guided or not, the spread of D's
predictions, the candidates' log-likelihood range, re-picks), for the per-episode
diagnostics of :mod:`agent.learn.diagnostics`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from .config import EpsilonSchedule, ExploreConfig, ExploreKind, FamiliarStates
from .d3qn import D3QN, Diverged
from .domain import DomainLearner, state_features
from .familiarity import Familiarity
from .replay import FrameReplay


@dataclass
class Choice:
    """The action to take, whether exploration (not the greedy policy) chose it, and what the
    choice was based on."""

    action: int
    explored: bool
    guided: bool = False
    """Guidance: the mixture chose (not the random fallback before its first fit)."""
    pred_spread: float = float("nan")
    """Guidance: RMS over the mixture's features of the std across actions of D(s, a)."""
    loglik_range: float = float("nan")
    """Guidance: max − min of the candidates' log-likelihoods (nats)."""
    repicks: int = 0
    """Convergence: converged actions skipped before this one."""
    all_converged: bool = False
    """Convergence: every action had converged (the action is a random one)."""


def epsilon_at(cfg: ExploreConfig, step: int, episode: int) -> float:
    """ε after ``step`` env steps in ``episode`` (from 1), for either schedule."""
    e0, e1 = cfg.epsilon_start, cfg.epsilon_end
    if cfg.epsilon_schedule is EpsilonSchedule.INVERSE_EPISODE:
        return e1 + (e0 - e1) / max(int(episode), 1)
    frac = min(max(step, 0) / cfg.epsilon_decay_steps, 1.0)
    return e0 + frac * (e1 - e0)


class Explorer(Protocol):
    """What the trainer needs of a strategy."""

    kind: ExploreKind
    stats: dict[str, float]

    def act(self, obs: np.ndarray, step: int, episode: int) -> Choice: ...

    def rate(self, step: int, episode: int) -> float: ...

    def learn(self, step: int, tensors: dict[str, torch.Tensor]) -> dict[str, float]: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, d: dict) -> None: ...


class _Base:
    kind: ExploreKind

    def __init__(self, cfg: ExploreConfig, agent: D3QN, seed: int) -> None:
        self.cfg = cfg
        self.agent = agent
        self.n_actions = agent.n_actions
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.stats: dict[str, float] = {}

    def rate(self, step: int, episode: int) -> float:
        """The current exploration probability (ε; 1 or 0 for convergence)."""
        return epsilon_at(self.cfg, step, episode)

    def learn(self, step: int, tensors: dict[str, torch.Tensor]) -> dict[str, float]:
        return {}

    def random_action(self) -> int:
        return int(self.rng.integers(self.n_actions))

    def state_dict(self) -> dict:
        return {"kind": self.kind.value, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, d: dict) -> None:
        if d["kind"] != self.kind.value:
            raise ValueError(f"checkpoint exploration {d['kind']!r} is not this run's "
                             f"{self.kind.value!r}")
        self.rng.bit_generator.state = d["rng"]


class EpsilonGreedy(_Base):
    """Uniform random action with probability ε, else argmax Q."""

    kind = ExploreKind.EPSILON

    def act(self, obs: np.ndarray, step: int, episode: int) -> Choice:
        if self.rng.random() < self.rate(step, episode):
            return Choice(self.random_action(), True)
        return Choice(self.agent.greedy(obs), False)


class ConvergenceExploration(_Base):
    """Algorithm 1: explore (skipping converged actions) while step < τ, then exploit."""

    kind = ExploreKind.CONVERGENCE

    def __init__(self, cfg: ExploreConfig, agent: D3QN, seed: int) -> None:
        super().__init__(cfg, agent, seed)
        self.stats = {"repicks": 0.0}

    def rate(self, step: int, episode: int) -> float:
        return 1.0 if step < self.cfg.tau_explore_steps else 0.0

    def act(self, obs: np.ndarray, step: int, episode: int) -> Choice:
        if step >= self.cfg.tau_explore_steps:
            return Choice(self.agent.greedy(obs), False)
        q, q_tar = self.agent.both_q_values(obs)
        return self.choose(q, q_tar)

    def choose(self, q: np.ndarray, q_tar: np.ndarray) -> Choice:
        """Algorithm 1's pick as a :class:`Choice`: the first action of a random order whose
        error (Q_tar − Q)² is ≥ ζ, after ``repicks`` converged ones; if every action has
        converged, a uniformly random action (``all_converged``)."""
        err = (q_tar - q) ** 2
        order = self.rng.permutation(self.n_actions)
        for i, a in enumerate(order):
            if err[a] >= self.cfg.zeta:
                self.stats["repicks"] += i
                return Choice(int(a), True, repicks=i)
        self.stats["repicks"] += self.n_actions
        self.stats["all_converged"] = self.stats.get("all_converged", 0.0) + 1
        return Choice(self.random_action(), True, repicks=self.n_actions, all_converged=True)

    def pick(self, q: np.ndarray, q_tar: np.ndarray) -> int:
        """The action of :meth:`choose`."""
        return self.choose(q, q_tar).action


class GuidanceExploration(_Base):
    """Algorithm 2: with probability ε the least familiar predicted next state's action."""

    kind = ExploreKind.GUIDANCE

    def __init__(self, cfg: ExploreConfig, agent: D3QN, seed: int, replay: FrameReplay,
                 obs_shape: tuple[int, ...]) -> None:
        super().__init__(cfg, agent, seed)
        self.replay = replay
        self.obs_shape = tuple(obs_shape)
        self.domain = DomainLearner(self.obs_shape, self.n_actions, cfg.domain, agent.device)
        self.familiarity = Familiarity(cfg.familiarity, self.domain.net.feature_dim)
        self.stats = {"bgmm_fit_ms": float("nan"), "guided": 0.0, "random_fallback": 0.0}
        self.learn_calls = 0
        self.domain_updates = 0
        """Updates of the domain network so far (on the learner thread under overlap: the
        acting thread only compares it with a threshold, so one update's lag is harmless)."""

    def features(self, obs: np.ndarray) -> np.ndarray:
        """Feature vectors (n, F) float64 of states (n, *obs_shape) (the mixture's space)."""
        f = state_features(torch.as_tensor(obs, dtype=torch.float32),
                           self.cfg.domain.feature_hw)
        return f.double().cpu().numpy()

    @property
    def domain_ready(self) -> bool:
        """D has had ``guide_after_domain_updates`` updates: its predictions are guidance."""
        return self.domain_updates >= self.cfg.guide_after_domain_updates

    def familiar_rows(self, idx: np.ndarray) -> np.ndarray:
        """S_V's new rows (n, F) for replay transitions ``idx``: the features of their states
        s_i, or (``familiar_states = predicted`` once D is ready) D's predictions
        D(s_i, a_i) of their next states."""
        kind = self.cfg.familiar_states
        if kind is not FamiliarStates.VISITED and self.domain_ready:
            predicted = self.domain.predict(self.replay.obs_at(idx), self.replay.actions_at(idx))
            if kind is FamiliarStates.PREDICTED:
                return predicted
        else:
            predicted = None
        newest = self.replay.newest_frames_at(idx)
        if newest.ndim == len(self.obs_shape):  # stacked images: (n, H, W) → (n, 1, H, W)
            newest = newest[:, None]
        visited = self.features(newest)
        return visited if predicted is None else np.concatenate([visited, predicted])

    def act(self, obs: np.ndarray, step: int, episode: int) -> Choice:
        if not self.rng.random() < self.rate(step, episode):
            return Choice(self.agent.greedy(obs), False)
        if len(self.replay) > 0:
            idx = self.replay.sample_indices(self.cfg.familiarity.samples_per_explore)
            self.familiarity.add(self.familiar_rows(idx))
        t0 = time.perf_counter()
        fit_ms = self.familiarity.step()
        if fit_ms is not None:
            self.stats["bgmm_fit_ms"] = fit_ms
        if not self.familiarity.ready or not self.domain_ready:
            self.stats["random_fallback"] += 1
            return Choice(self.random_action(), True)
        candidates = self.domain.predict_all_actions(obs)
        loglik, coords = self.familiarity.score(candidates)
        spread = float(np.sqrt(np.mean(np.var(coords, axis=0))))
        self.stats["guided"] += 1
        self.stats["guide_ms"] = (time.perf_counter() - t0) * 1e3
        return Choice(int(np.argmin(loglik)), True, guided=True, pred_spread=spread,
                      loglik_range=float(loglik.max() - loglik.min()))

    def learn(self, step: int, tensors: dict[str, torch.Tensor]) -> dict[str, float]:
        self.learn_calls += 1
        if (self.learn_calls - 1) % self.cfg.domain_train_every_updates:
            return {}
        try:
            loss = self.domain.update(tensors["obs"], tensors["actions"], tensors["next_obs"])
        except FloatingPointError as exc:  # a run stops on Diverged with its last checkpoint
            raise Diverged(f"domain network: {exc}") from None
        self.domain_updates += 1
        return {"domain": loss}

    def state_dict(self) -> dict:
        return super().state_dict() | {"domain": self.domain.state_dict(),
                                       "familiarity": self.familiarity.state_dict(),
                                       "stats": dict(self.stats),
                                       "learn_calls": self.learn_calls,
                                       "domain_updates": self.domain_updates}

    def load_state_dict(self, d: dict) -> None:
        super().load_state_dict(d)
        self.domain.load_state_dict(d["domain"])
        self.familiarity.load_state_dict(d["familiarity"])
        self.stats.update(d.get("stats", {}))
        self.learn_calls = int(d.get("learn_calls", 0))
        self.domain_updates = int(d.get("domain_updates", self.learn_calls))


def make_explorer(cfg: ExploreConfig, agent: D3QN, seed: int, replay: FrameReplay,
                  obs_shape: tuple[int, ...]) -> Explorer:
    """The strategy named by ``cfg.kind``."""
    if cfg.kind is ExploreKind.EPSILON:
        return EpsilonGreedy(cfg, agent, seed)
    if cfg.kind is ExploreKind.CONVERGENCE:
        return ConvergenceExploration(cfg, agent, seed)
    return GuidanceExploration(cfg, agent, seed, replay, obs_shape)
