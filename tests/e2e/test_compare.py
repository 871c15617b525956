"""`kestrel compare`: trials and baselines as processes, resumable, the paper's figures and
table, the local (--jobs) and Ray backends. CartPole trials keep most of these fast; one test
flies the Kestrel env through real lockstep bridges."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.compare import core_slots, trial_state

ROOT = Path(__file__).resolve().parents[2]
KESTREL = [sys.executable, "-m", "mission.cli"]

CARTPOLE = """
[mission]
name = "cp"
explorations = {explorations}
seeds = {seeds}
jobs = {jobs}
block_episodes = 2

[train]
env_id = "CartPole-v1"
episodes = {episodes}
eval_every_episodes = 3
eval_episodes = 1
checkpoint_every_episodes = 1
[train.d3qn]
learning_starts_steps = 50
hidden = 32
mlp_hidden = 32
[train.replay]
capacity = 2000
"""


def _mission(tmp_path, **kw) -> Path:
    kw = {"explorations": '["epsilon", "guidance"]', "seeds": 1, "jobs": 2, "episodes": 4} | kw
    f = tmp_path / "cp.toml"
    f.write_text(CARTPOLE.format(**kw))
    return f


def _compare(*args, timeout=240, **kw):
    return subprocess.run([*KESTREL, "compare", *args, "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, **kw)


def _episodes(run: Path) -> list[int]:
    with open(run / "episodes.csv", newline="") as f:
        return [int(r["episode"]) for r in csv.DictReader(f)]


def test_core_slots_split_the_cores():
    assert core_slots(1, [0, 1]) == [[0, 1]]
    assert core_slots(2, [0, 1]) == [[0], [1]]
    assert core_slots(2, [0, 1, 2, 3, 4]) == [[0, 1, 2], [3, 4]]
    assert core_slots(3, [0, 1]) == [[0], [1], [0]]


def test_trial_state(tmp_path):
    d = tmp_path / "t"
    assert trial_state(d) == "fresh"
    (d / "checkpoints").mkdir(parents=True)
    (d / "checkpoints" / "ckpt-000002.pt").write_bytes(b"x")
    assert trial_state(d) == "resume"
    (d / "summary.json").write_text(json.dumps({"status": "stopped"}))
    assert trial_state(d) == "resume"
    (d / "summary.json").write_text(json.dumps({"status": "completed"}))
    assert trial_state(d) == "done"


def test_table_blocks_ratios_and_the_papers_100_episode_block(tmp_path):
    """Hand-made run directories: the last-block and the last-100 means over seeds and their
    ratios to ε-greedy, as the table and summary.json give them."""
    from agent.learn.config import TrainConfig, apply_overrides, to_toml
    from mission.compare import comparison_table
    from mission.mission_file import parse_mission
    mission = parse_mission({"mission": {"name": "t", "explorations": ["epsilon", "guidance"],
                                         "seeds": 2, "block_episodes": 10, "baselines": []}},
                            tmp_path / "t.toml")
    # 120 episodes each: reward = episode index + a per-seed offset, guidance twice ε-greedy
    for explore, scale in (("epsilon", 1.0), ("guidance", 2.0)):
        for seed in (0, 1):
            d = tmp_path / "trials" / f"{explore}-s{seed}"
            d.mkdir(parents=True)
            cfg = apply_overrides(TrainConfig(), {"explore.kind": explore, "seed": seed})
            (d / "config.toml").write_text(to_toml(cfg))
            with open(d / "episodes.csv", "w") as f:
                f.write("episode,steps,reward\n")
                f.writelines(f"{i},{10 + seed},{scale * (i + 4 * seed)}\n" for i in range(120))
    _, numbers = comparison_table(mission, tmp_path, reps=200)
    eps, gui = numbers["arms"]["epsilon"], numbers["arms"]["guidance"]
    # last 10 of 0..119: mean 114.5 (+4 for seed 1); last 100: mean 69.5 (+4)
    assert eps["last_block_reward"]["scores"] == [114.5, 118.5]
    assert eps["first_block_reward"] == [4.5, 8.5]
    assert eps["paper_block_reward"]["scores"] == [69.5, 73.5]
    assert gui["paper_block_reward"]["scores"] == [139.0, 147.0]
    assert eps["last_block_steps"] == [10.0, 11.0]
    assert gui["ratio_to_epsilon"] == pytest.approx(2.0)
    assert gui["paper_block_ratio_to_epsilon"] == pytest.approx(2.0)
    assert eps["paper_block_ratio_to_epsilon"] == 1.0
    # no eval.csv in these directories: no test return, said so rather than invented
    assert eps["test_return"]["n"] == 0 and eps["test_return"]["iqm"] is None


def test_two_jobs_then_nothing_rerun(tmp_path, capsys):
    from mission import cli
    out = tmp_path / "out"
    p = _compare("--mission", str(_mission(tmp_path)), "--out", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    for e in ("epsilon", "guidance"):
        run = out / "trials" / f"{e}-s0"
        assert _episodes(run) == [0, 1, 2, 3]
        assert json.loads((run / "summary.json").read_text())["status"] == "completed"
    for f in ("reward.png", "steps.png", "reward_steps.png", "eval_steps.png", "summary.md",
              "summary.json", "mission.toml"):
        assert (out / f).stat().st_size > 0, f
    md = (out / "summary.md").read_text()
    assert "| epsilon | 0 | 4 |" in md and "| guidance | 0 | 4 |" in md
    numbers = json.loads((out / "summary.json").read_text())
    assert numbers["arms"]["epsilon"]["ratio_to_epsilon"] == 1.0
    assert numbers["provenance"]["libraries"]["kestrel"]
    before = (out / "trials" / "epsilon-s0" / "episodes.csv").stat().st_mtime_ns
    # the rerun in this process: it has nothing to start (the CLI process: the run above)
    code = cli.main(["compare", "--mission", str(_mission(tmp_path)), "--out", str(out),
                     "--quiet"])
    text = capsys.readouterr().out
    assert code == 0 and "0 trial(s)" in text, text
    assert (out / "trials" / "epsilon-s0" / "episodes.csv").stat().st_mtime_ns == before


@pytest.mark.slow  # ~60 s; trial resume itself is tested in test_train.py
def test_sigint_stops_cleanly_and_the_rerun_resumes(tmp_path):
    out = tmp_path / "out"
    mission = _mission(tmp_path, explorations='["epsilon"]', jobs=1, episodes=400)
    proc = subprocess.Popen([*KESTREL, "compare", "--mission", str(mission), "--out", str(out),
                             "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    run = out / "trials" / "epsilon-s0"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if list((run / "checkpoints").glob("ckpt-*.pt")) and len(_episodes(run)) >= 3:
            break
        time.sleep(0.2)
    else:
        proc.kill()
        pytest.fail("the trial wrote no checkpoint")
    proc.send_signal(signal.SIGINT)
    text, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, text
    assert json.loads((run / "summary.json").read_text())["status"] == "stopped"
    stopped_at = len(_episodes(run))
    assert 3 <= stopped_at < 400
    # no trial process left behind
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(run) not in ps
    # the rerun resumes it (a shorter budget: the run's own config keeps 400 episodes, so
    # stop it again and check the episode numbers go on without a gap or a repeat)
    proc = subprocess.Popen([*KESTREL, "compare", "--mission", str(mission), "--out", str(out),
                             "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(_episodes(run)) < stopped_at + 3:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    text, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, text
    eps = _episodes(run)
    assert eps == list(range(len(eps))) and len(eps) >= stopped_at + 3


@pytest.mark.timeout(600)
def test_kestrel_env_trials_and_baselines(tmp_path):
    """Four processes with a bridge each (2 trials, 2 baselines): ~1-2 min on an idle 2-core
    machine, over 240 s under load 8 (2026-12-25), so its wall limit is a hang guard only."""
    f = tmp_path / "k.toml"
    f.write_text("""
