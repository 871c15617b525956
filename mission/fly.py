"""``kestrel fly``: fly episodes of the avoidance env with a policy and record the results.

Without ``--connect`` a lockstep bridge is started (``BridgeRunner``; ``--clock realtime``: a
real-time one) and supervised: if it crashes, the episode is marked ``bridge_restarted`` and the
run goes on with a new bridge. ``--clock realtime`` flies a vehicle in real time (each step
0.2 s of its clock while the setpoint streams; ``kestrel proxy`` makes its link lossy). With
``--connect`` the vehicle's own clock is heard from its telemetry first
(:mod:`mission.clock_probe`) and flown: a default ``kestrel bridge`` (real time) works as it
is, and a ``--clock`` that disagrees, or a ``--world`` (the vehicle flies its own), is refused.
Episodes fly through ``agent.env.EpisodeRunner``, whose link-loss policy is the one of every
command: a reset that loses the link is retried after a reconnect (a dead bridge restarted)
up to 3 times, an episode that ends ``link_lost`` is followed by one.
Writes ``OUT/episodes.csv`` (episode, steps, reward, status, sim_s, wall_s, world_seed,
layout_seed; the header before anything flies, each row as its episode ends) and
``OUT/summary.json`` (also after an interruption, with ``complete`` false); prints a summary
table. ``--worlds``: ``sequence`` (default) flies world seed ``--seed``+i in the bridge's own
layout (layout_seed empty); ``test`` / ``validation`` fly episode j in the held-out world
``agent.learn.world_seeds.test_world_seed(j)`` / ``validation_world_seed(j)`` — as world seed
and layout seed — the worlds a trained policy is tested / validated on. SIGTERM stops the
bridge and exits 143; a SIGKILL takes the bridge down too (``mission.child``).
Everything (the policy file, the detector, the arguments) is checked before ``--out`` is
touched; ``--out`` is locked for the run (a second process is refused naming the holder's
PID) and one that holds an earlier run is refused unless ``--overwrite``.
``--video FILE``: RGB with the detection box beside the shaped depth state (MP4 needs an
ffmpeg plugin for imageio; else GIF).
"""
from __future__ import annotations

import argparse
import csv
import json
import signal
import statistics
import sys
import time
from datetime import datetime
from pathlib import Path

from rich.console import Console
from rich.table import Table
from tqdm import tqdm

from agent.learn import atomic
from mission import cli_output as say
from mission.episode_row import EPISODE_COLUMNS, episode_row
from mission.flight_setup import (FlyError, check_connect_url, check_policy_fits, check_world,
                                  claim_out, flight_env_config, load_detector, make_policy,
                                  policy_env_config)
from mission.sigterm import Terminated, on_sigterm_raise

