"""Person-detector cost per frame: the eager network against the traced, frozen, channels-last
one that ``PersonDetector.detect`` runs (``agent.perception.detector.compile_for_inference``).

One torch thread (what the trainer gives the agent process). Times are CPU seconds of the
calling thread (``time.thread_time``) as well as wall seconds, medians over interleaved rounds
(eager, compiled, eager, compiled, …) so that a noisy machine hurts both alike. Also the whole
``detect()`` (resize + network + peak decoding) on a 320×240 RGB frame.

    python3 bench/detector.py [--rounds 15] [--per-round 20]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from agent.perception.detector import (DEFAULT_WEIGHTS, PersonDetector,  # noqa: E402
                                       load_weights)


def _time(fn, x, n: int) -> tuple[float, float]:
    """(median thread-CPU ms, median wall ms) of ``fn(x)`` over n calls."""
    cpu, wall = [], []
    with torch.inference_mode():
        for _ in range(n):
            c0, w0 = time.thread_time(), time.perf_counter()
            fn(x)
            cpu.append(time.thread_time() - c0)
            wall.append(time.perf_counter() - w0)
    return statistics.median(cpu) * 1e3, statistics.median(wall) * 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--per-round", type=int, default=20)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    det = PersonDetector()
    eager, _ = load_weights(DEFAULT_WEIGHTS)
    s = det.input_size
    x = torch.rand(1, 3, s, s)
    x_cl = x.contiguous(memory_format=torch.channels_last)
    rgb = (np.random.default_rng(0).random((240, 320, 3)) * 255).astype(np.uint8)
    rows = {"network, eager": [], "network, compiled": [], "detect() 320x240": []}
    for fn, inp in ((eager, x), (det._run, x_cl)):
        _time(fn, inp, 10)  # warm-up
    for _ in range(args.rounds):
        rows["network, eager"].append(_time(eager, x, args.per_round))
        rows["network, compiled"].append(_time(det._run, x_cl, args.per_round))
        rows["detect() 320x240"].append(_time(det.detect, rgb, args.per_round))
    table = Table(title=f"person detector, input {s}x{s}, 1 torch thread, medians of "
                        f"{args.rounds} rounds x {args.per_round} calls")
    for col in ("stage", "CPU ms", "wall ms", "CPU x eager"):
        table.add_column(col, justify="right" if col != "stage" else "left")
    base = statistics.median(c for c, _ in rows["network, eager"])
    for name, vals in rows.items():
        c = statistics.median(v[0] for v in vals)
        w = statistics.median(v[1] for v in vals)
        table.add_row(name, f"{c:.2f}", f"{w:.2f}", f"{c / base:.2f}")
    Console().print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
