"""Benchmark: hostile input at scale against a bridge process, through real UDP.

A ground station latches the bridge's ``udpin`` endpoint, keeps its heartbeat and has a probe
command answered every 0.25 s, while it and a stranger socket send N datagrams of a seeded
hostile mix (tests/fuzz.py: random bytes; valid MAVLink 2 packets of every message the bridge
handles with random and extreme values; random payloads with good CRCs; unknown ids;
truncated, bit-flipped, wrong-CRC, MAVLink 1; with ``--signing``: wrongly signed, unsigned,
replayed, stale, forged). Half come from the partner's own socket — only those are parsed and
reach the handlers; the stranger's are dropped unread.

Prints a table: datagrams, datagrams/s, kernel drops, heartbeats and the longest gap, probes
answered and their latency, commands answered FAILED, the bridge's own counters (printed by it
on exit), RSS after the warm-up and at the end. Exit status 1 if a check failed (a crash, a
hang, a missing heartbeat or answer, the partner taken, RSS grown past the tolerance).

Usage: ``python bench/fuzz.py [--datagrams 1000000] [--clock realtime|lockstep] [--signing]
[--seed N] [--json FILE]``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fuzz import fuzz_bridge  # noqa: E402 - the fuzzer is the e2e test's helper too

RSS_TOLERANCE_KIB = 8 * 1024


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--datagrams", type=int, default=100_000, help="datagrams to send (default 100000)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--world", default="simple")
    p.add_argument("--signing", action="store_true", help="run the bridge with a signing key")
    p.add_argument("--no-camera", action="store_true")
    p.add_argument("--seed", type=int, default=10)
    p.add_argument("--partner-share", type=float, default=0.5,
                   help="share of the datagrams sent from the partner's own socket (default 0.5)")
    p.add_argument("--warmup", type=int, default=None,
                   help="datagrams before the 'before' RSS sample (default 5 %%, at least 2000)")
    p.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    a = p.parse_args(argv)
    args = ["--world", a.world, "--clock", a.clock] + (["--no-camera"] if a.no_camera else [])
    t0 = time.monotonic()
    rep = fuzz_bridge(a.datagrams, bridge_args=tuple(args), seed=a.seed, signing=a.signing,
                      partner_share=a.partner_share, warmup=a.warmup,
                      progress=lambda n: print(f"  … {n:,} sent ({time.monotonic() - t0:.0f} s)",
                                               file=sys.stderr, flush=True))
    s = rep.stats
    checks = {
        "bridge alive, clean exit": rep.alive and not rep.hung and rep.exit_code == 0,
        "no handler errors": s.get("handler_errors", -1) == 0,
        "no command answered FAILED": not rep.failed_acks,
        "heartbeat gap < 2.5 s": rep.max_heartbeat_gap_s < 2.5,
        "every probe answered": rep.probes_sent > 0 and rep.probes_answered == rep.probes_sent,
        "partner kept": s.get("partners") == 1 and rep.stranger_received == 0,
        "sim reset + probe after the fuzz": rep.final_check == "ok",
        f"RSS growth < {RSS_TOLERANCE_KIB // 1024} MiB": rep.rss_growth_kib < RSS_TOLERANCE_KIB,
    }
    rows = [
        ("machine", f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                    f"load {os.getloadavg()[0]:.1f}"),
        ("bridge", " ".join(args) + (" --signing-key K" if a.signing else "")),
        ("datagrams sent", f"{rep.datagrams:,} ({rep.from_partner:,} from the partner, "
                           f"{rep.bytes_sent / 1e6:.1f} MB)"),
        ("wall time", f"{rep.wall_s:.1f} s"),
        ("datagrams/s", f"{rep.datagrams_per_s:,.0f}"),
        ("kernel drops at the bridge", f"{rep.kernel_drops:,}"),
        ("heartbeats received / longest gap", f"{rep.heartbeats:,} / {rep.max_heartbeat_gap_s:.2f} s"),
        ("probes answered / sent", f"{rep.probes_answered} / {rep.probes_sent}"),
        ("probe latency p50 / max", f"{rep.probe_latency_p50_s * 1000:.0f} / "
                                    f"{rep.probe_latency_max_s * 1000:.0f} ms"),
        ("COMMAND_ACKs to the partner", f"{rep.acks:,}"),
        ("answered FAILED (by command)", json.dumps(rep.failed_acks) if rep.failed_acks else "0"),
        ("stranger got back", f"{rep.stranger_received}"),
        ("RSS after warm-up → end (max)", f"{rep.rss_kib_before / 1024:.1f} → "
                                          f"{rep.rss_kib_after / 1024:.1f} MiB "
                                          f"({rep.rss_growth_kib / 1024:+.1f} MiB; max "
                                          f"{rep.rss_kib_max / 1024:.1f})"),
        ("exit code", f"{rep.exit_code}"),
        ("final check", rep.final_check),
    ]
    for k in ("packets_in", "bad_data", "signing_rejected", "handler_errors", "commands_failed", "commands",
              "commands_unsupported", "setpoints", "setpoints_rejected", "ignored", "resets",
              "steps", "frames_sent", "collisions", "partners", "stranger_datagrams"):
        if k in s:
            rows.append((f"bridge: {k}", f"{s[k]:,}"))
    kinds = ", ".join(f"{k} {v:,}" for k, v in sorted(rep.by_kind.items(), key=lambda x: -x[1]))
    rows.append(("mix", kinds))
    w = max(len(k) for k, _ in rows)
    print(f"\n| {'what'.ljust(w)} | value |\n|{'-' * (w + 2)}|-------|")
    for k, v in rows:
        print(f"| {k.ljust(w)} | {v} |")
    print()
    for name, ok in checks.items():
        print(f"  [{'ok' if ok else 'FAILED'}] {name}")
    if a.json:
        Path(a.json).write_text(json.dumps(rep.as_dict(), indent=2, default=str))
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
