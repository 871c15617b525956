"""Flying helpers for the ``--fly`` checks: arm, take off, offboard, land — PX4 style.

Each flight check starts from whatever state the vehicle is in and gets it where it needs it
(:func:`ensure_airborne`, :func:`ensure_offboard`), so ``--only`` runs any of them alone.
:func:`land_and_disarm` is the runner's cleanup after the flight group, whatever happened.
Positions NED in metres (LOCAL_POSITION_NED, origin home), yaw in radians from north.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from mission.check.px4_modes import Px4Mode, is_mode, name
from mission.check.registry import CheckContext

VELOCITY_YAW_RATE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
"""Use velocity and yaw rate (0x05C7: MAVSDK's body-velocity mask)."""
VELOCITY_YAW_MASK = (VELOCITY_YAW_RATE_MASK & ~mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE) \
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
"""Use velocity and yaw (0x09C7: MAVSDK's NED-velocity mask)."""
TAKEOFF_PARAM = "MIS_TAKEOFF_ALT"
"""PX4's takeoff altitude above home (m): NAV_TAKEOFF with NaN altitude climbs to it."""
DEFAULT_TAKEOFF_ALT_M = 2.5
"""PX4's default MIS_TAKEOFF_ALT, if the parameter cannot be read."""
ALT_TOLERANCE_M = 0.5
"""Takeoff: altitude reached within this of the target."""
GROUND_TOLERANCE_M = 0.5
"""Landed: LOCAL_POSITION_NED z within this of home."""


def px4_only(ctx: CheckContext) -> None:
    """Skip on autopilots whose modes are not PX4's (the flight checks command PX4 modes)."""
    if not ctx.facts.is_px4:
        entry = mavlink.enums["MAV_AUTOPILOT"].get(int(ctx.facts.heartbeat.autopilot))
        ctx.skip(f"flight checks command PX4 modes; this autopilot is {entry.name if entry else '?'}")


def landed_name(value: int | None) -> str:
    entry = mavlink.enums["MAV_LANDED_STATE"].get(value) if value is not None else None
    return entry.name.removeprefix("MAV_LANDED_STATE_") if entry else "unknown"


def altitude_m(ctx: CheckContext) -> float:
    """Height above home from LOCAL_POSITION_NED (m, up positive); NaN before one arrived."""
    pos = ctx.link.state.position
    return -float(pos.z) if pos is not None else math.nan


def describe(ctx: CheckContext) -> str:
    s = ctx.link.state
    return (f"{'armed' if s.armed else 'disarmed'}, {name(s.custom_mode)}, "
            f"{landed_name(s.landed_state)}, alt {altitude_m(ctx):.2f} m")


def on_ground(state) -> bool:
    return state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def in_air(state) -> bool:
    return state.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR


def stream(ctx: CheckContext, frame: int, mask: int, *, velocity=(0.0, 0.0, 0.0),
           yaw: float = math.nan, yaw_rate: float = math.nan) -> None:
    """Stream this setpoint at 20 Hz from now on (until changed or :func:`stop_stream`)."""
    link = ctx.link

    def send() -> None:
        link.send_setpoint(frame, mask, velocity=velocity, yaw=yaw, yaw_rate=yaw_rate)

    link.setpoint = send


def stream_hover(ctx: CheckContext) -> None:
    """Stream a zero-velocity, zero-yaw-rate setpoint (LOCAL_NED)."""
    stream(ctx, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_YAW_RATE_MASK, yaw_rate=0.0)


def stop_stream(ctx: CheckContext) -> None:
    ctx.link.setpoint = None


def set_mode(ctx: CheckContext, mode: Px4Mode):
    """MAV_CMD_DO_SET_MODE with PX4's custom mode (as MAVSDK sends it); the COMMAND_ACK."""
    return ctx.link.command(mavlink.MAV_CMD_DO_SET_MODE,
                            [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode.main, mode.sub])


def takeoff_altitude_m(ctx: CheckContext) -> float:
    value = ctx.facts.param_value(TAKEOFF_PARAM)
    return DEFAULT_TAKEOFF_ALT_M if value is None else value


def arm(ctx: CheckContext, on: bool) -> None:
    ack = ctx.link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if on else 0.0])
    what = "arm" if on else "disarm"
    ctx.require(ack is not None, f"no COMMAND_ACK to {what}")
    ctx.require(ack.result == mavlink.MAV_RESULT_ACCEPTED,
                f"{what}: result {ack.result} ({describe(ctx)}; {ctx.link.statustexts[-1:]})")
    ok = ctx.link.wait_state(lambda s: s.armed == on, vehicle_s=3.0, wall_s=5.0)
    ctx.require(ok, f"HEARTBEAT still {'disarmed' if on else 'armed'} after an accepted {what}")


