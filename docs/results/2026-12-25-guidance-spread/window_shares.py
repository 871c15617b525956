"""The top action's share of guidance's exploration choices per 500-step window, with the
number of choices in the window (issue 19's spread criterion: <= 50 % in every window after
step 1,000). Reads the ``choices.csv`` of the 12k simple-world trials.

    python window_shares.py > window_shares.txt
"""
from __future__ import annotations

import collections
import csv
from pathlib import Path

RESULTS = Path(__file__).resolve().parent.parent
RUNS = {"K = 5": RESULTS / "2026-12-25-paper-simple-12k" / "trials",
        "K = 10": RESULTS / "2026-12-25-paper-simple-12k-k10" / "trials"}
WINDOW, START, END = 500, 1000, 12000
DENSE = 100
"""Windows with at least this many exploration choices count as dense (ε >= ~0.2)."""


def windows(choices: Path) -> list[tuple[int, int, int, float]]:
    """(first step, choices, top action, its share) per window after START."""
    rows = [r for r in csv.DictReader(open(choices)) if r["explored"] == "1"]
    out = []
    for w0 in range(START, END, WINDOW):
        acts = [int(r["action"]) for r in rows if w0 < int(r["global_step"]) <= w0 + WINDOW]
        if acts:
            a, n = collections.Counter(acts).most_common(1)[0]
            out.append((w0, len(acts), a, n / len(acts)))
    return out


def main() -> None:
    print(f"window {WINDOW} env steps; dense: >= {DENSE} exploration choices in the window")
    print("mixture | seed | dense windows: top share min-max (top action) | sparse windows: "
          "top share min-max | worst window: share, choices, step")
    for name, trials in RUNS.items():
        for seed in range(5):
            w = windows(trials / f"guidance-s{seed}" / "choices.csv")
            dense = [x for x in w if x[1] >= DENSE]
            sparse = [x for x in w if x[1] < DENSE]
            worst = max(w, key=lambda x: x[3])
            tops = sorted({x[2] for x in dense})
            print(f"{name} | {seed} | {min(x[3] for x in dense):.2f}-{max(x[3] for x in dense):.2f}"
                  f" (a{','.join(map(str, tops))}) | "
                  f"{min(x[3] for x in sparse):.2f}-{max(x[3] for x in sparse):.2f} | "
                  f"{worst[3]:.2f}, {worst[1]}, {worst[0]}-{worst[0] + WINDOW}")


if __name__ == "__main__":
    main()
