"""The PX4-flavoured endpoint seen by a plain pymavlink ground station over real UDP:
command acks and refusals, parameters, offboard rules and the setpoint-loss failsafe."""

from __future__ import annotations

import math
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from tests.gcs import NAN

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED, DENIED, UNSUPPORTED = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED,
                                 mavlink.MAV_RESULT_UNSUPPORTED)


def _mode(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def _wait_heartbeat(gcs, condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        hb = gcs.recv("HEARTBEAT", timeout_s=1.0, condition="HEARTBEAT.get_srcComponent()==1")
        if hb is not None and condition(hb):
            return hb
    raise AssertionError("heartbeat condition not met")


def test_heartbeat_identity(realtime_bridge):
    _, gcs = realtime_bridge
    hb = gcs.hello()
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert _mode(hb) == (4, 3)  # AUTO.LOITER (Hold)
    cam = gcs.recv("HEARTBEAT", timeout_s=3, condition="HEARTBEAT.get_srcComponent()==100")
    assert cam.type == mavlink.MAV_TYPE_CAMERA


def test_every_command_is_acked(realtime_bridge):
    _, gcs = realtime_bridge
    assert gcs.command(31337).result == UNSUPPORTED  # unknown command
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 3, 0).result == DENIED  # POSCTL needs RC
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == DENIED  # offboard w/o setpoints
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == DENIED  # no mission
    assert gcs.command(ARM, 0.5).result == DENIED  # invalid param
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF).result == DENIED  # not armed
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -5).result == DENIED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1000).result == UNSUPPORTED
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148).result == ACCEPTED
    av = gcs.recv("AUTOPILOT_VERSION", timeout_s=3)
    assert av is not None and av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242).result == ACCEPTED
    assert gcs.recv("HOME_POSITION", timeout_s=3) is not None
    # target_component 0 (pymavlink/MAVProxy default) is accepted too
    assert gcs.command(31337, target_component=0).result == UNSUPPORTED


def test_message_interval(realtime_bridge):
    _, gcs = realtime_bridge
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1).result == ACCEPTED  # ATTITUDE off
    gcs.drain()
    t_end = time.monotonic() + 1.0
    n = 0
    while time.monotonic() < t_end:
        if gcs.recv("ATTITUDE", timeout_s=0.1) is not None:
            n += 1
    assert n == 0
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0).result == ACCEPTED  # default
    assert gcs.recv("ATTITUDE", timeout_s=2) is not None


def test_parameters_px4_encoding(realtime_bridge):
    _, gcs = realtime_bridge
    v = gcs.param("MIS_TAKEOFF_ALT")
    assert v.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and abs(v.param_value - 2.5) < 1e-6
    sysid = gcs.param("MAV_SYS_ID")
    assert sysid.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1  # bytewise INT32
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 4.0, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = gcs.recv("PARAM_VALUE", timeout_s=3, condition="PARAM_VALUE.param_id=='MIS_TAKEOFF_ALT'")
    assert abs(echo.param_value - 4.0) < 1e-6
    # out of range: unchanged value echoed, and a STATUSTEXT says why
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", -3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = gcs.recv("PARAM_VALUE", timeout_s=3, condition="PARAM_VALUE.param_id=='MIS_TAKEOFF_ALT'")
    assert abs(echo.param_value - 4.0) < 1e-6
    # the whole list
    gcs.mav.param_request_list_send(1, 1)
    names = set()
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:
        m = gcs.recv("PARAM_VALUE", timeout_s=0.5)
        if m is None:
            break
        names.add(m.param_id)
        if len(names) == m.param_count:
            break
    assert {"COM_OF_LOSS_T", "MPC_XY_VEL_MAX", "MIS_TAKEOFF_ALT", "KS_STEP_S"} <= names


def test_offboard_rules_and_setpoint_loss_failsafe(realtime_bridge):
    _, gcs = realtime_bridge
    assert gcs.command(ARM, 1).result == ACCEPTED
    _wait_heartbeat(gcs, lambda hb: hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF).result == ACCEPTED
    _wait_heartbeat(gcs, lambda hb: _mode(hb) == (4, 3) and hb.system_status == mavlink.MAV_STATE_ACTIVE, 20)
    # OFFBOARD refused until setpoints stream
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == DENIED
    for _ in range(5):
        gcs.send_velocity(0.0, 0.0, 0.0)
        time.sleep(0.02)
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == ACCEPTED
    _wait_heartbeat(gcs, lambda hb: _mode(hb)[0] == 6)
    # stop streaming: after COM_OF_LOSS_T (1 s sim = 0.25 s wall at x4) → Hold with a STATUSTEXT
    hb = _wait_heartbeat(gcs, lambda hb: _mode(hb) == (4, 3), 5)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # and after KS_OBL_LAND_T (10 s sim) of further loss → Land
    _wait_heartbeat(gcs, lambda hb: _mode(hb) == (4, 6), 10)


