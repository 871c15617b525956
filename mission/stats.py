"""Statistics a reviewer accepts for a handful of seeds: the interquartile mean (IQM) with a
stratified-bootstrap confidence interval and the probability of improvement, via ``rliable``
(Agarwal et al., "Deep RL at the edge of the statistical precipice", NeurIPS 2021).

All functions are pure: numbers in, frozen dataclasses out. Every bootstrap is seeded
(``seed``), so a report made twice from the same run directories gives the same intervals.
rliable's bootstrap draws its indices from NumPy's global generator (its ``random_state``
argument does not reach them), so each call seeds that generator for its own duration and
puts the caller's state back afterwards.

With fewer than two runs a confidence interval is undefined: the point estimate is given and
the interval is ``(nan, nan)`` (no bootstrap is run). With no runs at all everything is nan.
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

DEFAULT_REPS = 2000
"""Bootstrap resamples per estimate (rliable's own default is 50,000; 2,000 keeps a report
within seconds and moves a 95 % bound by well under its own width)."""
DEFAULT_SEED = 0
"""Seed of every bootstrap unless given."""
CONFIDENCE = 0.95
"""Coverage of the intervals."""
NAN = float("nan")


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its confidence interval (``nan`` bounds: undefined)."""

    value: float
    """The estimate on all the runs."""
    low: float
    """Lower bound of the interval."""
    high: float
    """Upper bound of the interval."""

    @property
    def defined(self) -> bool:
        """Whether the interval exists (at least two runs on each side)."""
        return not (math.isnan(self.low) or math.isnan(self.high))

    def contains(self, x: float) -> bool:
        """``low <= x <= high`` (False where the interval is undefined)."""
        return self.defined and self.low <= x <= self.high

    def to_dict(self) -> dict:
        """``{"value", "ci"}`` with ``None`` for nan (JSON has no nan)."""
        return {"value": _num(self.value), "ci": [_num(self.low), _num(self.high)]}


@dataclass(frozen=True)
class ScoreStats:
    """One method's scalar scores over its runs (one score per run, e.g. per seed)."""

    n_runs: int
    """Runs the scores come from."""
    iqm: Estimate
    """Interquartile mean (25 % trimmed mean) with its stratified-bootstrap interval."""
    mean: Estimate
    """Plain mean with its bootstrap interval."""
    scores: tuple[float, ...]
    """The scores themselves, in the order given."""

    def to_dict(self) -> dict:
        return {"n": self.n_runs, "iqm": _num(self.iqm.value),
                "iqm_ci": [_num(self.iqm.low), _num(self.iqm.high)],
                "mean": _num(self.mean.value),
                "mean_ci": [_num(self.mean.low), _num(self.mean.high)],
                "scores": [_num(s) for s in self.scores]}


@dataclass(frozen=True)
class Improvement:
    """P(a run of ``method`` scores higher than a run of ``reference``): 0.5 is no difference."""

    method: str
    reference: str
    poi: Estimate
    """The probability (Mann–Whitney U / (n_x·n_y), ties count half) and its interval."""

    def to_dict(self) -> dict:
        return {"method": self.method, "reference": self.reference, **self.poi.to_dict()}


@dataclass(frozen=True)
class CurveStats:
    """One method's IQM curve: per point, the IQM over runs and its interval."""

    n_runs: int
    iqm: np.ndarray
    """Shape ``(n_points,)``."""
    low: np.ndarray
    """Shape ``(n_points,)``: lower bounds (nan with fewer than two runs)."""
    high: np.ndarray
    """Shape ``(n_points,)``: upper bounds."""

    def to_dict(self) -> dict:
        return {"n": self.n_runs, "iqm": [_num(v) for v in self.iqm],
                "ci_low": [_num(v) for v in self.low], "ci_high": [_num(v) for v in self.high]}


def _num(x: float) -> float | None:
    x = float(x)
    return None if math.isnan(x) or math.isinf(x) else x


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """NumPy's global generator seeded with ``seed`` for the block, then restored."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _runs(x: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if np.isnan(a).any():
        raise ValueError(f"{name}: scores contain nan (leave the missing runs out)")
    return a


def _interval(scores: np.ndarray | list[np.ndarray], func: Callable[..., np.ndarray],
              reps: int, seed: int) -> np.ndarray:
    """rliable's stratified-bootstrap percentile interval of ``func``: shape (2, k)."""
    from rliable import library as rly
    with _seeded(seed):
        _, ci = rly.get_interval_estimates({"x": scores}, func, reps=reps,
                                           confidence_interval_size=CONFIDENCE)
    return np.asarray(ci["x"], dtype=float)


