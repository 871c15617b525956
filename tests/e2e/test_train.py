"""The trainer and `kestrel train`: determinism, resume after kill -9, NaN stop, the CLI.

CartPole-v1 (gymnasium's own) keeps these fast; the Kestrel env runs end to end through a real
lockstep bridge in ``test_kestrel_train_and_fly_the_policy``.
"""
from __future__ import annotations

import csv
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import pytest
import torch

from agent.learn.checkpoint import safe_load
from agent.learn.config import TrainConfig, apply_overrides
from agent.learn.trainer import GymEnvSource, RunStatus, Trainer, train_world_seed
from agent.learn.world_seeds import validation_world_seed

ROOT = Path(__file__).resolve().parents[2]
KESTREL = [sys.executable, "-m", "mission.cli"]


def _cartpole_cfg(**over) -> TrainConfig:
    base = {"env_id": "CartPole-v1", "explore.kind": "epsilon", "episodes": 12,
            "d3qn.learning_starts_steps": 100, "d3qn.train_every_steps": 2,
            "d3qn.hidden": 64, "d3qn.mlp_hidden": 64, "d3qn.batch_size": 32,
            "replay.capacity": 2000, "explore.epsilon_decay_steps": 300,
            "eval_every_episodes": 4, "eval_episodes": 2, "checkpoint_every_episodes": 2}
    base.update(over)
    return apply_overrides(TrainConfig(), base)


