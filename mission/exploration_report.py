"""What each run's exploration did, at a glance: one Markdown row per run directory.

Read from a run's ``episodes.csv`` diagnostics and ``choices.csv`` (agent/learn/diagnostics.py):
the exploration choices' count, the share of each action among them (the top one and its
share), their normalised entropy (1 = uniform over the actions), the actions exploration
never chose, the worst 500-step window (the largest share one action took of the exploration
choices in any window after the first 1,000 steps that holds at least 20 of them), guided choices and the random fallback,
convergence's re-picks and all-converged choices, the altitude range and the mean coverage
(distinct 1 m cells per episode). ``concentrated`` says yes when one action took more than
half of the exploration choices in some window, or an action was never tried: a collapse in
the Kestrel world (no single action is the way to everything unseen there), the right
answer on the image chain (where "right" is).
"""
from __future__ import annotations

import csv
import math
import statistics
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.learn.diagnostics import normalised_entropy, parse_counts, window_shares

WINDOW_STEPS = 500
"""Env steps per window of the collapse check."""
SKIP_STEPS = 1000
"""Env steps before the collapse check starts (the mixture's first fits and the domain
network's first updates come first)."""
MIN_WINDOW_CHOICES = 20
"""Windows with fewer exploration choices (late, when ε is small) are not judged."""
COLLAPSE_SHARE = 0.5
"""A window in which one action takes more than this share of the exploration choices
counts as collapsed."""


@dataclass
class ExplorationSummary:
    """One run's exploration, summarised (see module docstring)."""

    path: Path
    explore_choices: int
    share_by_action: list[float]
    entropy: float
    never_chosen: list[int]
    worst_window_share: float
    worst_window_action: int | None
    windows: int
    guided: int
    repicks: int
    all_converged: int
    alt_min_m: float
    alt_max_m: float
    coverage_cells_mean: float

    @property
    def collapsed(self) -> bool:
        return bool(self.never_chosen) or (math.isfinite(self.worst_window_share)
                                           and self.worst_window_share > COLLAPSE_SHARE)


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


@dataclass
class EpisodeTotals:
    """The episodes' diagnostic columns added up over a run."""

    explore_counts: np.ndarray
    """(n_actions,) exploration choices per action (empty without diagnostics)."""
    action_counts: np.ndarray
    """(n_actions,) all choices per action."""
    guided: int
    repicks: int
    all_converged: int
    alt_min_m: float
    """NaN when no episode reported a position."""
    alt_max_m: float
    coverage_cells_mean: float


def episode_totals(rows) -> EpisodeTotals:
    """Add up diagnostic rows (dicts with :data:`agent.learn.diagnostics.DIAG_FIELDS`, as
    episodes.csv holds them or as the trainer's rows carry them)."""
    def total(key: str) -> np.ndarray:
        out = None
        for r in rows:
            c = parse_counts(str(r.get(key, "")))
            if len(c):
                out = c if out is None else out + c
        return np.zeros(0, np.int64) if out is None else out

    def fin(key: str) -> list[float]:
        return [v for v in (_float(r.get(key)) for r in rows) if math.isfinite(v)]

    lo, hi, cov = fin("alt_min_m"), fin("alt_max_m"), fin("coverage_cells")
    return EpisodeTotals(
        explore_counts=total("explore_counts"), action_counts=total("action_counts"),
        guided=int(sum(fin("guided"))), repicks=int(sum(fin("repicks"))),
        all_converged=int(sum(fin("all_converged"))),
        alt_min_m=min(lo) if lo else float("nan"), alt_max_m=max(hi) if hi else float("nan"),
        coverage_cells_mean=statistics.fmean(cov) if cov else float("nan"))


def summarise_run(run_dir: str | Path) -> ExplorationSummary | None:
    """The summary of one run directory; None when it has no diagnostics (an older run)."""
    run = Path(run_dir)
    try:
        with open(run / "episodes.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return None
    if not rows or "explore_counts" not in rows[0]:
        return None
    t = episode_totals(rows)
    exp = t.explore_counts
    total = int(exp.sum())
    worst, worst_a, n_win = float("nan"), None, 0
    try:
        with open(run / "choices.csv", newline="") as f:
            ch = list(csv.DictReader(f))
        if ch:
            wins = window_shares(np.array([int(c["action"]) for c in ch]),
                                 np.array([c["explored"] == "1" for c in ch]),
                                 np.array([int(c["global_step"]) for c in ch]),
                                 WINDOW_STEPS, SKIP_STEPS, n_actions=len(exp) or None)
            wins = [w for w in wins if w["n"] >= MIN_WINDOW_CHOICES]
            n_win = len(wins)
            if wins:
                w = max(wins, key=lambda x: x["top_share"])
                worst, worst_a = w["top_share"], w["top_action"]
    except (OSError, KeyError, ValueError):
        pass
    return ExplorationSummary(
        path=run, explore_choices=total,
        share_by_action=[float(v) / total for v in exp] if total else [],
        entropy=normalised_entropy(exp), never_chosen=[int(a) for a in np.flatnonzero(exp == 0)],
        worst_window_share=worst, worst_window_action=worst_a, windows=n_win,
        guided=t.guided, repicks=t.repicks, all_converged=t.all_converged,
        alt_min_m=t.alt_min_m, alt_max_m=t.alt_max_m,
        coverage_cells_mean=t.coverage_cells_mean)


def _f(v: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def _range(lo: float, hi: float) -> str:
    return "–" if not (math.isfinite(lo) and math.isfinite(hi)) else f"{lo:.2f}–{hi:.2f}"


def exploration_table(run_dirs, labels: list[str] | None = None) -> str:
    """Markdown table of :func:`summarise_run` for each run directory that has diagnostics
    ("" when none has)."""
    lines = []
    for i, d in enumerate(run_dirs):
        s = summarise_run(d)
        if s is None:
            continue
        label = labels[i] if labels else Path(d).name
        shares = " ".join(f"{v:.2f}" for v in s.share_by_action)
        worst = ("–" if s.worst_window_action is None
                 else f"{s.worst_window_share:.2f} (a{s.worst_window_action})")
        lines.append(f"| {label} | {s.explore_choices} | {shares} | {_f(s.entropy)} | "
                     f"{','.join(map(str, s.never_chosen)) or '–'} | {worst} | {s.guided} | "
                     f"{s.repicks} / {s.all_converged} | {_range(s.alt_min_m, s.alt_max_m)} | "
                     f"{_f(s.coverage_cells_mean, 1)} | {'**yes**' if s.collapsed else 'no'} |")
    if not lines:
        return ""
    head = ("| run | exploration choices | share of each action (a0 a1 …) | entropy | never "
            f"chosen | worst {WINDOW_STEPS}-step window after {SKIP_STEPS} (top share) | guided "
            "| re-picks / all converged | altitude m | cells per episode | concentrated |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    return head + "\n".join(lines) + "\n"
