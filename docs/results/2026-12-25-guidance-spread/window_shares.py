"""The top action's share of guidance's exploration choices per 500-step window, with the
number of choices in the window, in the report's windows (agent.learn.diagnostics.window_shares;
issue 19's spread criterion: <= 50 % in every window after
step 1,000). Reads the ``choices.csv`` of the 12k simple-world trials.

    python window_shares.py > window_shares.txt
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from agent.learn.diagnostics import window_shares
from mission.exploration_report import MIN_WINDOW_CHOICES, SKIP_STEPS, WINDOW_STEPS

RESULTS = Path(__file__).resolve().parent.parent
RUNS = {"K = 5": RESULTS / "2026-12-25-paper-simple-12k" / "trials",
        "K = 10": RESULTS / "2026-12-25-paper-simple-12k-k10" / "trials"}
DENSE = 100
"""Windows with at least this many exploration choices count as dense (ε >= ~0.2)."""


def windows(choices: Path) -> list[dict]:
    """The report's windows of one trial's choices.csv (those with >= MIN_WINDOW_CHOICES)."""
    with open(choices, newline="") as f:
        rows = list(csv.DictReader(f))
    wins = window_shares(np.array([int(r["action"]) for r in rows]),
                         np.array([r["explored"] == "1" for r in rows]),
                         np.array([int(r["global_step"]) for r in rows]),
                         WINDOW_STEPS, SKIP_STEPS)
    return [w for w in wins if w["n"] >= MIN_WINDOW_CHOICES]


def main() -> None:
    print(f"window {WINDOW_STEPS} env steps from step {SKIP_STEPS}, >= {MIN_WINDOW_CHOICES} "
          f"choices (as kestrel report); dense: >= {DENSE} exploration choices in the window")
    print("mixture | seed | dense windows: top share min-max (top action) | sparse windows: "
          "top share min-max | worst window: share, choices, steps")
    for name, trials in RUNS.items():
        for seed in range(5):
            w = windows(trials / f"guidance-s{seed}" / "choices.csv")
            dense = [x for x in w if x["n"] >= DENSE]
            sparse = [x for x in w if x["n"] < DENSE]
            worst = max(w, key=lambda x: x["top_share"])
            tops = sorted({x["top_action"] for x in dense})
            span = lambda ws: (f"{min(x['top_share'] for x in ws):.2f}-"
                               f"{max(x['top_share'] for x in ws):.2f}")
            print(f"{name} | {seed} | {span(dense)} (a{','.join(map(str, tops))}) | "
                  f"{span(sparse)} | {worst['top_share']:.2f}, {worst['n']}, "
                  f"{worst['start']}-{worst['end']}")


if __name__ == "__main__":
    main()
