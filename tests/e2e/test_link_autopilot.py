"""The link against a tiny scripted autopilot over real UDP (pymavlink on both sides)."""
from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from agent.link import (ClockMode, CommandRejected, CommandResult, CommandTimeout, FlightMode,
                        LinkConfig, LinkLost, SimResetUnsupported, StartState, Stream,
                        VelocitySetpoint)
from agent.link.mavlink_link import MavlinkLink
from mavlink_contract.sim_reset import SIM_RESET_COMMAND
from tests.mavlink_sender import Encoder, FakeAutopilot, UdpPeer, px4_int32_as_float


def make(**kw):
    cfg = dict(url="udpin:127.0.0.1:0", command_timeout_s=0.3, command_retries=2)
    cfg.update(kw)
    link = MavlinkLink(LinkConfig(**cfg))
    link.open()
    return link


@pytest.fixture
def pair():
    link = make()
    ap = FakeAutopilot(link.local_address, sysid=7)
    link.connect(timeout_s=2.0)
    yield link, ap
    ap.close()
    link.close()


def test_heartbeat_filtering_finds_the_autopilot():
    link = make()
    peer = UdpPeer(link.local_address)
    others = [  # camera of the vehicle, a GCS, MAVSDK, another companion
        (Encoder(7, 100), mavlink2.MAVLink_heartbeat_message(30, 8, 0, 0, 4, 3)),
        (Encoder(255, 190), mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)),
        (Encoder(245, 190), mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)),
        (Encoder(7, 191), mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)),
    ]
    try:
        for _ in range(5):
            for enc, msg in others:
                peer.send(enc.pack(msg))
        with pytest.raises(LinkLost):
            link.connect(timeout_s=0.4)
        assert link.target_component is None
        ap = FakeAutopilot(link.local_address, sysid=7)
        try:
            for enc, msg in others:
                peer.send(enc.pack(msg))
            link.connect(timeout_s=2.0)
            assert (link.target_system, link.target_component) == (7, 1)
            time.sleep(0.3)
            for enc, msg in others:  # later foreign heartbeats change nothing
                peer.send(enc.pack(msg))
            time.sleep(0.1)
            assert (link.target_system, link.target_component) == (7, 1)
            tm = link.telemetry()
            assert tm.flight_mode is FlightMode.HOLD and not tm.armed
            assert int(tm.autopilot) == 12
        finally:
            ap.close()
    finally:
        peer.close()
        link.close()


def test_command_accepted_with_nan_params(pair):
    link, ap = pair
    link.arm()
    (_, cmd), = ap.commands
    assert cmd.command == 400 and cmd.param1 == 1.0 and cmd.target_system == 7
    assert cmd.target_component == 1
    assert all(math.isnan(p) for p in (cmd.param2, cmd.param3, cmd.param4, cmd.param5,
                                        cmd.param6, cmd.param7))


@pytest.mark.parametrize("result", [CommandResult.DENIED, CommandResult.UNSUPPORTED,
                                    CommandResult.TEMPORARILY_REJECTED, CommandResult.FAILED])
def test_command_rejection_is_typed(pair, result):
    link, ap = pair
    ap.results[400] = int(result)
    with pytest.raises(CommandRejected) as ei:
        link.arm()
    assert ei.value.result is result and ei.value.command == 400
    assert len(ap.commands) == 1  # a rejection is not retried


def test_command_retry_then_success(pair):
    link, ap = pair
    ap.silent_first[21] = 2
    link.land()
    assert len(ap.command_times(21)) == 3
    confirmations = [c.confirmation for _, c in ap.commands]
    assert confirmations == [0, 1, 2]


def test_command_timeout_after_all_attempts(pair):
    link, ap = pair
    ap.results[22] = None
    t0 = time.monotonic()
    with pytest.raises(CommandTimeout) as ei:
        link.takeoff()
    assert ei.value.attempts == 3 and len(ap.command_times(22)) == 3
    assert 0.8 < time.monotonic() - t0 < 5.0  # all attempts waited for; no hang after them
    assert link.health().command_timeouts == 1


def test_sim_reset_on_a_real_autopilot_is_refused_clearly(pair):
    link, ap = pair
    ap.results[SIM_RESET_COMMAND] = int(CommandResult.UNSUPPORTED)
    with pytest.raises(SimResetUnsupported, match="Reposition"):
        link.sim_reset(seed=3)


