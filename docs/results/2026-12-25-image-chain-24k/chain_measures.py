"""Per-trial measures of the image-chain run and their rliable statistics (issue 19).

Reads ``trials/<arm>-s<seed>/{episodes,eval}.csv`` beside this file and prints, per trial:
goal episodes (training episodes with reward >= 1: only the goal pays 1), the env step of the
first, the share of the greedy validations that reached the goal, the greedy validation at the
end of training, and the test return of best.pt; then for each measure the IQM with its 95 %
stratified-bootstrap interval per arm and P(arm > epsilon) (mission/stats.py, rliable).

    python chain_measures.py > chain_measures.txt
"""
from __future__ import annotations

import csv
import re
from pathlib import Path

from mission.stats import probability_of_improvement, score_stats

HERE = Path(__file__).resolve().parent
ARMS = ("epsilon", "epsilon_per", "guidance")


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def trial(d: Path) -> dict[str, float]:
    eps, ev = (_rows(d / name) for name in ("episodes.csv", "eval.csv"))
    goals = [int(r["global_step"]) for r in eps if float(r["reward"]) >= 1]
    val = [float(r["reward"]) for r in ev if r["split"] == "val"]
    test = [float(r["reward"]) for r in ev if r["split"] == "test"]
    return {"goal episodes": len(goals), "first goal step": goals[0] if goals else float("nan"),
            "greedy validations at the goal": sum(v >= 1 for v in val) / len(val),
            "final greedy validation": val[-1], "test return of best.pt": test[0]}


def main() -> None:
    per: dict[str, dict[int, dict]] = {a: {} for a in ARMS}
    for d in sorted((HERE / "trials").iterdir()):
        m = re.fullmatch(r"(.+)-s(\d+)", d.name)
        if m and m[1] in per and (d / "summary.json").exists():
            per[m[1]][int(m[2])] = trial(d)
    keys = ("goal episodes", "first goal step", "greedy validations at the goal",
            "final greedy validation", "test return of best.pt")
    print("arm | seed | " + " | ".join(keys))
    for arm in ARMS:
        for s, t in sorted(per[arm].items()):
            print(f"{arm} | {s} | " + " | ".join(f"{t[k]:g}" for k in keys))
    for k in keys:
        if k == "first goal step":
            continue
        scores = {a: [t[k] for t in per[a].values()] for a in ARMS if per[a]}
        st = score_stats(scores)
        pi = probability_of_improvement(scores, "epsilon") if "epsilon" in scores else {}
        print(f"\n{k}:")
        for a, s in st.items():
            line = f"  {a:12s} n={s.n_runs}  IQM {s.iqm.value:.3g} [{s.iqm.low:.3g}, {s.iqm.high:.3g}]"
            if a in pi:
                p = pi[a].poi
                line += f"  P(> epsilon) {p.value:.2f} [{p.low:.2f}, {p.high:.2f}]"
            print(line)


if __name__ == "__main__":
    main()