FIELDS = (*EPISODE_COLUMNS, "layout_seed")
"""episodes.csv: the shared columns (``mission.episode_row``), then the layout seed (empty: the
bridge's own layout)."""
WORLDS = ("sequence", "test", "validation")
"""``--worlds`` choices."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", default="reactive",
                   help="random | reactive | a kestrel train RUN_DIR or checkpoint .pt | a "
                        "TorchScript file (default reactive)")
    p.add_argument("--world", default=None,
                   help="empty | simple | complex | world file: the world of the bridge fly "
                        "starts (default simple; refused with --connect, whose vehicle flies "
                        "its own)")
    p.add_argument("--seed", type=int, default=0,
                   help="the bridge's seed (its layout) and the policy's; with --worlds "
                        "sequence also the first episode's world seed: episode i uses seed+i "
                        "(default 0)")
    p.add_argument("--worlds", choices=WORLDS, default="sequence",
                   help="which worlds the episodes fly: sequence (default; world seed "
                        "--seed+i in the bridge's layout), test or validation (episode j: the "
                        "held-out world agent.learn.world_seeds.test_world_seed(j) / "
                        "validation_world_seed(j), its world and layout seed)")
    p.add_argument("--episodes", type=int, default=3, help="number of episodes (default 3)")
    p.add_argument("--max-steps", type=int, default=500, help="steps per episode (default 500)")
    p.add_argument("--max-altitude-m", type=float, default=None, metavar="M",
                   help="altitude above home that ends an episode out of bounds (default: the "
                        "env's, 3 m; kestrel compare passes its mission's); the reactive "
                        "policy keeps its climbs 0.4 m under it")
    p.add_argument("--connect", metavar="URL", default=None,
                   help="fly an already running bridge (or vehicle) at URL: udpin:0.0.0.0:14540 "
                        "for a default `kestrel bridge` (it sends to 14540, as PX4 SITL), "
                        "udpout:127.0.0.1:PORT for one started with --mavlink "
                        "udpin:127.0.0.1:PORT")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default=None,
                   help="the vehicle's clock: lockstep (one step per setpoint) or realtime "
                        "(setpoints stream, each step waits 0.2 s of the vehicle's clock). "
                        "Without --connect, the clock of the bridge started (default "
                        "lockstep); with --connect, the vehicle's own, heard from its "
                        "telemetry (a flag that disagrees is refused, naming the right one)")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default runs/fly-<timestamp>)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in --out (refused without it)")
    p.add_argument("--video", metavar="FILE", default=None, help="record a video (.mp4 or .gif)")
    p.add_argument("--no-detector", action="store_true", help="fly without the person detector")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    say.add_log_level(p, "warning")


# ------------------------------------------------------------------ video
class VideoWriter:
    """Frames (uint8 HxWx3) → MP4 (imageio-ffmpeg) or GIF (pillow), by the file's suffix."""

    def __init__(self, path: Path, fps: float, console: Console) -> None:
        import imageio.v2 as imageio
        if path.suffix.lower() in (".mp4", ".m4v", ".mov", ".mkv") and not mp4_available():
            gif = path.with_suffix(".gif")
            say.warning("fly", f"MP4 is unavailable (no ffmpeg plugin for imageio: "
                               f"pip install imageio-ffmpeg); writing a GIF instead: {gif}")
            path = gif
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        kw = {"fps": fps} if path.suffix.lower() != ".gif" else {"duration": 1.0 / fps, "loop": 0}
        self._w = imageio.get_writer(str(path), **kw)

    def add(self, frame) -> None:
        self._w.append_data(frame)

    def close(self) -> None:
        self._w.close()


def mp4_available() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401
        return True
    except ImportError:
        return False


# ------------------------------------------------------------------ flying
def _make_env(url: str, args, detector, env_config):
    """The frame-stacked env (obs (stack, H, W), newest last) of ``env_config`` on ``url``; a
    config the vehicle refuses (EnvConfigMismatch) is a FlyError."""
    from agent.env import EnvConfigMismatch, make_avoid_env
    try:
        return make_avoid_env(url, config=env_config, detector=detector,
                              render_mode="rgb_array" if args.video else None)
    except EnvConfigMismatch as exc:
        raise FlyError(f"{url}: {exc}") from None
    except (OSError, ImportError, OverflowError) as exc:  # the transport could not open
        why = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        raise FlyError(f"cannot connect to {url}: {why}") from None


def episode_worlds(worlds: str, seed: int, episode: int) -> tuple[int, int | None]:
    """(world seed, layout seed or None: the bridge's layout) of episode ``episode`` (from 0)
    for ``--worlds`` ``worlds``."""
    if worlds == "sequence":
        return seed + episode, None
    from agent.learn.world_seeds import test_world_seed, validation_world_seed
    s = (test_world_seed if worlds == "test" else validation_world_seed)(episode)
    return s, s


