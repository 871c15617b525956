"""A training run's records: episodes.csv, choices.csv, eval.csv and TensorBoard.

:class:`RunLog` opens them for appending; on resume it first keeps only the rows up to the
checkpoint it resumes from (written to a temp file and renamed over the old one, so a kill
at any moment leaves the old rows or the kept ones, never an empty or cut file) and
TensorBoard purges the events after its step, so no episode is lost or counted twice and
the step axis stays one line. Every row is flushed as it is written.

- ``episodes.csv``: one :class:`EpisodeRow` per training episode, with what the exploration
  did (:mod:`agent.learn.diagnostics`);
- ``choices.csv``: every training step's action, whether it was explored, what guided it;
- ``eval.csv``: greedy episodes — ``split`` ``val`` during training, ``test`` once at the end;
- ``tb/``: TensorBoard events under CleanRL's keys (``charts/episodic_return`` …).
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import atomic
from .diagnostics import DIAG_FIELDS

EPISODE_FIELDS = ("episode", "global_step", "steps", "reward", "status", "explore_share",
                  "epsilon", "wall_s", "sim_s", "world_seed") + DIAG_FIELDS
EVAL_FIELDS = ("after_episode", "global_step", "split", "eval_episode", "steps", "reward",
               "status", "world_seed")
CHOICE_FIELDS = ("global_step", "episode", "action", "explored", "guided", "loglik_range",
                 "pred_spread")
"""choices.csv: one row per training step (global_step counts from 1)."""

_DIAG_SCALARS = ("explore_top_share", "explore_entropy", "guide_pred_spread",
                 "guide_loglik_range", "repicks", "all_converged", "alt_min_m", "alt_max_m",
                 "coverage_cells")
"""Diagnostics also logged to TensorBoard (``diagnostics/<name>``)."""


def count_rows(path: Path) -> int:
    """Data rows of a CSV file (0 when it does not exist or cannot be read)."""
    try:
        with open(path, newline="") as f:
            return max(sum(1 for _ in f) - 1, 0)
    except OSError:
        return 0


@dataclass
class EpisodeRow:
    """One row of episodes.csv."""

    episode: int
    """Training episode index (from 0)."""
    global_step: int
    """Env steps of the run when the episode ended."""
    steps: int
    """Env steps of this episode."""
    reward: float
    """Return of the episode (sum of rewards)."""
    status: str
    """How it ended (the env's status name, ``step_budget``, ``interrupted``,
    ``bridge_restarted`` …)."""
    explore_share: float
    """Share of its steps whose action the exploration chose."""
    epsilon: float
    """The exploration rate at its end."""
    wall_s: float
    """Wall seconds it took."""
    sim_s: float
    """The vehicle's simulated seconds at its end (0 for envs without a clock)."""
    world_seed: int
    """The world it flew (agent/learn/world_seeds.py)."""
    diag: dict = field(default_factory=dict)
    """What the exploration did (:data:`agent.learn.diagnostics.DIAG_FIELDS`)."""

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "diag"}
        for k in ("reward", "explore_share", "epsilon", "wall_s", "sim_s"):
            d[k] = round(float(d[k]), 5)
        d.update(self.diag)
        return d


def rounded(v: float, digits: int):
    """``v`` rounded for a CSV cell; "" when it is not finite."""
    return round(v, digits) if math.isfinite(v) else ""


def _parse(key: str, value: str) -> Any:
    if key in ("episode", "global_step", "steps", "world_seed"):
        return int(float(value))
    if key == "status":
        return value
    return float(value)


