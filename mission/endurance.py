"""``kestrel endurance``: SITL-style long runs in real time — link, memory, failsafes.

Starts its own bridge in **real time** (``--clock realtime`` ×1, supervised by
``BridgeRunner``; or flies ``--connect URL``), and flies the avoidance env episode after
episode through the agent's real-time link (``mission.realtime_steps``: one env step per
``step_s`` = 0.2 s, the setpoint streamed at 20 Hz in between, as PX4 wants) with
``kestrel fly``'s policies (reactive, random, a ``kestrel train`` run directory or checkpoint)
and detector (``mission.flight_setup``), for ``--minutes``, each episode through
``agent.env.EpisodeRunner`` (its one link-loss policy: a lost link is followed by a
reconnect, a dead bridge restarted first). Every ``--sample-s`` it writes a row of
``OUT/endurance.csv`` (``mission.endurance_record.FIELDS``: link health counters, setpoint jitter, frame drops,
latency and age, RSS and CPU of both processes, failsafe events, episode statuses); also
``OUT/episodes.csv``, ``OUT/events.csv`` (STATUSTEXTs, mode changes, heartbeat losses,
restarts), ``OUT/summary.json``, ``OUT/endurance.png`` and the bridge's log, and prints a
summary table that flags a memory growth above ``--max-rss-growth-mb-per-h`` (linear fit after
the warm-up) and link failures.

``--mission endurance`` (or a mission file) takes the values of the mission's ``[endurance]``
table (``DEFAULTS``' keys) for the flags not given.

``--monitor-only`` flies nothing: it records the link and the agent process for ``--minutes``
— what works against a vehicle that cannot be reset (PX4 SITL, a real vehicle), which the
env refuses to fly episodes on.

Exit codes: 0 run complete, nothing flagged; 2 bad arguments, or a vehicle that cannot be
flown (one line); 3 run complete but flagged (memory growth, link failure); 130 SIGINT;
143 SIGTERM. Interrupted or not, the files are written (``summary.json``'s ``complete`` says
whether the run reached its end). The bridge dies with this process, even on SIGKILL
(``mission.child``).

As ``kestrel fly``: everything is checked before ``--out`` is touched, ``--out`` is locked for
the run, and one that holds an earlier run is refused unless ``--overwrite``.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

from rich.console import Console
from tqdm import tqdm

from agent.learn import atomic
from mission import cli_output as say
from mission.endurance_record import EPISODE_FIELDS, Recorder, judge, plot, print_summary, summarise
from mission.episode_row import episode_row
from mission.flight_setup import (FlyError, check_connect_url, check_policy_fits, check_world,
                                  claim_out, flight_env_config, load_detector, make_policy,
                                  policy_env_config)
from mission.realtime_steps import RealtimeStepper, RunDeadline, realtime_link_config
from mission.sigterm import Terminated, on_sigterm_raise

EXIT_OK, EXIT_USAGE, EXIT_FLAGGED = 0, 2, 3
_STARTED = (time.time(), time.process_time())
"""When this process imported the command (the start of its provenance's wall and CPU time)."""

DEFAULT_THRESHOLD_MB_PER_H = 20.0


DEFAULTS = {"minutes": 30.0, "policy": "reactive", "world": "simple", "seed": 0,
            "max_steps": 500, "sample_s": 10.0,
            "max_rss_growth_mb_per_h": DEFAULT_THRESHOLD_MB_PER_H, "warmup_s": None,
            "connect": None, "monitor_only": False, "no_detector": False}
"""The flags a mission file's ``[endurance]`` table may set (same names, ``_`` or ``-``), with
their defaults: a flag given on the command line wins over the mission (a flag left at its
default counts as not given)."""

_TYPES = {"minutes": float, "policy": str, "world": str, "seed": int, "max_steps": int,
          "sample_s": float, "max_rss_growth_mb_per_h": float, "warmup_s": float,
          "connect": str, "monitor_only": bool, "no_detector": bool}
_KINDS = {bool: "true or false", float: "a number", int: "an integer", str: "a string"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = DEFAULTS
    p.add_argument("--mission", metavar="NAME|FILE", default=None,
                   help="take the flags' values from a mission's [endurance] table (shipped: "
                        "endurance; or a .toml file); flags given here win")
    p.add_argument("--minutes", type=float, default=d["minutes"],
                   help="how long to fly, wall minutes (default 30)")
    p.add_argument("--policy", default=d["policy"],
                   help="random | reactive | a kestrel train RUN_DIR or checkpoint .pt | a "
                        "TorchScript file (default reactive)")
    p.add_argument("--world", default=d["world"],
                   help="empty | simple | complex | world file (own bridge only; default simple)")
    p.add_argument("--seed", type=int, default=d["seed"],
                   help="first episode's world seed; episode i uses seed+i (default 0)")
    p.add_argument("--max-steps", type=int, default=d["max_steps"],
                   help="steps per episode (default 500)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default runs/endurance-<timestamp>)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in --out (refused without it)")
    p.add_argument("--sample-s", type=float, default=d["sample_s"],
                   help="wall seconds between rows of endurance.csv (default 10)")
    p.add_argument("--max-rss-growth-mb-per-h", type=float,
                   default=d["max_rss_growth_mb_per_h"], metavar="X",
                   help="flag a process whose RSS grows faster than X MB per hour after the "
                        f"warm-up (default {DEFAULT_THRESHOLD_MB_PER_H:g})")
    p.add_argument("--warmup-s", type=float, default=d["warmup_s"],
                   help="seconds left out of the memory fit (default: 20%% of the run, at "
                        "most 120)")
    p.add_argument("--connect", metavar="URL", default=d["connect"],
                   help="fly (or with --monitor-only watch) a running real-time vehicle at URL "
                        "instead of starting a bridge: udpin:0.0.0.0:14540 for a default "
                        "`kestrel bridge` or PX4 SITL (they send to 14540), "
                        "udpout:127.0.0.1:PORT for a bridge started with --mavlink "
                        "udpin:127.0.0.1:PORT")
    p.add_argument("--connect-timeout-s", type=float, default=60.0,
                   help="seconds to wait for the vehicle's first heartbeat (default 60)")
    p.add_argument("--monitor-only", action="store_true",
                   help="fly nothing: record the link and the processes (a vehicle that "
                        "cannot be reset: PX4 SITL, a real one)")
    p.add_argument("--no-detector", action="store_true", help="fly without the person detector")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    say.add_log_level(p, "warning")


def apply_mission(args) -> None:
    """``--mission``: its ``[endurance]`` values into ``args`` where no flag was given
    (FlyError naming the file and the key for a bad mission)."""
    if not getattr(args, "mission", None):
        return
    from mission.mission_file import MissionError, load_mission
    try:
        m = load_mission(args.mission)
    except MissionError as exc:
        raise FlyError(str(exc)) from None
    for key, v in m.endurance.items():
        k = key.replace("-", "_")
        typ = _TYPES.get(k)
        if typ is None:
            raise FlyError(f"{m.path}: endurance.{key}: unknown key (known: "
                           f"{', '.join(sorted(_TYPES))})")
        if typ is bool:
            ok = isinstance(v, bool)
        elif typ is float:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        else:
            ok = isinstance(v, typ) and not isinstance(v, bool)
        if not ok:
            raise FlyError(f"{m.path}: endurance.{key} = {v!r}: must be {_KINDS[typ]}")
        if getattr(args, k) == DEFAULTS[k]:
            setattr(args, k, float(v) if typ is float else v)


class _StopRun(Exception):
    """The link is gone for good: end the run (flagged)."""


def _check_args(args) -> None:
    apply_mission(args)
    for name, lo in (("minutes", 0.0), ("sample_s", 0.0)):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > lo):
            raise FlyError(f"--{name.replace('_', '-')} must be a number > {lo:g}, got {v:g}")
    if args.sample_s < 0.5:
        raise FlyError(f"--sample-s must be >= 0.5, got {args.sample_s:g}")
    if not (math.isfinite(args.max_rss_growth_mb_per_h) and args.max_rss_growth_mb_per_h > 0):
        raise FlyError("--max-rss-growth-mb-per-h must be a number > 0, got "
                       f"{args.max_rss_growth_mb_per_h:g}")
    if args.warmup_s is None:
        args.warmup_s = min(120.0, 0.2 * args.minutes * 60.0)
    elif not (math.isfinite(args.warmup_s) and args.warmup_s >= 0):
        raise FlyError(f"--warmup-s must be a number >= 0, got {args.warmup_s:g}")
    if args.max_steps < 1:
        raise FlyError("--max-steps must be >= 1")
    if not (math.isfinite(args.connect_timeout_s) and args.connect_timeout_s > 0):
        raise FlyError("--connect-timeout-s must be > 0")
    if args.connect is not None:
        args.connect = check_connect_url(args.connect)
        if args.world != DEFAULTS["world"]:
            raise FlyError(f"--world {args.world} names the world of the bridge kestrel "
                           f"endurance starts; the vehicle at --connect {args.connect} flies "
                           f"its own (start it with --world {args.world}): drop --world")
    else:
        args._bridge_world = check_world(args.world)
    args.clock = "realtime"  # the env's config (where it has a clock): a real-time vehicle


def _prepare_out(args) -> Path:
    """The output folder, locked for this run (``args._out_lock``), episodes.csv's header
    written, no stale results of an earlier run (refused without --overwrite)."""
    out = Path(args.out or f"runs/endurance-{datetime.now():%Y%m%d-%H%M%S}")
    args._out_lock = claim_out(out, EPISODE_FIELDS, args.overwrite, "kestrel endurance",
                               stale=("summary.json", "endurance.png"))
    return out


def _open_link(url: str, timeout_s: float, step_s: float = 0.2):
    """The agent's real-time link to ``url``, connected (FlyError if not)."""
    from agent.link import LinkError, open_link
    try:
        link = open_link(realtime_link_config(url, step_s))
    except (OSError, ValueError) as exc:
        raise FlyError(f"cannot connect to {url}: {getattr(exc, 'strerror', None) or exc}") \
            from None
    try:
        link.connect(timeout_s=timeout_s)
    except LinkError as exc:
        link.close()
        raise FlyError(f"cannot connect to {url}: {exc}") from None
    except BaseException:
        link.close()
        raise
    return link


def _check_realtime(link, url: str, wait_s: float = 5.0) -> None:
    """A real-time vehicle streams LOCAL_POSITION_NED; a lockstep bridge sends nothing
    between steps (FlyError: endurance flies real time only)."""
    deadline = time.monotonic() + wait_s
    seen = set()
    while time.monotonic() < deadline:
        ms = link.telemetry().local.time_boot_ms
        if ms:
            seen.add(ms)
        if len(seen) >= 3:
            return
        time.sleep(0.05)
    raise FlyError(f"{url}: no telemetry stream (LOCAL_POSITION_NED) within {wait_s:g} s — a "
                   "lockstep bridge? kestrel endurance flies a real-time vehicle "
                   "(kestrel bridge --clock realtime)")


class Endurance:
    """One endurance run (see the module docstring); :meth:`run` → exit code."""

    def __init__(self, args, console: Console) -> None:
        self.args = args
        self.console = console
        self.out: Path | None = None
        self.runner = None
        self.link = None
        self.stepper = None
        self.recorder = None
        self.episodes = None  #: the EpisodeRunner flying the env over the stepper
        self.policy = None
        self.detector = None
        self.pbar = None
        self.unrecoverable: str | None = None
        self.env_config = None
        self._bar_t = 0.0
        self._episodes_f = None

    # ------------------------------------------------------------------ set-up
    def setup(self) -> None:
        from mission.runner import BridgeRunner, BridgeStartError
        args = self.args
        _check_args(args)
        policy_env = None
        if not args.monitor_only:
            self.policy = make_policy(args.policy, args.seed, 10)
            policy_env = policy_env_config(self.policy, args.policy)
        cfg = self.env_config = flight_env_config(args, policy_env)
        if not args.monitor_only:
            self.detector = load_detector(args, cfg)  # before the bridge: fail fast
        self.out = _prepare_out(args)  # everything checked before the output is touched
        if args.connect is None:
            self.runner = BridgeRunner(args._bridge_world, seed=args.seed, clock="realtime",
                                       log_path=self.out / "bridge.log")
            try:
                self.runner.start()
            except BridgeStartError as exc:
                raise FlyError(str(exc)) from None
        url = self.url
        self.link = _open_link(url, args.connect_timeout_s, cfg.step_s)
        if not args.monitor_only:
            _check_realtime(self.link, url)
        self.stepper = RealtimeStepper(self.link, step_s=cfg.step_s)
        if not args.monitor_only:
            from agent.env import EpisodeRunner
            self.episodes = EpisodeRunner(self._make_env, self._reconnect)
            check_policy_fits(self.policy, self.episodes.open(), args.policy)
        t0 = time.monotonic()
        self.stepper.deadline_s = t0 + args.minutes * 60.0
        self.recorder = Recorder(self.out, args.sample_s, self.stepper, os.getpid(),
                                 self._bridge_pid, t0=t0).start()
        self.pbar = tqdm(total=round(args.minutes * 60), unit="s", desc="endurance",
                         disable=args.quiet, file=sys.stderr)

    @property
    def url(self) -> str:
        return self.args.connect or self.runner.url

    def _make_env(self):
        """The avoidance env over the stepper (whichever link it flies now); FlyError for a
        vehicle that refuses its config or does not answer."""
        from agent.env import EnvConfigMismatch, make_avoid_env
        from agent.link import LinkError
        try:
            return make_avoid_env(self.stepper, config=self.env_config,
                                  detector=self.detector)
        except (EnvConfigMismatch, LinkError) as exc:
            raise FlyError(f"{self.url}: {exc}") from None

    def _bridge_pid(self) -> int | None:
        r = self.runner
        return r.proc.pid if r is not None and r.proc is not None and r.alive() else None

    # ------------------------------------------------------------------ flying
    def fly(self) -> None:
        if self.args.monitor_only:
            self._monitor()
            return
        from agent.env import EpisodeEnd, VehicleLost, VehicleResetUnsupported
        self._episodes_f = open(self.out / "episodes.csv", "a", newline="")
        w = csv.DictWriter(self._episodes_f, fieldnames=EPISODE_FIELDS)

        def record(ep: int, result, start_s: float) -> None:
            row = episode_row(ep, result) | {"start_s": round(start_s, 3)}
            w.writerow(row)
            self._episodes_f.flush()
            self.recorder.episode_done(row)
            self._bar(row["status"], force=True)

        ep = 0
        while time.monotonic() < self.stepper.deadline_s:
            self.recorder.episode = ep
            start_s = self.recorder.elapsed_s()
            try:
                # cut at the run's deadline (RunDeadline out of a step): status running
                res = self.episodes.run(self.policy.act, self.args.seed + ep,
                                        options={"episode": ep}, stop_on=(RunDeadline,),
                                        on_step=lambda obs, reward, info: self._bar())
            except VehicleResetUnsupported:
                raise FlyError(f"{self.url}: the vehicle refused the Kestrel sim reset (a real "
                               "PX4 or ArduPilot?): episodes need a Kestrel bridge; "
                               "--monitor-only records the link without flying") from None
            except VehicleLost as exc:
                if exc.result is not None:
                    record(ep, exc.result, start_s)
                self.unrecoverable = str(exc)
                self.recorder.event("link_unrecoverable", str(exc.__cause__ or exc))
                raise _StopRun() from None
            finally:
                self.stepper.hold_still()
            record(ep, res, start_s)
            if res.end is EpisodeEnd.STOPPED:
                break  # cut by the end of the run
            ep += 1

    def _reconnect(self) -> bool:
        """After a lost link (the runner's ``recover``): restart a dead bridge, open a new
        link for the stepper; True when the bridge had died."""
        from mission.runner import BridgeStartError
        rec = self.recorder
        dead = self.runner is not None and not self.runner.alive()
        if dead:
            rec.bridge_restarts += 1
            rec.event("bridge_restarted", f"bridge exit code {self.runner.proc.poll()}")
        old = self.link
        rec.replace_link(None)
        self.link = None
        old.close()
        try:
            if self.runner is not None:
                self.runner.ensure_running()
        except BridgeStartError as exc:
            raise FlyError(str(exc)) from None
        self.link = _open_link(self.url, self.args.connect_timeout_s, self.env_config.step_s)
        rec.replace_link(self.link)
        rec.reconnects += 1
        rec.event("reconnect", self.url)
        return dead

    def _monitor(self) -> None:
        while (left := self.stepper.deadline_s - time.monotonic()) > 0:
            time.sleep(min(1.0, left))
            if self.runner is not None and not self.runner.alive():
                self.recorder.bridge_restarts += 1
                self.recorder.event("bridge_restarted",
                                    f"bridge exit code {self.runner.proc.poll()}")
                self.runner.ensure_running()
            self._bar()

    def _bar(self, status: str | None = None, force: bool = False) -> None:
        now = time.monotonic()
        if self.pbar is None or (not force and now - self._bar_t < 1.0):
            return
        self._bar_t = now
        self.pbar.n = min(self.pbar.total, int(self.recorder.elapsed_s()))
        if status is not None:
            self.pbar.set_postfix(episodes=self.recorder.episodes, last=status, refresh=False)
        self.pbar.refresh()

    # ------------------------------------------------------------------ wrap-up
    def wrap_up(self, code: int, complete: bool) -> int:
        """Stop everything, write summary.json / endurance.png, print the table; the exit
        code (3 for a flagged run that would otherwise exit 0)."""
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a 2nd Ctrl-C: files first
        try:
            if self.pbar is not None:
                self._bar(force=True)
                self.pbar.close()
            if self.stepper is not None:
                self.stepper.hold_still()
            s = None
            if self.recorder is not None:
                rec = self.recorder
                duration = rec.elapsed_s()
                rec.stop()
                samples = rec.rows()
                growth, flags = judge(samples, rec.statuses,
                                      self.args.max_rss_growth_mb_per_h, self.args.warmup_s,
                                      self.unrecoverable)
                if code == EXIT_OK and flags:
                    code = EXIT_FLAGGED
                s = summarise(rec, samples, self.args, growth, flags, complete, duration, code)
                from mission.provenance import provenance
                s["provenance"] = provenance(*_STARTED)
                try:
                    atomic.write_text(self.out / "summary.json", json.dumps(s, indent=2))
                    what = "monitor only" if self.args.monitor_only else self.args.policy
                    plot(samples, self.out / "endurance.png",
                         f"kestrel endurance — {what}, {duration / 60:.1f} min")
                except OSError as exc:
                    say.error("endurance", f"cannot write results: {exc}")
            self._close()
            if s is not None:
                print_summary(self.console, s, self.out)
            return code
        finally:
            signal.signal(signal.SIGINT, old_int)

    def _close(self) -> None:
        if self._episodes_f is not None:
            self._episodes_f.close()
        if self.episodes is not None:
            self.episodes.close()
        if self.link is not None:
            self.link.close()
        if self.runner is not None:
            self.runner.stop()


def run(args: argparse.Namespace) -> int:
    console = Console(stderr=False)
    say.setup_logging(getattr(args, "log_level", "warning"))
    previous = on_sigterm_raise()
    e = Endurance(args, console)
    code, complete, error = EXIT_OK, False, None
    try:
        try:
            e.setup()
            e.fly()
            complete = True
        except FlyError as exc:
            code, error = EXIT_USAGE, str(exc)
        except _StopRun:
            code = EXIT_FLAGGED
        except KeyboardInterrupt:
            code = 130
            say.error("endurance", "interrupted")
        except Terminated:
            code = 128 + signal.SIGTERM
            say.error("endurance", "terminated (SIGTERM)")
        code = e.wrap_up(code, complete)
        if error is not None:
            say.error("endurance", str(error))
        return code
    except KeyboardInterrupt:
        return 130
    except Terminated:
        return 128 + signal.SIGTERM
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        lock = getattr(args, "_out_lock", None)
        if lock is not None:
            lock.release()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel endurance", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
