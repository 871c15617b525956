"""A run directory nothing can corrupt (issue 22, findings 1, 4 and 9).

1. a kill while ``--resume`` trims episodes.csv / eval.csv / choices.csv never leaves them
   empty or cut (the trimmed copy is renamed over the old file);
4. one process per run directory (a flock naming the holder's PID) for train, fly and
   endurance; fly and endurance check their inputs before touching ``--out`` and refuse an
   earlier run without ``--overwrite``;
9. stale temp files are removed on start; a checkpoint error never passes on PyTorch's advice
   to retry with ``weights_only=False``.
"""
from __future__ import annotations

import csv
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from agent.learn import atomic
from agent.learn.checkpoint import CheckpointError, safe_load
from agent.learn.config import TrainConfig, apply_overrides
from agent.learn.run_lock import RunLock, RunLocked
from agent.learn.trainer import GymEnvSource, RunStatus, Trainer

ROOT = Path(__file__).resolve().parents[2]


def cartpole_cfg(**over) -> TrainConfig:
    base = {"env_id": "CartPole-v1", "explore.kind": "epsilon", "episodes": 8,
            "d3qn.learning_starts_steps": 50, "d3qn.train_every_steps": 4,
            "d3qn.hidden": 32, "d3qn.mlp_hidden": 32, "d3qn.batch_size": 16,
            "d3qn.overlap": False, "replay.capacity": 1000, "explore.epsilon_decay_steps": 200,
            "eval_every_episodes": 4, "eval_episodes": 1, "checkpoint_every_episodes": 2}
    base.update(over)
    return apply_overrides(TrainConfig(), base)


def train(cfg, run, **kw):
    t = Trainer(cfg, run, GymEnvSource(cfg.env_id), progress=False, tensorboard=False, **kw)
    return t, t.run()


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class Killed(BaseException):
    """Stands for a SIGKILL: nothing after it runs."""


def test_a_kill_while_resume_trims_the_csvs_loses_no_row(tmp_path, monkeypatch):
    """Finding 1: the old trim opened episodes.csv with "w" and then wrote the kept rows; a
    kill between the two left a 0-byte (here: header-only) file."""
    run = tmp_path / "run"
    train(cartpole_cfg(), run)
    before = {n: rows(run / n) for n in ("episodes.csv", "eval.csv", "choices.csv")}
    assert len(before["episodes.csv"]) == 8
    real = csv.DictWriter.writerow
    calls = []

    def killed_mid_trim(self, row):
        calls.append(row)
        if len(calls) == 3:
            raise Killed
        return real(self, row)

    monkeypatch.setattr(csv.DictWriter, "writerow", killed_mid_trim)
    with pytest.raises(Killed):
        train(cartpole_cfg(episodes=10), run, resume=True)
    monkeypatch.undo()
    for name, old in before.items():
        assert rows(run / name) == old, name  # untouched: old rows, never empty or cut
    assert not list(run.glob(".*.tmp-*"))
    _, result = train(cartpole_cfg(episodes=10), run, resume=True)
    assert result.status is RunStatus.COMPLETED
    assert [int(r["episode"]) for r in rows(run / "episodes.csv")] == list(range(10))


def test_a_row_cut_by_a_kill_is_dropped_on_resume(tmp_path):
    run = tmp_path / "run"
    train(cartpole_cfg(), run)
    with open(run / "episodes.csv", "a") as f:
        f.write("8,999,3")  # a kill in the middle of a row
    _, result = train(cartpole_cfg(episodes=10), run, resume=True)
    assert result.status is RunStatus.COMPLETED
    got = rows(run / "episodes.csv")
    assert [int(r["episode"]) for r in got] == list(range(10))
    assert all(None not in r.values() for r in got)


def test_atomic_write_keeps_the_old_file_when_the_disk_is_full(tmp_path, monkeypatch):
    p = tmp_path / "summary.json"
    p.write_text("old")
    real_open = open

    class FullDisk:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            import errno
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.f, name)

    monkeypatch.setattr("builtins.open", lambda *a, **k: FullDisk(real_open(*a, **k)))
    with pytest.raises(OSError) as exc:
        atomic.write_text(p, "new")
    monkeypatch.undo()
    assert p.read_text() == "old"
    assert not list(tmp_path.glob(".*.tmp-*"))
    msg = atomic.describe_os_error(exc.value)
    assert "disk full" in msg and str(p) in msg and "MB free" in msg