def summarise(rows: list[dict], args, restarts: int, link: dict | None = None) -> dict:
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    rewards = [r["reward"] for r in rows] or [0.0]
    steps = [r["steps"] for r in rows] or [0]
    wall = sum(r["wall_s"] for r in rows)
    return {"policy": args.policy, "world": args.world, "seed": args.seed,
            "connect": getattr(args, "connect", None),
            "worlds": getattr(args, "worlds", "sequence"), "episodes": len(rows),
            "mean_reward": statistics.fmean(rewards), "mean_steps": statistics.fmean(steps),
            "max_steps": args.max_steps, "max_altitude_m": args.max_altitude_m,
            "statuses": statuses,
            "steps_per_s": (sum(steps) / wall) if wall > 0 else 0.0,
            "bridge_restarts": restarts, "clock": getattr(args, "clock", "lockstep"),
            "link": dict(sorted((link or {}).items()))}


def print_summary(console: Console, s: dict, out: Path) -> None:
    where = s["world"] if s.get("world") else f"the vehicle at {s.get('connect')}"
    t = Table(title=f"kestrel fly — {s['policy']} on {where}")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k in ("episodes", "mean_reward", "mean_steps", "steps_per_s", "bridge_restarts"):
        v = s[k]
        t.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    t.add_row("statuses", ", ".join(f"{k}: {v}" for k, v in s["statuses"].items()))
    console.print(t)
    console.print(f"results in {out}")


def run(args: argparse.Namespace) -> int:
    console = Console(stderr=False)
    say.setup_logging(getattr(args, "log_level", "warning"))
    previous = on_sigterm_raise()
    try:
        return _run(args, console)
    except FlyError as exc:
        say.error("fly", str(exc))
        return 2
    except KeyboardInterrupt:
        say.error("fly", "interrupted")
        return 130
    except Terminated:
        say.error("fly", "terminated (SIGTERM)")
        return 128 + signal.SIGTERM
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        lock = getattr(args, "_out_lock", None)
        if lock is not None:
            lock.release()


def connected_clock(url: str, asked: str | None) -> str:
    """The clock to fly the vehicle at ``url`` in: the one it keeps, heard from its
    telemetry (:mod:`mission.clock_probe`), else ``asked``, else lockstep. A ``--clock``
    that disagrees with what was heard is a FlyError naming the flag to give."""
    from mission.clock_probe import probe_vehicle_clock
    heard = probe_vehicle_clock(url).clock
    if heard is None:
        return asked or "lockstep"
    if asked is not None and asked != heard.value:
        if heard.value == "realtime":
            why = ("its clock advanced on its own while nothing stepped it: it runs in real "
                   "time (kestrel bridge's default): pass --clock realtime, or start the "
                   "bridge with --clock lockstep")
        else:
            why = ("its clock stands still until a setpoint steps it: it is a lockstep bridge: "
                   "pass --clock lockstep, or start the bridge with --clock realtime")
        raise FlyError(f"--clock {asked}: the vehicle at {url} disagrees: {why}")
    return heard.value


def _prepare_out(args) -> Path:
    """The output folder, locked for this run (``args._out_lock``), with episodes.csv's
    header written (FlyError if it cannot be: a file in the way, no permission, an earlier
    run without --overwrite, another process)."""
    out = Path(args.out or f"runs/fly-{datetime.now():%Y%m%d-%H%M%S}")
    args._out_lock = claim_out(out, FIELDS, args.overwrite, "kestrel fly")
    return out


