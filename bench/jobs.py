"""What `kestrel compare --jobs 2` gains over `--jobs 1`: the same trials, one at a time or two at once.

Each round runs the real ``kestrel compare`` (a subprocess, as a user runs it) on one small
mission — ``--trials`` Kestrel-env trials (own lockstep bridge, simple world, trained person
detector, the trainer's defaults: replay 5,000, batch 32, an update every 4 steps), each
bounded by ``--steps`` env steps, no evaluation, no baselines — once with ``--jobs 1`` and once
with ``--jobs 2`` into fresh output folders (the order alternates between rounds against
drift). Measured per round:

* wall s: the whole ``kestrel compare`` command, process start to exit (trial startup, bridge
  start, the trainers' final checkpoints, the report and its plots inside: what a user waits);
* env steps: the trials' steps, summed (``episodes.csv``: the last row's ``global_step``);
* aggregate SPS: env steps / wall s — the figure ``--jobs`` should raise;
* trial SPS: each trial's own steps / its summed episode wall time (``episodes.csv`` ``wall_s``),
  median over the round's trials — how much each trial slows when it shares the machine.

The ratio column is aggregate SPS against ``--jobs 1`` of the same round; the last row gives the
medians over rounds. With two cores, two jobs each get one core (``sched_setaffinity``): the
trainer, its bridge and its learner thread share it, against both cores for the single job.

    python3 bench/jobs.py [--trials 2] [--steps 1200] [--rounds 2] [--explore guidance] [--markdown]
"""
from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.tables import emit  # noqa: E402

MISSION = """
[mission]
name = "bench-jobs"
description = "bench/jobs.py: {trials} trials x {steps} env steps"
explorations = ["{explore}"]
seeds = {trials}
jobs = 1
block_episodes = 5
baselines = []

[train]
total_steps = {steps}
episodes = 100000
eval_every_episodes = 0
checkpoint_every_episodes = 1000

[train.kestrel]
world = "simple"
"""


def trial_figures(run_dir: Path) -> tuple[int, float]:
    """(env steps, summed episode wall s) of one trial's ``episodes.csv``."""
    with open(run_dir / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return 0, 0.0
    steps = int(rows[-1]["global_step"])  # env steps at the end of the episode
    return steps, sum(float(r["wall_s"]) for r in rows)


def one_round(mission: Path, out: Path, jobs: int) -> dict:
    start = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "mission.cli", "compare", "--mission", str(mission),
                        "--jobs", str(jobs), "--out", str(out), "--quiet"],
                       cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if p.returncode != 0:
        logs = "".join(f"\n--- {x}\n{x.read_text()[-3000:]}" for x in out.rglob("*.log"))
        raise SystemExit(f"kestrel compare --jobs {jobs} failed (exit {p.returncode}):\n"
                         f"{p.stdout[-2000:]}{p.stderr[-2000:]}{logs}")
    trials = sorted(d for d in (out / "trials").iterdir() if d.is_dir())
    figures = [trial_figures(d) for d in trials]
    steps = sum(s for s, _ in figures)
    return {"jobs": jobs, "wall_s": wall, "trials": len(trials), "steps": steps,
            "sps": steps / wall,
            "trial_sps": statistics.median(s / w for s, w in figures if w > 0)}


def machine() -> str:
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    cpu = "?"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
            f"{len(os.sched_getaffinity(0))} CPUs ({cpu}); load {load}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=2, help="trials per round (default 2)")
    p.add_argument("--steps", type=int, default=1200, help="env steps per trial (default 1200)")
    p.add_argument("--rounds", type=int, default=2, help="rounds of (--jobs 1, --jobs 2); medians")
    p.add_argument("--explore", default="guidance",
                   choices=["epsilon", "convergence", "guidance"])
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    a = p.parse_args(argv)
    console = Console(width=max(Console().width, 160))
    console.print(f"bench/jobs.py — {machine()}; {a.trials} {a.explore} trials x {a.steps} "
                  f"env steps, {a.rounds} round(s)")
    rows, by_jobs = [], {1: [], 2: []}
    with tempfile.TemporaryDirectory(prefix="kestrel-bench-jobs-") as tmp:
        mission = Path(tmp) / "bench-jobs.toml"
        mission.write_text(MISSION.format(trials=a.trials, steps=a.steps, explore=a.explore))
        for r in range(a.rounds):
            results = {}
            for jobs in ((1, 2) if r % 2 == 0 else (2, 1)):
                results[jobs] = one_round(mission, Path(tmp) / f"r{r}-j{jobs}", jobs)
                console.print(f"round {r + 1}, --jobs {jobs}: {results[jobs]['wall_s']:.1f} s, "
                              f"{results[jobs]['steps']} steps")
            for jobs in (1, 2):
                x = results[jobs]
                by_jobs[jobs].append(x)
                rows.append([f"round {r + 1}", f"--jobs {jobs}", f"{x['wall_s']:.1f}",
                             str(x["trials"]), f"{x['steps']:,}", f"{x['sps']:.1f}",
                             f"{x['trial_sps']:.1f}", f"{x['sps'] / results[1]['sps']:.2f}"])
    med = {j: {k: statistics.median(x[k] for x in v) for k in ("wall_s", "sps", "trial_sps")}
           for j, v in by_jobs.items()}
    for jobs in (1, 2):
        m = med[jobs]
        rows.append(["median", f"--jobs {jobs}", f"{m['wall_s']:.1f}", "", "", f"{m['sps']:.1f}",
                     f"{m['trial_sps']:.1f}", f"{m['sps'] / med[1]['sps']:.2f}"])
    emit(console, "kestrel compare: --jobs 2 against --jobs 1, same trials",
         ["round", "jobs", "wall s", "trials", "env steps", "aggregate SPS", "trial SPS (median)",
          "x --jobs 1"], rows, a.markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
