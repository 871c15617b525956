"""``kestrel compare``: the paper's comparison — D3QN with ε-greedy vs convergence vs guidance
exploration, each over several seeds, plus the hand-written baselines on the same evaluation
seeds — as one resumable job.

Each trial (exploration × seed) is a ``kestrel train`` process with its own lockstep bridge
(``OUT/trials/<exploration>-s<seed>/``, a normal run directory); each baseline a ``kestrel fly``
process (``OUT/baselines/<policy>-s<seed>/``) flying the trial seed's evaluation world seeds
(the trainer's ``eval_world_seed(seed, 0…)``, which training never uses). Then the paper's
Figures 5 and 6 (``OUT/reward.png``, ``OUT/steps.png``: average reward and steps per block for
each exploration with a min–max band over seeds) and ``OUT/summary.md`` (the table, the
ratios to ε-greedy, the baselines and the paper's figures beside ours).

Resumable: a trial whose ``summary.json`` says ``completed`` is not rerun; a trial with a
checkpoint goes on from it (``--resume``); a trial that died before its first checkpoint
starts again. Ctrl-C / SIGTERM stop the running trials cleanly (they checkpoint) and exit 130;
running the same command again continues.

Backends: ``local`` runs ``--jobs N`` trials at once on this machine, each pinned to its share
of the cores (``sched_setaffinity``: the trainer, its bridge and the detector stay on their
cores; torch uses one thread); ``ray`` runs the same commands as Ray tasks on a local Ray
instance or a cluster (``--ray-address``), results in the same layout.

Exit codes: 0 done, 2 bad mission/flag, 4 some trial failed (the others' results are kept),
130 stopped.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console

from mission import child
from mission.mission_file import Mission, MissionError, load_mission, parse_jobs, resolve_jobs

EXIT_FAILED = 4


class CompareError(RuntimeError):
    """A user-facing error: exit 2."""


@dataclass
class Job:
    """One process to run: a training trial or a baseline's flights."""

    name: str
    """``epsilon-s0``, ``baseline reactive-s0``…"""
    out: Path
    """Its run directory / output folder."""
    module: str
    """Python module run as ``python -m module args``."""
    args: list[str]
    """Its command-line arguments."""
    kind: str = "trial"
    """trial | baseline."""
    returncode: int | None = None
    """Exit status once finished."""
    log: Path | None = field(default=None)
    """stdout/stderr of the process."""


# ----------------------------------------------------------------------------- planning
def trial_state(run_dir: Path) -> str:
    """done | resume | fresh for a trial's run directory."""
    summary = run_dir / "summary.json"
    if summary.exists():
        try:
            if json.loads(summary.read_text()).get("status") == "completed":
                return "done"
        except (OSError, ValueError):
            pass
    if any((run_dir / "checkpoints").glob("ckpt-*.pt")):
        return "resume"
    return "fresh"


def plan(mission: Mission, out: Path, episodes: int | None) -> list[Job]:
    """The trials and baseline jobs still to run (finished ones left out)."""
    from agent.learn.trainer import eval_world_seed
    jobs: list[Job] = []
    for explore in mission.explorations:
        for seed in mission.seeds:
            run_dir = out / "trials" / f"{explore}-s{seed}"
            state = trial_state(run_dir)
            if state == "done":
                continue
            if state == "fresh" and run_dir.exists():
                shutil.rmtree(run_dir)  # died before its first checkpoint: nothing to keep
            args = ["train", "--mission", str(mission.path), "--explore", explore,
                    "--seed", str(seed), "--run-dir", str(run_dir), "--quiet"]
            if episodes is not None:
                args += ["--episodes", str(episodes)]
            if state == "resume":
                args = ["train", "--run-dir", str(run_dir), "--resume", "--quiet"]
            jobs.append(Job(f"{explore}-s{seed}", run_dir, "mission.cli", args))
    cfg = mission.train_config()
    world, max_steps = cfg.kestrel.world, cfg.env.max_steps
    for policy in mission.baselines:
        for seed in mission.seeds:
            d = out / "baselines" / f"{policy}-s{seed}"
            if (d / "summary.json").exists():
                continue
            if d.exists():
                shutil.rmtree(d)
            args = ["fly", "--policy", policy, "--world", world,
                    "--seed", str(eval_world_seed(seed, 0)),
                    "--episodes", str(mission.baseline_episodes), "--max-steps", str(max_steps),
                    "--out", str(d), "--quiet"]
            jobs.append(Job(f"{policy}-s{seed}", d, "mission.cli", args, kind="baseline"))
    return jobs


