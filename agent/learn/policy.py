"""A trained policy: the greedy action of a saved Q network (``kestrel fly --policy RUN_DIR``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .checkpoint import CHECKPOINT_FORMAT, POLICY_FORMAT, CheckpointError, safe_load
from .networks import QNetwork


def resolve_policy_file(path: str | Path) -> Path:
    """A run directory → its ``checkpoints/best.pt`` (else ``policy.pt``, else the newest
    ``ckpt-*.pt``); a file → itself. CheckpointError when nothing is there."""
    p = Path(path)
    if p.is_file():
        return p
    ck = p / "checkpoints" if (p / "checkpoints").is_dir() else p
    for name in ("best.pt", "policy.pt"):
        if (ck / name).is_file():
            return ck / name
    periodic = sorted(ck.glob("ckpt-*.pt"))
    if periodic:
        return periodic[-1]
    raise CheckpointError(f"{p}: no best.pt, policy.pt or ckpt-*.pt found")


class GreedyPolicy:
    """argmax_a Q(s, a) of a saved network; ``act(obs, info) → int``."""

    def __init__(self, net: QNetwork, source: Path | None = None,
                 train_config_toml: str | None = None) -> None:
        self.net = net.eval()
        self.source = source
        self.train_config_toml = train_config_toml
        """The resolved TrainConfig (TOML) of the run that wrote the file: in the file itself
        (every checkpoint; policy files since 2026-12-16), else its run directory's
        ``config.toml``; None when neither is there."""

    @classmethod
    def load(cls, path: str | Path) -> "GreedyPolicy":
        f = resolve_policy_file(path)
        d = safe_load(f)
        if d["format"] == POLICY_FORMAT:
            spec, weights = d["spec"], d["q"]
        elif d["format"] == CHECKPOINT_FORMAT:
            spec, weights = d["agent"]["spec"], d["agent"]["online"]
        else:
            raise CheckpointError(f"{f}: a {d['format']!r} file is not a policy")
        try:
            net = QNetwork.from_spec(spec)
            net.load_state_dict(weights)
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise CheckpointError(f"{f}: network does not load ({exc})") from None
        config = d.get("config")
        run_config = f.parent.parent / "config.toml"
        if not isinstance(config, str) and f.parent.name == "checkpoints" and run_config.is_file():
            config = run_config.read_text(encoding="utf-8")  # a policy file of an older run
        return cls(net, f, config if isinstance(config, str) else None)

    def train_env_config(self):
        """The EnvConfig the policy was trained with (its observations: frame stack, state
        size, depth range, shaping), or None for a Gymnasium-env run or when unknown.
        CheckpointError when the stored config does not parse."""
        if self.train_config_toml is None:
            return None
        from .config import ConfigError, config_from_toml
        try:
            cfg = config_from_toml(self.train_config_toml, self.source)
        except (ConfigError, ValueError, TypeError) as exc:
            raise CheckpointError(f"{self.source}: its training config does not load ({exc})") \
                from None
        return None if cfg.env_id else cfg.env

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return self.net.obs_shape

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            q = self.net(torch.as_tensor(np.asarray(obs), dtype=torch.float32).unsqueeze(0))
        return q[0].numpy()

    def act(self, obs: np.ndarray, info: dict | None = None) -> int:
        obs = np.asarray(obs)
        if obs.shape != self.obs_shape:
            raise ValueError(f"policy expects observations {self.obs_shape}, got {obs.shape}")
        return int(np.argmax(self.q_values(obs)))
