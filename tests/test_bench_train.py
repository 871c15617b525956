"""Smoke test of bench/train.py: a tiny CartPole budget (no bridge), ours and SB3's DQN."""
from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

BENCH = Path(__file__).resolve().parents[1] / "bench" / "train.py"


def _load_bench():
    spec = importlib.util.spec_from_file_location("bench_train", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.timeout(120)
def test_cartpole_rows(capsys):
    bench = _load_bench()
    rc = bench.main(["--env", "cartpole", "--steps", "120", "--learning-starts", "40",
                     "--in-process", "--skip-rss", "--markdown"])
    out = capsys.readouterr().out
    assert rc == 0
    rows = {m.group(1): m.group(2) for m in
            re.finditer(r"^\| (cartpole/[^|]+?) \| ([^|]*) \|", out, re.MULTILINE)}
    assert set(rows) == {"cartpole/epsilon", "cartpole/SB3 DQN"}, out
    for name, sps in rows.items():
        assert float(sps) > 0, (name, out)
    # the ratio column of our row is filled, as are the update stages of both
    ours = next(line for line in out.splitlines() if line.startswith("| cartpole/epsilon |"))
    cells = [c.strip() for c in ours.strip("|").split("|")]
    assert float(cells[3]) > 0  # × SB3
    assert "Kestrel" not in out and "kestrel/" not in out
