"""Checkpoints: atomic, weights-only, corrupt ones skipped, every field round-trips."""
from __future__ import annotations

import logging
import pickle

import numpy as np
import pytest
import torch

from agent.learn.checkpoint import (CheckpointError, CheckpointManager, atomic_save, decode,
                                    encode, safe_load)


def _state(k: int) -> dict:
    rng = np.random.Generator(np.random.PCG64(k))
    return {"arrays": {"u8": np.arange(12, dtype=np.uint8).reshape(3, 4) + k,
                       "f16": np.linspace(0, 1, 5).astype(np.float16),
                       "b": np.array([True, False])},
            "rng": rng.bit_generator.state, "net": {"w": torch.full((2, 2), float(k))},
            "counters": {"episode": k, "best": None, "name": "x"}, "tuple": (1, 2.5)}


def test_encode_decode_round_trip():
    s = _state(3)
    d = decode(encode(s))
    assert d["arrays"]["u8"].dtype == np.uint8 and np.array_equal(d["arrays"]["u8"], s["arrays"]["u8"])
    assert d["arrays"]["f16"].dtype == np.float16
    assert d["rng"] == s["rng"]  # 128-bit ints of PCG64 survive
    assert d["tuple"] == [1, 2.5]


def test_manager_keeps_the_last_n_and_loads_the_newest(tmp_path):
    m = CheckpointManager(tmp_path, keep=2)
    for ep in (5, 10, 15):
        m.save(_state(ep), ep)
    assert [p.name for p in m.periodic()] == ["ckpt-000010.pt", "ckpt-000015.pt"]
    path, st = m.load_latest()
    assert path.name == "ckpt-000015.pt" and st["counters"]["episode"] == 15
    assert torch.equal(st["net"]["w"], torch.full((2, 2), 15.0))
    assert not list(tmp_path.glob("checkpoints/.*tmp*"))


def test_truncated_latest_falls_back_with_a_warning(tmp_path, caplog):
    m = CheckpointManager(tmp_path, keep=3)
    m.save(_state(1), 1)
    p2 = m.save(_state(2), 2)
    p2.write_bytes(p2.read_bytes()[: len(p2.read_bytes()) // 2])
    with caplog.at_level(logging.WARNING):
        path, st = m.load_latest()
    assert path.name == "ckpt-000001.pt" and st["counters"]["episode"] == 1
    assert "skipping checkpoint ckpt-000002.pt" in caplog.text
    # all corrupt → a clear error, nothing deleted
    m.path_for(1).write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="no readable checkpoint"):
        m.load_latest()
    assert m.path_for(1).exists() and p2.exists()


def test_a_pickle_with_code_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("owned",))
    p = tmp_path / "evil.pt"
    torch.save({"format": "kestrel-checkpoint", "x": Evil()}, p, pickle_module=pickle)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        safe_load(p)


def test_wrong_format_and_missing(tmp_path):
    atomic_save({"format": "kestrel-policy", "version": 1}, tmp_path / "p.pt")
    with pytest.raises(CheckpointError, match="expected 'kestrel-checkpoint'"):
        safe_load(tmp_path / "p.pt", "kestrel-checkpoint")
    with pytest.raises(CheckpointError, match="no such file"):
        safe_load(tmp_path / "none.pt")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="no format tag"):
        safe_load(tmp_path / "list.pt")
