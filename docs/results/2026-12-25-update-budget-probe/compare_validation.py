"""The update-budget probe beside the reference trials: greedy validation return (mean of the 10
validation worlds) at each validation, the test return of best.pt and the last-20 training
reward, for ε-greedy seeds 0 and 1 with an update every env step (trials/, commit 8aec72c)
and every 4 (../2026-12-25-paper-simple-12k/trials, commit 98071d6).

    python compare_validation.py
"""
from __future__ import annotations

import csv
import json
import statistics
from pathlib import Path

HERE = Path(__file__).resolve().parent
REF = HERE.parent / "2026-12-25-paper-simple-12k" / "trials"


def main() -> None:
    for s in (0, 1):
        for name, d in (("update every 4 steps", REF / f"epsilon-s{s}"),
                        ("update every step", HERE / "trials" / f"eps-te1-s{s}")):
            with open(d / "eval.csv", newline="") as f:
                ev = list(csv.DictReader(f))
            steps = sorted({int(r["global_step"]) for r in ev if r["split"] == "val"})
            val = [statistics.fmean(float(r["reward"]) for r in ev
                                    if r["split"] == "val" and int(r["global_step"]) == st)
                   for st in steps]
            test = statistics.fmean(float(r["reward"]) for r in ev if r["split"] == "test")
            sm = json.loads((d / "summary.json").read_text())
            print(f"seed {s} | {name} | validation " +
                  ", ".join(f"{st}: {v:.1f}" for st, v in zip(steps, val)) +
                  f" | test {test:.1f} | last-20 reward {sm['last20_reward']:.1f} | "
                  f"wall {sm['provenance']['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