def test_non_finite_and_absurd_setpoints_are_rejected(realtime_bridge):
    _, gcs = realtime_bridge
    assert gcs.command(ARM, 1).result == ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF).result == ACCEPTED
    _wait_heartbeat(gcs, lambda hb: _mode(hb) == (4, 3) and hb.system_status == mavlink.MAV_STATE_ACTIVE, 20)
    for bad in ((NAN, 0.0, 0.0), (math.inf, 0.0, 0.0), (1e6, 0.0, 0.0)):
        gcs.send_velocity(*bad)
    text = gcs.recv("STATUSTEXT", timeout_s=3, condition="'rejected' in STATUSTEXT.text")
    assert text is not None
    # none of them counts as a fresh setpoint: OFFBOARD is still refused
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == DENIED
    # unknown frame
    gcs.send_velocity(1.0, 0.0, 0.0, frame=mavlink.MAV_FRAME_GLOBAL)
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == DENIED
    lp = gcs.recv("LOCAL_POSITION_NED", timeout_s=2)
    assert abs(lp.vx) < 0.2  # the vehicle never took them


def _local(gcs):
    """The newest LOCAL_POSITION_NED (older buffered telemetry is dropped first)."""
    gcs.drain()
    return gcs.recv("LOCAL_POSITION_NED", timeout_s=2)


def test_takeoff_to_an_amsl_altitude_then_return_to_launch(realtime_bridge):
    _, gcs = realtime_bridge
    gcs.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 6.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_VALUE", 3, condition="PARAM_VALUE.param_id=='RTL_RETURN_ALT'") is not None
    assert gcs.command(ARM, 1).result == ACCEPTED
    # PX4 reads param 7 of NAV_TAKEOFF as AMSL: home is 488 m, so 492 m = 4 m above home
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 492.0).result == ACCEPTED
    _wait_heartbeat(gcs, lambda hb: _mode(hb) == (4, 3) and hb.system_status == mavlink.MAV_STATE_ACTIVE, 20)
    assert abs(_local(gcs).z + 4.0) < 0.2
    # fly away in offboard, then RTL: climbs to RTL_RETURN_ALT, flies home, lands, disarms
    for _ in range(5):
        gcs.send_velocity(0.0, 0.0, 0.0)
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == ACCEPTED
    # 6 s of the vehicle's own time (LOCAL_POSITION_NED.time_boot_ms) at 2.2 m/s, the wall
    # clock a bound only: ≈ 12 m away
    t0_ms = _local(gcs).time_boot_ms
    deadline = time.monotonic() + 60
    while (lp := _local(gcs)).time_boot_ms - t0_ms < 6000:
        assert time.monotonic() < deadline, "the vehicle's clock did not advance 6 s"
        gcs.send_velocity(2.0, 1.0, 0.0)
        time.sleep(0.05)
    assert math.hypot(lp.x, lp.y) > 5.0
    assert gcs.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == ACCEPTED
    # the RTL is given 60 s of the vehicle's time; the wall clock only bounds a stuck bridge
    min_z, t_rtl_ms, hb = 0.0, lp.time_boot_ms, None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and lp.time_boot_ms - t_rtl_ms < 60_000:
        msg = gcs.recv(["LOCAL_POSITION_NED", "HEARTBEAT"], timeout_s=1)
        if msg is None:
            continue
        if msg.get_type() == "LOCAL_POSITION_NED":
            lp = msg
            min_z = min(min_z, lp.z)
        elif msg.get_srcComponent() == 1:
            hb = msg
            if not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                break
    else:
        raise AssertionError(
            f"RTL did not end in a landed, disarmed vehicle within 60 s of vehicle time "
            f"({(lp.time_boot_ms - t_rtl_ms) / 1e3:.1f} s passed; at {lp.x:.1f}, {lp.y:.1f}, "
            f"{lp.z:.1f} m, mode {_mode(hb) if hb else None})")
    assert min_z < -5.7  # climbed to the return altitude first
    lp = _local(gcs)
    assert math.hypot(lp.x, lp.y) < 0.5 and abs(lp.z) < 0.15


def test_offboard_loss_action_land(realtime_bridge):
    _, gcs = realtime_bridge
    gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0],
                           mavlink.MAV_PARAM_TYPE_INT32)
    echo = gcs.recv("PARAM_VALUE", 3, condition="PARAM_VALUE.param_id=='COM_OBL_RC_ACT'")
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 4
    assert gcs.command(ARM, 1).result == ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF).result == ACCEPTED
    _wait_heartbeat(gcs, lambda hb: _mode(hb) == (4, 3) and hb.system_status == mavlink.MAV_STATE_ACTIVE, 20)
    for _ in range(5):
        gcs.send_velocity(0.0, 0.0, 0.0)
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == ACCEPTED
    # stream stops → straight to AUTO.LAND
    _wait_heartbeat(gcs, lambda hb: _mode(hb) == (4, 6), 5)