def core_slots(jobs: int, cpus: list[int] | None = None) -> list[list[int]]:
    """The cores each of ``jobs`` parallel slots is pinned to: this process's cores split
    into contiguous, near-equal shares (every slot gets at least one; with more jobs than
    cores, slots share)."""
    cpus = sorted(cpus if cpus is not None else os.sched_getaffinity(0))
    if jobs <= len(cpus):
        k, r = divmod(len(cpus), jobs)
        out, i = [], 0
        for j in range(jobs):
            n = k + (1 if j < r else 0)
            out.append(cpus[i:i + n])
            i += n
        return out
    return [[cpus[j % len(cpus)]] for j in range(jobs)]


# ----------------------------------------------------------------------------- running
def _progress(job: Job) -> int:
    """Episodes written so far by a trial (rows of its episodes.csv)."""
    try:
        with open(job.out / "episodes.csv") as f:
            return max(sum(1 for _ in f) - 1, 0)
    except OSError:
        return 0


def run_local(jobs: list[Job], n_jobs: int, console: Console, stop, quiet: bool) -> None:
    """Run ``jobs`` with at most ``n_jobs`` at once, each pinned to its core slot. Started and
    watched from this (the main) thread, so each child dies with this process
    (``mission.child``)."""
    from tqdm import tqdm
    slots = core_slots(n_jobs)
    free = list(range(n_jobs))
    pending = list(jobs)
    running: dict[int, tuple[Job, subprocess.Popen, object]] = {}
    told: set[int] = set()  # pids already sent SIGTERM on a stop request
    bar = tqdm(total=len(jobs), desc="compare", unit="job", disable=quiet)
    try:
        while pending or running:
            while pending and free and not stop.requested:
                slot = free.pop(0)
                job = pending.pop(0)
                job.out.parent.mkdir(parents=True, exist_ok=True)
                job.log = job.out.parent / f"{job.out.name}.log"
                logf = open(job.log, "ab")
                cores = slots[slot]
                env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
                proc = subprocess.Popen(
                    child.command(job.module, job.args, signal.SIGTERM),
                    stdout=logf, stderr=subprocess.STDOUT, env=env,
                    preexec_fn=lambda c=cores: os.sched_setaffinity(0, c))
                running[slot] = (job, proc, logf)
            if stop.requested and not running:
                break
            time.sleep(0.5)
            for slot, (job, proc, logf) in list(running.items()):
                if stop.requested and proc.poll() is None and proc.pid not in told:
                    proc.send_signal(signal.SIGTERM)  # a clean stop with a checkpoint
                    told.add(proc.pid)
                rc = proc.poll()
                if rc is None:
                    continue
                logf.close()
                job.returncode = rc
                del running[slot]
                free.append(slot)
                bar.update(1)
                status = "ok" if rc == 0 else f"exit {rc}"
                bar.write(f"{job.kind} {job.name}: {status} → {job.out}")
            if running and not quiet:
                bar.set_postfix_str(", ".join(f"{j.name} ep {_progress(j)}"
                                              for j, _, _ in running.values()))
    finally:
        for job, proc, logf in running.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for job, proc, logf in running.values():
            try:
                job.returncode = proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
                job.returncode = proc.wait()
            logf.close()
        bar.close()


