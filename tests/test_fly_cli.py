"""``kestrel fly`` end to end: its own bridge, episodes.csv, summary.json, clear errors."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _fly(*args: str, timeout: float = 60.0):
    return subprocess.run([sys.executable, "-m", "mission.fly", "--quiet", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_fly_one_episode_writes_results(tmp_path):
    out = tmp_path / "run"
    p = _fly("--episodes", "1", "--max-steps", "15", "--policy", "random", "--no-detector",
             "--out", str(out), "--video", str(tmp_path / "v.gif"))
    assert p.returncode == 0, p.stdout + p.stderr
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert len(rows) == 1
    assert set(rows[0]) >= {"episode", "steps", "reward", "status", "sim_s", "wall_s"}
    assert 1 <= int(rows[0]["steps"]) <= 15
    s = json.loads((out / "summary.json").read_text())
    assert s["episodes"] == 1 and s["policy"] == "random"
    assert (tmp_path / "v.gif").stat().st_size > 0


def test_fly_bad_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"not a checkpoint")
    p = _fly("--policy", str(bad), "--out", str(tmp_path / "o"))
    assert p.returncode == 2
    assert "checkpoint policies arrive with the trainer" in p.stdout
    assert "Traceback" not in p.stdout + p.stderr
