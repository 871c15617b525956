"""PX4's takeoff rule (issue 22, finding 10), with a plain pymavlink client on a real bridge.

NAV_TAKEOFF's param 7 is AMSL (home 488 m). A suggestion below home + MIS_TAKEOFF_ALT
(2.5 m) is raised to that minimum with PX4's STATUSTEXT "Using minimum takeoff altitude:
2.50 m" and ACCEPTED (the "takeoff 5" of ArduPilot-minded ground stations used to be DENIED:
"altitude -483.0 m"); one below the current altitude keeps the current altitude ("Already
higher than takeoff altitude").
"""
from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

from tests.gcs import NAN

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _takeoff(gcs, amsl_m: float, wait_s: float = 3.0):
    """Send NAV_TAKEOFF to ``amsl_m``; (the COMMAND_ACK, the STATUSTEXT texts seen)."""
    gcs.drain()
    gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0,
                              NAN, NAN, NAN, NAN, NAN, NAN, amsl_m)
    ack, texts = None, []
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and (ack is None or not texts):
        m = gcs.recv(["COMMAND_ACK", "STATUSTEXT"], timeout_s=0.2)
        if m is None:
            continue
        if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            ack = m
        elif m.get_type() == "STATUSTEXT":
            texts.append(m.text)
    return ack, texts


def _altitude(gcs, settle_s: float, timeout_s: float = 30.0) -> float:
    """Metres above home once the vehicle's own clock has run ``settle_s`` more seconds."""
    gcs.drain()
    lp = gcs.recv("LOCAL_POSITION_NED", timeout_s=2)
    t0 = lp.time_boot_ms
    deadline = time.monotonic() + timeout_s
    while lp.time_boot_ms - t0 < settle_s * 1000:
        assert time.monotonic() < deadline, "the vehicle's clock did not advance"
        lp = gcs.recv("LOCAL_POSITION_NED", timeout_s=2)
    return -lp.z


def test_a_low_takeoff_is_raised_to_the_minimum_never_denied(realtime_bridge):
    _, gcs = realtime_bridge
    assert gcs.command(ARM, 1).result == ACCEPTED
    ack, texts = _takeoff(gcs, 5.0)  # "takeoff 5": 5 m AMSL, 483 m below home
    assert ack is not None and ack.result == ACCEPTED
    assert "Using minimum takeoff altitude: 2.50 m" in texts
    assert abs(_altitude(gcs, 8.0) - 2.5) < 0.3


def test_a_takeoff_below_the_current_altitude_keeps_it(realtime_bridge):
    _, gcs = realtime_bridge
    assert gcs.command(ARM, 1).result == ACCEPTED
    ack, _ = _takeoff(gcs, 488.0 + 6.0)
    assert ack.result == ACCEPTED
    assert abs(_altitude(gcs, 8.0) - 6.0) < 0.3
    ack, texts = _takeoff(gcs, 488.0 + 4.0)  # above the minimum, below where it is
    assert ack.result == ACCEPTED
    assert "Already higher than takeoff altitude" in texts
    assert abs(_altitude(gcs, 4.0) - 6.0) < 0.3
