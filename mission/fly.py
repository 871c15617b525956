"""``kestrel fly``: fly episodes of the avoidance env with a policy and record the results.

Without ``--connect`` a lockstep bridge is started (``BridgeRunner``) and supervised: if it
crashes, the episode is marked ``bridge_restarted`` and the run goes on with a new bridge.
Writes ``OUT/episodes.csv`` (episode, steps, reward, status, sim_s, wall_s, world_seed) and
``OUT/summary.json``; prints a summary table. ``--video FILE``: RGB with the detection box
beside the shaped depth state (MP4 needs an ffmpeg plugin for imageio; else GIF).
"""
from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import time
from datetime import datetime
from pathlib import Path

from rich.console import Console
from rich.table import Table
from tqdm import tqdm

FIELDS = ("episode", "steps", "reward", "status", "sim_s", "wall_s", "world_seed")


class FlyError(RuntimeError):
    """A user-facing error: printed without a traceback, exit code 2."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", default="reactive",
                   help="random | reactive | a kestrel train RUN_DIR or checkpoint .pt | a "
                        "TorchScript file (default reactive)")
    p.add_argument("--world", default="simple",
                   help="empty | simple | complex | world file (own bridge only; default simple)")
    p.add_argument("--seed", type=int, default=0,
                   help="first episode's world seed; episode i uses seed+i (default 0)")
    p.add_argument("--episodes", type=int, default=3, help="number of episodes (default 3)")
    p.add_argument("--max-steps", type=int, default=500, help="steps per episode (default 500)")
    p.add_argument("--connect", metavar="URL", default=None,
                   help="fly an already running lockstep bridge at URL (e.g. udpout:127.0.0.1:14540)")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default runs/fly-<timestamp>)")
    p.add_argument("--video", metavar="FILE", default=None, help="record a video (.mp4 or .gif)")
    p.add_argument("--no-detector", action="store_true", help="fly without the person detector")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


# ------------------------------------------------------------------ policies
def make_policy(spec: str, seed: int, n_actions: int):
    """random | reactive | a `kestrel train` run directory or checkpoint (.pt: its greedy
    policy) | a TorchScript module path (obs → Q-values, act = argmax)."""
    from agent.policies import RandomPolicy, ReactivePolicy
    if spec == "random":
        return RandomPolicy(n_actions, seed=seed)
    if spec == "reactive":
        return ReactivePolicy()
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
            console.print(f"[yellow]MP4 is unavailable (no ffmpeg plugin for imageio: "
                          f"pip install imageio-ffmpeg); writing a GIF instead: {gif}[/]")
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
def _env_config(args):
    from agent.env import EnvConfig
    return EnvConfig(max_steps=args.max_steps)


def _load_detector(args):
    """The detector every env of the run shares: NoDetector for --no-detector, else the
    trained PersonDetector (FlyError when it cannot load: no silent flying without it)."""
    from agent.env import DetectorUnavailable, resolve_detector
    try:
        return resolve_detector(False if args.no_detector else "auto",
                                _env_config(args).detector_threads)
    except DetectorUnavailable as exc:
        raise FlyError(str(exc)) from None


def _make_env(url: str, args, detector):
    """The frame-stacked env (obs (4, 84, 84), newest last) on ``url``; a config the vehicle
    refuses (EnvConfigMismatch) is a FlyError."""
    from agent.env import EnvConfigMismatch, make_avoid_env
    try:
        return make_avoid_env(url, config=_env_config(args), detector=detector,
                              render_mode="rgb_array" if args.video else None)
    except EnvConfigMismatch as exc:
        raise FlyError(f"{url}: {exc}") from None


def fly_episode(env, policy, seed: int, episode: int, video=None, pbar=None) -> dict:
    """One episode; returns a row of episodes.csv. LinkLost during reset → status link_lost."""
    from agent.env import EpisodeStatus
    from agent.link import LinkError
    t0 = time.perf_counter()
    steps, total, sim_s = 0, 0.0, 0.0
    status = EpisodeStatus.LINK_LOST
    world_seed = seed
    try:
        obs, info = env.reset(seed=seed, options={"episode": episode})
        world_seed = info.get("world_seed", seed)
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
            "world_seed": world_seed}


def summarise(rows: list[dict], args, restarts: int) -> dict:
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    rewards = [r["reward"] for r in rows] or [0.0]
    steps = [r["steps"] for r in rows] or [0]
    wall = sum(r["wall_s"] for r in rows)
    return {"policy": args.policy, "world": args.world, "seed": args.seed, "episodes": len(rows),
            "mean_reward": statistics.fmean(rewards), "mean_steps": statistics.fmean(steps),
            "max_steps": args.max_steps, "statuses": statuses,
            "steps_per_s": (sum(steps) / wall) if wall > 0 else 0.0,
            "bridge_restarts": restarts}


def print_summary(console: Console, s: dict, out: Path) -> None:
    t = Table(title=f"kestrel fly — {s['policy']} on {s['world']}")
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
    try:
        return _run(args, console)
    except FlyError as exc:
        console.print(f"[red]kestrel fly: {exc}[/]")
        return 2
    except KeyboardInterrupt:
        console.print("[yellow]kestrel fly: interrupted[/]")
        return 130


def _run(args, console: Console) -> int:
    from agent.env import EpisodeStatus
    from agent.link import LinkError
    from mission.runner import BridgeRunner, BridgeStartError
    if args.episodes < 1:
        raise FlyError("--episodes must be >= 1")
    out = Path(args.out or f"runs/fly-{datetime.now():%Y%m%d-%H%M%S}")
    out.mkdir(parents=True, exist_ok=True)
    policy = make_policy(args.policy, args.seed, 10)
    detector = _load_detector(args)  # before the bridge starts: a missing detector fails fast
    runner = None
    if args.connect is None:
        runner = BridgeRunner(args.world, seed=args.seed, log_path=out / "bridge.log")
        try:
            runner.start()
        except BridgeStartError as exc:
            raise FlyError(str(exc)) from None
    url = args.connect or runner.url
    video = VideoWriter(Path(args.video), 5.0, console) if args.video else None
    rows: list[dict] = []
    env = None
    try:
        try:
            env = _make_env(url, args, detector)
        except LinkError as exc:
            raise FlyError(f"cannot connect to {url}: {exc}") from None
        pbar = tqdm(total=args.episodes * args.max_steps, unit="step", disable=args.quiet,
                    desc="fly", file=sys.stderr)
        with open(out / "episodes.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=FIELDS)
            w.writeheader()
            for ep in range(args.episodes):
                row = fly_episode(env, policy, args.seed + ep, ep, video, pbar)
                pbar.update(args.max_steps - row["steps"])
                if row["status"] == EpisodeStatus.LINK_LOST.value:
                    # a dead bridge is restarted (episode marked); a live one is reconnected
                    if runner is not None and not runner.alive():
                        row["status"] = EpisodeStatus.BRIDGE_RESTARTED.value
                    env.close()
                    env = None
                    try:
                        if runner is not None:
                            runner.ensure_running()
                        env = _make_env(url, args, detector)
                    except (BridgeStartError, LinkError) as exc:
                        rows.append(row)
                        w.writerow(row)
                        raise FlyError(f"lost the link and could not get it back: {exc}") from None
                rows.append(row)
                w.writerow(row)
                f.flush()
        pbar.close()
    finally:
        if env is not None:
            env.close()
        if video is not None:
            video.close()
            console.print(f"video: {video.path}")
        if runner is not None:
            runner.stop()
    s = summarise(rows, args, runner.restarts if runner else 0)
    (out / "summary.json").write_text(json.dumps(s, indent=2))
    print_summary(console, s, out)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel fly", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
