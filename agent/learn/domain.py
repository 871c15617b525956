"""The domain network D(s, a) of guidance exploration: a one-step-ahead prediction of the next
state's FEATURES for every action (Roghair et al., Algorithm 2).

Feature space (see :func:`state_features`): for image observations (stack, H, W) in [0, 1] it is
the NEWEST frame area-pooled to ``feature_hw`` and flattened (16 x 16 -> 256 values in [0, 1]);
for vector observations (d,) it is the observation itself. D is trained on
``MSE(D(s_t, a_t), state_features(s_{t+1}))``: a fixed target, so the predictor cannot collapse
the way a learned latent trained by a forward loss alone would. The Bayesian Gaussian mixture of
:mod:`agent.learn.familiarity` is fitted in the same space.

Architecture: an ICM-style encoder of s (Pathak et al. 2017: 4 conv layers, 32 filters 3x3,
stride 2, pad 1, ELU) for images or a 2-layer MLP for vectors; the encoding concatenated with
a one-hot action feeds a fully connected predictor (hidden -> feature_dim), with a sigmoid on
image outputs. This module never imports the simulator.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .optim import make_adam
from .pooling import area_pool


@dataclass(frozen=True)
class DomainConfig:
    """Settings of :class:`DomainNetwork` and :class:`DomainLearner` (validated on creation)."""

    feature_hw: tuple[int, int] = (16, 16)
    """(height, width) in pixels that the newest frame is area-pooled to (image observations
    only): feature_dim = height * width."""
    hidden: int = 256
    """Units of the fully connected predictor's hidden layer (and of the vector encoder)."""
    learning_rate: float = 1e-3
    """Adam learning rate of :class:`DomainLearner`."""
    input_hw: tuple[int, int] | None = (42, 42)
    """Images are area-pooled to this (height, width) before the encoder, as ICM's 42x42
    input (Pathak et al.); 4x fewer conv FLOPs than 84x84. None: the full frame."""

    def __post_init__(self):
        hw = tuple(self.feature_hw) if isinstance(self.feature_hw, (tuple, list)) else None
        if (hw is None or len(hw) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in hw)):
            raise ValueError(f"feature_hw must be two positive ints, got {self.feature_hw!r}")
        object.__setattr__(self, "feature_hw", hw)
        if self.input_hw is not None:
            ihw = tuple(self.input_hw) if isinstance(self.input_hw, (tuple, list)) else None
            if (ihw is None or len(ihw) != 2 or not all(
                    isinstance(v, int) and not isinstance(v, bool) and v >= 8 for v in ihw)):
                raise ValueError(f"input_hw must be two ints >= 8 or None, got {self.input_hw!r}")
            object.__setattr__(self, "input_hw", ihw)
        if not isinstance(self.hidden, int) or isinstance(self.hidden, bool) or self.hidden < 1:
            raise ValueError(f"hidden must be a positive int, got {self.hidden!r}")
        lr = self.learning_rate
        if not isinstance(lr, (int, float)) or isinstance(lr, bool) or not math.isfinite(lr) or lr <= 0:
            raise ValueError(f"learning_rate must be a finite number > 0, got {lr!r}")


def state_features(obs: torch.Tensor | np.ndarray,
                   feature_hw: tuple[int, int] = (16, 16)) -> torch.Tensor:
    """The feature space shared by the domain network's target and the familiarity mixture.

    Images: (B, stack, H, W) or one (stack, H, W) -> (B, fh * fw) float32, the newest (LAST)
    frame area-pooled to ``feature_hw`` (:func:`agent.learn.pooling.area_pool`: the windows of
    ``F.adaptive_avg_pool2d``) and flattened row-major.
    Vectors: (B, d) or one (d,) -> (B, d) float32, unchanged. A single observation gives B = 1.
    """
    x = torch.as_tensor(obs)
    if x.ndim in (1, 3):
        x = x.unsqueeze(0)
    if x.ndim == 2:
        return x.float()
    if x.ndim != 4:
        raise ValueError(f"obs must be (d,), (B, d), (stack, H, W) or (B, stack, H, W); "
                         f"got shape {tuple(x.shape)}")
    newest = x[:, -1].float()  # (B, H, W)
    return area_pool(newest, tuple(feature_hw)).reshape(len(newest), -1)


def _conv_encoder(in_channels: int) -> nn.Sequential:
    """ICM encoder: 4 x (conv 32 filters 3x3, stride 2, pad 1; ELU), flattened."""
    layers: list[nn.Module] = []
    for i in range(4):
        layers += [nn.Conv2d(in_channels if i == 0 else 32, 32, 3, stride=2, padding=1), nn.ELU()]
    return nn.Sequential(*layers, nn.Flatten())