def take_off(ctx: CheckContext) -> float:
    """Arm, NAV_TAKEOFF (NaN altitude: MIS_TAKEOFF_ALT), wait until at altitude in Hold.
    Returns the target altitude (m above home)."""
    target = takeoff_altitude_m(ctx)
    if not ctx.link.state.armed:
        arm(ctx, True)
    ack = ctx.link.command(mavlink.MAV_CMD_NAV_TAKEOFF, [])
    ctx.require(ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED,
                f"NAV_TAKEOFF: {None if ack is None else ack.result} ({describe(ctx)})")
    climb_s = target / 0.5 + 10.0  # PX4's slowest MPC_TKO_SPEED, and spin-up
    ok = ctx.link.wait_state(
        lambda s: altitude_m(ctx) >= target - ALT_TOLERANCE_M and in_air(s)
        and is_mode(s.custom_mode, Px4Mode.HOLD), vehicle_s=climb_s, wall_s=climb_s * 3)
    ctx.require(ok, f"not at {target:g} m in Hold and IN_AIR after takeoff: {describe(ctx)}")
    return target


def ensure_landed_disarmed(ctx: CheckContext) -> None:
    s = ctx.link.state
    if s.armed and not on_ground(s):
        land_and_disarm(ctx)
    elif s.armed:
        arm(ctx, False)


def ensure_airborne(ctx: CheckContext) -> None:
    s = ctx.link.state
    if not (s.armed and in_air(s)):
        ensure_landed_disarmed(ctx)
        take_off(ctx)


def ensure_offboard(ctx: CheckContext) -> None:
    """Airborne in OFFBOARD, a hover setpoint streaming."""
    ensure_airborne(ctx)
    if is_mode(ctx.link.state.custom_mode, Px4Mode.OFFBOARD) and ctx.link.setpoint is not None:
        return
    stream_hover(ctx)
    ctx.link.wait_vehicle_time(0.5, wall_s=3.0)
    ack = set_mode(ctx, Px4Mode.OFFBOARD)
    ctx.require(ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED,
                f"OFFBOARD with setpoints streaming: {None if ack is None else ack.result}")
    ctx.require(ctx.link.wait_state(lambda s: is_mode(s.custom_mode, Px4Mode.OFFBOARD),
                                    vehicle_s=2.0, wall_s=5.0), "HEARTBEAT never showed OFFBOARD")


def land_and_disarm(ctx: CheckContext, land_vehicle_s: float = 40.0) -> None:
    """NAV_LAND, wait ON_GROUND, then disarmed (PX4 disarms after COM_DISARM_LAND; else we
    disarm)."""
    link = ctx.link
    stop_stream(ctx)
    if not link.state.armed:
        return
    if not on_ground(link.state):
        ack = link.command(mavlink.MAV_CMD_NAV_LAND, [])
        ctx.require(ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED,
                    f"NAV_LAND: {None if ack is None else ack.result}")
        ok = link.wait_state(on_ground, vehicle_s=land_vehicle_s, wall_s=land_vehicle_s * 3)
        ctx.require(ok, f"not ON_GROUND {land_vehicle_s:g} s after NAV_LAND: {describe(ctx)}")
    if not link.wait_state(lambda s: not s.armed, vehicle_s=5.0, wall_s=15.0):
        arm(ctx, False)
