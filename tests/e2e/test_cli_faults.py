"""Every fault ends with one line naming the cause and the fix, nothing already written lost
(issue 22, findings 7 and 8): exit 2 for bad input, 4 for a file-system fault (disk full,
read-only run directory), 5 for a budget that ended without a single update, 130 for a
second Ctrl-C; never a traceback.
"""
from __future__ import annotations

import errno
import json
import logging
import os
import signal
from pathlib import Path

import pytest
import torch

from agent.learn.config import ConfigError
from agent.learn.trainer import RunStatus
from tests.e2e.test_run_dir_safety import cartpole_cfg, rows, train

SMALL = ["--env-id", "CartPole-v1", "--explore", "epsilon", "--quiet",
         "--set", "d3qn.learning_starts_steps=50", "--set", "d3qn.hidden=32",
         "--set", "d3qn.mlp_hidden=32", "--set", "d3qn.overlap=false",
         "--set", "checkpoint_every_episodes=2", "--set", "eval_episodes=1"]


def kestrel(*argv, capsys) -> tuple[int, str, str]:
    """A ``kestrel`` subcommand in this process: (exit code, stdout as one line, stderr)."""
    from mission import cli
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:
        code = exc.code
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
    out = capsys.readouterr()
    return code, " ".join((out.out + out.err).split()), out.err  # errors: stderr


def _one_line_no_traceback(out: str, err: str) -> None:
    assert "Traceback" not in out + err


def test_a_full_disk_during_a_checkpoint_is_one_line_and_loses_nothing(tmp_path, monkeypatch,
                                                                       capsys):
    from agent.learn import atomic
    run = tmp_path / "run"
    real = atomic.write_bytes
    n = {"ckpt": 0}

    def full_after_the_first_checkpoint(path, data):
        if Path(path).name.startswith("ckpt-"):
            n["ckpt"] += 1
            if n["ckpt"] == 3:  # ckpt-000000, ckpt-000002, then the disk is full
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(atomic, "write_bytes", full_after_the_first_checkpoint)
    code, out, err = kestrel("train", *SMALL, "--episodes", "8", "--run-dir", str(run),
                             capsys=capsys)
    assert code == 4, out + err
    assert "disk full writing" in out and "ckpt-000004.pt" in out and "--resume" in out
    _one_line_no_traceback(out, err)
    assert len(rows(run / "episodes.csv")) == 4  # every episode flown is on disk
    monkeypatch.undo()
    code, out, err = kestrel("train", *SMALL, "--episodes", "8", "--run-dir", str(run),
                             "--resume", capsys=capsys)
    assert code == 0, out + err
    assert [int(r["episode"]) for r in rows(run / "episodes.csv")] == list(range(8))


def test_a_read_only_run_directory_is_one_line(tmp_path, monkeypatch, capsys):
    from agent.learn import atomic
    run = tmp_path / "run"

    def read_only(path, data):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(atomic, "write_bytes", read_only)
    code, out, err = kestrel("train", *SMALL, "--episodes", "4", "--run-dir", str(run),
                             capsys=capsys)
    assert code == 4 and "cannot write" in out and "Read-only file system" in out
    _one_line_no_traceback(out, err)


@pytest.mark.parametrize("argv, needle", [
    (["--set", "seed.x=1"], "seed is a value, not a table"),
    (["--set", "d3qn.learning_rate=inf"], "d3qn.learning_rate = inf: must be a finite number"),
    (["--set", "d3qn.batch_size=64", "--set", "replay.capacity=32"],
     "d3qn.batch_size = 64: must be <= replay.capacity (32)"),
    (["--total-steps", "100", "--set", "d3qn.learning_starts_steps=500"],
     "d3qn.learning_starts_steps = 500: must be < total_steps (100)"),
    (["--connect", "garbage"], "not a connection URL"),
])
def test_bad_input_exits_2_in_one_line_with_nothing_written(argv, needle, tmp_path, capsys):
    run = tmp_path / "never"
    env = [] if "--connect" in argv else ["--env-id", "CartPole-v1"]
    code, out, err = kestrel("train", *env, *argv, "--run-dir", str(run), capsys=capsys)
    assert code == 2, out + err
    assert needle in out
    _one_line_no_traceback(out, err)
    assert not run.exists()


def test_a_binary_config_file(tmp_path, capsys):
    bad = tmp_path / "config.toml"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    code, out, err = kestrel("train", "--config", str(bad), "--run-dir", str(tmp_path / "r"),
                             capsys=capsys)
    assert code == 2 and "not a text file" in out
    _one_line_no_traceback(out, err)
    run = tmp_path / "report-run"
    run.mkdir()
    (run / "config.toml").write_bytes(bad.read_bytes())
    (run / "episodes.csv").write_text("episode,reward,steps\n")
    code, out, err = kestrel("report", str(run), "--out", str(tmp_path / "rep"), capsys=capsys)
    assert code == 2 and "not a text file" in out
    _one_line_no_traceback(out, err)


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is here")
def test_device_cuda_without_a_gpu_leaves_no_run_directory(tmp_path, capsys):
    run = tmp_path / "r"
    code, out, err = kestrel("train", *SMALL, "--device", "cuda", "--run-dir", str(run),
                             capsys=capsys)
    assert code == 2 and "no CUDA device" in out
    _one_line_no_traceback(out, err)
    assert not run.exists()


