"""``kestrel check``: run MAVLink contract checks against a vehicle and report them.

Exit status: 0 nothing failed, 1 a check failed, 2 bad arguments or no vehicle answered.
"""

from __future__ import annotations

import argparse
import math
import sys

from mission.check.link import DEFAULT_URL, NoVehicle, UrlError, VehicleLink, normalize_url
from mission.check.registry import SelectionError, all_checks, select
from mission.check.report import EXIT_USAGE, RunReport, print_table, write_json, write_junit
from mission.check.runner import RunOptions, run_checks

DEFAULT_WAIT_S = 10.0
"""How long to wait for the vehicle's first HEARTBEAT, s."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default=DEFAULT_URL, metavar="URL",
                   help=f"the vehicle: udpin:HOST:PORT (listen), udpout:HOST:PORT, tcp:HOST:PORT, "
                        f"or MAVSDK's udpin://HOST:PORT (default {DEFAULT_URL}, where PX4 SITL "
                        "and `kestrel bridge` send)")
    p.add_argument("--fly", action="store_true",
                   help="also run the destructive checks: arm, take off (MIS_TAKEOFF_ALT), "
                        "offboard, fly ~3 m along the heading, land. Needs room")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key (32 raw bytes or 64 hex characters): sign, and "
                        "run the signing checks")
    p.add_argument("--only", action="append", metavar="NAME",
                   help="run only these checks or groups (repeatable, or comma-separated)")
    p.add_argument("--list", action="store_true", help="list the checks and exit")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    p.add_argument("--junit", metavar="FILE", help="write the results as JUnit XML")
    p.add_argument("--timeout-s", type=float, metavar="S",
                   help="time limit of every check, s (default: each check's own, 5-90 s)")
    p.add_argument("--wait-s", type=float, default=DEFAULT_WAIT_S, metavar="S",
                   help=f"how long to wait for the vehicle's first HEARTBEAT (default {DEFAULT_WAIT_S:g})")
    p.add_argument("--plain", action="store_true", help="plain-text table (no rich)")
    p.add_argument("--quiet", action="store_true",
                   help="print only the failed checks and the summary line")


def _error(text: str) -> int:
    print(f"kestrel check: {text}", file=sys.stderr)
    return EXIT_USAGE


def _list() -> int:
    for c in all_checks():
        flags = " [--fly]" if c.destructive else ""
        print(f"{c.group.value:11} {c.name:36} {c.description}{flags}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.list:
        return _list()
    try:
        url = normalize_url(args.connect)
        checks = select(args.only)
    except (UrlError, SelectionError) as exc:
        return _error(str(exc))
    if args.timeout_s is not None and not (args.timeout_s > 0 and math.isfinite(args.timeout_s)):
        return _error(f"--timeout-s {args.timeout_s:g}: must be > 0 (and finite, in seconds)")
    if not (args.wait_s > 0 and math.isfinite(args.wait_s)):
        return _error(f"--wait-s {args.wait_s:g}: must be > 0 (and finite, in seconds)")
    key = None
    if args.signing_key:
        from mavlink_contract.signing import SigningKeyError, load_signing_key

        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as exc:
            return _error(str(exc))
    try:
        link = VehicleLink(url, signing_key=key)
    except OSError as exc:
        return _error(f"--connect {args.connect}: {exc.strerror or exc}")
    t0 = link.clock()
    try:
        try:
            hb = link.connect(args.wait_s)
        except NoVehicle as exc:
            hint = " (is the vehicle running and sending here? with signing on, is the key right?)"
            return _error(f"{exc}{hint}")
        vehicle = _vehicle(link, hb)
        options = RunOptions(fly=args.fly, signing_key=key, timeout_s=args.timeout_s)
        results, warnings = run_checks(link, checks, options)
    finally:
        link.close()
    report = RunReport(url, vehicle, results, warnings, link.clock() - t0)
    print_table(report, plain=args.plain, quiet=args.quiet)
    if args.json:
        write_json(report, args.json)
    if args.junit:
        write_junit(report, args.junit)
    return report.exit_code


def _vehicle(link: VehicleLink, hb) -> dict[str, object]:
    from pymavlink.dialects.v20 import common as mavlink

    def name(enum: str, value: int) -> str:
        entry = mavlink.enums[enum].get(int(value))
        return entry.name if entry else str(value)

    return {"sysid": link.target_system, "compid": link.target_component,
            "autopilot": name("MAV_AUTOPILOT", hb.autopilot), "type": name("MAV_TYPE", hb.type)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel check", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
