"""Destructive checks (``--fly`` only): arming, takeoff and landing, offboard — PX4's rules.

They arm and fly the vehicle: a few metres up and about three metres along its current
heading. Durations are measured on the vehicle's clock (its LOCAL_POSITION_NED / ATTITUDE
``time_boot_ms``). After the group the runner lands and disarms whatever state it ended in.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from mission.check import flight
from mission.check.px4_modes import Px4Mode, is_mode, name
from mission.check.registry import CheckContext, Group, check

OFFBOARD_LOSS_PARAM = "COM_OF_LOSS_T"
"""PX4: seconds without setpoints before the offboard-loss failsafe."""
LOSS_EARLY_S = 0.15
"""Failsafe may come this much before COM_OF_LOSS_T (the stop time is known to ~1 stamp)."""
LOSS_LATE_S = 1.0
"""…and at most this much after it."""
TURN_RAD = math.radians(60.0)
"""The body-frame check first turns this far, so that body and NED frames differ."""
LEG_SPEED_M_S = 1.0
"""Body-frame leg speed."""
LEG_VEHICLE_S = 1.5
"""Body-frame leg duration, vehicle s."""
LEG_MIN_M = 0.5
"""A leg must move at least this far."""
DIRECTION_TOLERANCE_RAD = math.radians(25.0)
"""A leg's NED track within this of the expected direction."""
HEADING_TOLERANCE_RAD = math.radians(15.0)
"""Yaw held within this while the mask says "ignore yaw" and yaw rate is 0."""


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _yaw(ctx: CheckContext) -> float:
    att = ctx.link.state.attitude
    ctx.require(att is not None, "no ATTITUDE from the autopilot")
    return float(att.yaw)


def _xy(ctx: CheckContext) -> tuple[float, float]:
    pos = ctx.link.state.position
    ctx.require(pos is not None, "no LOCAL_POSITION_NED from the autopilot")
    return float(pos.x), float(pos.y)


@check(Group.FLIGHT, "on the ground: ARM ACCEPTED → HEARTBEAT armed; DISARM ACCEPTED → disarmed",
       timeout_s=40, destructive=True, streaming=True)
def arm_disarm(ctx: CheckContext) -> None:
    """MAV_CMD_COMPONENT_ARM_DISARM arms and disarms a landed vehicle, and HEARTBEAT's
    MAV_MODE_FLAG_SAFETY_ARMED follows (MAVSDK learns the armed state only from it)."""
    flight.px4_only(ctx)
    flight.ensure_landed_disarmed(ctx)
    ctx.require(flight.on_ground(ctx.link.state), f"not ON_GROUND: {flight.describe(ctx)}")
    flight.arm(ctx, True)
    flight.arm(ctx, False)
    ctx.saw("armed and disarmed on the ground")


@check(Group.FLIGHT, "NAV_TAKEOFF (NaN altitude) climbs to MIS_TAKEOFF_ALT ±0.5 m, "
       "EXTENDED_SYS_STATE IN_AIR, then AUTO.LOITER", timeout_s=60, destructive=True, streaming=True)
def takeoff(ctx: CheckContext) -> None:
    """Armed on the ground, MAV_CMD_NAV_TAKEOFF with all params NaN (what MAVSDK sends) climbs
    to MIS_TAKEOFF_ALT (PX4 rule), landed state goes TAKEOFF → IN_AIR and the vehicle holds
    (AUTO.LOITER) when there."""
    flight.px4_only(ctx)
    flight.ensure_landed_disarmed(ctx)
    states = set()
    with ctx.link.listening(lambda m: states.add(m.landed_state)
                            if m.get_type() == "EXTENDED_SYS_STATE" else None):
        target = flight.take_off(ctx)
    seen = [flight.landed_name(v) for v in sorted(states)]
    ctx.saw(f"target {target:g} m: {flight.describe(ctx)}; landed states {', '.join(seen)}")


@check(Group.FLIGHT, "DO_SET_MODE OFFBOARD without a setpoint stream: not ACCEPTED, mode unchanged",
       timeout_s=60, destructive=True, streaming=True)
