"""The link's stream schedule (agent.link.pacing.Pacer) on made-up times: the rate it keeps
for a caller that wakes on time, late, or after a stall, whatever the machine is doing."""
from __future__ import annotations

import random
from itertools import pairwise

import pytest

from agent.link.pacing import Pacer

PERIOD_S = 1 / 16  # 16 Hz: binary-exact, so that the made-up times add up exactly


def ticks(pacer: Pacer, wakes) -> list[float]:
    """The wake times at which a tick was due."""
    return [t for t in wakes if pacer.due(t)]


def test_a_caller_on_time_gets_one_tick_per_period():
    p = Pacer(PERIOD_S, first_s=10.0)
    got = ticks(p, [10.0 + k * PERIOD_S for k in range(200)])
    assert len(got) == 200
    assert p.next_s == 10.0 + 200 * PERIOD_S


def test_polling_between_ticks_adds_none():
    p = Pacer(PERIOD_S)
    wakes = [k / 1024 for k in range(1024)]  # about every ms for 1 s
    assert ticks(p, wakes) == [k * PERIOD_S for k in range(16)]


def test_late_wakes_keep_the_grid_and_the_rate():
    """Each wake up to 0.9 of a period late: every tick still taken, none extra, no drift."""
    rng = random.Random(3)
    p = Pacer(PERIOD_S)
    wakes = [k * PERIOD_S + rng.uniform(0.0, 0.9 * PERIOD_S) for k in range(400)]
    got = ticks(p, wakes)
    assert len(got) == 400  # 16 per second of the clock over 25 s
    assert p.next_s == 400 * PERIOD_S  # booked on the grid, not on the wakes


def test_a_stall_gives_one_tick_then_a_new_grid_not_a_burst():
    p = Pacer(PERIOD_S)
    assert ticks(p, [0.0, 0.0625, 0.125]) == [0.0, 0.0625, 0.125]
    assert p.due(0.5)  # 0.3125 s late: one tick …
    assert not p.due(0.5) and not p.due(0.5625 - 1e-9)  # … not the five it missed
    assert p.next_s == 0.5625  # the grid starts again from the late tick
    assert p.due(0.5625)


def test_never_more_ticks_than_the_elapsed_time_allows():
    rng = random.Random(7)
    p = Pacer(PERIOD_S)
    t, wakes = 0.0, []
    for _ in range(5000):  # wakes anywhere from at once to three periods apart
        t += rng.choice([0.0, rng.uniform(0.0, 3 * PERIOD_S)])
        wakes.append(t)
    got = ticks(p, wakes)
    assert len(got) <= 1 + (got[-1] - got[0]) / PERIOD_S + 1e-9
    assert all(b - a > 0 for a, b in pairwise(got))  # one tick per wake at most


def test_restart_puts_the_next_tick_a_period_after_an_out_of_turn_send():
    p = Pacer(PERIOD_S)
    assert p.due(0.0)
    p.restart(0.03125)  # e.g. a new setpoint sent at once
    assert not p.due(0.0625) and not p.due(0.09375 - 1e-9)
    assert p.due(0.09375)


@pytest.mark.parametrize("period", [0.0, -1.0, float("nan")])
def test_a_period_must_be_positive(period):
    with pytest.raises(ValueError):
        Pacer(period)
