"""``kestrel fly``: fly episodes of the avoidance env with a policy and record the results.

Without ``--connect`` a lockstep bridge is started (``BridgeRunner``; ``--clock realtime``: a
real-time one) and supervised: if it crashes, the episode is marked ``bridge_restarted`` and the
run goes on with a new bridge. ``--clock realtime`` flies a vehicle in real time (each step
0.2 s of its clock while the setpoint streams; ``kestrel proxy`` makes its link lossy). With
``--connect`` the vehicle's own clock is heard from its telemetry first
(:mod:`mission.clock_probe`) and flown: a default ``kestrel bridge`` (real time) works as it
is, and a ``--clock`` that disagrees, or a ``--world`` (the vehicle flies its own), is refused.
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
import io
import json
import os
import signal
import socket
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

FIELDS = ("episode", "steps", "reward", "status", "sim_s", "wall_s", "world_seed", "layout_seed")
WORLDS = ("sequence", "test", "validation")
"""``--worlds`` choices."""


class FlyError(RuntimeError):
    """A user-facing error: printed without a traceback, exit code 2."""


class Terminated(BaseException):
    """SIGTERM arrived: unwind (stopping the bridge, closing the files) and exit 143.
    A BaseException, so that no ``except Exception`` on the way swallows it."""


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


# ------------------------------------------------------------------ policies
def make_policy(spec: str, seed: int, n_actions: int, max_altitude_m: float | None = None):
    """random | reactive | a `kestrel train` run directory or checkpoint (.pt: its greedy
    policy) | a TorchScript module path (obs → Q-values, act = argmax). ``max_altitude_m``:
    the flight's ceiling, below which the reactive policy keeps its climbs (0.4 m under it,
    cruising 0.2 m lower still, as its defaults do under the env's 3 m)."""
    from agent.policies import RandomPolicy, ReactivePolicy
    if spec == "random":
        return RandomPolicy(n_actions, seed=seed)
    if spec == "reactive":
        if max_altitude_m is None or max_altitude_m <= 0:
            return ReactivePolicy()
        from agent.policies.reactive import ReactiveConfig
        base = ReactiveConfig()
        climb = min(base.max_climb_altitude_m, max_altitude_m - 0.4)
        return ReactivePolicy(ReactiveConfig(max_climb_altitude_m=climb,
                                             cruise_altitude_m=min(base.cruise_altitude_m,
                                                                   climb - 0.2)))
    path = Path(spec)
    if not path.exists():
        raise FlyError(f"--policy {spec!r}: not 'random', 'reactive', a run directory or an "
                       "existing checkpoint file")
    from agent.learn.checkpoint import CheckpointError
    from agent.learn.policy import GreedyPolicy
    try:
        policy = GreedyPolicy.load(path)
    except CheckpointError as exc:
        if path.is_dir():
            raise FlyError(f"--policy {spec}: {exc}") from None
        return TorchScriptPolicy.load(path)  # not a Kestrel checkpoint: maybe TorchScript
    if policy.net.n_actions != n_actions:
        raise FlyError(f"--policy {spec}: the network has {policy.net.n_actions} actions, "
                       f"the env {n_actions}")
    return policy