def run_ray(jobs: list[Job], address: str | None, console: Console, cpus_per_job: float,
            num_cpus: int | None = None) -> None:
    """Run ``jobs`` as Ray tasks (each the same command as the local backend, from the same
    working directory); local Ray instance unless ``address``."""
    try:
        import ray
    except ImportError:
        raise CompareError("--backend ray needs Ray: pip install -e '.[ray]'") from None
    init_kw: dict = {"address": address} if address else {"num_cpus": num_cpus,
                                                          "include_dashboard": False}
    ray.init(ignore_reinit_error=True, log_to_driver=False, **init_kw)
    try:
        niceness = os.getpriority(os.PRIO_PROCESS, 0)

        @ray.remote(num_cpus=cpus_per_job)
        def _run(module: str, args: list[str], log: str, cwd: str) -> int:
            env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")

            def _priority() -> None:
                # Ray starts its workers niced; a trial is the job's real work, so it runs
                # at the driver's priority where this user may raise it back.
                try:
                    os.setpriority(os.PRIO_PROCESS, 0, niceness)
                except OSError:
                    pass

            with open(log, "ab") as f:
                return subprocess.call([sys.executable, "-m", module, *args], stdout=f,
                                       stderr=subprocess.STDOUT, cwd=cwd, env=env,
                                       preexec_fn=_priority)

        refs = {}
        for job in jobs:
            job.out.parent.mkdir(parents=True, exist_ok=True)
            job.log = job.out.parent / f"{job.out.name}.log"
            refs[_run.remote(job.module, job.args, str(job.log.resolve()), os.getcwd())] = job
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            job = refs[done[0]]
            job.returncode = int(ray.get(done[0]))
            console.print(f"{job.kind} {job.name}: "
                          f"{'ok' if job.returncode == 0 else f'exit {job.returncode}'} → {job.out}")
    finally:
        ray.shutdown()


# ----------------------------------------------------------------------------- results
@dataclass
class BaselineResult:
    """A baseline's episodes over the seeds it flew."""

    policy: str
    reward: list[float] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)


def load_baselines(out: Path, mission: Mission) -> list[BaselineResult]:
    res = []
    for policy in mission.baselines:
        b = BaselineResult(policy)
        for seed in mission.seeds:
            p = out / "baselines" / f"{policy}-s{seed}" / "episodes.csv"
            if not p.exists():
                continue
            with open(p, newline="") as f:
                for row in csv.DictReader(f):
                    b.reward.append(float(row["reward"]))
                    b.steps.append(int(row["steps"]))
        if b.reward:
            res.append(b)
    return res


