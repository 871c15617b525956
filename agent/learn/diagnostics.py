"""What an exploration did in one episode: the numbers that show whether it collapsed.

The trainer feeds :class:`EpisodeDiagnostics` every choice of the episode (a
:class:`~agent.learn.explore.Choice`) and every position the vehicle reported, and writes
:meth:`EpisodeDiagnostics.row` into ``episodes.csv`` (and TensorBoard). The columns:

- ``explore_counts`` / ``action_counts``: how often each action was chosen by exploration / in
  all, as ``"c0|c1|…|c9"`` (action index order).
- ``explore_top_share``: the largest share of one action among the exploration choices (1.0:
  exploration picked one action only; 1/|A|: perfectly even); ``explore_entropy``: the
  normalised entropy of those choices in [0, 1] (1: uniform over all actions, 0: one action).
- ``guided``: guidance choices made by the mixture (not the random fallback before its first
  fit); ``guide_pred_spread``: mean over guided choices of how far apart the domain network's
  predicted next states are across actions (root mean square over features of the standard
  deviation across actions, in the mixture's scaled feature units: 0 means D predicts the same
  state whatever the action, and the argmin is then decided by noise); ``guide_loglik_range``:
  mean over guided choices of max − min of the candidates' log-likelihoods under the mixture
  (nats: how decisive the choice was).
- ``repicks``: convergence exploration's re-picks (converged actions skipped) this episode;
  ``all_converged``: choices where every action had converged (a random action was taken).
- ``alt_min_m`` / ``alt_max_m``: the vehicle's altitude range above home (m, −z of NED);
  ``coverage_cells``: distinct 1 m × 1 m (north, east) cells it visited — the paper's "covered
  area" in m².

Values that do not apply (no exploration choice, not guidance, no position) are NaN; CSV
writes them as ``nan``.
"""
from __future__ import annotations

import math

import numpy as np

DIAG_FIELDS = ("explore_counts", "action_counts", "explore_top_share", "explore_entropy",
               "guided", "guide_pred_spread", "guide_loglik_range", "repicks", "all_converged",
               "alt_min_m", "alt_max_m", "coverage_cells")
"""The episodes.csv columns this module fills, in order."""

CELL_M = 1.0
"""Side of a coverage cell, m."""


def counts_text(counts: np.ndarray) -> str:
    """(n_actions,) ints → ``"c0|c1|…"``."""
    return "|".join(str(int(c)) for c in counts)


def parse_counts(text: str) -> np.ndarray:
    """``"c0|c1|…"`` → (n_actions,) int64; an empty or missing value → an empty array."""
    text = (text or "").strip()
    if not text or text == "nan":
        return np.zeros(0, dtype=np.int64)
    return np.array([int(v) for v in text.split("|")], dtype=np.int64)


def normalised_entropy(counts: np.ndarray) -> float:
    """Entropy of the empirical distribution of ``counts`` over log |A|, in [0, 1]; NaN when
    empty."""
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum()
    if total <= 0 or len(counts) < 2:
        return float("nan")
    p = counts[counts > 0] / total
    return float(-(p * np.log(p)).sum() / math.log(len(counts)))


class EpisodeDiagnostics:
    """Accumulates one episode's choices and positions (see module docstring)."""

    def __init__(self, n_actions: int) -> None:
        self.n_actions = int(n_actions)
        self.explore_counts = np.zeros(self.n_actions, dtype=np.int64)
        self.action_counts = np.zeros(self.n_actions, dtype=np.int64)
        self.guided = 0
        self._spread_sum = 0.0
        self._range_sum = 0.0
        self.repicks = 0
        self.all_converged = 0
        self._alt_min = math.inf
        self._alt_max = -math.inf
        self._cells: set[tuple[int, int]] = set()

    def choice(self, choice) -> None:
        """Count one :class:`~agent.learn.explore.Choice`."""
        a = int(choice.action)
        self.action_counts[a] += 1
        if choice.explored:
            self.explore_counts[a] += 1
        if choice.guided:
            self.guided += 1
            self._spread_sum += float(choice.pred_spread)
            self._range_sum += float(choice.loglik_range)
        self.repicks += int(choice.repicks)
        self.all_converged += int(choice.all_converged)

    def position(self, position_ned_m) -> None:
        """Count one reported position (north, east, down) in m; non-finite ones are skipped."""
        if position_ned_m is None:
            return
        n, e, d = (float(v) for v in position_ned_m)
        if not (math.isfinite(n) and math.isfinite(e) and math.isfinite(d)):
            return
        alt = -d
        self._alt_min = min(self._alt_min, alt)
        self._alt_max = max(self._alt_max, alt)
        self._cells.add((math.floor(n / CELL_M), math.floor(e / CELL_M)))

    def row(self) -> dict:
        """The episode's diagnostic columns (:data:`DIAG_FIELDS`)."""
        n_exp = int(self.explore_counts.sum())
        nan = float("nan")
        has_pos = math.isfinite(self._alt_min)
        return {
            "explore_counts": counts_text(self.explore_counts),
            "action_counts": counts_text(self.action_counts),
            "explore_top_share": (round(float(self.explore_counts.max()) / n_exp, 5)
                                  if n_exp else nan),
            "explore_entropy": round(normalised_entropy(self.explore_counts), 5) if n_exp else nan,
            "guided": self.guided,
            "guide_pred_spread": round(self._spread_sum / self.guided, 6) if self.guided else nan,
            "guide_loglik_range": round(self._range_sum / self.guided, 4) if self.guided else nan,
            "repicks": self.repicks,
            "all_converged": self.all_converged,
            "alt_min_m": round(self._alt_min, 3) if has_pos else nan,
            "alt_max_m": round(self._alt_max, 3) if has_pos else nan,
            "coverage_cells": len(self._cells) if has_pos else nan,
        }


def window_shares(actions: np.ndarray, explored: np.ndarray, steps: np.ndarray,
                  window_steps: int = 500, start_step: int = 0,
                  n_actions: int | None = None) -> list[dict]:
    """Per window of ``window_steps`` env steps from ``start_step``: the exploration choices'
    count, the top action and its share, and how many distinct actions were tried.

    ``actions``, ``explored`` (bool) and ``steps`` (global env step of each choice): (n,)
    arrays as in ``choices.csv``. Returns one dict per window that holds any exploration
    choice: ``start``, ``end`` (steps, end exclusive), ``n``, ``top_action``, ``top_share``,
    ``distinct``."""
    actions = np.asarray(actions, dtype=np.int64)
    explored = np.asarray(explored, dtype=bool)
    steps = np.asarray(steps, dtype=np.int64)
    k = int(n_actions if n_actions is not None else (actions.max() + 1 if len(actions) else 1))
    out = []
    if not len(steps):
        return out
    for lo in range(int(start_step), int(steps.max()) + 1, int(window_steps)):
        sel = explored & (steps >= lo) & (steps < lo + window_steps)
        n = int(sel.sum())
        if not n:
            continue
        c = np.bincount(actions[sel], minlength=k)
        out.append({"start": lo, "end": lo + window_steps, "n": n,
                    "top_action": int(c.argmax()), "top_share": float(c.max()) / n,
                    "distinct": int((c > 0).sum())})
    return out
