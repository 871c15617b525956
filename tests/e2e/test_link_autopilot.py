"""The link against a tiny scripted autopilot over real UDP (pymavlink on both sides)."""
from __future__ import annotations

import math
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from agent.link import (ClockMode, CommandRejected, CommandResult, CommandTimeout, FlightMode,
                        LinkConfig, LinkLost, SimResetUnsupported, StartState, Stream,
                        VelocitySetpoint)
from agent.link.mavlink_link import MavlinkLink
from mavlink_contract.sim_reset import SIM_RESET_COMMAND
from tests.mavlink_sender import Encoder, FakeAutopilot, UdpPeer, px4_int32_as_float


SHORT_TIMEOUT_S = 0.3
"""The command timeout of the tests that wait one out (the autopilot stays silent)."""


def make(**kw):
    # a command that is answered is answered within this however busy the machine is: a
    # late ACK is not taken for a lost one (which would resend and count two commands)
    cfg = dict(url="udpin:127.0.0.1:0", command_timeout_s=30.0, command_retries=2)
    cfg.update(kw)
    link = MavlinkLink(LinkConfig(**cfg))
    link.open()
    return link


def _eventually(predicate, what: str, wall_s: float = 30.0):
    """``predicate()``'s first truthy value (a thread of the link or of the fake autopilot to
    run); only a hang runs out."""
    deadline = time.monotonic() + wall_s
    while not (v := predicate()):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {wall_s:g} s")
        time.sleep(0.01)
    return v


@pytest.fixture
def pair(request):
    link = make(**getattr(request, "param", {}))
    ap = FakeAutopilot(link.local_address, sysid=7)
    link.connect(timeout_s=30.0)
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
            link.connect(timeout_s=30.0)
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


@pytest.mark.parametrize("pair", [{"command_timeout_s": SHORT_TIMEOUT_S, "command_retries": 20}],
                         indirect=True)
def test_command_retry_then_success(pair):
    """Two attempts go unanswered, a later one is: resent with the confirmation counting up.
    (Enough retries that an answer a busy machine delays past a short timeout is still
    taken, by a later attempt: on a quiet one it is the third.)"""
    link, ap = pair
    ap.silent_first[21] = 2
    link.land()
    n = len(ap.command_times(21))
    assert n >= 3
    confirmations = [c.confirmation for _, c in ap.commands]
    assert confirmations == list(range(n))


@pytest.mark.parametrize("pair", [{"command_timeout_s": SHORT_TIMEOUT_S}], indirect=True)
def test_command_timeout_after_all_attempts(pair):
    link, ap = pair
    ap.results[22] = None
    t0 = time.monotonic()
    with pytest.raises(CommandTimeout) as ei:
        link.takeoff()
    assert ei.value.attempts == 3 and len(ap.command_times(22)) == 3
    # every attempt waited its timeout out (a hang after them is pytest-timeout's to catch)
    assert time.monotonic() - t0 >= 3 * SHORT_TIMEOUT_S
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
    _eventually(lambda: link.telemetry().flight_mode is FlightMode.LAND, "mode LAND")


def _stamps_s(setpoints) -> list[float]:
    """The setpoints' own time_boot_ms (the link's clock when it sent each), in seconds."""
    return [m.time_boot_ms / 1000.0 for _, m in setpoints]