def score_stats(scores: Mapping[str, ArrayLike], *, reps: int = DEFAULT_REPS,
                seed: int = DEFAULT_SEED) -> dict[str, ScoreStats]:
    """IQM and mean with 95 % stratified-bootstrap intervals of each method's scores.

    ``scores``: {method: array of shape ``(n_runs,)``}, one scalar per run (e.g. a trial's
    final test return per seed). → {method: :class:`ScoreStats`}. The IQM is rliable's
    ``metrics.aggregate_iqm`` (``scipy.stats.trim_mean(x, 0.25)``); each method's bootstrap
    uses ``seed``, so the result does not depend on the order of the methods.
    """
    from rliable import metrics
    out = {}
    for method, x in scores.items():
        a = _runs(x, method)
        n = len(a)
        if n == 0:
            out[method] = ScoreStats(0, Estimate(NAN, NAN, NAN), Estimate(NAN, NAN, NAN), ())
            continue
        m = a.reshape(n, 1)
        iqm, mean = float(metrics.aggregate_iqm(m)), float(metrics.aggregate_mean(m))
        if n < 2:
            lo = hi = np.array([NAN, NAN])
        else:
            ci = _interval(m, lambda s: np.array([metrics.aggregate_iqm(s),
                                                   metrics.aggregate_mean(s)]), reps, seed)
            lo, hi = ci[0], ci[1]
        out[method] = ScoreStats(n, Estimate(iqm, float(lo[0]), float(hi[0])),
                                 Estimate(mean, float(lo[1]), float(hi[1])),
                                 tuple(float(v) for v in a))
    return out


def probability_of_improvement(scores: Mapping[str, ArrayLike], reference: str, *,
                               reps: int = DEFAULT_REPS,
                               seed: int = DEFAULT_SEED) -> dict[str, Improvement]:
    """P(method > ``reference``) with its 95 % stratified-bootstrap interval, for each method
    of ``scores`` other than the reference.

    ``scores``: {method: array ``(n_runs,)``} (methods may have different ``n_runs``);
    ``reference`` must be one of its keys. → {method: :class:`Improvement`}. The value is
    rliable's ``metrics.probability_of_improvement`` (identical samples: exactly 0.5); the
    interval resamples each side's runs independently. A side with fewer than two runs: the
    value alone, interval nan; a side with none: nan.
    """
    from rliable import metrics
    if reference not in scores:
        raise ValueError(f"reference {reference!r} is not among {sorted(scores)}")
    y = _runs(scores[reference], reference)
    out = {}
    for method, x in scores.items():
        if method == reference:
            continue
        a = _runs(x, method)
        if len(a) == 0 or len(y) == 0:
            out[method] = Improvement(method, reference, Estimate(NAN, NAN, NAN))
            continue
        xs, ys = a.reshape(-1, 1), y.reshape(-1, 1)
        p = float(metrics.probability_of_improvement(xs, ys))
        if len(a) < 2 or len(y) < 2:
            lo = hi = NAN
        else:
            ci = _interval([xs, ys], lambda u, v: np.array(
                [metrics.probability_of_improvement(u, v)]), reps, seed)
            lo, hi = float(ci[0][0]), float(ci[1][0])
        out[method] = Improvement(method, reference, Estimate(p, lo, hi))
    return out


def iqm_curve(curves: Mapping[str, ArrayLike], *, reps: int = DEFAULT_REPS,
              seed: int = DEFAULT_SEED) -> dict[str, CurveStats]:
    """Per point, the IQM over runs with its 95 % stratified-bootstrap interval.

    ``curves``: {method: array ``(n_runs, n_points)``}, each run's value at common x points
    (e.g. env steps). → {method: :class:`CurveStats`} with arrays ``(n_points,)``. Each point
    is ``metrics.aggregate_iqm`` of that column; the bootstrap resamples runs per point, as
    rliable's sample-efficiency curves do. A nan in a column: that point is nan.
    """
    from scipy import stats as sps
    out = {}
    for method, c in curves.items():
        a = np.asarray(c, dtype=float)
        if a.ndim != 2:
            raise ValueError(f"{method}: curves must be (n_runs, n_points), got {a.shape}")
        n, k = a.shape
        if n == 0 or k == 0:
            empty = np.full(k, NAN)
            out[method] = CurveStats(n, empty, empty.copy(), empty.copy())
            continue
        iqm = np.asarray(sps.trim_mean(a, 0.25, axis=0), dtype=float)
        if n < 2:
            lo, hi = np.full(k, NAN), np.full(k, NAN)
        else:
            # (runs, 1 task, points); rliable samples run indices for every (task, point)
            ci = _interval(a.reshape(n, 1, k),
                           lambda s: np.asarray(sps.trim_mean(s[:, 0, :], 0.25, axis=0)),
                           reps, seed)
            lo, hi = ci[0], ci[1]
            bad = np.isnan(a).any(axis=0)
            lo[bad], hi[bad] = NAN, NAN
        out[method] = CurveStats(n, iqm, np.asarray(lo, float), np.asarray(hi, float))
    return out


def interval_relation(a: Estimate, b: Estimate) -> str:
    """Where ``a``'s interval lies against ``b``'s: ``above`` (a.low > b.high), ``below``
    (a.high < b.low), ``overlap``, or ``undefined`` (either interval undefined)."""
    if not (a.defined and b.defined):
        return "undefined"
    if a.low > b.high:
        return "above"
    if a.high < b.low:
        return "below"
    return "overlap"


def value_relation(a: Estimate, x: float) -> str:
    """Where ``a``'s interval lies against the number ``x``: ``above`` (low > x), ``below``
    (high < x), ``includes``, or ``undefined`` (no interval, or ``x`` is nan)."""
    if not a.defined or math.isnan(x):
        return "undefined"
    if a.low > x:
        return "above"
    if a.high < x:
        return "below"
    return "includes"
