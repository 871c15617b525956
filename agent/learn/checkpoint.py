"""Checkpoints that survive a crash: atomic writes, the last few kept, corrupt ones skipped.

A checkpoint is one ``torch.save`` file of plain containers, tensors and numbers (numpy arrays
travel as tensors tagged ``{"__ndarray__": tensor}``), loaded with
``torch.load(weights_only=True)``: nothing in it can execute code. Writes go to a temporary
file in the same folder, are fsynced and renamed over the target (then the folder is
fsynced), so a crash or ``kill -9`` leaves either the old file or the new one, never half.

Files in ``RUN/checkpoints/``: ``ckpt-EEEEEE.pt`` (after episode E, the last
``keep`` of them), ``best.pt`` (the policy with the best evaluation return) and
``policy.pt`` (the latest policy) — the two policy files hold only the Q network and its spec.
"""
from __future__ import annotations

import io
import logging
import pickle
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import atomic

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "kestrel-checkpoint"
POLICY_FORMAT = "kestrel-policy"
FORMAT_VERSION = 1
_CKPT_RE = re.compile(r"^ckpt-(\d{6,})\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read, is not Kestrel's, or does not fit this run."""


def encode(obj: Any) -> Any:
    """numpy arrays → tagged tensors, numpy scalars → Python numbers, tuples → lists."""
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: encode(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [encode(v) for v in obj]
    return obj


def decode(obj: Any) -> Any:
    """The inverse of ``encode`` (tagged tensors → numpy arrays)."""
    if isinstance(obj, dict):
        if set(obj) == {"__ndarray__"}:
            return obj["__ndarray__"].numpy()
        return {k: decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode(v) for v in obj]
    return obj


def atomic_save(obj: Any, path: str | Path) -> Path:
    """``torch.save(encode(obj))`` to ``path`` atomically (tmp file, fsync, rename, fsync dir).

    The file is serialised in memory first, so a full disk is an ``OSError`` (ENOSPC) from
    the write, with the path, instead of a torch zip-writer error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(encode(obj), buf)
    return atomic.write_bytes(path, buf.getvalue())


def safe_load(path: str | Path, expected_format: str | None = None) -> dict:
    """Load a file written by ``atomic_save`` with ``weights_only=True``; CheckpointError if
    it is unreadable, truncated or not of ``expected_format``."""
    path = Path(path)
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such file") from None
    except pickle.UnpicklingError:  # weights_only refused an object: never advise to lift it
        raise CheckpointError(f"{path}: not a readable checkpoint: it holds objects other than "
                              "tensors and plain containers "
                              "(refused: loading it could run code); use a file written by "
                              "kestrel train") from None
    except Exception as exc:  # noqa: BLE001 - a truncated zip, garbage
        first = str(exc).splitlines()[0][:200] if str(exc) else ""
        if "weights_only" in first or "Weights only" in first:
            first = "refused by the safe loader"
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: "
                              f"{first}); it may be cut or not a Kestrel file: use another "
                              "one") from None
    if not isinstance(raw, dict) or "format" not in raw:
        raise CheckpointError(f"{path}: not a Kestrel checkpoint (no format tag)")
    if expected_format is not None and raw["format"] != expected_format:
        raise CheckpointError(f"{path}: a {raw['format']!r} file, expected {expected_format!r}")
    if int(raw.get("version", 0)) > FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {raw['version']} is newer than this "
                              f"Kestrel's ({FORMAT_VERSION})")
    return decode(raw)


class CheckpointManager:
    """The checkpoints of one run directory."""

    def __init__(self, run_dir: str | Path, keep: int = 3) -> None:
        self.dir = Path(run_dir) / "checkpoints"
        self.keep = int(keep)

    def path_for(self, episode: int) -> Path:
        return self.dir / f"ckpt-{int(episode):06d}.pt"

    def periodic(self) -> list[Path]:
        """Periodic checkpoints, oldest first."""
        if not self.dir.is_dir():
            return []
        found = [(int(m.group(1)), p) for p in self.dir.iterdir()
                 if (m := _CKPT_RE.match(p.name))]
        return [p for _, p in sorted(found)]

    def save(self, state: dict, episode: int) -> Path:
        """Write the checkpoint after ``episode`` and drop all but the newest ``keep``."""
        path = atomic_save({"format": CHECKPOINT_FORMAT, "version": FORMAT_VERSION, **state},
                           self.path_for(episode))
        for old in self.periodic()[:-self.keep]:
            old.unlink(missing_ok=True)
        return path

    def load_latest(self) -> tuple[Path, dict] | None:
        """The newest readable checkpoint (a corrupt newer one is skipped with a warning);
        None when there is none at all. CheckpointError when every one is unreadable."""
        paths = self.periodic()
        if not paths:
            return None
        errors = []
        for p in reversed(paths):
            try:
                return p, safe_load(p, CHECKPOINT_FORMAT)
            except CheckpointError as exc:
                log.warning("skipping checkpoint %s: %s", p.name, exc)
                errors.append(str(exc))
        raise CheckpointError("no readable checkpoint: " + "; ".join(errors))

    def save_policy(self, name: str, q_state: dict, spec: dict, **meta: Any) -> Path:
        """``best.pt`` / ``policy.pt``: the Q network's weights and spec only."""
        return atomic_save({"format": POLICY_FORMAT, "version": FORMAT_VERSION,
                            "q": q_state, "spec": spec, **meta}, self.dir / name)
