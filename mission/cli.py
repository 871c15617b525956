"""The ``kestrel`` command: one entry point with subcommands.

- ``kestrel bridge`` — run the simulated PX4 vehicle behind MAVLink (see ``docs/mavlink.md``).
- ``kestrel fly`` — fly a policy against a bridge it starts itself (or ``--connect URL``).
- ``kestrel train`` — train D3QN with ε-greedy, convergence or guidance exploration.
- ``kestrel report`` — per-block curves over seeds and a table from training runs.
- ``kestrel endurance`` — long real-time runs: link, memory, CPU, failsafes, judged.
- ``kestrel compare`` — the paper's comparison: every exploration over seeds on the same
  worlds and budget, baselines, rliable statistics, plots.
- ``kestrel proxy`` — a degraded UDP link (loss, duplicates, reordering, jitter) between a
  client and a vehicle.
- ``kestrel check`` — MAVLink message tests against any vehicle: table, JSON, JUnit XML.
"""

from __future__ import annotations

import argparse
import importlib
import sys


COMMANDS = (
    ("bridge", "sim_bridge.cli", "run the simulated vehicle (PX4 SITL-like) behind MAVLink"),
    ("fly", "mission.fly", "fly a policy (random, reactive or a checkpoint) and write episodes.csv"),
    ("train", "mission.train", "train D3QN (epsilon | convergence | guidance exploration)"),
    ("report", "mission.report", "curves per block and a table from training runs"),
    ("endurance", "mission.endurance", "long real-time runs: link, memory, CPU, failsafes"),
    ("compare", "mission.compare", "the paper's comparison: the three explorations over seeds, with baselines"),
    ("proxy", "mission.udp_proxy", "a lossy, duplicating, reordering, delaying UDP link (seeded)"),
    ("check", "mission.check.cli", "MAVLink message tests against any vehicle (bridge, PX4/ArduPilot SITL, real)"),
)
"""Subcommands: (name, module with add_arguments(parser) and run(args), help)."""


def version() -> str:
    """The installed distribution's version (pyproject's when run from a checkout)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version
    try:
        return dist_version("kestrel")
    except PackageNotFoundError:
        import tomllib
        from pathlib import Path
        pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
        return tomllib.loads(pyproject.read_text())["project"]["version"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kestrel", description="Kestrel: MAVLink-in-the-loop vision-based obstacle avoidance")
    parser.add_argument("--version", action="version", version=f"kestrel {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    parsers = {}
    for name, module, help_text in COMMANDS:
        mod = importlib.import_module(module)
        p = parsers[name] = sub.add_parser(name, help=help_text)
        mod.add_arguments(p)
        p.set_defaults(func=mod.run)

    args, extra = parser.parse_known_args(argv)
    if extra:  # the subcommand's usage and its name in the message, not the top level's
        (parsers[args.command] if args.command else parser).error(
            f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
