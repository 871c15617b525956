"""kestrel report: blocks, the table over seeds, the plots, bad input."""
from __future__ import annotations

import argparse
import csv

from agent.learn.config import TrainConfig, apply_overrides, to_toml
from mission.report import blocks, run


def _run_dir(tmp, name, explore, seed, rewards, steps):
    d = tmp / name
    d.mkdir()
    cfg = apply_overrides(TrainConfig(), {"explore.kind": explore, "seed": seed})
    (d / "config.toml").write_text(to_toml(cfg))
    with open(d / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["episode", "steps", "reward"])
        w.writeheader()
        for i, (r, s) in enumerate(zip(rewards, steps)):
            w.writerow({"episode": i, "steps": s, "reward": r})
    return d


def test_blocks():
    assert blocks([1, 2, 3, 4, 5], 2) == [1.5, 3.5]
    assert blocks([1, 2], 5) == [1.5]


def test_report_table_and_plots(tmp_path):
    dirs = [_run_dir(tmp_path, "g0", "guidance", 0, [0] * 20 + [10] * 20, [50] * 20 + [200] * 20),
            _run_dir(tmp_path, "g1", "guidance", 1, [2] * 20 + [6] * 20, [60] * 20 + [40] * 20),
            _run_dir(tmp_path, "e0", "epsilon", 0, [1] * 40, [100] * 40)]
    out = tmp_path / "rep"
    args = argparse.Namespace(runs=[str(d) for d in dirs], out=str(out), block=20, window=20)
    assert run(args) == 0
    md = (out / "summary.md").read_text()
    # guidance: first 20 = (0 + 2)/2, last 20 = (10 + 6)/2 = 8; ε-greedy last 20 = 1 → ratio 8
    row = next(line for line in md.splitlines() if "| guidance |" in line)
    assert "| 1.00 ± 1.41 | 8.00 ± 2.83 |" in row and "| 8.00 |" in row and "| 1/2 |" in row
    assert (out / "reward.png").stat().st_size > 1000 and (out / "steps.png").exists()


def test_report_bad_dir(tmp_path):
    args = argparse.Namespace(runs=[str(tmp_path / "none")], out=str(tmp_path / "o"), block=100,
                              window=20)
    assert run(args) == 2