def test_offboard_streams_setpoints_before_request_at_rate(pair):
    """PX4's rule: setpoints stream before OFFBOARD is requested (for offboard_prestream_s)
    and go on after it. Timing is read from the setpoints' own time_boot_ms, the link's
    clock when it sent them, so when the fake autopilot's thread got to read them does not
    count; how many a starved ticker gets out is the machine's, not asserted: the schedule
    (never faster than the rate, keeping it when woken late, no burst after a stall) is
    tests/unit/test_link_pacing.py's, on made-up times."""
    link, ap = pair
    rate_hz = link.config.setpoint_rate_hz
    link.start_offboard(VelocitySetpoint.body(1.0, 0.0, 0.0, 0.2))
    t_mode = ap.command_times(176)[0]
    (_, mode_cmd), = ap.commands
    assert (mode_cmd.param2, mode_cmd.param3) == (6.0, 0.0)

    def three_after():  # the stream goes on after the request
        heard = [(t, m) for t, m in ap.setpoints if t > t_mode]
        return heard[:3] if len(heard) >= 3 else None

    after = _eventually(three_after, "three setpoints after the OFFBOARD request")
    before = [(t, m) for t, m in ap.setpoints if t < t_mode]
    assert before  # the first was sent at once, before the prestream wait
    for _, sp in before + after:
        assert sp.coordinate_frame == 9 and sp.type_mask == 0x05C7
        assert (sp.vx, sp.vy, sp.vz, sp.yaw_rate) == pytest.approx((1.0, 0.0, 0.0, 0.2))
        assert sp.target_system == 7 and sp.target_component == 1
    # on the link's clock, the request went out no sooner than offboard_prestream_s after
    # the stream began: setpoints heard after the request were sent after it (the second
    # oldest of three: one sent just before the request, from the ticker's thread, may come
    # in just after it; ms stamps)
    prestream_s = link.config.offboard_prestream_s
    assert sorted(_stamps_s(after))[1] - _stamps_s(before)[0] >= prestream_s - 0.001
    link.set_velocity_ned(0.0, 1.0, 0.0)
    last = _eventually(lambda: [m for _, m in ap.setpoints[-1:] if m.coordinate_frame == 1],
                       "the LOCAL_NED setpoint streamed")[0]
    assert last.vy == pytest.approx(1.0) and last.type_mask == 0x05C7
    _eventually(lambda: link.health().setpoint_jitter.count >= 10, "ten setpoints sent")
    # never faster than the rate, on the link's clock: at most one tick per period of it,
    # plus the two sent at once (start_offboard, set_velocity_ned); 1 ms stamp rounding
    stamps = _stamps_s(ap.setpoints)
    assert len(stamps) <= 3 + (max(stamps) - min(stamps) + 0.002) * rate_hz
    link.stop_offboard()
    sent = link.health().setpoints_sent
    time.sleep(0.2)  # four ticks' time: a ticker that went on would send them
    assert link.health().setpoints_sent <= sent + 1  # one already past its check, at most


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
        link.connect(timeout_s=30.0)
        obs = link.sim_reset(seed=42, start_state=StartState.HOVER_HOLD)
        assert obs.seed == 42
        assert obs.frame(Stream.DEPTH) is not None and obs.frame(Stream.RGB) is not None
        (_, rc), = ap.commands
        assert (rc.command, rc.param1, rc.param2) == (SIM_RESET_COMMAND, 42.0, 1.0)
        assert math.isnan(rc.param3)
        for k in range(1, 31):
            r = link.step(VelocitySetpoint.body(1.0, 0.0, 0.0))
            assert r.sim_time_s == pytest.approx(0.2 * k)  # the vehicle's clock, per step
            assert [f.stream for f in r.frames] == [Stream.DEPTH, Stream.RGB]
            assert r.telemetry.local.x_m == 1.0 and r.telemetry.sim_time_s == r.sim_time_s
            assert r.wall_s >= 0.0
        # exactly one setpoint per step, nothing streamed (how fast a step is: bench/bridge.py)
        assert len(ap.setpoints) == 30
        ap.lockstep_replies = False  # the vehicle stops answering → LinkLost, not a hang
        t0 = time.monotonic()
        with pytest.raises(LinkLost, match=r"within 0.3 s \(step_timeout_s\)"):
            link.step(timeout_s=0.3)
        assert time.monotonic() - t0 >= 0.3  # the step's own timeout ran out, not sooner
    finally:
        ap.close()
        link.close()
