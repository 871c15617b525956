"""D3QN: the dueling double DQN update, top to bottom.

One ``update(batch)``:

1. y = r + γ · (1 − terminated) · Q_tar(s', argmax_a Q(s', a))   (double DQN; plain DQN
   takes max_a Q_tar(s', a)). Truncated transitions bootstrap: only a true terminal (a
   collision, leaving the geofence) masks the future.
2. loss = mean_i w_i · huber(y_i − Q(s_i, a_i)) (w: importance-sampling weights, 1 for
   uniform replay).
3. Adam step with gradient-norm clipping; soft (Polyak) or hard target update.

Every value that could go bad (Q, loss, gradient norm) is checked: a non-finite one raises
``Diverged`` *before* the optimiser steps, so the weights stay as they were.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .config import D3QNConfig, TargetUpdate
from .helper import Helper, Task
from .networks import QNetwork
from .optim import make_adam
from .replay import Batch


class Diverged(FloatingPointError):
    """A NaN or Inf in an observation, reward, Q-value, loss or gradient."""


@dataclass
class UpdateStats:
    """What one gradient update measured."""

    td_loss: float  #: weighted Huber loss
    q_mean: float  #: mean Q(s, a) of the batch's actions
    grad_norm: float  #: gradient norm before clipping
    td_errors: np.ndarray  #: float64 (B,) y − Q(s, a), for the priorities


def td_targets(q_online_next: torch.Tensor, q_target_next: torch.Tensor, rewards: torch.Tensor,
               terminated: torch.Tensor, gamma: float, double_q: bool = True) -> torch.Tensor:
    """y (B,) from Q(s', ·) of both networks (B, n), rewards (B,), terminated (B,) ∈ {0, 1}."""
    if double_q:
        best = q_online_next.argmax(dim=1, keepdim=True)
        next_v = q_target_next.gather(1, best).squeeze(1)
    else:
        next_v = q_target_next.max(dim=1).values
    return rewards + gamma * (1.0 - terminated) * next_v


class D3QN:
    """Online and target ``QNetwork``, their Adam optimiser and the update rule."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, config: D3QNConfig,
                 device: torch.device | str = "cpu") -> None:
        self.config = config
        self.device = torch.device(device)
        kw = dict(hidden=config.hidden, mlp_hidden=config.mlp_hidden, dueling=config.dueling)
        self.online = QNetwork(obs_shape, n_actions, **kw).to(self.device)
        self.target = QNetwork(obs_shape, n_actions, **kw).to(self.device)
        self.target.load_state_dict(self.online.state_dict())
        self.target.requires_grad_(False)
        self.optimizer = make_adam(self.online.parameters(), config.learning_rate)
        self.n_actions = int(n_actions)
        self.updates = 0
        self.actor, self.actor_target = self.online, self.target
        """The networks acting reads (``q_values``): the learning ones, or copies refreshed
        by ``sync_acting`` while the learning ones update on another thread."""

    def enable_acting_copies(self, target_too: bool = False) -> None:
        """Act with copies of the networks, refreshed only by ``sync_acting``
        (``target_too``: also a copy of the target network, for convergence exploration)."""
        if self.actor is self.online:
            self.actor = copy.deepcopy(self.online).requires_grad_(False)
        if target_too and self.actor_target is self.target:
            self.actor_target = copy.deepcopy(self.target)

    def sync_acting(self) -> None:
        """Copy the learning networks' weights into the acting copies (if any)."""
        with torch.no_grad():
            for dst, src in ((self.actor, self.online), (self.actor_target, self.target)):
                if dst is not src:
                    torch._foreach_copy_(list(dst.parameters()), list(src.parameters()))

    # ------------------------------------------------------------------ acting
    def q_values(self, obs: np.ndarray, target: bool = False) -> np.ndarray:
        """Q(s, ·) float64 (n_actions,) for one observation (*obs_shape)."""
        net = self.actor_target if target else self.actor
        with torch.no_grad():
            q = net(torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0))
        q = q[0].double().cpu().numpy()
        if not np.isfinite(q).all():
            raise Diverged(f"non-finite Q-values {q}")
        return q

    def both_q_values(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Q(s, ·), Q_tar(s, ·)) for one observation, each float64 (n_actions,)."""
        return self.q_values(obs), self.q_values(obs, target=True)

    def greedy(self, obs: np.ndarray) -> int:
        return int(np.argmax(self.q_values(obs)))

    # ------------------------------------------------------------------ learning
    def tensors(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The batch as tensors on the device. Stacked images (B, C, H, W) come channels-last,
        the layout the conv torso runs in: converted here, once, by the caller (the acting
        thread under overlap) instead of in each of the update's three forward passes."""
        dev = self.device

        def states(x: np.ndarray) -> torch.Tensor:
            t = torch.as_tensor(x, device=dev)
            return t.contiguous(memory_format=torch.channels_last) if t.ndim == 4 else t

        return {"obs": states(batch.obs),
                "actions": torch.as_tensor(batch.actions, dtype=torch.int64, device=dev),
                "rewards": torch.as_tensor(batch.rewards, dtype=torch.float32, device=dev),
                "next_obs": states(batch.next_obs),
                "terminated": torch.as_tensor(batch.terminated, dtype=torch.float32, device=dev),
                "weights": torch.as_tensor(batch.weights, dtype=torch.float32, device=dev)}

    def _target_next(self, next_obs: torch.Tensor) -> torch.Tensor:
        """Q_tar(s', ·) (B, n) without gradients (a helper-thread piece of the update)."""
        with torch.no_grad():
            return self.target(next_obs)

    def _online_next(self, next_obs: torch.Tensor) -> torch.Tensor:
        """Q(s', ·) (B, n) without gradients, for the double-DQN argmax."""
        with torch.no_grad():
            return self.online(next_obs)

    def warm_compiled(self, batch_size: int) -> None:
        """Run the learning networks as :meth:`update` does (Q_tar and Q without gradients,
        Q with gradients and a backward) on a zero batch of ``batch_size``: compiles them
        (agent.learn.compiled). Leaves gradients behind (the caller clears them), no weight
        or optimiser state changes."""
        x = torch.zeros(batch_size, *self.online.obs_shape, device=self.device)
        if x.ndim == 4:
            x = x.contiguous(memory_format=torch.channels_last)
        self._target_next(x)
        self._online_next(x)
        self.online(x).sum().backward()

    def submit_target_next(self, t: dict[str, torch.Tensor], helper: Helper) -> Task:
        """Queue Q_tar(s', ·) of the batch ``t`` on ``helper`` (for :meth:`update`'s
        ``target_job``)."""
        return helper.submit(self._target_next, t["next_obs"])

    def update(self, batch: Batch, t: dict[str, torch.Tensor] | None = None,
               target_job: Task | None = None) -> UpdateStats:
        """One gradient step on ``batch``; raises Diverged on a non-finite value.

        ``target_job`` (queued on a helper thread by :meth:`submit_target_next`): Q_tar(s', ·)
        is computed there (or by this thread if the helper has not started it when y is
        needed) while this thread computes Q(s', ·) and Q(s, ·): the same operations on the
        same tensors, all before the optimiser step, so the update is the same
        (tests/unit/test_update_equivalence.py)."""
        c = self.config
        t = t or self.tensors(batch)
        q_on_next = self._online_next(t["next_obs"]) if c.double_q else None
        q_all = self.online(t["obs"])
        q_tar_next = (target_job.result() if target_job is not None
                      else self._target_next(t["next_obs"]))
        with torch.no_grad():
            y = td_targets(q_tar_next if q_on_next is None else q_on_next, q_tar_next,
                           t["rewards"], t["terminated"], c.gamma, c.double_q)
        q = q_all.gather(1, t["actions"].unsqueeze(1)).squeeze(1)
        td = y - q
        if c.huber_delta > 0:
            per = F.huber_loss(q, y, reduction="none", delta=c.huber_delta)
        else:
            per = td.pow(2)
        loss = (t["weights"] * per).mean()
        if not torch.isfinite(loss):
            raise Diverged(f"non-finite TD loss {loss.item()} (Q mean {q.mean().item()})")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = [p for p in self.online.parameters() if p.grad is not None]
        grad_norm = torch.nn.utils.get_total_norm([p.grad for p in params])
        if not torch.isfinite(grad_norm):
            self.optimizer.zero_grad(set_to_none=True)
            raise Diverged(f"non-finite gradient norm {grad_norm.item()}")
        # clip_grad_norm_ scales every gradient by min(1, max / (norm + 1e-6)); a scale of
        # exactly 1 changes nothing, so the 3.3 M-value pass is skipped when it would be 1
        if c.max_grad_norm > 0 and bool(c.max_grad_norm / (grad_norm + 1e-6) < 1.0):
            torch.nn.utils.clip_grads_with_norm_(params, c.max_grad_norm, grad_norm)
        self.optimizer.step()
        self.updates += 1
        if c.target_update is TargetUpdate.SOFT:
            self.soft_update(c.tau_target)
        return UpdateStats(float(loss.item()), float(q.mean().item()), float(grad_norm.item()),
                           td.detach().double().cpu().numpy())

    def set_learning_rate(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def soft_update(self, tau: float) -> None:
        """θ_tar ← τ·θ + (1 − τ)·θ_tar."""
        with torch.no_grad():
            torch._foreach_lerp_(list(self.target.parameters()), list(self.online.parameters()),
                                 tau)

    def hard_update(self) -> None:
        """θ_tar ← θ."""
        self.target.load_state_dict(self.online.state_dict())

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {"online": self.online.state_dict(), "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict(), "updates": self.updates,
                "spec": self.online.spec()}

    def load_state_dict(self, d: dict) -> None:
        spec = self.online.spec()
        if dict(d["spec"]) != spec:
            raise ValueError(f"checkpoint network {d['spec']} does not match this run's {spec}")
        self.online.load_state_dict(d["online"])
        self.target.load_state_dict(d["target"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.updates = int(d["updates"])
        self.sync_acting()