def _final_eval(run_dir: Path) -> float | None:
    """Mean return of a trial's last evaluation (greedy, on evaluation world seeds): the rows
    of eval.csv with the largest ``after_episode``."""
    p = run_dir / "eval.csv"
    if not p.exists():
        return None
    with open(p, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    last = max(int(r["after_episode"]) for r in rows)
    return statistics.fmean(float(r["reward"]) for r in rows if int(r["after_episode"]) == last)


def _ms(xs: list[float], digits: int = 2) -> str:
    if not xs:
        return "–"
    if len(xs) == 1:
        return f"{xs[0]:.{digits}f}"
    return f"{statistics.fmean(xs):.{digits}f} ± {statistics.stdev(xs):.{digits}f}"


PAPER_BLOCK_EPISODES = 100
"""Roghair et al. average reward and steps over blocks of 100 episodes (Figures 5 and 6)."""


def _ratio(xs: list[float], base: float | None, is_base: bool) -> str:
    if is_base:
        return "1.00" if xs else "–"
    return f"{statistics.fmean(xs) / base:.2f}" if base and xs else "–"


def comparison_table(mission: Mission, out: Path) -> tuple[str, dict]:
    """Markdown table of the last block per exploration (mean ± sd over seeds, ratio to
    ε-greedy, final greedy evaluation), the paper's measure (mean reward over the last
    ``PAPER_BLOCK_EPISODES`` episodes, or all of a shorter run, and its ratio to ε-greedy) and
    the baselines; also the numbers as a dict."""
    from mission.report import load_run
    block = mission.block_episodes
    rows, numbers = [], {}
    last_r: dict[str, list[float]] = {}
    paper_r: dict[str, list[float]] = {}
    for explore in mission.explorations:
        runs = []
        for seed in mission.seeds:
            d = out / "trials" / f"{explore}-s{seed}"
            if (d / "episodes.csv").exists() and (d / "config.toml").exists():
                runs.append((d, load_run(d)))
        lr = [statistics.fmean(r.reward[-block:]) for _, r in runs if r.reward]
        ls = [statistics.fmean(r.steps[-block:]) for _, r in runs if r.steps]
        fr = [statistics.fmean(r.reward[:block]) for _, r in runs if r.reward]
        pr = [statistics.fmean(r.reward[-PAPER_BLOCK_EPISODES:]) for _, r in runs if r.reward]
        ev = [v for v in (_final_eval(d) for d, _ in runs) if v is not None]
        eps = [len(r.reward) for _, r in runs]
        last_r[explore] = lr
        paper_r[explore] = pr
        numbers[explore] = {"seeds": len(runs), "episodes": eps, "last_block_reward": lr,
                            "last_block_steps": ls, "first_block_reward": fr,
                            "paper_block_reward": pr, "final_eval_return": ev}
        rows.append((explore, len(runs), eps, fr, lr, ls, pr, ev))
    base = statistics.fmean(last_r["epsilon"]) if last_r.get("epsilon") else None
    paper_base = statistics.fmean(paper_r["epsilon"]) if paper_r.get("epsilon") else None
    pb = PAPER_BLOCK_EPISODES
    lines = [f"| policy | seeds | episodes | reward, first {block} | reward, last {block} | "
             f"steps per episode, last {block} | last-block reward / ε-greedy | reward, last "
             f"{pb} (the paper's block) | last-{pb} reward / ε-greedy | final greedy eval "
             f"return |", "|---|---|---|---|---|---|---|---|---|---|"]
    for explore, n, eps, fr, lr, ls, pr, ev in rows:
        ratio = _ratio(lr, base, explore == "epsilon")
        paper_ratio = _ratio(pr, paper_base, explore == "epsilon")
        numbers[explore]["ratio_to_epsilon"] = ratio
        numbers[explore]["paper_block_ratio_to_epsilon"] = paper_ratio
        lines.append(f"| D3QN + {explore} | {n} | {','.join(map(str, eps)) or '–'} | {_ms(fr)} | "
                     f"{_ms(lr)} | {_ms(ls, 1)} | {ratio} | {_ms(pr)} | {paper_ratio} | "
                     f"{_ms(ev)} |")
    for b in load_baselines(out, mission):
        numbers[f"baseline:{b.policy}"] = {"reward": statistics.fmean(b.reward),
                                           "steps": statistics.fmean(b.steps),
                                           "episodes": len(b.reward)}
        what = "hand-written" if b.policy == "reactive" else "uniform"
        lines.append(f"| baseline: {b.policy} ({what}, evaluation seeds) | {len(mission.seeds)} | "
                     f"{len(b.reward)} | – | {_ms(b.reward)} (per episode) | "
                     f"{_ms([float(s) for s in b.steps], 1)} | – | – | – | – |")
    return "\n".join(lines) + "\n", numbers


def paper_lines(mission: Mission) -> str:
    p = mission.paper
    out = []
    if p.reward_ratio_guidance_vs_epsilon:
        out.append(f"- guidance / ε-greedy average reward, last {PAPER_BLOCK_EPISODES} "
                   f"episodes: **{p.reward_ratio_guidance_vs_epsilon:g}×**")
    if p.steps_guidance and p.steps_epsilon:
        out.append(f"- steps per episode, last {PAPER_BLOCK_EPISODES} episodes: guidance "
                   f"~{p.steps_guidance:g}, ε-greedy ~{p.steps_epsilon:g}")
    if p.note:
        out.append(f"- {p.note}")
    return "\n".join(out) + "\n" if out else "(none given)\n"


def write_report(mission: Mission, out: Path) -> tuple[str, list[Path]]:
    """Figures 5 and 6 and summary.md from whatever trials have episodes; → (table, files)."""
    from mission.report import load_run, plot
    groups: dict[tuple[str, str], list] = {}
    for explore in mission.explorations:
        for seed in mission.seeds:
            d = out / "trials" / f"{explore}-s{seed}"
            if (d / "episodes.csv").exists() and (d / "config.toml").exists():
                r = load_run(d)
                if r.reward:
                    groups.setdefault((r.env, r.explore), []).append(r)
    table, numbers = comparison_table(mission, out)
    files = []
    if groups:
        files.append(plot(groups, "reward", mission.block_episodes, out / "reward.png"))
        files.append(plot(groups, "steps", mission.block_episodes, out / "steps.png"))
    md = [f"# {mission.name}: {mission.description}\n\n",
          f"Blocks of {mission.block_episodes} episodes; mean ± sd over seeds "
          f"({', '.join(map(str, mission.seeds))}). Baselines fly each seed's evaluation world "
          f"seeds ({mission.baseline_episodes} episodes each).\n\n", table,
          "\nThe paper (Roghair et al.) for this setup:\n\n", paper_lines(mission),
          "\n![average reward per block](reward.png)\n![average steps per block](steps.png)\n",
          "\nTrials: `trials/<exploration>-s<seed>/` (run directories: episodes.csv, eval.csv, "
          "TensorBoard in tb/, checkpoints/); baselines: `baselines/<policy>-s<seed>/`.\n"]
    (out / "summary.md").write_text("".join(md))
    (out / "summary.json").write_text(json.dumps(numbers, indent=2))
    files += [out / "summary.md", out / "summary.json"]
    return table, files


# ----------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", default="paper-simple", metavar="NAME|FILE",
                   help="mission (default paper-simple; shipped: quickstart, paper-simple, "
                        "paper-complex)")
    p.add_argument("--seeds", type=int, metavar="N", help="seeds 0…N-1 instead of the mission's")
    p.add_argument("--episodes", type=int, metavar="N", help="episodes per trial instead of the mission's")
    p.add_argument("--explore", metavar="LIST", help="comma-separated subset of the explorations")
    p.add_argument("--jobs", metavar="N|auto",
                   help="trials at once, or auto: one per CPU (default: the mission's)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--ray-address", metavar="ADDR", help="a Ray cluster (default: local Ray)")
    p.add_argument("--out", metavar="DIR", help="output folder (default runs/compare-<mission>)")
    p.add_argument("--report-only", action="store_true", help="re-make plots and tables only")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


