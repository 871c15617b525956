"""The MAVLink-free pieces under AUTO.MISSION, goto and orbit, in-process: the reference point
that leads the vehicle, the geofence zones, the item checks, and the geodetic conversion
they share with the vehicle's reported position."""

from __future__ import annotations

import math

import pytest

from sim_bridge.autopilot.geofence import FenceZone, Geofence
from sim_bridge.autopilot.mission_store import (
    MissionCommand,
    MissionFrame,
    MissionItem,
    MissionResult,
    MissionType,
    check_item,
)
from sim_bridge.autopilot.trajectory import PathReference
from sim_bridge.fdm import FlightDynamics

NAN = float("nan")


def test_the_reference_point_keeps_its_limits_and_arrives():
    ref = PathReference((0.0, 0.0, -2.0), (20.0, 0.0, -2.0), 5.0, 3.0,
                        start_velocity=(0.0, 4.0, 0.0))  # moving east, the target is north
    dt, t, v_prev = 0.025, 0.0, (0.0, 4.0, 0.0)
    top = 0.0
    while not ref.done and t < 30.0:
        ref.advance(dt)
        v = tuple(ref.velocity)
        if ref.done:  # arrived: the last few cm/s are dropped at the point
            assert math.sqrt(sum(c * c for c in v_prev)) < 0.3
            break
        accel = math.sqrt(sum((a - b) ** 2 for a, b in zip(v, v_prev))) / dt
        assert accel <= 3.0 + 1e-6
        top = max(top, math.sqrt(sum(c * c for c in v)))
        v_prev, t = v, t + dt
    assert ref.done and ref.position_ned_m == (20.0, 0.0, -2.0)
    assert 4.9 < top <= 5.0 + 1e-9
    assert ref.advance(dt).velocity_ned_m_s == (0.0, 0.0, 0.0)  # held there


def test_a_climb_is_kept_within_the_climb_rate():
    ref = PathReference((0.0, 0.0, 0.0), (1.0, 0.0, -30.0), 5.0, 3.0, climb_max_m_s=1.5)
    for _ in range(400):
        ref.advance(0.025)
        assert -ref.velocity[2] <= 1.5 + 1e-9


def test_fence_zones_inclusion_and_exclusion():
    square = FenceZone(True, ((-10.0, -10.0), (-10.0, 10.0), (10.0, 10.0), (10.0, -10.0)))
    hole = FenceZone(False, center_ne_m=(5.0, 5.0), radius_m=2.0)
    fence = Geofence((square, hole))
    assert fence.breach((0.0, 0.0, -3.0), 0.0, 0.0) is None
    assert fence.breach((12.0, 0.0, -3.0), 0.0, 0.0) == "outside the inclusion zones"
    assert fence.breach((5.5, 5.5, -3.0), 0.0, 0.0) == "inside an exclusion zone"
    assert "GF_MAX_HOR_DIST" in fence.breach((8.0, 8.0, -3.0), 10.0, 0.0)
    assert "GF_MAX_VER_DIST" in fence.breach((0.0, 0.0, -31.0), 0.0, 30.0)
    assert Geofence().breach((1e4, 1e4, -1e3), 0.0, 0.0) is None  # nothing to breach


def test_geodetic_conversion_is_the_inverse_of_the_reported_position():
    fdm = FlightDynamics()
    for n, e in ((0.0, 0.0), (123.4, -56.7), (-9000.0, 9000.0)):
        lat, lon = fdm.geodetic_from_ned(n, e)
        back = fdm.ned_from_geodetic(lat, lon)
        assert back == pytest.approx((n, e), abs=1e-6)


@pytest.mark.parametrize("item,result", [
    (MissionItem(0, MissionFrame.GLOBAL_RELATIVE_ALT_INT, MissionCommand.NAV_LAND, 0, 1,
                 0, NAN, 0, NAN, 0, 0, 0.0), MissionResult.ACCEPTED),  # land "here"
    (MissionItem(0, MissionFrame.GLOBAL_INT, MissionCommand.NAV_WAYPOINT, 0, 1,
                 0, NAN, 0, NAN, 473977420, 85455940, 488.0 + 5.0), MissionResult.ACCEPTED),
    (MissionItem(0, MissionFrame.GLOBAL_INT, MissionCommand.NAV_WAYPOINT, 0, 1,
                 0, NAN, 0, NAN, 473977420, 85455940, 5.0), MissionResult.INVALID_PARAM7),  # AMSL
    (MissionItem(0, MissionFrame.MISSION, MissionCommand.NAV_WAYPOINT, 0, 1,
                 0, NAN, 0, NAN, 0, 0, 5.0), MissionResult.UNSUPPORTED_FRAME),
    (MissionItem(0, MissionFrame.GLOBAL_INT, MissionCommand.NAV_WAYPOINT, 0, 1,
                 0, NAN, 0, math.inf, 473977420, 85455940, 493.0), MissionResult.INVALID_PARAM4),
    (MissionItem(0, MissionFrame.GLOBAL_INT, MissionCommand.NAV_RALLY_POINT, 0, 1,
                 0, 0, 0, 0, 473977420, 85455940, 500.0), MissionResult.UNSUPPORTED),  # not here
])
def test_item_checks(item, result):
    fdm = FlightDynamics()
    assert check_item(item, MissionType.MISSION, fdm.ned_from_geodetic, 488.0).result is result
