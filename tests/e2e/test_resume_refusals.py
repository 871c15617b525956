"""``--resume`` goes on exactly or refuses (issue 22, findings 2, 3, 5 and 6).

2. rows but no periodic checkpoint → exit 2 naming what is missing (it used to start over,
   overwriting best.pt); ``kestrel compare`` never deletes a trial that holds rows;
3. the checkpoint's config is the run's: a config.toml or flag that differs is refused,
   naming the fields, unless ``--allow-config-change`` (recorded); ``--resume --seed 2`` on a
   seed-0 run is refused;
5. resuming a finished run is a no-op (no evaluation or test rows appended);
6. the evaluation due when a run was stopped (Ctrl-C) runs on resume.
"""
from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest

from agent.learn.trainer import GymEnvSource, ResumeError, RunStatus, Trainer
from tests.e2e.test_run_dir_safety import cartpole_cfg, rows, train

FLAGS = ["--env-id", "CartPole-v1", "--explore", "epsilon", "--episodes", "8", "--quiet",
         "--set", "d3qn.learning_starts_steps=50", "--set", "d3qn.hidden=32",
         "--set", "d3qn.mlp_hidden=32", "--set", "d3qn.batch_size=16",
         "--set", "d3qn.overlap=false", "--set", "replay.capacity=1000",
         "--set", "eval_every_episodes=4", "--set", "eval_episodes=1",
         "--set", "checkpoint_every_episodes=2", "--set", "test_episodes=2"]


def cli(*argv, capsys) -> tuple[int, str]:
    """``kestrel train`` in this process: (exit code, stdout as one line)."""
    from mission import cli as kestrel
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    try:
        code = kestrel.main(["train", *argv])
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
    out = capsys.readouterr()
    return code, " ".join((out.out + out.err).split())  # errors: stderr


@pytest.fixture
def finished(tmp_path, capsys) -> Path:
    run = tmp_path / "run"
    code, out = cli(*FLAGS, "--run-dir", str(run), capsys=capsys)
    assert code == 0, out
    return run


def _snapshot(run: Path) -> dict:
    return {n: (run / n).read_bytes() for n in ("episodes.csv", "eval.csv", "choices.csv")}


def test_rows_without_a_checkpoint_are_refused(finished, capsys):
    run = finished
    best = (run / "checkpoints" / "best.pt").read_bytes()
    before = _snapshot(run)
    for p in (run / "checkpoints").glob("ckpt-*.pt"):
        p.unlink()  # only best.pt and policy.pt left
    code, out = cli("--run-dir", str(run), "--resume", "--quiet", capsys=capsys)
    assert code == 2
    assert "holds 8 episodes but no periodic checkpoint" in out and "another --run-dir" in out
    assert _snapshot(run) == before
    assert (run / "checkpoints" / "best.pt").read_bytes() == best
    shutil.rmtree(run / "checkpoints")
    with pytest.raises(ResumeError, match="holds 8 episodes"):
        train(cartpole_cfg(), run, resume=True)
    assert _snapshot(run) == before


def test_compare_never_deletes_a_trial_that_holds_rows(finished, tmp_path):
    from mission.compare import plan
    from mission.mission_file import load_mission
    mission = load_mission("quickstart")
    out = tmp_path / "cmp"
    arm, seed = mission.explorations[0], mission.seeds[0]
    trial = out / "trials" / f"{arm}-s{seed}"
    trial.parent.mkdir(parents=True)
    shutil.copytree(finished, trial)
    shutil.rmtree(trial / "checkpoints")
    (trial / "summary.json").unlink()
    jobs = plan(mission, out, None)
    assert trial.is_dir() and len(rows(trial / "episodes.csv")) == 8
    job = next(j for j in jobs if j.out == trial)
    assert "--resume" in job.args  # which refuses (exit 2) instead of starting over