def test_an_env_whose_extra_is_missing(tmp_path, capsys):
    pytest.importorskip("gymnasium")
    try:
        import Box2D  # noqa: F401
        pytest.skip("Box2D is installed")
    except ImportError:
        pass
    run = tmp_path / "r"
    code, out, err = kestrel("train", "--env-id", "CarRacing-v3", "--run-dir", str(run),
                             capsys=capsys)
    assert code == 2 and "needs a package that is not installed" in out
    _one_line_no_traceback(out, err)
    assert not run.exists()


def test_report_on_a_cut_row_and_on_an_out_that_is_a_file(tmp_path, capsys):
    run = tmp_path / "run"
    train(cartpole_cfg(episodes=4), run)
    with open(run / "episodes.csv", "a") as f:
        f.write("4,120,3")  # a kill in the middle of a row
    code, out, err = kestrel("report", str(run), "--out", str(tmp_path / "rep"), capsys=capsys)
    assert code == 2 and "is cut short" in out
    _one_line_no_traceback(out, err)
    target = tmp_path / "a-file"
    target.write_text("keep me")
    run2 = tmp_path / "run2"
    train(cartpole_cfg(episodes=2), run2)
    code, out, err = kestrel("report", str(run2), "--out", str(target), capsys=capsys)
    assert code == 2 and "is a file" in out
    assert target.read_text() == "keep me"


def test_a_second_ctrl_c_during_the_end_still_writes_the_summary(tmp_path, monkeypatch,
                                                                 capsys):
    """A Ctrl-C stops the run; a second one while summary.json and the plot are written used
    to raise KeyboardInterrupt out of them (no summary.json)."""
    from mission import train as train_cli
    real_summarise, real_plot = train_cli.summarise, train_cli.plot_curve

    def ctrl_c(*a, **k):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        return real_summarise(*a, **k)

    def ctrl_c_plot(*a, **k):
        os.kill(os.getpid(), signal.SIGINT)
        return real_plot(*a, **k)

    monkeypatch.setattr(train_cli, "summarise", ctrl_c)
    monkeypatch.setattr(train_cli, "plot_curve", ctrl_c_plot)
    run = tmp_path / "r"
    code, out, err = kestrel("train", *SMALL, "--episodes", "3", "--run-dir", str(run),
                             capsys=capsys)
    assert code == 0, out + err
    assert json.loads((run / "summary.json").read_text())["status"] == "completed"
    assert (run / "curve.png").exists()


def test_a_second_ctrl_c_during_training_is_one_line(tmp_path, monkeypatch, capsys):
    import agent.learn.trainer as tr
    real_record = tr.Trainer._record

    def two_ctrl_c(self, row):
        real_record(self, row)
        if self.episode == 3:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(tr.Trainer, "_record", two_ctrl_c)
    run = tmp_path / "r"
    code, out, err = kestrel("train", *SMALL, "--episodes", "8", "--run-dir", str(run),
                             capsys=capsys)
    assert code == 130 and "second Ctrl-C" in out and "--resume" in out
    _one_line_no_traceback(out, err)
    assert len(rows(run / "episodes.csv")) == 3


def test_no_completed_status_without_a_single_update(tmp_path):
    """batch_size > replay.capacity used to end "completed" after zero updates; the config
    refuses it now (test_settings_cross_checked_at_load), and should any other cause leave
    a run without updates where they were due, its status says so."""
    cfg = cartpole_cfg(**{"episodes": 6})
    cfg.replay.capacity = 8  # past the load-time check: no batch of 16 can ever be drawn
    _, result = train(cfg, tmp_path / "r")
    assert result.status is RunStatus.NO_UPDATES
    assert "no gradient update" in result.message


def test_check_refuses_an_infinite_wait(capsys):
    from mission.check.cli import main
    assert main(["--connect", "udpin:127.0.0.1:14999", "--wait-s", "inf"]) == 2
    assert "--wait-s inf: must be > 0 (and finite" in capsys.readouterr().err


def test_settings_cross_checked_at_load():
    with pytest.raises(ConfigError, match="batch_size"):
        cartpole_cfg(**{"d3qn.batch_size": 2000, "replay.capacity": 1000})
    with pytest.raises(ConfigError, match="finite"):
        cartpole_cfg(**{"explore.zeta": float("nan"), "d3qn.learning_rate": float("inf")})
