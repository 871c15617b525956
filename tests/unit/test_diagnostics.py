"""Exploration diagnostics: what each choice was, what the vehicle covered, which windows
concentrated (agent/learn/diagnostics.py, mission/exploration_report.py)."""
from __future__ import annotations

import csv
import math

import numpy as np

from agent.learn.diagnostics import (DIAG_FIELDS, EpisodeDiagnostics, normalised_entropy,
                                     parse_counts, window_shares)
from agent.learn.explore import Choice
from mission.exploration_report import exploration_table, summarise_run


def test_one_episode_counts_choices_altitude_and_cells():
    d = EpisodeDiagnostics(4)
    d.choice(Choice(2, True, guided=True, pred_spread=0.5, loglik_range=3.0))
    d.choice(Choice(2, True, guided=True, pred_spread=1.5, loglik_range=5.0))
    d.choice(Choice(0, False))
    d.choice(Choice(1, True, repicks=3))
    d.choice(Choice(3, True, repicks=4, all_converged=True))
    for p in [(0.2, 0.3, -1.5), (0.9, 0.1, -2.0), (1.2, 0.4, -1.0), (-0.5, 3.7, -1.2),
              (float("nan"), 0.0, -9.0), None]:
        d.position(p)
    row = d.row()
    assert set(row) == set(DIAG_FIELDS)
    assert row["explore_counts"] == "0|1|2|1" and row["action_counts"] == "1|1|2|1"
    assert row["explore_top_share"] == 0.5
    assert row["guided"] == 2 and row["guide_pred_spread"] == 1.0
    assert row["guide_loglik_range"] == 4.0
    assert row["repicks"] == 7 and row["all_converged"] == 1
    assert (row["alt_min_m"], row["alt_max_m"]) == (1.0, 2.0)
    assert row["coverage_cells"] == 3  # (0,0) twice, (1,0), (-1,3)


def test_entropy_and_counts_text():
    assert normalised_entropy(np.array([5, 5, 5, 5])) == 1.0
    assert normalised_entropy(np.array([9, 0, 0])) == 0.0
    assert math.isnan(normalised_entropy(np.zeros(3)))
    assert list(parse_counts("1|0|7")) == [1, 0, 7] and len(parse_counts("")) == 0


def test_empty_episode_is_nan_not_zero():
    row = EpisodeDiagnostics(3).row()
    assert math.isnan(row["explore_top_share"]) and math.isnan(row["coverage_cells"])


def test_windows_find_the_concentrated_one():
    steps = np.arange(1, 2001)
    actions = np.where(steps >= 1500, 4, steps % 5)  # uniform, then only action 4
    wins = window_shares(actions, np.ones(2000, bool), steps, 500, 1000, n_actions=5)
    assert [w["start"] for w in wins] == [1000, 1500, 2000]
    assert wins[0]["top_share"] == 0.2 and wins[1]["top_share"] == 1.0
    assert wins[1]["distinct"] == 1


def _run_dir(tmp_path, actions, n_actions=4):
    fields = ("episode", "global_step", "reward", "steps") + DIAG_FIELDS
    d = EpisodeDiagnostics(n_actions)
    for a in actions:
        d.choice(Choice(int(a), True))
    d.position((0.0, 0.0, -1.5))
    with open(tmp_path / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerow({"episode": 0, "global_step": len(actions), "reward": 1.0,
                    "steps": len(actions)} | d.row())
    with open(tmp_path / "choices.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["global_step", "episode", "action", "explored", "guided", "loglik_range",
                    "pred_spread"])
        for i, a in enumerate(actions):
            w.writerow([i + 1, 0, int(a), 1, 0, "", ""])
    return tmp_path


def test_the_report_flags_a_collapse_and_passes_a_spread(tmp_path):
    spread = _run_dir(tmp_path / "a" if (tmp_path / "a").mkdir() is None else None,
                      np.arange(3000) % 4)
    collapsed = _run_dir(tmp_path / "b" if (tmp_path / "b").mkdir() is None else None,
                         np.r_[np.arange(1500) % 4, np.full(1500, 2)])
    s, c = summarise_run(spread), summarise_run(collapsed)
    assert not s.collapsed and s.worst_window_share == 0.25 and s.entropy == 1.0
    assert c.collapsed and c.worst_window_action == 2 and c.worst_window_share == 1.0
    table = exploration_table([spread, collapsed])
    assert table.count("\n") == 4 and "**yes**" in table.splitlines()[-1]
    assert summarise_run(tmp_path / "missing") is None