def test_px4_int32_param_bytewise(pair):
    link, ap = pair
    ap.params["COM_OBL_RC_ACT"] = (px4_int32_as_float(5), 6)  # INT32
    ap.params["MPC_XY_VEL_MAX"] = (12.0, 9)  # REAL32
    ap.params["BIG_INT"] = (px4_int32_as_float(-123456789), 6)
    assert link.get_param("COM_OBL_RC_ACT") == 5
    assert link.get_param("BIG_INT") == -123456789
    assert link.get_param("MPC_XY_VEL_MAX") == pytest.approx(12.0)
    assert link.set_param("COM_OBL_RC_ACT", 4) == 4
    raw = struct.pack("<f", ap.params["COM_OBL_RC_ACT"][0])
    assert struct.unpack("<i", raw)[0] == 4  # it went bytewise on the wire
    assert link.set_param("MPC_XY_VEL_MAX", 8.5) == pytest.approx(8.5)


def test_set_mode_px4_encoding_and_mode_decode(pair):
    link, ap = pair
    link.set_mode(FlightMode.LAND)
    (_, cmd), = ap.commands
    assert (cmd.command, cmd.param1, cmd.param2, cmd.param3) == (176, 1.0, 4.0, 6.0)
    deadline = time.monotonic() + 2
    while link.telemetry().flight_mode is not FlightMode.LAND and time.monotonic() < deadline:
        time.sleep(0.02)
    assert link.telemetry().flight_mode is FlightMode.LAND


def test_offboard_streams_setpoints_before_request_at_rate(pair):
    link, ap = pair
    link.start_offboard(VelocitySetpoint.body(1.0, 0.0, 0.0, 0.2))
    t_mode = ap.command_times(176)[0]
    before = [t for t in ap.setpoint_times() if t < t_mode]
    assert len(before) >= 3  # 0.5 s at 20 Hz: ~10 on a quiet machine (rates: bench/)
    span = before[-1] - before[0]
    assert (len(before) - 1) / span >= 5.0
    (_, mode_cmd), = ap.commands
    assert (mode_cmd.param2, mode_cmd.param3) == (6.0, 0.0)
    _, sp = ap.setpoints[0]
    assert sp.coordinate_frame == 9 and sp.type_mask == 0x05C7
    assert (sp.vx, sp.vy, sp.vz, sp.yaw_rate) == pytest.approx((1.0, 0.0, 0.0, 0.2))
    assert sp.target_system == 7 and sp.target_component == 1
    time.sleep(0.5)
    link.set_velocity_ned(0.0, 1.0, 0.0)
    time.sleep(0.3)
    _, last = ap.setpoints[-1]
    assert last.coordinate_frame == 1 and last.vy == pytest.approx(1.0)
    j = link.health().setpoint_jitter
    # the stream is 20 Hz; what a loaded box must still give is well above PX4's 2 Hz offboard
    # minimum (the stream's timing itself is measured in bench/, not asserted here)
    assert j.count >= 10 and j.mean_rate_hz >= 5.0
    assert j.median_interval_s == pytest.approx(0.05, abs=0.03)
    # One late tick is the OS's to give (a loaded 2-core CI box once showed 0.133 s); what
    # must hold is that no gap comes near PX4's offboard-loss timeout (COM_OF_LOSS_T, 1 s).
    assert j.max_interval_s < 0.5
    link.stop_offboard()
    n = len(ap.setpoints)
    time.sleep(0.2)
    assert len(ap.setpoints) <= n + 1


def test_offboard_refused_stops_stream(pair):
    link, ap = pair
    ap.results[176] = int(CommandResult.DENIED)
    with pytest.raises(CommandRejected):
        link.start_offboard()
    assert not link.streaming


def test_lockstep_reset_and_steps():
    link = make(clock=ClockMode.LOCKSTEP)
    ap = FakeAutopilot(link.local_address)
    ap.lockstep_replies = True
    try:
        link.connect(timeout_s=2.0)
        obs = link.sim_reset(seed=42, start_state=StartState.HOVER_HOLD)
        assert obs.seed == 42
        assert obs.frame(Stream.DEPTH) is not None and obs.frame(Stream.RGB) is not None
        (_, rc), = ap.commands
        assert (rc.command, rc.param1, rc.param2) == (SIM_RESET_COMMAND, 42.0, 1.0)
        assert math.isnan(rc.param3)
        walls = []
        for k in range(1, 31):
            r = link.step(VelocitySetpoint.body(1.0, 0.0, 0.0))
            assert r.sim_time_s == pytest.approx(0.2 * k)
            assert [f.stream for f in r.frames] == [Stream.DEPTH, Stream.RGB]
            assert r.telemetry.local.x_m == 1.0 and r.telemetry.sim_time_s == r.sim_time_s
            walls.append(r.wall_s)
        assert len(ap.setpoints) == 30  # exactly one setpoint per step, nothing streamed
        assert np.median(walls) < 0.5  # no poll interval in the way (speed: bench/bridge.py)
        ap.lockstep_replies = False  # the vehicle stops answering → LinkLost, not a hang
        t0 = time.monotonic()
        with pytest.raises(LinkLost):
            link.step(timeout_s=0.3)
        assert time.monotonic() - t0 < 5.0  # no hang
    finally:
        ap.close()
        link.close()
