"""The ``kestrel`` command: one entry point with subcommands.

- ``kestrel bridge`` — run the simulated PX4 vehicle behind MAVLink (see ``docs/mavlink.md``).
- ``kestrel fly`` — fly a policy against a bridge it starts itself (or ``--connect URL``).
- ``kestrel train`` — train D3QN with ε-greedy, convergence or guidance exploration.
- ``kestrel report`` — per-block curves over seeds and a table from training runs.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kestrel", description="Kestrel: MAVLink-in-the-loop vision-based obstacle avoidance")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    from sim_bridge import cli as bridge_cli

    p_bridge = sub.add_parser("bridge", help="run the simulated vehicle (PX4 SITL-like) behind MAVLink")
    bridge_cli.add_arguments(p_bridge)
    p_bridge.set_defaults(func=bridge_cli.run)

    from mission import fly

    p_fly = sub.add_parser("fly", help="fly a policy (random, reactive or a checkpoint) and write episodes.csv")
    fly.add_arguments(p_fly)
    p_fly.set_defaults(func=fly.run)

    from mission import train

    p_train = sub.add_parser("train", help="train D3QN (epsilon | convergence | guidance exploration)")
    train.add_arguments(p_train)
    p_train.set_defaults(func=train.run)

    from mission import report

    p_report = sub.add_parser("report", help="curves per block and a table from training runs")
    report.add_arguments(p_report)
    p_report.set_defaults(func=report.run)

    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
