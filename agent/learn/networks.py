"""The Q network: a torso chosen from the observation's shape, dueling heads.

- image observations float32 (C, H, W) (C = stacked frames) or (H, W): the conv torso of
  Xie et al.'s D3QN / the Nature DQN (32 8×8/4, 64 4×4/2, 64 3×3/1, ReLU);
- vector observations float32 (d,): two fully connected layers (``mlp_hidden``, ReLU).

Heads: value V(s) and advantage A(s, a), each one hidden layer of ``hidden`` units;
Q(s, a) = V(s) + A(s, a) − mean_a' A(s, a') — the mean over the *actions* of each sample
(a public D3QN port subtracts the batch mean; ``tests/unit/test_d3qn.py`` checks ours).
"""
from __future__ import annotations

import torch
from torch import nn


def _conv_torso(in_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, 32, kernel_size=8, stride=4), nn.ReLU(),
        nn.Conv2d(32, 64, kernel_size=4, stride=2), nn.ReLU(),
        nn.Conv2d(64, 64, kernel_size=3, stride=1), nn.ReLU(),
        nn.Flatten())


def _mlp_torso(in_features: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_features, hidden), nn.ReLU(),
                         nn.Linear(hidden, hidden), nn.ReLU())


def is_image(obs_shape: tuple[int, ...]) -> bool:
    """(C, H, W) and (H, W) observations get the conv torso; (d,) the MLP."""
    return len(obs_shape) in (2, 3)


class QNetwork(nn.Module):
    """Q(s, ·): (B, *obs_shape) float32 → (B, n_actions) float32."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, *, hidden: int = 512,
                 mlp_hidden: int = 128, dueling: bool = True) -> None:
        super().__init__()
        self.obs_shape = tuple(int(v) for v in obs_shape)
        self.n_actions = int(n_actions)
        self.dueling = bool(dueling)
        if is_image(self.obs_shape):
            channels = self.obs_shape[0] if len(self.obs_shape) == 3 else 1
            # channels-last: oneDNN's faster convolution layout on CPU (BENCHMARKS.md, "the
            # domain network's conv encoder in channels-last"; bench/detector.py measures it)
            self.torso = _conv_torso(channels).to(memory_format=torch.channels_last)
        elif len(self.obs_shape) == 1:
            self.torso = _mlp_torso(self.obs_shape[0], mlp_hidden)
        else:
            raise ValueError(f"observation shape {self.obs_shape}: expected (d,), (H, W) or (C, H, W)")
        with torch.no_grad():
            n_feat = self.torso(torch.zeros(1, *self._net_shape())).shape[1]
        self.advantage = nn.Sequential(nn.Linear(n_feat, hidden), nn.ReLU(),
                                       nn.Linear(hidden, self.n_actions))
        self.value = (nn.Sequential(nn.Linear(n_feat, hidden), nn.ReLU(), nn.Linear(hidden, 1))
                      if self.dueling else None)

    def _net_shape(self) -> tuple[int, ...]:
        return (1, *self.obs_shape) if len(self.obs_shape) == 2 else self.obs_shape

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if len(self.obs_shape) == 2:
            obs = obs.unsqueeze(1)
        if obs.ndim == 4:
            obs = obs.contiguous(memory_format=torch.channels_last)
        h = self.torso(obs)
        adv = self.advantage(h)
        if self.value is None:
            return adv
        return dueling_combine(self.value(h), adv)

    def spec(self) -> dict:
        """What it takes to rebuild this network (saved beside its weights)."""
        return {"obs_shape": list(self.obs_shape), "n_actions": self.n_actions,
                "hidden": self.advantage[0].out_features,
                "mlp_hidden": (self.torso[0].out_features if len(self.obs_shape) == 1 else 128),
                "dueling": self.dueling}

    @classmethod
    def from_spec(cls, spec: dict) -> "QNetwork":
        return cls(tuple(spec["obs_shape"]), int(spec["n_actions"]), hidden=int(spec["hidden"]),
                   mlp_hidden=int(spec["mlp_hidden"]), dueling=bool(spec["dueling"]))


def dueling_combine(value: torch.Tensor, advantage: torch.Tensor) -> torch.Tensor:
    """Q = V + A − mean over actions of A, per sample: value (B, 1), advantage (B, n) → (B, n)."""
    return value + advantage - advantage.mean(dim=1, keepdim=True)