def offboard_refused_without_setpoints(ctx: CheckContext) -> None:
    """PX4 refuses OFFBOARD until setpoints arrive (no setpoint within COM_OF_LOSS_T): the
    DO_SET_MODE is DENIED or TEMPORARILY_REJECTED and the vehicle stays in its mode."""
    flight.px4_only(ctx)
    flight.ensure_airborne(ctx)
    flight.stop_stream(ctx)
    loss_s = ctx.facts.param_value(OFFBOARD_LOSS_PARAM) or 1.0
    if ctx.link.last_setpoint_vehicle_s is not None:  # let any earlier stream go stale
        ctx.link.wait_vehicle_time(loss_s + 0.3, wall_s=(loss_s + 0.3) * 3 + 2)
    if is_mode(ctx.link.state.custom_mode, Px4Mode.OFFBOARD):
        flight.set_mode(ctx, Px4Mode.HOLD)
    before = ctx.link.state.custom_mode
    ack = flight.set_mode(ctx, Px4Mode.OFFBOARD)
    ctx.require(ack is not None, "no COMMAND_ACK to DO_SET_MODE OFFBOARD")
    result = mavlink.enums["MAV_RESULT"][ack.result].name.removeprefix("MAV_RESULT_")
    ctx.link.wait_vehicle_time(0.3, wall_s=2.0)
    ctx.saw(f"{result}, mode {name(ctx.link.state.custom_mode)}")
    ctx.require(ack.result in (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
                f"OFFBOARD without setpoints: {result}")
    ctx.require(ctx.link.state.custom_mode == before, f"mode changed to {name(ctx.link.state.custom_mode)}")


@check(Group.FLIGHT, "setpoints streaming 0.5 s, then DO_SET_MODE OFFBOARD: ACCEPTED, HEARTBEAT "
       "OFFBOARD", timeout_s=60, destructive=True, streaming=True)
def offboard_accepted_with_setpoints(ctx: CheckContext) -> None:
    """With SET_POSITION_TARGET_LOCAL_NED streaming (20 Hz), DO_SET_MODE OFFBOARD is ACCEPTED
    and the HEARTBEAT shows OFFBOARD (PX4 offboard rules)."""
    flight.px4_only(ctx)
    flight.ensure_airborne(ctx)
    flight.ensure_offboard(ctx)
    ctx.saw(flight.describe(ctx))


@check(Group.FLIGHT, "body-frame velocity (BODY_NED 8, BODY_OFFSET_NED 9) flown along the heading, "
       "not as NED; yaw ignored per type_mask", timeout_s=60, destructive=True, streaming=True)
def body_velocity_setpoint(ctx: CheckContext) -> None:
    """Body-frame velocity setpoints are rotated by the vehicle's yaw (PX4; x forward, y
    right): after turning 60°, a body velocity pointing 60° back to the left moves the vehicle
    along its original heading, where a vehicle reading it as NED would go ≥ 60° off. The type
    mask is honoured: with YAW_IGNORE set, a yaw field pointing backwards is not flown."""
    flight.px4_only(ctx)
    flight.ensure_offboard(ctx)
    link = ctx.link
    heading0 = _yaw(ctx)
    turn = TURN_RAD if heading0 >= 0 else -TURN_RAD  # away from north: frames differ by ≥ 60°
    heading1 = _wrap(heading0 + turn)
    flight.stream(ctx, mavlink.MAV_FRAME_LOCAL_NED, flight.VELOCITY_YAW_MASK, yaw=heading1)
    ok = link.wait_state(lambda s: s.attitude is not None
                         and abs(_wrap(s.attitude.yaw - heading1)) < math.radians(5),
                         vehicle_s=6.0, wall_s=18.0)
    ctx.require(ok, f"yaw setpoint {math.degrees(heading1):.0f}° not reached: yaw {math.degrees(_yaw(ctx)):.0f}°")
    body = (LEG_SPEED_M_S * math.cos(-turn), LEG_SPEED_M_S * math.sin(-turn), 0.0)
    legs = []
    for frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
        x0, y0 = _xy(ctx)
        flight.stream(ctx, frame, flight.VELOCITY_YAW_RATE_MASK, velocity=body, yaw_rate=0.0,
                      yaw=_wrap(heading1 + math.pi))
        link.wait_vehicle_time(LEG_VEHICLE_S, wall_s=LEG_VEHICLE_S * 3 + 2)
        x1, y1 = _xy(ctx)
        flight.stream_hover(ctx)
        link.wait_vehicle_time(1.0, wall_s=5.0)
        dist = math.hypot(x1 - x0, y1 - y0)
        track = math.atan2(y1 - y0, x1 - x0)
        off = abs(_wrap(track - heading0))
        legs.append(f"frame {frame}: {dist:.2f} m at {math.degrees(track):.0f}° "
                    f"(heading {math.degrees(heading0):.0f}°, NED reading {math.degrees(-turn):.0f}°)")
        ctx.require(dist >= LEG_MIN_M, f"frame {frame}: moved {dist:.2f} m in {LEG_VEHICLE_S:g} s")
        ctx.require(off <= DIRECTION_TOLERANCE_RAD, f"frame {frame}: track {math.degrees(track):.0f}°, "
                    f"expected {math.degrees(heading0):.0f}°")
        yaw_err = abs(_wrap(_yaw(ctx) - heading1))
        ctx.require(yaw_err <= HEADING_TOLERANCE_RAD,
                    f"frame {frame}: yaw moved {math.degrees(yaw_err):.0f}° (ignored yaw field flown?)")
    ctx.saw("; ".join(legs))


@check(Group.FLIGHT, "setpoints stop in OFFBOARD → AUTO.LOITER or AUTO.LAND after COM_OF_LOSS_T "
       "(−0.15…+1 s, vehicle clock)", timeout_s=60, destructive=True, streaming=True)
def offboard_loss_failsafe(ctx: CheckContext) -> None:
    """PX4's offboard-loss failsafe: with no setpoint for COM_OF_LOSS_T seconds the vehicle
    leaves OFFBOARD for Hold or Land (COM_OBL_RC_ACT), timed here on the vehicle's clock from
    the last setpoint to the HEARTBEAT announcing the new mode."""
    flight.px4_only(ctx)
    flight.ensure_offboard(ctx)
    loss_s = ctx.facts.param_value(OFFBOARD_LOSS_PARAM)
    ctx.require(loss_s is not None, f"no {OFFBOARD_LOSS_PARAM} parameter")
    link = ctx.link
    link.wait_vehicle_time(0.3, wall_s=2.0)
    flight.stop_stream(ctx)
    t_stop = link.last_setpoint_vehicle_s
    ok = link.wait_state(lambda s: not is_mode(s.custom_mode, Px4Mode.OFFBOARD),
                         vehicle_s=loss_s + LOSS_LATE_S + 2.0, wall_s=(loss_s + 3.0) * 3)
    t_mode = link.vehicle_time_s
    mode = link.state.custom_mode
    ctx.require(ok, f"still OFFBOARD {loss_s + LOSS_LATE_S + 2:g} s after the last setpoint")
    delay = t_mode - t_stop
    ctx.saw(f"{name(mode)} {delay:.2f} s after the last setpoint ({OFFBOARD_LOSS_PARAM} {loss_s:g} s)")
    ctx.require(is_mode(mode, Px4Mode.HOLD) or is_mode(mode, Px4Mode.LAND),
                f"failsafe went to {name(mode)}, not Hold or Land")
    ctx.require(loss_s - LOSS_EARLY_S <= delay <= loss_s + LOSS_LATE_S,
                f"failsafe after {delay:.2f} s, {OFFBOARD_LOSS_PARAM} {loss_s:g} s")


@check(Group.FLIGHT, "NAV_LAND: LANDING → ON_GROUND at home height ±0.5 m, then disarmed",
       timeout_s=90, destructive=True, streaming=True)
def land(ctx: CheckContext) -> None:
    """MAV_CMD_NAV_LAND lands the vehicle: EXTENDED_SYS_STATE goes LANDING then ON_GROUND,
    LOCAL_POSITION_NED z returns to home height, and it disarms (PX4: by itself after
    COM_DISARM_LAND; otherwise a DISARM is ACCEPTED on the ground)."""
    flight.px4_only(ctx)
    flight.ensure_airborne(ctx)
    states = set()
    with ctx.link.listening(lambda m: states.add(m.landed_state)
                            if m.get_type() == "EXTENDED_SYS_STATE" else None):
        flight.land_and_disarm(ctx)
    seen = [flight.landed_name(v) for v in sorted(states)]
    ctx.saw(f"{flight.describe(ctx)}; landed states {', '.join(seen)}")
    ctx.require(mavlink.MAV_LANDED_STATE_LANDING in states, "no LANDING landed state on the way down")
    ctx.require(abs(flight.altitude_m(ctx)) <= flight.GROUND_TOLERANCE_M,
                f"on the ground at {flight.altitude_m(ctx):.2f} m from home height")
