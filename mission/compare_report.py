"""The report of ``kestrel compare``: what the run directories support, in numbers a reviewer
accepts, beside the paper's own measure.

Read from ``OUT/trials/<arm>-s<seed>/`` (``config.toml``, ``episodes.csv``, ``eval.csv``,
``summary.json``) and ``OUT/baselines/<policy>-s<seed>/episodes.csv``; written to
``OUT/summary.md``, ``OUT/summary.json`` and the figures:

- ``reward_steps.png``: training episode return against env steps (per trial a trailing mean
  over ``block_episodes`` episodes at each episode's ``global_step``, put on a common
  ``CURVE_POINTS``-point env-step grid with ``np.interp``), IQM over seeds with its 95 % band;
- ``eval_steps.png``: the greedy validation return (``split = val`` rows of eval.csv, mean per
  evaluation) against env steps, the same way;
- ``reward.png`` / ``steps.png``: the paper's Figures 5 and 6 (mean reward and steps per block
  of episodes, mean over seeds with a min–max band).

The primary measure is a trial's final greedy **test** return (the ``split = test`` rows of
eval.csv: ``best.pt`` on the test worlds, which every trial and baseline fly); the secondary
the mean training reward over the last ``block_episodes`` episodes. Each is given per arm as
the IQM over seeds with a 95 % stratified-bootstrap interval and the mean (``mission.stats``),
with the probability of improvement over ε-greedy and a sentence saying what the intervals
support. The paper's measure (mean reward over the last 100 episodes, its ratio to ε-greedy)
and the paper's figures stand beside them.

Old run directories still report: an eval.csv without ``split`` is all validation rows (no
test return), an episodes.csv without ``global_step`` is placed on env steps by the running
sum of its ``steps``.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.learn import atomic
from mission import stats as st
from mission.mission_file import Mission

PAPER_BLOCK_EPISODES = 100
"""Roghair et al. average reward and steps over blocks of 100 episodes (Figures 5 and 6)."""
REFERENCE_ARM = "epsilon"
"""The arm every other is compared with (D3QN with ε-greedy)."""
CURVE_POINTS = 50
"""Points of the common env-step grid of the curves."""
ARM_LABELS = {"epsilon": "ε-greedy", "epsilon_per": "ε-greedy + PER",
              "convergence": "convergence", "guidance": "guidance"}
"""How an arm is named in sentences."""
MEASURES = ("test_return", "last_block_reward")
"""The measures compared between arms (IQM intervals and the probability of improvement)."""


def label(arm: str) -> str:
    return ARM_LABELS.get(arm, arm)


# ----------------------------------------------------------------------------- reading
@dataclass
class Trial:
    """One trial's run directory, as read."""

    arm: str
    seed: int
    path: Path
    env: str
    reward: list[float]
    """Per training episode."""
    steps: list[int]
    global_step: list[int]
    """Env steps at the end of each episode (the running sum of ``steps`` in old files)."""
    env_steps: int
    episodes: int
    status: str | None
    summary_arm: str | None
    val: list[tuple[int, float]]
    """(global_step, mean return) per validation evaluation, by step."""
    test_rewards: list[float]
    test_world_seeds: list[int]
    test_return: float | None
    test_return_source: str | None
    """``eval.csv`` (its test rows) or ``summary.json`` (its ``test_return``) or None."""
    files: list[str]
    run: object = None
    """The :class:`mission.report.Run` (for the per-block figures)."""

    def block_mean(self, values: list, n: int, last: bool = True) -> float | None:
        if not values:
            return None
        return statistics.fmean(values[-n:] if last else values[:n])

    @property
    def final_val_return(self) -> float | None:
        return self.val[-1][1] if self.val else None


def _read_csv(p: Path) -> list[dict]:
    with open(p, newline="") as f:
        return list(csv.DictReader(f))


def _int(v, default=None):
    try:
        return int(float(v))
    except (TypeError, ValueError):
        return default


def read_eval(p: Path, episode_steps: list[int]) -> tuple[list[tuple[int, float]],
                                                          list[dict]]:
    """eval.csv → (validation curve, test rows). The curve is (global_step, mean reward) per
    evaluation; rows without ``split`` are validation rows; rows without ``global_step`` take
    the env steps at the end of episode ``after_episode`` (``episode_steps``)."""
    if not p.exists():
        return [], []
    val: dict[int, list[float]] = {}
    test = []
    for r in _read_csv(p):
        split = (r.get("split") or "val").strip() or "val"
        if split == "test":
            test.append(r)
            continue
        if split != "val":
            continue
        gs = _int(r.get("global_step"))
        if gs is None:
            k = _int(r.get("after_episode"), 0)
            gs = episode_steps[min(k, len(episode_steps)) - 1] if k > 0 and episode_steps else 0
        val.setdefault(gs, []).append(float(r["reward"]))
    return sorted((gs, statistics.fmean(v)) for gs, v in val.items()), test