[mission]
name = "k"
explorations = ["epsilon", "epsilon_per"]
seeds = 1
block_episodes = 1
baselines = ["reactive", "random"]
baseline_episodes = 1
[train]
episodes = 2
eval_every_episodes = 0
test_episodes = 1
[train.d3qn]
learning_starts_steps = 5
[train.env]
max_steps = 12
[train.kestrel]
world = "simple"
detector = false
""")
    out = tmp_path / "out"
    p = _compare("--mission", str(f), "--out", str(out), timeout=540)
    assert p.returncode == 0, p.stdout + p.stderr + "".join(
        x.read_text() for x in out.rglob("*.log"))
    from agent.learn.world_seeds import test_world_seed, train_world_seed
    # the fair protocol: both arms of seed 0 fly the same training worlds, are tested on the
    # same held-out world, and the baselines fly exactly that world (layout included)
    tested = {}
    for arm in ("epsilon", "epsilon_per"):
        run = out / "trials" / f"{arm}-s0"
        assert _episodes(run) == [0, 1]
        with open(run / "episodes.csv", newline="") as fh:
            assert [int(r["world_seed"]) for r in csv.DictReader(fh)] == \
                [train_world_seed(0, 0), train_world_seed(0, 1)]
        with open(run / "eval.csv", newline="") as fh:
            tested[arm] = [(r["split"], int(r["world_seed"])) for r in csv.DictReader(fh)]
        summary = json.loads((run / "summary.json").read_text())
        assert summary["arm"] == arm and summary["test_return"] is not None
    assert tested["epsilon"] == tested["epsilon_per"] == [("test", test_world_seed(0))]
    for policy in ("reactive", "random"):
        with open(out / "baselines" / f"{policy}-s0" / "episodes.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert [int(r["world_seed"]) for r in rows] == [test_world_seed(0)]
        assert [int(r["layout_seed"]) for r in rows] == [test_world_seed(0)]
        assert int(rows[0]["steps"]) <= 12
    md = (out / "summary.md").read_text()
    assert "baseline: reactive" in md and "baseline: random" in md


def test_ray_backend_two_trials(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    mission = _mission(tmp_path, explorations='["epsilon"]', seeds=2, jobs=2, episodes=3)
    env = dict(os.environ, RAY_ENABLE_UV_RUN_RUNTIME_ENV="0")
    p = _compare("--mission", str(mission), "--out", str(out), "--backend", "ray",
                 timeout=300, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    for s in (0, 1):
        assert _episodes(out / "trials" / f"epsilon-s{s}") == [0, 1, 2]
    assert "| epsilon | 0,1 | 3,3 |" in (out / "summary.md").read_text()


@pytest.mark.parametrize("value", ["0", "-2", "many"])
def test_bad_jobs_is_refused_before_anything_runs(tmp_path, capsys, value):
    from mission import cli
    out = tmp_path / "out"
    code = cli.main(["compare", "--mission", str(_mission(tmp_path)), "--jobs", value,
                     "--out", str(out), "--quiet"])
    text = " ".join(capsys.readouterr().err.split())
    assert code == 2 and f"--jobs {value!r}: must be an integer >= 1 or auto" in text
    assert not out.exists()