class _Stop:
    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum, frame) -> None:
        self.requested = True


def _mission_for(args) -> Mission:
    import dataclasses
    m = load_mission(args.mission)
    over = {}
    if args.seeds is not None:
        if args.seeds < 1:
            raise CompareError("--seeds must be >= 1")
        over["seeds"] = tuple(range(args.seeds))
    if args.explore:
        wanted = tuple(x.strip() for x in args.explore.split(",") if x.strip())
        bad = [x for x in wanted if x not in ("epsilon", "convergence", "guidance")]
        if bad or not wanted:
            raise CompareError(f"--explore {args.explore!r}: choose from epsilon, convergence, "
                               "guidance")
        over["explorations"] = wanted
    if args.jobs is not None:
        try:
            over["jobs"] = parse_jobs(args.jobs, text=True)
        except ValueError:
            raise CompareError(f"--jobs {args.jobs!r}: must be an integer >= 1 or auto") from None
    if args.episodes is not None and args.episodes < 1:
        raise CompareError("--episodes must be >= 1")
    return dataclasses.replace(m, **over) if over else m


def run(args: argparse.Namespace) -> int:
    console = Console()
    try:
        return _run(args, console)
    except (CompareError, MissionError) as exc:
        console.print(f"[red]kestrel compare: {exc}[/]")
        return 2


def _run(args, console: Console) -> int:
    mission = _mission_for(args)
    n_jobs = resolve_jobs(mission.jobs)
    out = Path(args.out) if args.out else Path("runs") / f"compare-{mission.name}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CompareError(f"--out {out}: {exc.strerror or exc}") from None
    stop = _Stop()
    code = 0
    if not args.report_only:
        plan_file = out / "plan.json"
        plan_file.write_text(json.dumps({
            "mission": str(mission.path), "explorations": mission.explorations,
            "seeds": mission.seeds, "episodes": args.episodes, "jobs": n_jobs,
            "backend": args.backend}, indent=2))
        shutil.copyfile(mission.path, out / "mission.toml")
        jobs = plan(mission, out, args.episodes)
        n_trials = sum(j.kind == "trial" for j in jobs)
        console.print(f"{mission.name}: {n_trials} trial(s) and "
                      f"{len(jobs) - n_trials} baseline job(s) to run → {out}")
        old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if args.backend == "ray":
                run_ray(jobs, args.ray_address, console, cpus_per_job=1.0,
                        num_cpus=None if args.ray_address else n_jobs)
            else:
                run_local(jobs, n_jobs, console, stop, args.quiet)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        failed = [j for j in jobs if j.returncode not in (0,)]
        if stop.requested:
            console.print("[yellow]stopped: run the same command again to continue[/]")
            code = 130
        elif failed:
            for j in failed:
                console.print(f"[red]{j.kind} {j.name} failed (exit {j.returncode}); log: "
                              f"{j.log}[/]")
            code = EXIT_FAILED
    table, files = write_report(mission, out)
    console.print(table)
    console.print("written: " + ", ".join(str(f) for f in files))
    console.print(f"  tensorboard --logdir {out / 'trials'}")
    return code


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel compare", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