def load_trial(path: Path, arm: str, seed: int) -> Trial:
    """Read a trial's run directory (``config.toml`` and ``episodes.csv`` are needed: as
    :func:`mission.report.load_run`); raises ``mission.report.ReportError``."""
    from mission.report import ReportError, load_run
    run = load_run(path)
    rows = _read_csv(path / "episodes.csv")
    gsteps: list[int] = []
    total = 0
    for r in rows:
        total += _int(r.get("steps"), 0)
        gs = _int(r.get("global_step"))
        gsteps.append(total if gs is None else gs)
    summary: dict = {}
    if (path / "summary.json").exists():
        try:
            summary = json.loads((path / "summary.json").read_text())
        except (OSError, ValueError) as exc:
            raise ReportError(f"{path}/summary.json: unreadable ({exc})") from None
    try:
        val, test = read_eval(path / "eval.csv", gsteps)
    except (OSError, KeyError, ValueError) as exc:
        raise ReportError(f"{path}/eval.csv: unreadable ({exc})") from None
    test_rewards = [float(r["reward"]) for r in test]
    if test_rewards:
        tr, source = statistics.fmean(test_rewards), "eval.csv"
    elif isinstance(summary.get("test_return"), (int, float)):
        tr, source = float(summary["test_return"]), "summary.json"
    else:
        tr, source = None, None
    env_steps = _int(summary.get("global_step"))
    if env_steps is None:
        env_steps = gsteps[-1] if gsteps else 0
    episodes = _int(summary.get("episodes"))
    return Trial(
        arm=arm, seed=seed, path=path, env=run.env, reward=list(run.reward),
        steps=list(run.steps), global_step=gsteps, env_steps=env_steps,
        episodes=len(rows) if episodes is None else episodes, status=summary.get("status"),
        summary_arm=summary.get("arm"), val=val, test_rewards=test_rewards,
        test_world_seeds=[s for s in (_int(r.get("world_seed")) for r in test) if s is not None],
        test_return=tr, test_return_source=source,
        files=sorted(f for f in ("config.toml", "episodes.csv", "eval.csv", "summary.json")
                     if (path / f).exists()),
        run=run)


@dataclass
class Baseline:
    """A baseline's episodes over the seeds it flew (the test worlds)."""

    policy: str
    seeds: list[int] = field(default_factory=list)
    reward: list[float] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    world_seeds: list[int] = field(default_factory=list)
    paths: list[Path] = field(default_factory=list)


def load_baselines(out: Path, mission: Mission) -> list[Baseline]:
    """Each of the mission's baselines that has flown: ``OUT/baselines/<policy>-s<seed>/``."""
    res = []
    for policy in mission.baselines:
        b = Baseline(policy)
        for seed in mission.seeds:
            p = out / "baselines" / f"{policy}-s{seed}" / "episodes.csv"
            if not p.exists():
                continue
            rows = _read_csv(p)
            if not rows:
                continue
            b.seeds.append(seed)
            b.paths.append(p)
            for row in rows:
                b.reward.append(float(row["reward"]))
                b.steps.append(int(row["steps"]))
                ws = _int(row.get("world_seed"))
                if ws is not None:
                    b.world_seeds.append(ws)
        if b.reward:
            res.append(b)
    return res