def _rows(run: Path, name: str = "episodes.csv") -> list[dict]:
    with open(run / name, newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def _weights(run: Path) -> dict:
    return safe_load(run / "checkpoints" / "policy.pt")["q"]


def _same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _train(cfg, run, **kw):
    t = Trainer(cfg, run, GymEnvSource(cfg.env_id), progress=False, **kw)
    return t, t.run()


@pytest.mark.parametrize("explore", ["epsilon", "convergence", "guidance"])
def test_same_seed_same_episodes_and_weights(tmp_path, explore):
    cfg = _cartpole_cfg(**{"explore.kind": explore, "episodes": 6, "explore.tau_explore_steps": 150,
                           "explore.familiarity.min_points": 32, "explore.familiarity.window": 128})
    _, r1 = _train(cfg, tmp_path / "a", tensorboard=False)
    _, r2 = _train(cfg, tmp_path / "b", tensorboard=False)
    assert r1.status is RunStatus.COMPLETED and r1.episodes == 6
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b")
    assert _same_weights(_weights(tmp_path / "a"), _weights(tmp_path / "b"))
    if explore == "guidance":  # its domain network learns beside the Q network
        nets = [safe_load(sorted((tmp_path / r / "checkpoints").glob("ckpt-*.pt"))[-1])
                ["explore"]["domain"]["net"] for r in ("a", "b")]
        assert _same_weights(*nets)
    other = apply_overrides(cfg, {"seed": 1})
    _train(other, tmp_path / "c", tensorboard=False)
    assert _rows(tmp_path / "c") != _rows(tmp_path / "a")


def test_guidance_learns_the_same_on_either_thread(tmp_path):
    """explorer_learns_on moves guidance's domain update between the acting and the learner
    thread: same batches, same order, same refresh points — the same run bit for bit."""
    cfg = _cartpole_cfg(**{"explore.kind": "guidance", "episodes": 6,
                           "explore.familiarity.min_points": 32, "explore.familiarity.window": 128})
    runs = {}
    for thread in ("acting", "learner"):
        _train(apply_overrides(cfg, {"d3qn.explorer_learns_on": thread}), tmp_path / thread,
               tensorboard=False)
        runs[thread] = safe_load(sorted((tmp_path / thread / "checkpoints").glob("ckpt-*.pt"))[-1])
    assert _rows(tmp_path / "acting") == _rows(tmp_path / "learner")
    assert _same_weights(_weights(tmp_path / "acting"), _weights(tmp_path / "learner"))
    a, b = (runs[t]["explore"]["domain"]["net"] for t in ("acting", "learner"))
    assert _same_weights(a, b)


@pytest.mark.parametrize("explore, prioritized", [("guidance", True), ("epsilon", False)])
def test_prioritized_batches_are_drawn_after_the_update_in_flight(tmp_path, monkeypatch,
                                                                  explore, prioritized):
    """Prioritized replay draws with every priority written back (nothing in flight); uniform
    replay draws while the last update still runs (its draw cannot depend on it)."""
    from agent.learn.replay import FrameReplay

    in_flight: list[bool] = []
    real = FrameReplay.sample
    trainers: list[Trainer] = []

    def sample(self, *a, **kw):
        in_flight.append(trainers[0].updater._pending is not None)
        return real(self, *a, **kw)

    monkeypatch.setattr(FrameReplay, "sample", sample)
    cfg = _cartpole_cfg(**{"explore.kind": explore, "episodes": 20,
                           "explore.familiarity.min_points": 32, "explore.familiarity.window": 128})
    t = Trainer(cfg, tmp_path, GymEnvSource(cfg.env_id), progress=False, tensorboard=False)
    trainers.append(t)
    assert t.run().status is RunStatus.COMPLETED
    assert t.replay.config.prioritized is prioritized and len(in_flight) > 10
    assert any(in_flight) is not prioritized


def test_a_diverging_domain_network_stops_the_run_as_diverged(tmp_path, monkeypatch):
    from agent.learn import domain

    real, calls = domain.DomainLearner.update, []

    def update(self, *args):
        calls.append(1)
        if len(calls) == 40:
            raise FloatingPointError("domain network loss is not finite: nan")
        return real(self, *args)

    monkeypatch.setattr(domain.DomainLearner, "update", update)
    cfg = _cartpole_cfg(**{"explore.kind": "guidance", "episodes": 60,
                           "checkpoint_every_episodes": 1})
    _, result = _train(cfg, tmp_path, tensorboard=False)
    assert result.status is RunStatus.DIVERGED and "domain network" in result.message
    assert len(calls) == 40 and len(_rows(tmp_path)) == result.episodes


def test_run_directory_contents(tmp_path):
    cfg = _cartpole_cfg()
    trainer, result = _train(cfg, tmp_path)
    assert result.status is RunStatus.COMPLETED
    rows = _rows(tmp_path)
    assert [int(r["episode"]) for r in rows] == list(range(12))
    assert [int(r["world_seed"]) for r in rows] == [train_world_seed(0, i) for i in range(12)]
    ev = _rows(tmp_path, "eval.csv")
    assert {int(r["after_episode"]) for r in ev} == {4, 8, 12}
    assert {int(r["world_seed"]) for r in ev} == {validation_world_seed(0), validation_world_seed(1)}
    assert not {int(r["world_seed"]) for r in ev} & {int(r["world_seed"]) for r in rows}
    ck = tmp_path / "checkpoints"
    assert {p.name for p in ck.iterdir()} == {"ckpt-000008.pt", "ckpt-000010.pt",
                                              "ckpt-000012.pt", "best.pt", "policy.pt"}
    from agent.learn.config import load_config
    assert load_config(tmp_path / "config.toml") == cfg
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(str(tmp_path / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"charts/episodic_return", "charts/episodic_length", "charts/SPS", "charts/epsilon",
            "losses/td_loss", "losses/q_values", "eval/episodic_return",
            "eval/episodic_length"} <= tags
    rets = [e.value for e in acc.Scalars("charts/episodic_return")]
    assert rets == pytest.approx([float(r["reward"]) for r in rows])


def test_resume_after_kill_9_matches_a_straight_run(tmp_path):
    """N episodes straight vs killed (SIGKILL) after a checkpoint, then --resume: the same
    episodes (none lost or counted twice) and bit-identical weights on CPU. The straight run
    goes on beside the one that is killed (two processes, one core each)."""
    args = ["train", "--env-id", "CartPole-v1", "--explore", "epsilon", "--episodes", "18",
            "--quiet", "--set", "d3qn.learning_starts_steps=100", "--set", "d3qn.hidden=64",
            "--set", "d3qn.mlp_hidden=64", "--set", "replay.capacity=3000",
            "--set", "explore.epsilon_decay_steps=400", "--set", "eval_every_episodes=6",
            "--set", "eval_episodes=1", "--set", "checkpoint_every_episodes=3"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    straight = tmp_path / "straight"
    straight_proc = subprocess.Popen([*KESTREL, *args, "--run-dir", str(straight)], cwd=ROOT,
                                     env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([*KESTREL, *args, "--run-dir", str(killed)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ckpt = killed / "checkpoints" / "ckpt-000009.pt"
        deadline = time.monotonic() + 300
        while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        out, _ = straight_proc.communicate(timeout=600)
        assert straight_proc.returncode == 0, out
    finally:
        for p in (proc, straight_proc):
            if p.poll() is None:
                p.kill()
                p.wait(10)
    n_before = len(_rows(killed))
    assert 9 <= n_before < 18
    r = subprocess.run([*KESTREL, *args, "--run-dir", str(killed), "--resume"], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert _rows(killed) == _rows(straight)
    assert _rows(killed, "eval.csv") == _rows(straight, "eval.csv")
    assert _same_weights(_weights(killed), _weights(straight))


class NaNRewardEnv(gym.Wrapper):
    """CartPole whose reward turns NaN at global step ``at``."""

    def __init__(self, at: int = 250):
        super().__init__(gym.make("CartPole-v1"))
        self.n, self.at = 0, at

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self.n += 1
        return obs, (float("nan") if self.n >= self.at else r), term, trunc, info


class _NaNSource(GymEnvSource):
    def make(self):
        return NaNRewardEnv()


def test_nan_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    cfg = _cartpole_cfg(**{"episodes": 100, "checkpoint_every_episodes": 1})
    t = Trainer(cfg, tmp_path, _NaNSource("CartPole-v1"), progress=False, tensorboard=False)
    result = t.run()
    assert result.status is RunStatus.DIVERGED
    assert "non-finite reward" in result.message
    ck = sorted((tmp_path / "checkpoints").glob("ckpt-*.pt"))
    assert ck, "a checkpoint from before the NaN"
    last = safe_load(ck[-1])
    assert last["counters"]["episode"] == result.episodes  # nothing written after the NaN
    assert len(_rows(tmp_path)) == result.episodes


def _cli(*args, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([*KESTREL, *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args, needle", [
    (["--set", "explore.kind=greedy"], "allowed values are 'epsilon', 'convergence', 'guidance'"),
    (["--set", "d3qn.gamma=2"], "d3qn.gamma = 2"),
    (["--set", "nosuch=1"], "unknown key 'nosuch'"),
    (["--env-id", "NoSuchEnv-v9"], "not a registered gymnasium id"),
    (["--resume"], "--resume needs --run-dir"),
])
def test_cli_bad_values_exit_2_naming_the_field(args, needle, tmp_path, capsys):
    """In this process (each refusal comes before any training; that the process itself
    exits 2 is test_cli_cartpole_smoke_and_refuses_to_overwrite's subprocess check)."""
    from mission import cli
    run = tmp_path / "never"
    extra = [] if "--resume" in args else ["--run-dir", str(run)]
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level  # `kestrel train` configures logging
    try:
        code = cli.main(["train", "--env-id", "CartPole-v1", *args, *extra])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
    out = capsys.readouterr()
    assert code == 2, out.out + out.err
    assert needle in " ".join(out.err.split()) and out.out == ""  # errors: stderr
    assert "Traceback" not in out.out + out.err
    assert not run.exists()  # nothing written for a refused run


def test_cli_cartpole_smoke_and_refuses_to_overwrite(tmp_path):
    run = tmp_path / "run"
    r = _cli("train", "--env-id", "CartPole-v1", "--explore", "epsilon", "--total-steps", "600",
             "--run-dir", str(run), "--quiet", "--set", "d3qn.learning_starts_steps=100")
    assert r.returncode == 0, r.stdout + r.stderr
    for name in ("config.toml", "episodes.csv", "eval.csv", "summary.json", "curve.png",
                 "checkpoints/policy.pt", "checkpoints/best.pt"):
        assert (run / name).exists(), name
    assert list((run / "tb").glob("events.out.tfevents.*"))
    s = json.loads((run / "summary.json").read_text())
    assert s["global_step"] == 600 and s["status"] == "completed"
    again = _cli("train", "--env-id", "CartPole-v1", "--run-dir", str(run), timeout=120)
    assert again.returncode == 2 and "--resume" in again.stderr


def test_kestrel_train_and_fly_the_policy(tmp_path, capsys):
    """The real thing, small: guidance on the simple world through a lockstep bridge, then
    `kestrel fly --policy RUN_DIR` flies what it learned (in this process: the flight is
    the agent's, its bridge a process of its own either way). The run's states are not the
    default's (48x56, a stack of 3): fly takes the env the policy learnt on from the policy
    file, and a policy file without its config is a clear error, not a crash."""
    from agent.learn.checkpoint import atomic_save, safe_load
    from mission import fly
    run = tmp_path / "k"
    r = _cli("train", "--episodes", "2", "--run-dir", str(run), "--quiet",
             "--set", "env.max_steps=40", "--set", "d3qn.learning_starts_steps=30",
             "--set", "eval_every_episodes=2", "--set", "eval_episodes=1",
             "--set", "explore.familiarity.min_points=32", "--set", "env.state_height_px=48",
             "--set", "env.state_width_px=56", "--set", "env.frame_stack=3")
    assert r.returncode == 0, r.stdout + r.stderr
    rows = _rows(run)
    assert len(rows) == 2 and all(int(x["steps"]) >= 1 for x in rows)
    assert {x["status"] for x in rows} <= {"collision", "time_limit", "out_of_bounds"}
    s = json.loads((run / "summary.json").read_text())
    assert s["explore"] == "guidance" and s["stage_s"]["domain"] > 0
    code = fly.main(["--policy", str(run), "--episodes", "1", "--max-steps", "20",
                     "--out", str(tmp_path / "fly"), "--quiet"])
    assert code == 0, "".join(capsys.readouterr())
    flown = list(csv.DictReader(open(tmp_path / "fly" / "episodes.csv")))
    assert len(flown) == 1 and int(flown[0]["steps"]) >= 1
    best = safe_load(run / "checkpoints" / "best.pt")
    assert "state_height_px = 48" in best["config"]
    del best["config"]
    bare = tmp_path / "elsewhere" / "bare.pt"
    bare.parent.mkdir()
    atomic_save(best, bare)
    capsys.readouterr()
    code = fly.main(["--policy", str(bare), "--episodes", "1", "--max-steps", "5",
                     "--out", str(tmp_path / "fly-bare"), "--quiet"])
    err = "".join(capsys.readouterr())
    assert code == 2 and "takes observations (3, 48, 56), this env gives (4, 84, 84)" in err, err


def test_gradient_steps_run_several_updates_per_call(tmp_path):
    cfg = _cartpole_cfg(**{"episodes": None, "total_steps": 300, "d3qn.train_every_steps": 8,
                           "d3qn.gradient_steps": 3, "eval_every_episodes": 0,
                           "checkpoint_every_episodes": 0})
    t, result = _train(cfg, tmp_path, tensorboard=False)
    calls = sum(1 for s in range(cfg.d3qn.learning_starts_steps + 1, result.global_step + 1)
                if s % 8 == 0)
    assert t.agent.updates == 3 * calls > 0


def test_learner_thread_pinned_to_the_last_cpu_and_affinity_restored(tmp_path, monkeypatch):
    import threading
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("needs 2 CPUs")
    real, calls = os.sched_setaffinity, []

    def spy(pid, mask):
        calls.append((threading.current_thread().name.split("_")[0], sorted(mask)))
        real(pid, mask)

    monkeypatch.setattr(os, "sched_setaffinity", spy)
    cfg = _cartpole_cfg(**{"episodes": None, "total_steps": 300, "eval_every_episodes": 0,
                           "checkpoint_every_episodes": 0})
    _, r = _train(cfg, tmp_path / "p", tensorboard=False)
    assert r.status is RunStatus.COMPLETED
    assert ("MainThread", cpus[:-1]) in calls and ("kestrel-learner", cpus[-1:]) in calls
    assert calls[-1] == ("MainThread", cpus) and sorted(os.sched_getaffinity(0)) == cpus
    calls.clear()
    _train(apply_overrides(cfg, {"d3qn.pin_learner": False}), tmp_path / "q", tensorboard=False)
    assert calls == []