class TorchScriptPolicy:
    """A TorchScript module mapping obs (1, stack, H, W) float32 → Q-values (1, n)."""

    def __init__(self, module) -> None:
        self.module = module

    @classmethod
    def load(cls, path: Path) -> "TorchScriptPolicy":
        try:
            import torch
            module = torch.jit.load(str(path), map_location="cpu")
            module.eval()
        except Exception as exc:  # noqa: BLE001 - anything but TorchScript
            raise FlyError(f"{path}: not a TorchScript module ({type(exc).__name__}); "
                           "checkpoint policies arrive with the trainer") from None
        return cls(module)

    def act(self, obs, info) -> int:
        import torch
        with torch.no_grad():
            q = self.module(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
        return int(torch.as_tensor(q).reshape(-1).argmax())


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
def flight_env_config(args, policy_env=None):
    """The EnvConfig of a flight: ``policy_env`` — a trained policy's own training EnvConfig
    (:func:`policy_env_config`: the observations it learnt on) — or the defaults, with this
    command's ``--max-steps`` and ``--clock``."""
    import dataclasses

    from agent.env import EnvConfig
    clock = getattr(args, "clock", "lockstep")
    over = {"max_steps": args.max_steps, "clock": clock}
    if getattr(args, "max_altitude_m", None) is not None:
        over["max_altitude_m"] = float(args.max_altitude_m)
    if policy_env is None:
        return EnvConfig(**over)
    return dataclasses.replace(policy_env, **over)


def policy_env_config(policy, spec: str):
    """The EnvConfig a trained GreedyPolicy learnt on (None for the others); FlyError when its
    stored config does not load."""
    from agent.learn.checkpoint import CheckpointError
    if not hasattr(policy, "train_env_config"):
        return None
    try:
        return policy.train_env_config()
    except CheckpointError as exc:
        raise FlyError(f"--policy {spec}: {exc}") from None


def check_policy_fits(policy, env, spec: str) -> None:
    """FlyError, before anything flies, when a trained network's input is not the env's
    observation (e.g. a policy of a run with another state size or frame stack)."""
    want = getattr(policy, "obs_shape", None)
    got = tuple(env.observation_space.shape)
    if want is not None and tuple(want) != got:
        raise FlyError(f"--policy {spec}: the network takes observations {tuple(want)}, this "
                       f"env gives {got} (its training config is not with it)")


def load_detector(args, env_config):
    """The detector every env of the run shares: NoDetector for --no-detector, else the
    trained PersonDetector (FlyError when it cannot load: no silent flying without it)."""
    from agent.env import DetectorUnavailable, resolve_detector
    try:
        return resolve_detector(False if args.no_detector else "auto",
                                env_config.detector_threads)
    except DetectorUnavailable as exc:
        raise FlyError(str(exc)) from None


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


def fly_episode(env, policy, seed: int, episode: int, video=None, pbar=None,
                layout: int | None = None) -> dict:
    """One episode in world ``seed`` (and layout ``layout``; None: the vehicle's current one);
    returns a row of episodes.csv. LinkLost during reset → status link_lost."""
    from agent.env import EpisodeStatus
    from agent.link import LinkError
    t0 = time.perf_counter()
    steps, total, sim_s = 0, 0.0, 0.0
    status = EpisodeStatus.LINK_LOST
    world_seed, layout_seed = seed, layout
    try:
        obs, info = env.reset(seed=seed, options={"episode": episode, "layout": layout})
        world_seed = info.get("world_seed", seed)
        layout_seed = info.get("layout_seed", layout)
        if video is not None:
            video.add(env.render())
        while True:
            obs, r, term, trunc, info = env.step(policy.act(obs, info))
            steps += 1
            total += r
            sim_s = info.get("sim_time_s", sim_s)
            if video is not None:
                video.add(env.render())
            if pbar is not None:
                pbar.update(1)
            if term or trunc:
                status = info["status"]
                break
    except LinkError:
        status = EpisodeStatus.LINK_LOST
    return {"episode": episode, "steps": steps, "reward": round(total, 4), "status": status.value,
            "sim_s": round(sim_s, 3), "wall_s": round(time.perf_counter() - t0, 3),
            "world_seed": world_seed, "layout_seed": layout_seed}


def _add_counters(total: dict, env) -> None:
    """Add what the env's link counted (``LinkHealth.counters()``: frames whole and dropped by
    reason, packets lost, stale, reordered and bad ones — the numbers behind "no frame that
    failed its checks was used") into the run's ``total``."""
    from agent.env.link_counters import add_counters, env_link_counters
    add_counters(total, env_link_counters(env))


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
    previous = _on_sigterm_raise()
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


def _on_sigterm_raise():
    """SIGTERM → :class:`Terminated` in the main thread (once: a second SIGTERM during the
    clean-up is ignored). Returns the previous handler (None off the main thread)."""
    fired = []

    def handler(signum, frame):
        if not fired:
            fired.append(signum)
            raise Terminated()

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        return None


_UDP_SCHEMES = ("udpin", "udp", "udpout")
_TCP_SCHEMES = ("tcp", "tcpin")


def check_connect_url(url: str) -> str:
    """``--connect`` URL → itself (stripped), or FlyError saying what is wrong with it:
    ``udpin:``/``udp:``/``udpout:HOST:PORT`` (``//`` after the colon allowed),
    ``tcp:``/``tcpin:HOST:PORT``, or a serial device path ``/dev/ttyX[,BAUD]`` (pyserial)."""
    u = url.strip()
    forms = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device /dev/ttyX[,BAUD]"
    scheme, sep, rest = u.partition(":")
    scheme = scheme.lower()
    if sep and scheme in _UDP_SCHEMES + _TCP_SCHEMES:
        host, sep2, port_s = rest.lstrip("/").rpartition(":")
        try:
            port = int(port_s)
        except ValueError:
            port = None
        if not sep2 or port is None:
            raise FlyError(f"--connect {url!r}: expected {scheme}:HOST:PORT")
        if not 1 <= port <= 65535:
            raise FlyError(f"--connect {url!r}: port {port} is not in 1..65535")
        if scheme in ("udpout", "tcp"):
            if not host:
                raise FlyError(f"--connect {url!r}: {scheme} needs a HOST")
            try:
                socket.getaddrinfo(host, port)
            except (socket.gaierror, UnicodeError) as exc:
                raise FlyError(f"--connect {url!r}: unknown host {host!r} "
                               f"({getattr(exc, 'strerror', None) or exc})") from None
        if scheme == "tcp":  # pymavlink would retry and print; say it once
            try:
                socket.create_connection((host, port), timeout=5.0).close()
            except OSError as exc:
                raise FlyError(f"cannot connect to {u}: {exc.strerror or exc}") from None
        return u
    device = u.partition(",")[0]
    if u and (device.startswith("/dev/") or os.path.exists(device)):
        if not os.path.exists(device):
            raise FlyError(f"--connect {url!r}: no such serial device {device}")
        try:
            import serial  # noqa: F401 - what mavutil needs for a serial port
        except ImportError:
            raise FlyError(f"--connect {url!r}: a serial port needs pyserial "
                           "(pip install 'kestrel[serial]')") from None
        return u
    raise FlyError(f"--connect {url!r}: not a connection URL (expected {forms})")


BUILTIN_WORLDS = ("empty", "simple", "complex")
"""The bridge's built-in worlds (``kestrel bridge --world``); anything else is a file."""


def check_world(world: str) -> str:
    """``--world`` → what the bridge is given: a built-in world's name, or an existing file's
    absolute path (the bridge runs in the checkout, not in the caller's folder; a path
    relative to the checkout is passed on as it is). FlyError for anything else, before
    anything is written; whether the file can be flown the bridge says when it starts."""
    from mission.launch import ROOT
    if world in BUILTIN_WORLDS:
        return world
    if Path(world).is_file():
        return str(Path(world).resolve())
    if (ROOT / world).is_file():
        return world
    raise FlyError(f"--world {world!r}: no such world file (built-in worlds: "
                   f"{', '.join(BUILTIN_WORLDS)})")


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


def claim_out(out: Path, fields: tuple[str, ...], overwrite: bool, what: str,
              stale: tuple[str, ...] = ("summary.json",)):
    """Lock the output folder (``agent.learn.run_lock``), refuse one that holds an earlier
    run unless ``overwrite``, then write episodes.csv's header (atomically) and remove the
    ``stale`` results of an earlier run. Returns the lock, held until the caller releases it.
    FlyError (exit 2) naming the cause and the fix."""
    from agent.learn.run_lock import RunLock, RunLocked
    from agent.learn.trainer import count_rows
    try:
        lock = RunLock(out, what).acquire()
    except RunLocked as exc:
        raise FlyError(str(exc)) from None
    except OSError as exc:
        raise FlyError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None
    try:
        n = count_rows(out / "episodes.csv")
        if not overwrite and (n or (out / "summary.json").exists()):
            raise FlyError(f"--out {out} holds an earlier run ({n} episodes): pass --overwrite "
                           "to replace it, or give another --out")
        buf = io.StringIO(newline="")
        csv.DictWriter(buf, fieldnames=fields).writeheader()
        atomic.write_text(out / "episodes.csv", buf.getvalue())
        for name in stale:
            (out / name).unlink(missing_ok=True)
    except OSError as exc:
        lock.release()
        why = exc.strerror or str(exc)
        where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(out) else ""
        raise FlyError(f"--out {out}: cannot write there: {why}{where}") from None
    except BaseException:
        lock.release()
        raise
    return lock


def _prepare_out(args) -> Path:
    """The output folder, locked for this run (``args._out_lock``), with episodes.csv's
    header written (FlyError if it cannot be: a file in the way, no permission, an earlier
    run without --overwrite, another process)."""
    out = Path(args.out or f"runs/fly-{datetime.now():%Y%m%d-%H%M%S}")
    args._out_lock = claim_out(out, FIELDS, args.overwrite, "kestrel fly")
    return out


def _run(args, console: Console) -> int:
    from agent.env import EpisodeStatus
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
    env = None
    flew = False
    link_total: dict = {}  # the link counters of every env of the run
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
        try:
            env = _make_env(url, args, detector, env_config)
        except LinkError as exc:
            raise FlyError(f"cannot connect to {url}: {exc}") from None
        check_policy_fits(policy, env, args.policy)
        flew = True
        pbar = tqdm(total=args.episodes * args.max_steps, unit="step", disable=args.quiet,
                    desc="fly", file=sys.stderr)
        with open(out / "episodes.csv", "a", newline="") as f:  # the header is written
            w = csv.DictWriter(f, fieldnames=FIELDS)
            for ep in range(args.episodes):
                world_seed, layout = episode_worlds(args.worlds, args.seed, ep)
                row = fly_episode(env, policy, world_seed, ep, video, pbar, layout)
                pbar.update(args.max_steps - row["steps"])
                if row["status"] == EpisodeStatus.LINK_LOST.value:
                    # a dead bridge is restarted (episode marked); a live one is reconnected
                    if runner is not None and not runner.alive():
                        row["status"] = EpisodeStatus.BRIDGE_RESTARTED.value
                    _add_counters(link_total, env)
                    env.close()
                    env = None
                    try:
                        if runner is not None:
                            runner.ensure_running()
                        env = _make_env(url, args, detector, env_config)
                    except (BridgeStartError, LinkError) as exc:
                        rows.append(row)
                        w.writerow(row)
                        f.flush()
                        raise FlyError(f"lost the link and could not get it back: {exc}") from None
                rows.append(row)
                w.writerow(row)
                f.flush()
        pbar.close()
    except BaseException:
        if env is not None:
            _add_counters(link_total, env)
            env.close()
            env = None
        if flew:  # interrupted or failed mid-run: the summary of the episodes flown so far
            _write_summary(out, summarise(rows, args, runner.restarts if runner else 0,
                                          link_total), complete=False)
        raise
    finally:
        if env is not None:
            _add_counters(link_total, env)
            env.close()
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