# ----------------------------------------------------------------------------- curves
def trailing_mean(values: list[float], window: int) -> np.ndarray:
    """Mean of the last ``window`` values at each index (fewer at the start)."""
    a = np.asarray(values, dtype=float)
    c = np.concatenate([[0.0], np.cumsum(a)])
    i = np.arange(1, len(a) + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


def common_grid(xs: list[np.ndarray], n: int = CURVE_POINTS) -> np.ndarray:
    """``n`` env steps from the latest first point to the earliest last point of the series
    ``xs`` (the range every series covers); one point where that range is empty."""
    lo = max(float(x[0]) for x in xs)
    hi = min(float(x[-1]) for x in xs)
    if hi <= lo:
        return np.array([hi])
    return np.linspace(lo, hi, n)


def _on_grid(series: dict[str, list[tuple[np.ndarray, np.ndarray]]],
             n: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """{arm: [(x, y) per trial]} → (grid, {arm: (n_trials, n_points)}) by ``np.interp``
    (the trials' own points where all have the same ones, at most ``n`` of them)."""
    xs = [x for v in series.values() for x, _ in v]
    if not xs:
        return np.array([]), {}
    if len(xs[0]) <= n and all(np.array_equal(x, xs[0]) for x in xs):
        grid = np.asarray(xs[0], dtype=float)  # every trial has the same points: keep them
    else:
        grid = common_grid(xs, n)
    return grid, {arm: np.array([np.interp(grid, x, y) for x, y in v])
                  for arm, v in series.items() if v}


def reward_series(t: Trial, window: int) -> tuple[np.ndarray, np.ndarray] | None:
    if not t.reward:
        return None
    x = np.asarray(t.global_step, dtype=float)
    order = np.argsort(x, kind="stable")
    return x[order], trailing_mean(t.reward, window)[order]


def val_series(t: Trial) -> tuple[np.ndarray, np.ndarray] | None:
    if not t.val:
        return None
    return (np.array([g for g, _ in t.val], dtype=float),
            np.array([v for _, v in t.val], dtype=float))


def plot_curves(grid: np.ndarray, curves: dict[str, st.CurveStats], title: str, ylabel: str,
                path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for arm, c in curves.items():
        style = {"marker": "o", "markersize": 3} if len(grid) <= 20 else {}
        line, = ax.plot(grid, c.iqm, label=f"{label(arm)} ({c.n_runs} seeds)", **style)
        ok = ~(np.isnan(c.low) | np.isnan(c.high))
        if ok.any():
            ax.fill_between(grid, np.where(ok, c.low, np.nan), np.where(ok, c.high, np.nan),
                            alpha=0.2, color=line.get_color())
    ax.set_title(title)
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if curves:
        ax.legend()
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- text
def _f(x: float | None, d: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:.{d}f}"


def _ci(e: st.Estimate, d: int = 2) -> str:
    return f"[{_f(e.low, d)}, {_f(e.high, d)}]" if e.defined else "[CI undefined]"


def _iqm_cell(s: st.ScoreStats, n_expected: int) -> str:
    if s.n_runs == 0:
        return "–"
    n = f" (n={s.n_runs})" if s.n_runs != n_expected else ""
    return f"{_f(s.iqm.value)} {_ci(s.iqm)}{n}"


def _ms(xs: list[float], d: int = 2) -> str:
    if not xs:
        return "–"
    if len(xs) == 1:
        return _f(xs[0], d)
    return f"{statistics.fmean(xs):.{d}f} ± {statistics.stdev(xs):.{d}f}"


def _ratio(xs: list[float], ref: list[float]) -> float | None:
    if not xs or not ref:
        return None
    b = statistics.fmean(ref)
    return statistics.fmean(xs) / b if b else None


def iqm_sentence(arm: str, ref: str, what: str, a: st.ScoreStats, b: st.ScoreStats) -> tuple[
        str, str]:
    """(relation, sentence) of ``arm``'s IQM interval against ``ref``'s on measure ``what``."""
    A, R = label(arm), label(ref)
    if a.n_runs == 0 or b.n_runs == 0:
        who = A if a.n_runs == 0 else R
        return "missing", f"{A} vs {R}, {what}: no {what} for {who} in its run directories: " \
                          "not compared"
    rel = st.interval_relation(a.iqm, b.iqm)
    if rel == "undefined":
        return rel, (f"{A}'s IQM {what} {_f(a.iqm.value)} ({a.n_runs} seed(s)) vs {R}'s "
                     f"{_f(b.iqm.value)} ({b.n_runs}): a CI needs at least 2 seeds a side, so "
                     "no difference can be shown")
    head = f"{A}'s IQM {what} CI {_ci(a.iqm)}"
    tail = {"overlap": f"overlaps {R}'s {_ci(b.iqm)}: no difference shown",
            "above": f"lies above {R}'s {_ci(b.iqm)}: {A} is better",
            "below": f"lies below {R}'s {_ci(b.iqm)}: {A} is worse"}[rel]
    return rel, f"{head} {tail}"


def poi_sentence(arm: str, ref: str, what: str, imp: st.Improvement) -> tuple[str, str]:
    """(relation to 0.5, sentence) of P(arm > ref) on measure ``what``."""
    A, R = label(arm), label(ref)
    p = imp.poi
    if math.isnan(p.value):
        return "missing", f"P({A} > {R}), {what}: no scores on one side: not shown"
    rel = st.value_relation(p, 0.5)
    head = f"P({A} > {R}) on {what} = {_f(p.value)}"
    tail = {"undefined": "CI undefined (fewer than 2 seeds a side): improvement not shown",
            "includes": f"CI {_ci(p)} includes 0.5: improvement not shown",
            "above": f"CI {_ci(p)} lies above 0.5: improvement shown",
            "below": f"CI {_ci(p)} lies below 0.5: {A} is worse (shown)"}[rel]
    return rel, f"{head}, {tail}"


def baseline_sentence(arm: str, policy: str, a: st.ScoreStats, b: st.ScoreStats) -> tuple[
        str, str, float | None]:
    """(relation, sentence, IQM difference) of ``arm``'s test return against a baseline's
    mean return per episode on the same test worlds."""
    A = label(arm)
    if a.n_runs == 0:
        return "missing", f"{A}: no test return in its run directories: not compared with " \
                          f"the {policy} baseline", None
    diff = a.iqm.value - b.iqm.value
    rel = st.value_relation(a.iqm, b.mean.value)
    head = (f"{A}'s IQM test return {_f(a.iqm.value)} {_ci(a.iqm)} vs the {policy} baseline's "
            f"mean {_f(b.mean.value)} per episode (IQM {_f(b.iqm.value)}): IQM difference "
            f"{diff:+.2f}")
    tail = {"undefined": f"CI undefined: beating {policy} not shown",
            "above": f"the CI lies above the baseline's mean: {A} beats {policy}",
            "includes": f"the CI includes the baseline's mean: beating {policy} not shown",
            "below": f"the CI lies below the baseline's mean: {A} is worse than {policy}"}[rel]
    return rel, f"{head}; {tail}", diff


def paper_lines(mission: Mission, ours: dict) -> str:
    """The paper's figures for this setup, ours beside each."""
    p = mission.paper
    out = []
    pb = PAPER_BLOCK_EPISODES
    if p.reward_ratio_guidance_vs_epsilon:
        out.append(f"- guidance / ε-greedy average reward, last {pb} episodes: paper "
                   f"**{p.reward_ratio_guidance_vs_epsilon:g}×**, ours "
                   f"{_f(ours.get('reward_ratio_guidance_vs_epsilon'))}×")
    if p.steps_guidance and p.steps_epsilon:
        out.append(f"- steps per episode, last {pb} episodes: paper guidance ~{p.steps_guidance:g}"
                   f", ε-greedy ~{p.steps_epsilon:g}; ours guidance "
                   f"{_f(ours.get('steps_guidance'), 1)}, ε-greedy "
                   f"{_f(ours.get('steps_epsilon'), 1)}")
    if p.note:
        out.append(f"- {p.note}")
    return "\n".join(out) + "\n" if out else "(none given)\n"


def _clean(x):
    """JSON-safe: nan/inf → None, numpy scalars → Python, paths → str."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_clean(v) for v in x.tolist()]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return None if math.isnan(x) or math.isinf(x) else x
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    return x


# ----------------------------------------------------------------------------- the report
@dataclass
class Report:
    """Everything the report states, and its Markdown."""

    numbers: dict
    """What ``summary.json`` holds (JSON-safe)."""
    table: str
    """The per-arm and baseline tables (Markdown)."""
    markdown: str
    """All of ``summary.md``."""
    trials: list[Trial]
    curves: dict
    """``reward_steps`` / ``eval_steps``: (grid, {arm: CurveStats})."""


def _rel(p: Path, out: Path) -> str:
    try:
        return os.path.relpath(p, out)
    except ValueError:
        return str(p)


def build_report(mission: Mission, out: Path, *, reps: int = st.DEFAULT_REPS,
                 seed: int = st.DEFAULT_SEED) -> Report:
    """Read the mission's run directories under ``out`` and compute the report."""
    from mission.report import ReportError
    out = Path(out)
    block = mission.block_episodes
    pb = PAPER_BLOCK_EPISODES
    arms = list(mission.explorations)
    trials: dict[str, list[Trial]] = {a: [] for a in arms}
    missing, unreadable = [], {}
    for arm in arms:
        for s in mission.seeds:
            d = out / "trials" / f"{arm}-s{s}"
            if not ((d / "episodes.csv").exists() and (d / "config.toml").exists()):
                missing.append(_rel(d, out))
                continue
            try:
                trials[arm].append(load_trial(d, arm, s))
            except ReportError as exc:
                unreadable[_rel(d, out)] = str(exc)

    # per-trial scalars → per-arm scores
    scores: dict[str, dict[str, list[float]]] = {m: {} for m in (
        "test_return", "last_block_reward", "paper_block_reward", "final_val_return")}
    arm_numbers: dict[str, dict] = {}
    for arm in arms:
        rows = []
        for t in trials[arm]:
            rows.append({
                "seed": t.seed, "path": _rel(t.path, out), "status": t.status,
                "summary_arm": t.summary_arm, "env_steps": t.env_steps, "episodes": t.episodes,
                "test_return": t.test_return, "test_episodes": len(t.test_rewards),
                "test_return_source": t.test_return_source,
                "final_val_return": t.final_val_return, "val_evaluations": len(t.val),
                "first_block_reward": t.block_mean(t.reward, block, last=False),
                "last_block_reward": t.block_mean(t.reward, block),
                "last_block_steps": t.block_mean(t.steps, block),
                "paper_block_reward": t.block_mean(t.reward, pb),
                "paper_block_steps": t.block_mean(t.steps, pb)})
        for m in scores:
            scores[m][arm] = [r[m] for r in rows if r[m] is not None]
        arm_numbers[arm] = {
            "label": label(arm), "seeds": [t.seed for t in trials[arm]],
            "n_seeds": len(trials[arm]), "env_steps": [t.env_steps for t in trials[arm]],
            "episodes": [t.episodes for t in trials[arm]], "trials": rows,
            "last_block_steps": [r["last_block_steps"] for r in rows
                                 if r["last_block_steps"] is not None],
            "paper_block_steps": [r["paper_block_steps"] for r in rows
                                  if r["paper_block_steps"] is not None],
            "first_block_reward": [r["first_block_reward"] for r in rows
                                   if r["first_block_reward"] is not None]}
    stats = {m: st.score_stats(v, reps=reps, seed=seed) for m, v in scores.items()}
    for m, by_arm in stats.items():
        for arm, s in by_arm.items():
            arm_numbers[arm][m] = s.to_dict()

    ref = REFERENCE_ARM if REFERENCE_ARM in arms else None
    comparisons = []
    for arm in arms:
        a = arm_numbers[arm]
        a["ratio_to_epsilon"] = _ratio(scores["last_block_reward"][arm],
                                       scores["last_block_reward"].get(REFERENCE_ARM, []))
        a["paper_block_ratio_to_epsilon"] = _ratio(
            scores["paper_block_reward"][arm], scores["paper_block_reward"].get(REFERENCE_ARM, []))
        a["poi_vs_epsilon"] = None
    if ref is not None:
        for m in MEASURES:
            what = _what(m, block)
            pois = st.probability_of_improvement(scores[m], ref, reps=reps, seed=seed)
            for arm, imp in pois.items():
                if arm_numbers[arm]["poi_vs_epsilon"] is None:
                    arm_numbers[arm]["poi_vs_epsilon"] = {}
                arm_numbers[arm]["poi_vs_epsilon"][m] = imp.to_dict()
                rel, text = iqm_sentence(arm, ref, what, stats[m][arm], stats[m][ref])
                comparisons.append({"kind": "iqm_ci", "measure": m, "arm": arm, "against": ref,
                                    "relation": rel, "sentence": text})
                rel, text = poi_sentence(arm, ref, what, imp)
                comparisons.append({"kind": "poi", "measure": m, "arm": arm, "against": ref,
                                    "relation": rel, "sentence": text,
                                    "poi": imp.poi.value,
                                    "poi_ci": [imp.poi.low, imp.poi.high]})

    # baselines on the test worlds
    trial_worlds = [sorted(set(t.test_world_seeds)) for a in arms for t in trials[a]
                    if t.test_world_seeds]
    shared = trial_worlds[0] if trial_worlds and all(w == trial_worlds[0]
                                                     for w in trial_worlds) else None
    base_numbers = {}
    baselines = load_baselines(out, mission)
    for b in baselines:
        bs = st.score_stats({b.policy: b.reward}, reps=reps, seed=seed)[b.policy]
        same = (sorted(set(b.world_seeds)) == shared) if shared and b.world_seeds else None
        base_numbers[b.policy] = {
            "seeds": b.seeds, "episodes": len(b.reward), "paths": [_rel(p, out) for p in b.paths],
            "return_per_episode": bs.to_dict(), "mean_steps": statistics.fmean(b.steps),
            "world_seeds": sorted(set(b.world_seeds)), "same_test_worlds_as_trials": same}
        for arm in arms:
            rel, text, diff = baseline_sentence(arm, b.policy, stats["test_return"][arm], bs)
            arm_numbers[arm].setdefault("vs_baselines", {})[b.policy] = {
                "iqm_difference": diff, "baseline_mean": bs.mean.value,
                "baseline_iqm": bs.iqm.value, "relation": rel,
                "beats": None if rel in ("undefined", "missing") else rel == "above",
                "sentence": text}
            comparisons.append({"kind": "baseline", "measure": "test_return", "arm": arm,
                                "against": f"baseline:{b.policy}", "relation": rel,
                                "sentence": text, "iqm_difference": diff})

    # curves against env steps
    rs = {a: [s for s in (reward_series(t, block) for t in trials[a]) if s is not None]
          for a in arms}
    vs = {a: [s for s in (val_series(t) for t in trials[a]) if s is not None] for a in arms}
    r_grid, r_curves = _on_grid(rs, CURVE_POINTS)
    v_grid, v_curves = _on_grid(vs, CURVE_POINTS)
    r_stats = st.iqm_curve(r_curves, reps=reps, seed=seed)
    v_stats = st.iqm_curve(v_curves, reps=reps, seed=seed)
    curves_numbers = {
        "reward_steps": {"env_steps": r_grid, "window_episodes": block,
                         "arms": {a: c.to_dict() for a, c in r_stats.items()}},
        "eval_steps": {"env_steps": v_grid, "split": "val",
                       "arms": {a: c.to_dict() for a, c in v_stats.items()}}}

    def _mean(m: str, arm: str) -> float | None:
        xs = arm_numbers.get(arm, {}).get(m) or []
        return statistics.fmean(xs) if xs else None

    ours = {"reward_ratio_guidance_vs_epsilon": arm_numbers.get("guidance", {}).get(
                "paper_block_ratio_to_epsilon"),
            "steps_guidance": _mean("paper_block_steps", "guidance"),
            "steps_epsilon": _mean("paper_block_steps", "epsilon")}
    numbers = {
        "mission": {"name": mission.name, "file": str(mission.path),
                    "explorations": arms, "seeds": list(mission.seeds),
                    "block_episodes": block, "baselines": list(mission.baselines),
                    "baseline_episodes": mission.baseline_episodes},
        "statistics": {
            "reps": reps, "seed": seed, "confidence": st.CONFIDENCE,
            "interval": "percentile, stratified bootstrap over seeds "
                        "(rliable.library.get_interval_estimates)",
            "iqm": "rliable.metrics.aggregate_iqm (25 % trimmed mean)",
            "poi": "rliable.metrics.probability_of_improvement",
            "reference_arm": ref, "primary_measure": "test_return",
            "measures": {m: _what(m, block) for m in scores}},
        "arms": arm_numbers,
        "baselines": base_numbers,
        "test_worlds_shared_by_trials": shared is not None if trial_worlds else None,
        "comparisons": comparisons,
        "curves": curves_numbers,
        "paper": {"block_episodes": pb, **dataclasses.asdict(mission.paper), "ours": ours},
        "sources": {"root": _shown_root(out),
                    "trials": {_rel(t.path, out): t.files for a in arms for t in trials[a]},
                    "baselines": [_rel(p, out) for b in baselines for p in b.paths],
                    "missing": missing, "unreadable": unreadable},
    }
    table = _tables(mission, arm_numbers, stats, base_numbers, block)
    md = _markdown(mission, numbers, table, comparisons, ours, block, out)
    return Report(_clean(numbers), table, md, [t for a in arms for t in trials[a]],
                  {"reward_steps": (r_grid, r_stats), "eval_steps": (v_grid, v_stats)})


def _what(m: str, block: int) -> str:
    return {"test_return": "test return",
            "last_block_reward": f"training reward over the last {block} episodes",
            "paper_block_reward": f"training reward over the last {PAPER_BLOCK_EPISODES} "
                                  "episodes",
            "final_val_return": "final validation return"}[m]


def _tables(mission: Mission, arm_numbers: dict, stats: dict, base_numbers: dict,
            block: int) -> str:
    ref = label(REFERENCE_ARM)
    lines = [f"| arm | seeds | episodes per trial | env steps per trial | test return: IQM "
             f"[95 % CI] | test return: mean | reward, last {block} episodes: IQM [95 % CI] | "
             f"reward, last {block}: mean | P(arm > {ref}), test return [95 % CI] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for arm, a in arm_numbers.items():
        n = a["n_seeds"]
        t, lb = stats["test_return"][arm], stats["last_block_reward"][arm]
        poi = (a.get("poi_vs_epsilon") or {}).get("test_return")
        poi_s = "–" if arm == REFERENCE_ARM or not poi or poi["value"] is None else (
            f"{_f(poi['value'])} " + (f"[{_f(poi['ci'][0])}, {_f(poi['ci'][1])}]"
                                      if poi["ci"][0] is not None else "[CI undefined]"))
        lines.append(f"| {arm} | {','.join(map(str, a['seeds'])) or '–'} | "
                     f"{','.join(map(str, a['episodes'])) or '–'} | "
                     f"{','.join(map(str, a['env_steps'])) or '–'} | {_iqm_cell(t, n)} | "
                     f"{_f(t.mean.value)} | {_iqm_cell(lb, n)} | {_f(lb.mean.value)} | {poi_s} |")
    if base_numbers:
        lines += ["", "| baseline (test worlds) | seeds | episodes | return per episode: mean | "
                      "return per episode: IQM [95 % CI] | steps per episode: mean | same test "
                      "worlds as the trials |", "|---|---|---|---|---|---|---|"]
        for policy, b in base_numbers.items():
            r = b["return_per_episode"]
            ci = (f"[{_f(r['iqm_ci'][0])}, {_f(r['iqm_ci'][1])}]" if r["iqm_ci"][0] is not None
                  else "[CI undefined]")
            same = {True: "yes", False: "**no**", None: "–"}[b["same_test_worlds_as_trials"]]
            lines.append(f"| baseline: {policy} | {','.join(map(str, b['seeds']))} | "
                         f"{b['episodes']} | {_f(r['mean'])} | {_f(r['iqm'])} {ci} | "
                         f"{_f(b['mean_steps'], 1)} | {same} |")
    return "\n".join(lines) + "\n"


def _shown_root(out: Path) -> str:
    """The output folder as a reader can find it: relative to the working directory when it
    lies below it (a results folder in the repository), else absolute."""
    try:
        return str(out.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(out.resolve())


def _exploration_md(mission: Mission, out: Path) -> str:
    """What each trial's exploration did (mission/exploration_report.py), "" without
    diagnostics."""
    from mission.exploration_report import exploration_table
    dirs = [out / "trials" / f"{arm}-s{seed}" for arm in mission.explorations
            for seed in mission.seeds]
    table = exploration_table([d for d in dirs if (d / "episodes.csv").exists()])
    return ("\n## What the exploration did\n\n" + table + "\nShares are of the exploration "
            "choices over the whole run; the worst window is the largest share one action took "
            "of the exploration choices in a 500-step window after the first 1,000 steps "
            "(windows with at least 20 choices); altitude in m above home; cells: distinct "
            "1 m cells flown over per episode (mean).\n") if table else ""


def _markdown(mission: Mission, numbers: dict, table: str, comparisons: list, ours: dict,
              block: int, out: Path | None = None) -> str:
    pb = PAPER_BLOCK_EPISODES
    s = numbers["statistics"]
    arms = numbers["arms"]
    md = [f"# {mission.name}: {mission.description}\n\n",
          f"Arms {', '.join(mission.explorations)} × seeds "
          f"{', '.join(map(str, mission.seeds))}. The primary measure is each trial's final "
          "greedy **test return** (`best.pt` on the test worlds, the mean over the test rows "
          "of its eval.csv); the secondary the mean training reward over the last "
          f"{block} episodes. Per arm: the interquartile mean (IQM) over seeds with a "
          f"{s['confidence']:.0%} stratified-bootstrap confidence interval (rliable, "
          f"{s['reps']} resamples, seed {s['seed']}) and the mean; P(arm > ε-greedy) is the "
          "probability of improvement with its interval. With one seed an interval is "
          "undefined.\n\n", table,
          "\n## What the intervals support\n\n"]
    for c in comparisons:
        md.append(f"- {c['sentence']}\n")
    if not comparisons:
        md.append("- nothing to compare yet\n")
    md += [f"\n## The paper's measure (mean reward over the last {pb} episodes of training)\n\n",
           f"| arm | reward, last {pb}: mean ± sd over seeds | / ε-greedy | steps per episode, "
           f"last {pb} | reward, first {block} | reward, last {block} / ε-greedy | final "
           "validation return: IQM [95 % CI] |\n", "|---|---|---|---|---|---|---|\n"]
    for arm, a in arms.items():
        pr = a["paper_block_reward"]["scores"]
        fv = a["final_val_return"]
        fv_s = "–" if fv["iqm"] is None else (
            f"{_f(fv['iqm'])} " + (f"[{_f(fv['iqm_ci'][0])}, {_f(fv['iqm_ci'][1])}]"
                                    if fv["iqm_ci"][0] is not None else "[CI undefined]"))
        md.append(f"| {arm} | {_ms(pr)} | {_f(a['paper_block_ratio_to_epsilon'])} | "
                  f"{_ms(a['paper_block_steps'], 1)} | {_ms(a['first_block_reward'])} | "
                  f"{_f(a['ratio_to_epsilon'])} | {fv_s} |\n")
    md += ["\nThe paper (Roghair et al.) for this setup:\n\n", paper_lines(mission, ours),
           _exploration_md(mission, out) if out is not None else "",
           "\n## Curves\n\n",
           f"Training return against env steps (trailing mean of {block} episodes, IQM over "
           "seeds, 95 % band): ![reward against env steps](reward_steps.png)\n\n",
           "Greedy validation return against env steps (IQM over seeds, 95 % band): "
           "![validation return against env steps](eval_steps.png)\n\n",
           f"The paper's figures, per block of {block} episodes (mean over seeds, min–max "
           "band): ![average reward per block](reward.png) ![average steps per block]"
           "(steps.png)\n\n",
           "## Sources\n\n",
           f"Every number above is computed from these files (under `{numbers['sources']['root']}`"
           "); summary.json holds them all.\n\n"]
    for d, files in numbers["sources"]["trials"].items():
        md.append(f"- `{d}/`: {', '.join(files)}\n")
    for p in numbers["sources"]["baselines"]:
        md.append(f"- `{p}`\n")
    for d in numbers["sources"]["missing"]:
        md.append(f"- `{d}/`: missing (no episodes.csv and config.toml)\n")
    for d, why in numbers["sources"]["unreadable"].items():
        md.append(f"- `{d}/`: unreadable: {why}\n")
    return "".join(md)


def _provenance_md(p: dict) -> str:
    libs = ", ".join(f"{k} {v}" for k, v in (p.get("libraries") or {}).items() if v)
    dirty = {True: " (dirty tree)", False: "", None: ""}[p.get("git_dirty")]
    dev = (p.get("device") or {}).get("name")
    return (f"\n## Provenance\n\n- commit `{p.get('git_commit')}`{dirty}\n"
            f"- Python {p.get('python')}; {libs}\n"
            f"- {p.get('cpu_model')}, {p.get('cpu_affinity')} of {p.get('cpu_count')} CPUs; "
            f"device {dev}; host {p.get('hostname')}\n"
            f"- started {p.get('started_utc')}; this process {p.get('wall_s')} s wall, "
            f"{p.get('cpu_s')} s CPU; its children {p.get('children_cpu_s')} s CPU\n")


def write_report(mission: Mission, out: Path, *, reps: int = st.DEFAULT_REPS,
                 seed: int = st.DEFAULT_SEED,
                 provenance: dict | Callable[[], dict] | None = None) -> tuple[str, list[Path]]:
    """Build the report and write ``summary.md``, ``summary.json`` (with ``provenance`` under
    its key when given: a dict, or a function called once the figures are drawn, so that its
    wall and CPU times include the report's own work), ``reward_steps.png``, ``eval_steps.png``, ``reward.png`` and
    ``steps.png`` (the figures only where there is data). → (the tables, files written)."""
    from mission.report import plot
    out = Path(out)
    rep = build_report(mission, out, reps=reps, seed=seed)
    files: list[Path] = []
    groups: dict[tuple[str, str], list] = {}
    for t in rep.trials:
        if t.reward:
            groups.setdefault((t.env, t.arm), []).append(t.run)
    if groups:
        files.append(plot(groups, "reward", mission.block_episodes, out / "reward.png"))
        files.append(plot(groups, "steps", mission.block_episodes, out / "steps.png"))
    grid, curves = rep.curves["reward_steps"]
    if curves:
        files.append(plot_curves(grid, curves, "training return against env steps",
                                 f"episode return (trailing mean of {mission.block_episodes})",
                                 out / "reward_steps.png"))
    grid, curves = rep.curves["eval_steps"]
    if curves:
        files.append(plot_curves(grid, curves, "greedy validation return against env steps",
                                 "validation return", out / "eval_steps.png"))
    md = rep.markdown
    numbers = dict(rep.numbers)
    numbers["files"] = [f.name for f in files] + ["summary.md", "summary.json"]
    if provenance is not None:
        prov = provenance() if callable(provenance) else provenance
        numbers["provenance"] = _clean(prov)
        md += _provenance_md(prov)
    atomic.write_text(out / "summary.md", md)
    atomic.write_text(out / "summary.json", json.dumps(numbers, indent=2, allow_nan=False))
    files += [out / "summary.md", out / "summary.json"]
    return rep.table, files
