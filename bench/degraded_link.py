"""Benchmark: ``kestrel fly --connect`` in real time through a clean and a degraded link.

For each condition a fresh ``kestrel bridge --clock realtime`` (simple world) runs behind a
``kestrel proxy`` — clean: no impairment (the same path, one hop more than a direct link);
degraded: ``--loss 0.2 --dup 0.05 --reorder 0.05 --jitter-ms 50`` by default — and ``kestrel
fly --clock realtime --connect`` flies the same episodes (same seeds, reactive policy, no
detector unless ``--detector``). Prints per condition: episodes, how they ended, the share
that ended for a flight reason (collision, time limit, out of bounds — not LINK_LOST, not a
mode lost to a failsafe), steps/s, and what the agent's link counted (frames whole and dropped
by reason, packets lost / duplicated / reordered, stale and out-of-order packets dropped); and
the degraded flight-reason rate over the clean one (goal ≥ 0.95).

Usage: ``python bench/degraded_link.py [--episodes 20] [--max-steps 100] [--loss 0.2]
[--dup 0.05] [--reorder 0.05] [--jitter-ms 50] [--seed 0] [--json FILE]``.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mission import child  # noqa: E402
from mission.launch import BridgeProcess, LaunchConfig, free_udp_port  # noqa: E402

FLIGHT_REASONS = ("collision", "time_limit", "out_of_bounds")


def _popen(*args: str, log=None) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "mission.cli", *args], cwd=ROOT, env=env,
                            stdout=log or subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(p: subprocess.Popen) -> str:
    return child.stop(p, 20.0)


def run_condition(name: str, proxy_args: list[str], a, out_dir: Path) -> dict:
    proxy_port = free_udp_port()
    bridge = BridgeProcess(LaunchConfig(
        args=("--world", a.world, "--clock", "realtime", "--render-threads", "1"),
        start_timeout_s=120.0, stop_timeout_s=20.0))
    port = bridge.port
    proxy = None
    try:
        bridge.start()
        proxy = _popen("proxy", "--listen", f"udpin:127.0.0.1:{proxy_port}",
                       "--to", f"udpout:127.0.0.1:{port}", "--seed", str(a.seed), *proxy_args)
        out = out_dir / name
        t0 = time.monotonic()
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        fly = subprocess.run(
            [sys.executable, "-m", "mission.cli", "fly", "--quiet", "--policy", a.policy,
             "--clock", "realtime", "--connect", f"udpout:127.0.0.1:{proxy_port}",
             "--episodes", str(a.episodes), "--max-steps", str(a.max_steps),
             "--seed", str(a.seed), "--out", str(out)] + ([] if a.detector else ["--no-detector"]),
            cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.monotonic() - t0
        if fly.returncode != 0:
            raise RuntimeError(f"kestrel fly exited {fly.returncode}: {fly.stdout}{fly.stderr}")
    finally:
        proxy_out = _stop(proxy) if proxy is not None else ""
        bridge.stop()
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    summary = json.loads((out / "summary.json").read_text())
    m = re.search(r"kestrel proxy: stopped; (\{.*\})", proxy_out)
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    flight = sum(statuses.get(k, 0) for k in FLIGHT_REASONS)
    return {"name": name, "proxy": proxy_args, "episodes": len(rows), "statuses": statuses,
            "flight_reason_rate": flight / len(rows) if rows else 0.0,
            "steps": sum(int(r["steps"]) for r in rows),
            "steps_per_s": summary["steps_per_s"], "wall_s": wall,
            "mean_reward": summary["mean_reward"], "link": summary["link"],
            "proxy_stats": json.loads(m.group(1)) if m else {}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--max-steps", type=int, default=100)
    p.add_argument("--world", default="simple")
    p.add_argument("--policy", default="reactive")
    p.add_argument("--detector", action="store_true", help="fly with the person detector")
    p.add_argument("--loss", default="0.2")
    p.add_argument("--dup", default="0.05")
    p.add_argument("--reorder", default="0.05")
    p.add_argument("--jitter-ms", default="50")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="FILE")
    a = p.parse_args(argv)
    degraded = ["--loss", a.loss, "--dup", a.dup, "--reorder", a.reorder, "--jitter-ms", a.jitter_ms]
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="kestrel-degraded-") as tmp:
        res = [run_condition("clean", [], a, Path(tmp)),
               run_condition("degraded", degraded, a, Path(tmp))]
    ratio = (res[1]["flight_reason_rate"] / res[0]["flight_reason_rate"]
             if res[0]["flight_reason_rate"] else float("nan"))
    print(f"\nmachine: {platform.machine()}, {os.cpu_count()} cores, load {load0:.1f} → "
          f"{os.getloadavg()[0]:.1f}; {a.episodes} episodes × ≤ {a.max_steps} steps, "
          f"{a.world} world, {a.policy} policy, seeds {a.seed}…{a.seed + a.episodes - 1}\n")
    keys = ["frames_ok", "frame_drops", "packets_lost", "packets_duplicated",
            "packets_reordered", "heartbeat_losses", "packets_stale_after_reset",
            "telemetry_out_of_order"]
    drop_keys = sorted({k for r in res for k, v in r["link"].items()
                        if k.startswith("frame_drops_") and v})
    print("| | " + " | ".join(r["name"] + (" (" + " ".join(r["proxy"]) + ")" if r["proxy"] else "")
                                for r in res) + " |")
    print("|---|" + "---|" * len(res))
    lines = [("episodes", lambda r: str(r["episodes"])),
             ("statuses", lambda r: ", ".join(f"{k} {v}" for k, v in sorted(r["statuses"].items()))),
             ("ended for a flight reason", lambda r: f"{r['flight_reason_rate']:.0%}"),
             ("steps (steps/s)", lambda r: f"{r['steps']} ({r['steps_per_s']:.2f})"),
             ("mean reward", lambda r: f"{r['mean_reward']:.2f}")]
    lines += [(k, (lambda k: lambda r: f"{r['link'].get(k, 0):,}")(k)) for k in keys + drop_keys]
    lines += [("proxy: dropped up / down", lambda r: f"{r['proxy_stats'].get('up', {}).get('dropped', 0):,} / "
                                                     f"{r['proxy_stats'].get('down', {}).get('dropped', 0):,}")]
    for label, f in lines:
        print(f"| {label} | " + " | ".join(f(r) for r in res) + " |")
    print(f"\ndegraded / clean flight-reason rate: {ratio:.3f} (goal ≥ 0.95)")
    if a.json:
        Path(a.json).write_text(json.dumps({"conditions": res, "ratio": ratio}, indent=2))
    return 0 if ratio >= 0.95 else 1


if __name__ == "__main__":
    sys.exit(main())
