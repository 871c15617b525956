"""kill -9 at random moments of ``kestrel train`` + ``--resume``: no row lost, every file parses.

One uninterrupted CartPole-v1 run (the reference, timed) first. Then cycles: a fresh
``kestrel train`` in a new run directory, SIGKILLed after a delay drawn uniformly from
[0.3, 1] x the median wall time of a whole run (the reference's and every fresh run that
ended by itself: the load of a shared machine changes; ``--from-frac``: the first ~30 % is
mostly Python's imports), then ``kestrel train --resume`` on it, killed the same
way, and so on until a process ends by itself; that cycle's files are then compared with the
reference. After every kill the run directory is checked:

* episodes.csv, eval.csv and choices.csv parse, every row complete, episodes numbered 0..n-1
  with no gap and no repeat, and each row equal to the reference's row of that number
  (``wall_s`` aside) — a row that differs or goes missing is a loss;
* config.toml parses as the run's config; summary.json (when there) parses; every
  checkpoint file loads (``safe_load``).

At the end of each cycle, episodes.csv, eval.csv and choices.csv equal the reference's
(``wall_s`` aside) and the final weights are bit-identical. Kills continue over as many cycles
as it takes to reach ``--kills``. Prints one summary line (and ``--json`` writes the numbers).

    nice -n 10 python bench/kill_resume.py --kills 50
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import random
import signal
import subprocess
import sys
import time
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLAGS = ["--env-id", "CartPole-v1", "--explore", "epsilon", "--quiet",
         "--set", "d3qn.learning_starts_steps=100", "--set", "d3qn.hidden=64",
         "--set", "d3qn.mlp_hidden=64", "--set", "replay.capacity=3000",
         "--set", "explore.epsilon_decay_steps=400", "--set", "eval_every_steps=300",
         "--set", "eval_episodes=2", "--set", "test_episodes=2",
         "--set", "checkpoint_every_episodes=3"]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def _cmd(run: Path, steps: int, resume: bool) -> list[str]:
    base = [sys.executable, "-m", "mission.cli", "train"]  # `kestrel train`
    if resume:
        return [*base, "--run-dir", str(run), "--resume", "--quiet"]
    return [*base, *FLAGS, "--total-steps", str(steps), "--run-dir", str(run)]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT))


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        if None in r.values() or None in r:
            raise ValueError(f"{path.name}: a row cut short: {r}")
    return rows


def _strip(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def check(run: Path, ref: dict) -> tuple[int, list[str]]:
    """(rows lost, problems) of a run directory after a kill."""
    from agent.learn.checkpoint import CheckpointError, safe_load
    from agent.learn.config import load_config
    problems: list[str] = []
    lost = 0
    if not run.exists():
        return 0, []
    if (run / "config.toml").exists():
        try:
            load_config(run / "config.toml")
        except Exception as exc:  # noqa: BLE001
            problems.append(f"config.toml: {exc}")
    for name in ("episodes.csv", "eval.csv", "choices.csv"):
        p = run / name
        if not p.exists():
            continue
        try:
            rows = _strip(read_csv(p))
        except (OSError, ValueError) as exc:
            problems.append(str(exc))
            continue
        if name == "episodes.csv":
            eps = [int(r["episode"]) for r in rows]
            if eps != list(range(len(eps))):
                problems.append(f"episodes.csv: episodes {eps[:3]}…{eps[-3:]} not 0..n-1")
            lost += sum(1 for r in rows if ref["episodes"][int(r["episode"])] != r)
            # rows a checkpoint vouches for must all be there
            cks = sorted((run / "checkpoints").glob("ckpt-*.pt"))
            if cks:
                newest = int(cks[-1].stem.split("-")[1])
                lost += max(0, newest - len(rows))
        else:
            key = ref[name.split(".")[0] + "_set"]
            lost += sum(1 for r in rows if tuple(r.items()) not in key)
    if (run / "summary.json").exists():
        try:
            json.loads((run / "summary.json").read_text())
        except ValueError as exc:
            problems.append(f"summary.json: {exc}")
    ck = run / "checkpoints"
    if ck.is_dir():
        for p in ck.glob("*.pt"):
            try:
                safe_load(p)
            except CheckpointError as exc:
                problems.append(str(exc))
    return lost, problems


def reference(tmp: Path, steps: int) -> tuple[dict, float]:
    run = tmp / "reference"
    t0 = time.monotonic()
    r = subprocess.run(_cmd(run, steps, False), cwd=ROOT, env=_env(), capture_output=True,
                       text=True)
    wall = time.monotonic() - t0
    if r.returncode != 0:
        sys.exit(f"the reference run failed (exit {r.returncode}): {r.stdout[-500:]}")
    ref = {"episodes": _strip(read_csv(run / "episodes.csv")),
           "eval": _strip(read_csv(run / "eval.csv")),
           "choices": _strip(read_csv(run / "choices.csv")), "dir": run}
    for k in ("eval", "choices"):
        ref[k + "_set"] = {tuple(r.items()) for r in ref[k]}
    return ref, wall


def same_weights(a: Path, b: Path) -> bool:
    import torch

    from agent.learn.checkpoint import safe_load
    qa, qb = safe_load(a)["q"], safe_load(b)["q"]
    return qa.keys() == qb.keys() and all(torch.equal(qa[k], qb[k]) for k in qa)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=50, help="SIGKILLs in all (default 50)")
    p.add_argument("--steps", type=int, default=1500, help="the run's env-step budget")
    p.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    p.add_argument("--from-frac", type=float, default=0.3,
                   help="kill moments are uniform in [this, 1] x a whole run's wall time "
                        "(default 0.3: most land after the imports, in training, a resume's "
                        "trim or the end)")
    p.add_argument("--dir", default=None, help="work folder (default a temp one)")
    p.add_argument("--json", default=None, help="write the numbers to this file")
    args = p.parse_args(argv)
    import tempfile
    tmp = Path(args.dir or tempfile.mkdtemp(prefix="kill-resume-"))
    tmp.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    t_start = time.monotonic()
    ref, ref_wall = reference(tmp, args.steps)
    print(f"reference: {len(ref['episodes'])} episodes in {ref_wall:.1f} s", flush=True)
    kills, lost, problems, cycles, refusals = 0, 0, [], 0, []
    lives = [ref_wall]  # whole runs' wall times (the machine's load changes: kept up to date)
    mismatched_cycles = 0
    while kills < args.kills:
        cycles += 1
        run = tmp / f"cycle-{cycles:03d}"
        resume = False
        while True:
            t_proc = time.monotonic()
            proc = subprocess.Popen(_cmd(run, args.steps, resume), cwd=ROOT, env=_env(),
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            life = sorted(lives)[len(lives) // 2]  # median life of a whole run, as measured
            delay = rng.uniform(args.from_frac * life, life)
            try:
                out, _ = proc.communicate(timeout=delay)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.communicate()
                kills += 1
                n_lost, probs = check(run, ref)
                lost += n_lost
                problems += [f"cycle {cycles} kill {kills}: {x}" for x in probs]
                print(f"kill {kills:3d} (cycle {cycles}, after {delay:5.1f} s): "
                      f"{len(read_csv(run / 'episodes.csv')) if (run / 'episodes.csv').exists() else 0}"
                      f" rows, lost {n_lost}{', ' + '; '.join(probs) if probs else ''}",
                      flush=True)
                resume = (run / "config.toml").exists()  # else nothing to resume yet
                if kills >= args.kills:
                    break
                continue
            if proc.returncode != 0:
                refusals.append(f"cycle {cycles}: exit {proc.returncode}: "
                                f"{out.strip().splitlines()[-1] if out.strip() else ''}")
                print(refusals[-1], flush=True)
                break
            if not resume:
                lives.append(time.monotonic() - t_proc)
            # ended by itself: the whole cycle against the reference
            ok = (_strip(read_csv(run / "episodes.csv")) == ref["episodes"]
                  and _strip(read_csv(run / "eval.csv")) == ref["eval"]
                  and _strip(read_csv(run / "choices.csv")) == ref["choices"]
                  and same_weights(run / "checkpoints" / "policy.pt",
                                   ref["dir"] / "checkpoints" / "policy.pt"))
            mismatched_cycles += not ok
            print(f"cycle {cycles} complete: {'identical to' if ok else 'DIFFERS from'} the "
                  "reference", flush=True)
            break
    # the last cycle, killed at its last kill: finish it and compare too
    if (run / "config.toml").exists():
        r = subprocess.run(_cmd(run, args.steps, True), cwd=ROOT, env=_env(),
                           capture_output=True, text=True)
        if r.returncode == 0:
            ok = (_strip(read_csv(run / "episodes.csv")) == ref["episodes"]
                  and _strip(read_csv(run / "eval.csv")) == ref["eval"])
            mismatched_cycles += not ok
        else:
            refusals.append(f"last cycle: exit {r.returncode}")
    wall = time.monotonic() - t_start
    numbers = {"date": date.today().isoformat(), "kills": kills, "cycles": cycles,
               "rows_lost": lost, "problems": problems, "refusals": refusals,
               "cycles_differing": mismatched_cycles, "wall_s": round(wall, 1),
               "reference_wall_s": round(ref_wall, 1), "steps": args.steps,
               "cpu": cpu_model(), "cpus": os.cpu_count()}
    print(f"{kills} kills over {cycles} cycles: {lost} rows lost, {len(problems)} unparseable "
          f"files, {len(refusals)} refusals, {mismatched_cycles} cycles differing from the "
          f"reference; {wall:.0f} s on {numbers['cpu']}")
    if args.json:
        Path(args.json).write_text(json.dumps(numbers, indent=2))
    return 0 if not (lost or problems or refusals or mismatched_cycles) else 1


if __name__ == "__main__":
    sys.exit(main())