class DomainNetwork(nn.Module):
    """D(s, a): an ICM-style conv encoder of s (Pathak et al. 2017: 4 conv layers, 32 filters
    3x3 stride 2 pad 1, ELU) for images, a 2-layer MLP encoder for vectors; the state encoding
    concatenated with a one-hot action feeds a fully connected predictor (hidden ->
    feature_dim). Image outputs pass a sigmoid (features are in [0, 1])."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, config: DomainConfig):
        super().__init__()
        obs_shape = tuple(int(v) for v in obs_shape)
        if len(obs_shape) not in (1, 3) or min(obs_shape) < 1:
            raise ValueError(f"obs_shape must be (d,) or (stack, H, W), got {obs_shape}")
        if isinstance(n_actions, bool) or int(n_actions) != n_actions or n_actions < 1:
            raise ValueError(f"n_actions must be a positive int, got {n_actions!r}")
        n_actions = int(n_actions)
        self.obs_shape = obs_shape
        self.n_actions = n_actions
        self.feature_hw = config.feature_hw
        self.is_image = len(obs_shape) == 3
        self.input_hw = (config.input_hw if self.is_image and config.input_hw is not None
                         and tuple(config.input_hw) != tuple(obs_shape[1:]) else None)
        if self.is_image:
            # channels_last: oneDNN's fast path on CPU (BENCHMARKS.md, "Optimiser")
            self.encoder = _conv_encoder(obs_shape[0]).to(memory_format=torch.channels_last)
            with torch.no_grad():
                encoding_dim = self._encode(torch.zeros(1, *obs_shape)).shape[1]
            self.feature_dim = config.feature_hw[0] * config.feature_hw[1]
        else:
            self.encoder = nn.Sequential(nn.Linear(obs_shape[0], config.hidden), nn.ELU(),
                                         nn.Linear(config.hidden, config.hidden), nn.ELU())
            encoding_dim = config.hidden
            self.feature_dim = obs_shape[0]
        self.encoding_dim = int(encoding_dim)
        """Width of the state encoding (for (4, 84, 84) images pooled to 42x42: 32 x 3 x 3 = 288,
        the size of ICM's feature vector)."""
        self.predictor = nn.Sequential(nn.Linear(self.encoding_dim + n_actions, config.hidden),
                                       nn.ELU(), nn.Linear(config.hidden, self.feature_dim))

    def _encode(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, *obs_shape) -> (B, encoding_dim)."""
        if self.is_image:
            if self.input_hw is not None:
                obs = area_pool(obs, self.input_hw)
            obs = obs.contiguous(memory_format=torch.channels_last)
        return self.encoder(obs)

    def _predict(self, encoding: torch.Tensor, one_hot: torch.Tensor) -> torch.Tensor:
        """(B, encoding_dim), (B, n_actions) -> (B, feature_dim)."""
        out = self.predictor(torch.cat([encoding, one_hot], dim=1))
        return torch.sigmoid(out) if self.is_image else out

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """obs (B, *obs_shape) float32, actions (B,) int64 in [0, n_actions) ->
        predicted next-state features (B, feature_dim)."""
        if tuple(obs.shape[1:]) != self.obs_shape or obs.ndim != len(self.obs_shape) + 1:
            raise ValueError(f"obs must be (B, {self.obs_shape}), got {tuple(obs.shape)}")
        if actions.shape != obs.shape[:1]:
            raise ValueError(f"actions must be ({obs.shape[0]},), got {tuple(actions.shape)}")
        one_hot = F.one_hot(actions.long(), self.n_actions).to(obs.dtype)
        return self._predict(self._encode(obs), one_hot)

    def predict_all_actions(self, obs: torch.Tensor) -> torch.Tensor:
        """One obs (*obs_shape) or (1, *obs_shape) -> (n_actions, feature_dim): row a is D(s, a).
        The state is encoded once; the predictor runs on all n_actions one-hots in one batch."""
        if tuple(obs.shape) == self.obs_shape:
            obs = obs.unsqueeze(0)
        if tuple(obs.shape) != (1, *self.obs_shape):
            raise ValueError(f"obs must be {self.obs_shape} or (1, {self.obs_shape}), "
                             f"got {tuple(obs.shape)}")
        encoding = self._encode(obs).expand(self.n_actions, -1)
        one_hot = torch.eye(self.n_actions, dtype=encoding.dtype, device=encoding.device)
        return self._predict(encoding, one_hot)


class DomainLearner:
    """Owns a DomainNetwork and its Adam optimiser; update() takes one MSE step on (s, a, s')."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, config: DomainConfig,
                 device: torch.device | str = "cpu"):
        self.config = config
        self.device = torch.device(device)
        self.net = DomainNetwork(obs_shape, n_actions, config).to(self.device)
        self.optimizer = make_adam(self.net.parameters(), config.learning_rate)
        self.acting_net = self.net
        """The network ``predict_all_actions`` uses: ``net`` itself, or a copy refreshed by
        ``sync_acting`` while ``net`` learns on another thread (see Trainer, overlap)."""

    def enable_acting_copy(self) -> None:
        """Predict with a copy of the network, refreshed only by ``sync_acting``."""
        if self.acting_net is self.net:
            self.acting_net = copy.deepcopy(self.net).requires_grad_(False).eval()

    def sync_acting(self) -> None:
        """Copy the learning network's weights into the acting copy (if any)."""
        if self.acting_net is not self.net:
            with torch.no_grad():
                torch._foreach_copy_(list(self.acting_net.parameters()),
                                     list(self.net.parameters()))

    def _tensor(self, x: torch.Tensor | np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(x).to(device=self.device, dtype=dtype)

    def update(self, obs: torch.Tensor | np.ndarray, actions: torch.Tensor | np.ndarray,
               next_obs: torch.Tensor | np.ndarray) -> float:
        """One Adam step on MSE(D(obs, actions), state_features(next_obs)); returns the loss.

        obs, next_obs: (B, *obs_shape) float32; actions: (B,) int. Raises FloatingPointError
        (without stepping) when the loss is not finite."""
        obs = self._tensor(obs, torch.float32)
        target = state_features(self._tensor(next_obs, torch.float32), self.config.feature_hw)
        if obs.shape[0] != target.shape[0]:
            raise ValueError(f"obs and next_obs batch sizes differ: {obs.shape[0]} vs "
                             f"{target.shape[0]}")
        self.net.train()
        loss = F.mse_loss(self.net(obs, self._tensor(actions, torch.int64)), target)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"domain network loss is not finite: {loss.item()}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return float(loss.item())

    def warm_compiled(self, batch_size: int) -> None:
        """Run the learning network as :meth:`update` does (forward and backward of the MSE)
        on a zero batch of ``batch_size``: compiles it (agent.learn.compiled). Leaves gradients
        behind (the caller clears them); no weight or optimiser state changes."""
        x = torch.zeros(batch_size, *self.net.obs_shape, device=self.device)
        if x.ndim == 4:
            x = x.contiguous(memory_format=torch.channels_last)
        a = torch.zeros(batch_size, dtype=torch.int64, device=self.device)
        self.net.train()
        F.mse_loss(self.net(x, a), state_features(x, self.config.feature_hw)).backward()

    @torch.no_grad()
    def predict(self, obs: torch.Tensor | np.ndarray,
                actions: torch.Tensor | np.ndarray) -> np.ndarray:
        """D(obs_i, actions_i) for a batch: obs (n, *obs_shape) float32, actions (n,) int ->
        float64 numpy (n, feature_dim), by the acting network."""
        net = self.acting_net
        net.eval()
        pred = net(self._tensor(obs, torch.float32), self._tensor(actions, torch.int64))
        return pred.cpu().double().numpy()

    @torch.no_grad()
    def predict_all_actions(self, obs: torch.Tensor | np.ndarray) -> np.ndarray:
        """One obs (*obs_shape) or (1, *obs_shape) -> float64 numpy (n_actions, feature_dim)."""
        net = self.acting_net
        net.eval()
        pred = net.predict_all_actions(self._tensor(obs, torch.float32))
        return pred.cpu().double().numpy()

    def state_dict(self) -> dict:
        """Network and optimiser state, plus the shapes they were built for."""
        return {"obs_shape": list(self.net.obs_shape), "n_actions": self.net.n_actions,
                "feature_hw": list(self.config.feature_hw), "net": self.net.state_dict(),
                "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        """Restore a :meth:`state_dict`; ValueError when it was made for other shapes."""
        mine = {"obs_shape": list(self.net.obs_shape), "n_actions": self.net.n_actions,
                "feature_hw": list(self.config.feature_hw)}
        for key, value in mine.items():
            if list(np.atleast_1d(d.get(key))) != list(np.atleast_1d(value)):
                raise ValueError(f"domain state_dict {key} is {d.get(key)!r}, this learner's is "
                                 f"{value!r}")
        self.net.load_state_dict(d["net"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.sync_acting()