def test_stale_temp_files_are_removed_on_start(tmp_path):
    """Finding 9: .ckpt-*.tmp-PID and .NAME.tmp-PID of dead processes go; a live one stays."""
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = [run / "checkpoints" / f".ckpt-000002.pt.tmp-{dead}", run / f".episodes.csv.tmp-{dead}"]
    for p in stale:
        p.write_bytes(b"half")
    live = run / f".summary.json.tmp-{os.getppid()}"
    live.write_bytes(b"someone else's")
    train(cartpole_cfg(episodes=2), run)
    assert not any(p.exists() for p in stale)
    assert live.exists()


class NotAllowed:
    """Not a tensor nor a plain container: weights_only refuses it."""


def test_a_checkpoint_error_never_advises_weights_only_false(tmp_path):
    p = tmp_path / "ckpt-000002.pt"
    torch.save({"format": "kestrel-checkpoint", "obj": NotAllowed()}, p)
    with pytest.raises(CheckpointError) as exc:
        safe_load(p)
    assert "weights_only" not in str(exc.value)
    assert "could run code" in str(exc.value)
    (tmp_path / "cut.pt").write_bytes(p.read_bytes()[:100])
    with pytest.raises(CheckpointError) as exc:
        safe_load(tmp_path / "cut.pt")
    assert "weights_only" not in str(exc.value)


# ------------------------------------------------------------------ the lock (finding 4)
def _cli(*args, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "mission.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_a_second_process_is_refused_naming_the_holder(tmp_path):
    run = tmp_path / "run"
    with RunLock(run, "kestrel train"):
        r = _cli("train", "--env-id", "CartPole-v1", "--explore", "epsilon", "--total-steps",
                 "600", "--run-dir", str(run), "--quiet")
        assert r.returncode == 2, r.stdout + r.stderr
        out = " ".join(r.stderr.split())
        assert f"PID {os.getpid()} kestrel train" in out and "Traceback" not in r.stderr
        assert not (run / "episodes.csv").exists()
        with pytest.raises(RunLocked, match=str(os.getpid())):
            RunLock(run).acquire()
    with RunLock(run):  # released: free again (and a kill -9 releases it too: the kernel's)
        pass


def _fly(*argv):
    from mission import fly
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    try:
        return fly.main(["--quiet", *argv])
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)


def test_fly_checks_the_policy_before_touching_out(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "episodes.csv").write_text("episode,steps\n0,12\n")
    assert _fly("--policy", str(tmp_path / "typo.pt"), "--out", str(out), "--overwrite") == 2
    assert (out / "episodes.csv").read_text() == "episode,steps\n0,12\n"


def test_fly_and_endurance_refuse_an_earlier_run_without_overwrite(tmp_path, capsys):
    from mission import endurance
    out = tmp_path / "o"
    out.mkdir()
    (out / "episodes.csv").write_text("episode,steps\n0,12\n")
    assert _fly("--policy", "random", "--no-detector", "--out", str(out)) == 2
    said = " ".join(capsys.readouterr().err.split())
    assert "holds an earlier run (1 episodes)" in said and "--overwrite" in said
    assert endurance.main(["--quiet", "--policy", "random", "--no-detector", "--minutes", "1",
                           "--out", str(out)]) == 2
    said = " ".join(capsys.readouterr().err.split())
    assert "holds an earlier run" in said
    assert (out / "episodes.csv").read_text() == "episode,steps\n0,12\n"
    with RunLock(out, "kestrel fly"):
        assert _fly("--policy", "random", "--no-detector", "--out", str(out),
                    "--overwrite") == 2
        assert f"PID {os.getpid()}" in " ".join(capsys.readouterr().err.split())


def test_compare_locks_its_output_folder(tmp_path, capsys):
    from mission import compare
    out = tmp_path / "cmp"
    with RunLock(out, "kestrel compare"):
        assert compare.main(["--mission", "quickstart", "--out", str(out), "--report-only",
                             "--quiet"]) == 2
        said = " ".join(capsys.readouterr().err.split())
        assert f"PID {os.getpid()} kestrel compare" in said
    assert [p.name for p in out.iterdir()] == [".lock"]