class RunLog:
    """The records of the run in ``run_dir`` (module docstring).

    ``resume``: keep the rows up to ``episode`` / ``global_step`` (the checkpoint's counters)
    and drop the rest; ``test_episodes``: the size of a complete final test in eval.csv."""

    def __init__(self, run_dir: Path, *, resume: bool, episode: int, global_step: int,
                 test_episodes: int, tensorboard: bool) -> None:
        self.run_dir = Path(run_dir)
        self.resume = resume
        self.test_episodes = test_episodes
        self.global_step = global_step
        self.rows: list[EpisodeRow] = []
        """The episodes kept on resume, then every one recorded."""
        self.kept_test: list[float] = []
        """Returns of a complete final test kept on resume (it is not flown twice)."""
        self.kept_val: list[tuple[int, int]] = []
        """(after_episode, global_step) of the validation rows kept on resume."""
        self._files = []
        self._episodes = self._open("episodes.csv", EPISODE_FIELDS, "episode", episode)
        self._eval = self._open("eval.csv", EVAL_FIELDS, "after_episode", episode,
                                inclusive=True)
        self._choices = self._open("choices.csv", CHOICE_FIELDS, "global_step", global_step,
                                   inclusive=True)
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter
            kw = {"purge_step": global_step} if resume else {}
            self.writer = SummaryWriter(str(self.run_dir / "tb"), **kw)

    def _open(self, name: str, fields: tuple[str, ...], key: str, upto: int,
              inclusive: bool = False):
        """Open ``name`` for appending; on resume first keep only rows with key < upto (≤).
        In eval.csv, ``test`` rows are kept only when the test is complete
        (``test_episodes`` of them at this step): a test cut by a kill is flown again."""
        path = self.run_dir / name
        kept: list[dict] = []
        if self.resume and path.exists():
            with open(path, newline="") as f:
                for row in csv.DictReader(f):
                    try:
                        k = int(row[key])
                    except (KeyError, TypeError, ValueError):
                        continue
                    if None in row.values():
                        continue  # a row cut short by a kill
                    if k < upto or (inclusive and k == upto):
                        kept.append(row)
            if name == "eval.csv":
                tests = [r for r in kept if r.get("split") == "test"]
                if tests and (len(tests) != self.test_episodes
                              or any(int(r["global_step"]) != self.global_step for r in tests)):
                    kept = [r for r in kept if r.get("split") != "test"]
        buf = io.StringIO(newline="")
        w = csv.DictWriter(buf, fieldnames=fields)
        w.writeheader()
        for row in kept:
            w.writerow({k: row.get(k, "") for k in fields})
        atomic.write_text(path, buf.getvalue())  # a fresh run: the header alone
        f = open(path, "a", newline="")
        self._files.append(f)
        w = csv.DictWriter(f, fieldnames=fields)
        if name == "episodes.csv":
            base = [k for k in fields if k not in DIAG_FIELDS]
            self.rows = [EpisodeRow(**{k: _parse(k, row[k]) for k in base},
                                    diag={k: row.get(k, "") for k in DIAG_FIELDS})
                         for row in kept]
        if name == "eval.csv":
            self.kept_test = [float(r["reward"]) for r in kept if r.get("split") == "test"]
            for r in kept:
                if r.get("split", "val") == "val":
                    try:
                        self.kept_val.append((int(r["after_episode"]), int(r["global_step"])))
                    except (KeyError, TypeError, ValueError):
                        continue
        return f, w

    # ------------------------------------------------------------------ writing
    def scalar(self, key: str, value: float | None, step: int) -> None:
        """One TensorBoard scalar (skipped when None or not finite)."""
        if self.writer is not None and value is not None and math.isfinite(value):
            self.writer.add_scalar(key, value, step)

    def episode(self, row: EpisodeRow, choices: list[tuple], scalars: dict[str, float]) -> None:
        """Record a finished training episode: its row, its steps' choices (tuples in
        :data:`CHOICE_FIELDS` order), its TensorBoard scalars (``scalars`` plus CleanRL's
        charts and the diagnostics), all at the step the episode ended."""
        self.rows.append(row)
        f, w = self._episodes
        w.writerow(row.as_dict())
        f.flush()
        cf, cw = self._choices
        for c in choices:
            cw.writerow(dict(zip(CHOICE_FIELDS, c)))
        cf.flush()
        s = row.global_step
        self.scalar("charts/episodic_return", row.reward, s)
        self.scalar("charts/episodic_length", row.steps, s)
        self.scalar("charts/epsilon", row.epsilon, s)
        self.scalar("charts/explore_share", row.explore_share, s)
        for k, v in scalars.items():
            self.scalar(k, v, s)
        for k in _DIAG_SCALARS:
            v = row.diag.get(k)
            if isinstance(v, (int, float)):
                self.scalar(f"diagnostics/{k}", float(v), s)
        counts = row.diag.get("explore_counts")
        if isinstance(counts, str) and counts:
            c = np.array([int(x) for x in counts.split("|")], float)
            if c.sum() > 0:
                for a, share in enumerate(c / c.sum()):
                    self.scalar(f"explore_actions/{a}", float(share), s)

    def eval_row(self, **row) -> None:
        """One greedy episode in eval.csv (the :data:`EVAL_FIELDS`)."""
        self._eval[1].writerow(row)

    def flush_eval(self) -> None:
        self._eval[0].flush()

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = []
        if self.writer is not None:
            self.writer.close()
            self.writer = None
