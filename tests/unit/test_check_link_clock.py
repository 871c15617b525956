"""The checker's VehicleLink runs on an injectable clock: its 1 Hz HEARTBEAT, its 20 Hz
setpoint stream and the running check's deadline are judged on that clock, not on how busy
the machine is (no vehicle, no bridge: a bound UDP socket that nobody talks to)."""
from __future__ import annotations

import pytest

from mission.check.link import (GCS_HEARTBEAT_PERIOD_S, SETPOINT_PERIOD_S, CheckTimeout,
                                VehicleLink)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def link_and_clock():
    from mission.launch import free_udp_port

    clock = FakeClock()
    link = VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}", clock=clock)
    yield link, clock
    link.close()


def test_heartbeat_and_setpoint_periods_follow_the_links_clock(link_and_clock):
    link, clock = link_and_clock
    heartbeats, setpoints = [], []
    send = link.mav.heartbeat_send
    link.mav.heartbeat_send = lambda *a, **k: (heartbeats.append(clock.t), send(*a, **k))
    link.setpoint = lambda: setpoints.append(clock.t)
    start = clock.t
    for _ in range(1001):  # 10 s of the fake clock in 10 ms ticks, no wall time passes
        link._tick()
        clock.t += 0.01
    assert len(heartbeats) == pytest.approx(10.0 / GCS_HEARTBEAT_PERIOD_S + 1, abs=1)
    assert heartbeats[0] == start
    gaps = [b - a for a, b in zip(heartbeats, heartbeats[1:])]
    assert min(gaps) >= GCS_HEARTBEAT_PERIOD_S - 1e-9 and max(gaps) < GCS_HEARTBEAT_PERIOD_S + 0.011
    assert len(setpoints) == pytest.approx(10.0 / SETPOINT_PERIOD_S, rel=0.05)
    sp_gaps = [b - a for a, b in zip(setpoints, setpoints[1:])]
    assert min(sp_gaps) >= SETPOINT_PERIOD_S - 1e-9


def test_the_checks_deadline_is_read_on_the_links_clock(link_and_clock):
    link, clock = link_and_clock
    link.deadline = clock.t + 5.0
    clock.t += 6.0  # the limit has passed on the link's clock: no wall wait before the verdict
    with pytest.raises(CheckTimeout):
        link._next(30.0)
    with link.extra_time(2.0):
        assert link.deadline == pytest.approx(clock.t + 2.0)
    assert link.deadline == pytest.approx(clock.t - 1.0)