def test_a_config_that_differs_from_the_checkpoint_is_refused(finished, capsys):
    run = finished
    (run / "summary.json").unlink()  # not finished: a resume would go on
    text = (run / "config.toml").read_text()
    cut = text[:text.index("[d3qn]")]  # a config.toml cut before [d3qn]: defaults after it
    (run / "config.toml").write_text(cut)
    before = _snapshot(run)
    code, out = cli("--run-dir", str(run), "--resume", "--quiet", capsys=capsys)
    assert code == 2
    assert "differ from the checkpoint's config in" in out
    assert "d3qn.batch_size (16 -> 32)" in out and "--allow-config-change" in out
    assert _snapshot(run) == before
    (run / "config.toml").write_text(text)
    code, out = cli("--run-dir", str(run), "--resume", "--seed", "2", "--quiet", capsys=capsys)
    assert code == 2 and "seed (0 -> 2)" in out
    (run / "config.toml").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff")
    code, out = cli("--run-dir", str(run), "--resume", "--quiet", capsys=capsys)
    assert code == 2 and "not a text file" in out and "Traceback" not in out


def test_an_asked_config_change_is_recorded(finished, capsys):
    run = finished
    code, out = cli("--run-dir", str(run), "--resume", "--episodes", "10",
                    "--allow-config-change", "--quiet", capsys=capsys)
    assert code == 0, out
    assert len(rows(run / "episodes.csv")) == 10
    log = (run / "config-changes.log").read_text()
    assert "episodes 8 -> 10" in log
    s = json.loads((run / "summary.json").read_text())
    assert any("episodes 8 -> 10" in c for c in s["config_changes"])
    assert "episodes = 10" in (run / "config.toml").read_text()


def test_resuming_a_finished_run_is_a_no_op(finished, capsys):
    run = finished
    before = _snapshot(run)
    for _ in range(2):
        code, out = cli("--run-dir", str(run), "--resume", "--quiet", capsys=capsys)
        assert code == 0 and "already complete" in out and "nothing to do" in out
    assert _snapshot(run) == before
    # the trainer itself, without summary.json: no duplicate test rows either
    for _ in range(2):
        _, result = train(cartpole_cfg(**{"test_episodes": 2}), run, resume=True)
        assert result.status is RunStatus.COMPLETED and result.test_return is not None
    ev = rows(run / "eval.csv")
    assert sum(r["split"] == "test" for r in ev) == 2
    assert rows(run / "episodes.csv") == [r for r in rows(run / "episodes.csv")][:8]


def test_the_evaluation_due_at_a_stop_runs_on_resume(tmp_path):
    """Ctrl-C ends the current episode (a row with status ``interrupted``) and checkpoints;
    the evaluation due at that episode's end used to be skipped for good."""
    cfg = cartpole_cfg(**{"episodes": None, "total_steps": 700, "eval_every_steps": 200,
                          "eval_every_episodes": 0})
    run = tmp_path / "run"
    holder = {}
    t = Trainer(cfg, run, GymEnvSource(cfg.env_id), progress=False, tensorboard=False,
                should_stop=lambda: holder["t"].global_step >= 200)  # mid-episode at 200
    holder["t"] = t
    result = t.run()
    assert result.status is RunStatus.STOPPED
    assert rows(run / "episodes.csv")[-1]["status"] == "interrupted"
    step = result.global_step
    assert step >= 200
    assert not [r for r in rows(run / "eval.csv") if int(r["global_step"]) == step]
    _, result = train(cfg, run, resume=True)
    assert result.status is RunStatus.COMPLETED
    val = [r for r in rows(run / "eval.csv") if r["split"] == "val"]
    steps = sorted({int(r["global_step"]) for r in val})
    assert steps[0] == step  # the evaluation that was due, with the weights of that moment
    assert steps[-1] == 700  # the final one, at the budget
    periodic = steps[:-1]
    assert len(periodic) == len({s // 200 for s in periodic})  # one per multiple, none twice
