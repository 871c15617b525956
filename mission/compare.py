"""``kestrel compare``: the paper's comparison — D3QN with ε-greedy vs convergence vs guidance
exploration, each over several seeds, plus the hand-written baselines on the same evaluation
seeds — as one resumable job.

Each trial (exploration × seed) is a ``kestrel train`` process with its own lockstep bridge
(``OUT/trials/<exploration>-s<seed>/``, a normal run directory); each baseline a ``kestrel fly``
process (``OUT/baselines/<policy>-s<seed>/``) flying the test worlds every trial's ``best.pt``
is tested on (``agent.learn.world_seeds.test_world_seed(0…)``, which training never uses). Then the paper's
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
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console

from mission import cli_output as say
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
    """done | resume | fresh for a trial's run directory: resume when it holds a checkpoint
    or any episode row (``kestrel train --resume`` then goes on, or refuses with exit 2
    when the rows have no checkpoint: a trial with rows is never deleted)."""
    summary = run_dir / "summary.json"
    if summary.exists():
        try:
            if json.loads(summary.read_text()).get("status") == "completed":
                return "done"
        except (OSError, ValueError):
            pass
    if any((run_dir / "checkpoints").glob("ckpt-*.pt")):
        return "resume"
    from agent.learn.trainer import count_rows
    if count_rows(run_dir / "episodes.csv"):
        return "resume"
    return "fresh"


def _remove_empty_trial(run_dir: Path) -> None:
    """Delete a trial directory without a single row, unless a live process holds its lock."""
    from agent.learn.run_lock import RunLock, RunLocked
    try:
        with RunLock(run_dir, "kestrel compare (cleaning)"):
            pass
    except RunLocked as exc:
        raise CompareError(str(exc)) from None
    shutil.rmtree(run_dir)


def _arm_args(arm: str) -> list[str]:
    """``kestrel train`` flags of an arm (mission_file.ARMS)."""
    from mission.mission_file import ARMS
    over = ARMS[arm]
    return ["--explore", over["explore.kind"],
            "--set", f"d3qn.prioritized_replay={'true' if over['d3qn.prioritized_replay'] else 'false'}"]


def plan(mission: Mission, out: Path, episodes: int | None,
         total_steps: int | None = None) -> list[Job]:
    """The trials and baseline jobs still to run (finished ones left out).

    Every trial of seed s flies the same training worlds whatever its arm, and every trial
    and baseline is tested on the same held-out test worlds (agent/learn/world_seeds.py); a
    baseline flies those test worlds once (``OUT/baselines/<policy>-s0``: the worlds do not
    depend on the seed)."""
    jobs: list[Job] = []
    for arm in mission.explorations:
        for seed in mission.seeds:
            run_dir = out / "trials" / f"{arm}-s{seed}"
            state = trial_state(run_dir)
            if state == "done":
                continue
            if state == "fresh" and run_dir.exists():
                _remove_empty_trial(run_dir)  # died before its first episode: nothing to keep
            args = ["train", "--mission", str(mission.path), *_arm_args(arm),
                    "--seed", str(seed), "--run-dir", str(run_dir), "--quiet"]
            if episodes is not None:
                args += ["--episodes", str(episodes)]
            if total_steps is not None:
                args += ["--total-steps", str(total_steps)]
            if state == "resume":
                args = ["train", "--run-dir", str(run_dir), "--resume", "--quiet"]
            jobs.append(Job(f"{arm}-s{seed}", run_dir, "mission.cli", args))
    cfg = mission.train_config()
    if cfg.env_id is not None:  # the hand-written baselines fly the Kestrel env only
        return jobs
    world, max_steps = cfg.kestrel.world, cfg.env.max_steps
    n_test = cfg.test_episodes or mission.baseline_episodes
    for policy in mission.baselines:
        d = out / "baselines" / f"{policy}-s0"
        if (d / "summary.json").exists():
            continue
        if d.exists():
            shutil.rmtree(d)
        args = ["fly", "--policy", policy, "--world", world, "--worlds", "test", "--seed", "0",
                "--episodes", str(n_test), "--max-steps", str(max_steps),
                "--max-altitude-m", str(cfg.env.max_altitude_m), "--out", str(d), "--quiet"]
        if not cfg.kestrel.detector:
            args.append("--no-detector")
        jobs.append(Job(f"{policy}-s0", d, "mission.cli", args, kind="baseline"))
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
# The report itself lives in mission/compare_report.py (statistics: mission/stats.py).
_STARTED = (time.time(), time.process_time())
"""When this module was imported (the CLI's start): the provenance's wall and CPU origin."""


def comparison_table(mission: Mission, out: Path, *, reps: int | None = None) -> tuple[str, dict]:
    """The per-arm and baseline tables (Markdown) and every number of the report as a dict
    (``summary.json``'s content less ``files`` and ``provenance``):
    :func:`mission.compare_report.build_report`."""
    from mission.compare_report import build_report
    from mission.stats import DEFAULT_REPS
    rep = build_report(mission, out, reps=DEFAULT_REPS if reps is None else reps)
    return rep.table, rep.numbers


def write_report(mission: Mission, out: Path, *, reps: int | None = None,
                 started: tuple[float, float] | None = None) -> tuple[str, list[Path]]:
    """summary.md, summary.json (with ``provenance``), reward_steps.png, eval_steps.png,
    reward.png and steps.png from whatever trials and baselines have results; → (tables,
    files). ``started``: (``time.time()``, ``time.process_time()``) at the start of the work
    (default: when this module was imported)."""
    from mission.compare_report import write_report as _write
    from mission.provenance import provenance
    from mission.stats import DEFAULT_REPS
    wall, cpu = started or _STARTED
    return _write(mission, out, reps=DEFAULT_REPS if reps is None else reps,
                  provenance=lambda: provenance(wall, cpu))


# ----------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", default="paper-simple", metavar="NAME|FILE",
                   help="mission (default paper-simple; shipped: quickstart, paper-simple, "
                        "paper-complex)")
    p.add_argument("--seeds", type=int, metavar="N", help="seeds 0…N-1 instead of the mission's")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--episodes", type=int, metavar="N",
                   help="episodes per trial instead of the mission's budget")
    g.add_argument("--total-steps", type=int, metavar="N",
                   help="env steps per trial instead of the mission's budget (the same for "
                        "every arm)")
    p.add_argument("--explore", metavar="LIST", help="comma-separated subset of the explorations")
    p.add_argument("--jobs", metavar="N|auto",
                   help="trials at once, or auto: one per CPU (default: the mission's)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--ray-address", metavar="ADDR", help="a Ray cluster (default: local Ray)")
    p.add_argument("--out", metavar="DIR", help="output folder (default runs/compare-<mission>)")
    p.add_argument("--report-only", action="store_true", help="re-make plots and tables only")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    say.add_log_level(p, "warning")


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
        from mission.mission_file import ARMS
        bad = [x for x in wanted if x not in ARMS]
        if bad or not wanted:
            raise CompareError(f"--explore {args.explore!r}: choose from {', '.join(ARMS)}")
        over["explorations"] = wanted
    if args.jobs is not None:
        try:
            over["jobs"] = parse_jobs(args.jobs, text=True)
        except ValueError:
            raise CompareError(f"--jobs {args.jobs!r}: must be an integer >= 1 or auto") from None
    if args.episodes is not None and args.episodes < 1:
        raise CompareError("--episodes must be >= 1")
    if args.total_steps is not None and args.total_steps < 1:
        raise CompareError("--total-steps must be >= 1")
    return dataclasses.replace(m, **over) if over else m


def run(args: argparse.Namespace) -> int:
    from agent.learn.run_lock import RunLocked
    console = Console()
    say.setup_logging(getattr(args, "log_level", "warning"))
    try:
        return _run(args, console)
    except (CompareError, MissionError, RunLocked) as exc:
        say.error("compare", str(exc))
        return 2
    except OSError as exc:
        from agent.learn.atomic import describe_os_error
        say.error("compare", describe_os_error(exc))
        return 4


def _run(args, console: Console) -> int:
    from agent.learn.run_lock import RunLock
    mission = _mission_for(args)
    n_jobs = resolve_jobs(mission.jobs)
    out = Path(args.out) if args.out else Path("runs") / f"compare-{mission.name}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = RunLock(out, "kestrel compare").acquire()
    except OSError as exc:
        raise CompareError(f"--out {out}: {exc.strerror or exc}") from None
    try:
        return _run_locked(args, console, mission, n_jobs, out)
    finally:
        lock.release()


def _run_locked(args, console: Console, mission, n_jobs: int, out: Path) -> int:
    from agent.learn import atomic
    stop = _Stop()
    code = 0
    if not args.report_only:
        plan_file = out / "plan.json"
        atomic.write_text(plan_file, json.dumps({
            "mission": str(mission.path), "explorations": mission.explorations,
            "seeds": mission.seeds, "episodes": args.episodes, "total_steps": args.total_steps,
            "jobs": n_jobs, "backend": args.backend}, indent=2))
        atomic.write_bytes(out / "mission.toml", Path(mission.path).read_bytes())
        jobs = plan(mission, out, args.episodes, args.total_steps)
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
