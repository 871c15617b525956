"""mission.stats: IQM with stratified-bootstrap intervals, the probability of improvement and
IQM curves (rliable), on inputs whose answers are known."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import trim_mean

from mission import stats

REPS = 500


def test_iqm_is_the_25_percent_trimmed_mean_and_its_ci_contains_it():
    x = np.array([1.0, 2.0, 3.0, 4.0, 10.0, 20.0, 5.0, 6.0, -3.0, 7.0, 8.0, 9.0])
    s = stats.score_stats({"a": x}, reps=REPS)["a"]
    assert s.n_runs == 12 and s.scores == tuple(x)
    assert s.iqm.value == pytest.approx(trim_mean(x, 0.25))
    assert s.mean.value == pytest.approx(x.mean())
    assert s.iqm.defined and s.iqm.low <= s.iqm.value <= s.iqm.high
    assert s.mean.contains(x.mean())
    assert s.iqm.low >= x.min() and s.iqm.high <= x.max()
    d = s.to_dict()
    assert d["iqm"] == s.iqm.value and d["iqm_ci"] == [s.iqm.low, s.iqm.high] and d["n"] == 12


def test_seeded_hence_reproducible_and_the_global_rng_is_left_alone():
    x = {"a": np.random.default_rng(3).normal(size=6), "b": [1.0, 2.0, 5.0]}
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    one = stats.score_stats(x, reps=REPS, seed=7)
    assert np.array_equal(np.random.get_state()[1], before)
    two = stats.score_stats(dict(reversed(list(x.items()))), reps=REPS, seed=7)
    assert one["a"] == two["a"] and one["b"] == two["b"]
    other = stats.score_stats(x, reps=REPS, seed=8)
    assert other["a"].iqm.value == one["a"].iqm.value
    assert (other["a"].iqm.low, other["a"].iqm.high) != (one["a"].iqm.low, one["a"].iqm.high)


def test_wider_confidence_from_more_spread():
    rng = np.random.default_rng(0)
    base = rng.normal(size=10)
    narrow = stats.score_stats({"n": base}, reps=REPS)["n"].iqm
    wide = stats.score_stats({"w": 10 * base}, reps=REPS)["w"].iqm
    assert wide.high - wide.low > 5 * (narrow.high - narrow.low)


def test_poi_of_separated_samples_is_one_and_of_identical_samples_one_half():
    p = stats.probability_of_improvement(
        {"ref": [1.0, 2.0, 3.0, 4.0], "better": [10.0, 11.0, 12.0, 13.0],
         "worse": [-9.0, -8.0, -7.0], "same": [1.0, 2.0, 3.0, 4.0]}, "ref", reps=REPS)
    assert set(p) == {"better", "worse", "same"}
    assert p["better"].poi.value == pytest.approx(1.0)
    assert p["better"].poi.low == pytest.approx(1.0) and p["better"].poi.high == 1.0
    assert p["worse"].poi.value == pytest.approx(0.0) and p["worse"].poi.high == 0.0
    assert p["same"].poi.value == 0.5 and p["same"].poi.contains(0.5)
    assert p["same"].method == "same" and p["same"].reference == "ref"
    assert stats.value_relation(p["better"].poi, 0.5) == "above"
    assert stats.value_relation(p["same"].poi, 0.5) == "includes"
    assert stats.value_relation(p["worse"].poi, 0.5) == "below"
    with pytest.raises(ValueError):
        stats.probability_of_improvement({"a": [1.0]}, "b")


def test_poi_counts_ties_as_half():
    # x beats y in 2 of the 4 pairs, ties in 2 → (2 + 0.5·2) / 4
    p = stats.probability_of_improvement({"y": [1.0, 3.0], "x": [3.0, 3.0]}, "y", reps=REPS)
    assert p["x"].poi.value == pytest.approx(0.75)


def test_one_run_gives_the_value_and_an_undefined_interval():
    s = stats.score_stats({"a": [4.0], "none": []}, reps=REPS)
    assert s["a"].n_runs == 1 and s["a"].iqm.value == 4.0 and s["a"].mean.value == 4.0
    assert not s["a"].iqm.defined and math.isnan(s["a"].iqm.low)
    assert s["a"].to_dict()["iqm_ci"] == [None, None]
    assert s["none"].n_runs == 0 and math.isnan(s["none"].iqm.value)
    p = stats.probability_of_improvement({"r": [1.0], "x": [2.0], "y": []}, "r", reps=REPS)
    assert p["x"].poi.value == 1.0 and not p["x"].poi.defined
    assert math.isnan(p["y"].poi.value)
    c = stats.iqm_curve({"a": [[1.0, 2.0, 3.0]]}, reps=REPS)["a"]
    assert c.iqm.tolist() == [1.0, 2.0, 3.0] and np.isnan(c.low).all() and np.isnan(c.high).all()
    with pytest.raises(ValueError):
        stats.score_stats({"a": [1.0, float("nan")]})


def test_iqm_curve_per_point():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 20)) + np.linspace(0, 10, 20)
    c = stats.iqm_curve({"m": a}, reps=REPS)["m"]
    assert c.n_runs == 6 and c.iqm.shape == c.low.shape == c.high.shape == (20,)
    assert c.iqm == pytest.approx(trim_mean(a, 0.25, axis=0))
    from rliable import metrics
    assert c.iqm[7] == pytest.approx(metrics.aggregate_iqm(a[:, 7:8]))
    assert (c.low <= c.iqm).all() and (c.iqm <= c.high).all()
    assert c.iqm[-1] > c.iqm[0] + 5
    d = c.to_dict()
    assert len(d["iqm"]) == len(d["ci_low"]) == 20
    with pytest.raises(ValueError):
        stats.iqm_curve({"m": [1.0, 2.0]})


def test_interval_relations():
    E = stats.Estimate
    nan = float("nan")
    assert stats.interval_relation(E(5, 4, 6), E(1, 0, 2)) == "above"
    assert stats.interval_relation(E(1, 0, 2), E(5, 4, 6)) == "below"
    assert stats.interval_relation(E(1, 0, 3), E(2, 2.5, 4)) == "overlap"
    assert stats.interval_relation(E(1, nan, nan), E(2, 2.5, 4)) == "undefined"
    assert stats.value_relation(E(1, 0, 3), nan) == "undefined"