def _run(args, console: Console) -> int:
    from agent.env import EpisodeRunner, VehicleLost, VehicleResetUnsupported
    from agent.link import LinkError
    from mission.runner import BridgeRunner, BridgeStartError
    if args.episodes < 1:
        raise FlyError("--episodes must be >= 1")
    if args.max_steps < 1:
        raise FlyError("--max-steps must be >= 1")
    if args.connect is not None:
        args.connect = check_connect_url(args.connect)
        if args.world is not None:
            raise FlyError(f"--world {args.world} names the world of the bridge kestrel fly "
                           f"starts; the vehicle at --connect {args.connect} flies its own "
                           f"(start it with --world {args.world}): drop --world")
        args.clock = connected_clock(args.connect, args.clock)
    else:
        args.world = args.world or "simple"
        args._bridge_world = check_world(args.world)
        args.clock = args.clock or "lockstep"
    policy = make_policy(args.policy, args.seed, 10, args.max_altitude_m)  # checked before --out
    env_config = flight_env_config(args, policy_env_config(policy, args.policy))
    detector = load_detector(args, env_config)  # before the bridge: a missing one fails fast
    out = _prepare_out(args)  # episodes.csv's header is on disk before anything flies
    runner = None
    video = None
    rows: list[dict] = []
    episodes = None
    flew = False
    link_total: dict = {}  # the link counters of every env of the run

    def bring_back() -> bool:
        """After a lost link: a dead bridge is started again (True: the episode is marked
        bridge_restarted); a live one is only reconnected (the runner builds a new env)."""
        return runner is not None and runner.ensure_running()

    try:
        if args.connect is None:
            runner = BridgeRunner(args._bridge_world, seed=args.seed,
                                  log_path=out / "bridge.log", clock=args.clock)
            try:
                runner.start()
            except BridgeStartError as exc:
                raise FlyError(str(exc)) from None
        url = args.connect or runner.url
        if args.video:
            try:
                video = VideoWriter(Path(args.video), 5.0, console)
            except OSError as exc:
                raise FlyError(f"--video {args.video}: {exc.strerror or exc}") from None
        episodes = EpisodeRunner(lambda: _make_env(url, args, detector, env_config), bring_back)
        try:
            env = episodes.open()
        except LinkError as exc:
            raise FlyError(f"cannot connect to {url}: {exc}") from None
        check_policy_fits(policy, env, args.policy)
        flew = True
        pbar = tqdm(total=args.episodes * args.max_steps, unit="step", disable=args.quiet,
                    desc="fly", file=sys.stderr)

        def watch(obs, reward, info) -> None:
            if video is not None:
                video.add(episodes.env.render())
            if reward is not None:
                pbar.update(1)

        with open(out / "episodes.csv", "a", newline="") as f:  # the header is written
            w = csv.DictWriter(f, fieldnames=FIELDS)

            def record(ep: int, result, layout: int | None) -> None:
                row = episode_row(ep, result) | {
                    "layout_seed": result.info.get("layout_seed", layout)}
                rows.append(row)
                w.writerow(row)
                f.flush()

            for ep in range(args.episodes):
                world_seed, layout = episode_worlds(args.worlds, args.seed, ep)
                try:
                    res = episodes.run(policy.act, world_seed, on_step=watch,
                                       options={"episode": ep, "layout": layout})
                except VehicleLost as exc:
                    if exc.result is not None:
                        record(ep, exc.result, layout)
                    raise FlyError(str(exc)) from None
                except VehicleResetUnsupported as exc:
                    raise FlyError(f"{url}: {exc}") from None
                pbar.update(args.max_steps - res.steps)
                record(ep, res, layout)
        pbar.close()
    except BaseException:
        if episodes is not None:
            link_total = episodes.link_totals()
            episodes.close()
            episodes = None
        if flew:  # interrupted or failed mid-run: the summary of the episodes flown so far
            _write_summary(out, summarise(rows, args, runner.restarts if runner else 0,
                                          link_total), complete=False)
        raise
    finally:
        if episodes is not None:
            link_total = episodes.link_totals()
            episodes.close()
        if video is not None:
            video.close()
            console.print(f"video: {video.path}")
        if runner is not None:
            runner.stop()
    s = summarise(rows, args, runner.restarts if runner else 0, link_total)
    _write_summary(out, s, complete=True)
    print_summary(console, s, out)
    return 0


_STARTED = (time.time(), time.process_time())
"""When this process imported the command (the start of its provenance's wall and CPU time)."""


def _write_summary(out: Path, s: dict, complete: bool) -> None:
    from mission.provenance import provenance
    s = dict(s, complete=complete, provenance=provenance(*_STARTED))
    try:
        atomic.write_text(out / "summary.json", json.dumps(s, indent=2))
    except OSError:
        if complete:
            raise FlyError(f"--out {out}: cannot write summary.json") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel fly", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
