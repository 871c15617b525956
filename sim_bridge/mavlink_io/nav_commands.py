"""The mission, goto and orbit commands (COMMAND_LONG / COMMAND_INT) onto the commander:
MISSION_START, DO_SET_MISSION_CURRENT, DO_CHANGE_SPEED, DO_PAUSE_CONTINUE, DO_REPOSITION,
DO_ORBIT (docs/mavlink.md, "Missions, geofence, goto and orbit").

Params as PX4 reads them: NaN = not given; param 5/6 latitude and longitude in degrees (a
COMMAND_INT's x and y ÷ 10⁷, converted by the bridge), param 7 altitude above mean sea level
whatever a COMMAND_INT's frame says (PX4 does not look at it, and MAVSDK's do_orbit sends an
AMSL altitude in its default GLOBAL_RELATIVE_ALT frame).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot.commander import CommandOutcome, CommandResult
from sim_bridge.autopilot.mission_store import MAX_HOME_DISTANCE_M, MAX_RELATIVE_ALT_M
from sim_bridge.simulation import Simulation

NAV_COMMANDS = frozenset({
    mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
    mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_DO_PAUSE_CONTINUE,
    mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_ORBIT,
})
"""The commands :func:`execute_nav` executes."""


def _denied(text: str) -> CommandOutcome:
    return CommandOutcome(CommandResult.DENIED, text)


def _north_east(sim: Simulation, lat_deg: float, lon_deg: float, what: str):
    """(north, east) m of a commanded position, or the refusal's text."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)
            and -90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        return None, f"{what} denied: latitude/longitude invalid"
    n, e = sim.ne_from_geodetic(lat_deg, lon_deg)
    if max(abs(n), abs(e)) > MAX_HOME_DISTANCE_M:
        return None, f"{what} denied: {math.hypot(n, e) / 1000:.0f} km from home"
    return (n, e), None


def execute_nav(sim: Simulation, command: int, p: list[float]) -> CommandOutcome:
    """Apply one of :data:`NAV_COMMANDS` with params ``p`` (seven floats, NaN = not given)."""
    cmd = sim.commander
    view = sim.view()
    if command == mavlink.MAV_CMD_MISSION_START:
        return cmd.start_mission(p[0], view)
    if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
        return cmd.set_mission_current(p[0])
    if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        return cmd.change_speed(p[0], p[1])
    if command == mavlink.MAV_CMD_DO_PAUSE_CONTINUE:
        if p[0] == 0.0:
            return cmd.hold(view)
        if p[0] == 1.0:
            return cmd.enter_mission(view)
        return _denied("Pause/continue: param1 must be 0 or 1")
    here_n, here_e, here_d = view.position_ned_m
    home_alt = sim.home_alt_amsl_m
    if command == mavlink.MAV_CMD_DO_REPOSITION:
        if p[4] == p[4] or p[5] == p[5]:
            ne, why = _north_east(sim, p[4], p[5], "Reposition")
            if ne is None:
                return _denied(why)
        else:
            ne = (here_n, here_e)
        if not (p[6] != p[6] or abs(p[6] - home_alt) <= MAX_RELATIVE_ALT_M):
            return _denied("Reposition denied: altitude out of range")
        down = -(p[6] - home_alt) if p[6] == p[6] else here_d
        flags = int(p[1]) if math.isfinite(p[1]) and 0 <= p[1] < 2**31 else 0
        yaw = p[3] if math.isfinite(p[3]) else math.nan  # rad, as MAVSDK and PX4
        if yaw == yaw and flags & mavlink.MAV_DO_REPOSITION_FLAGS_RELATIVE_YAW:
            yaw += view.yaw_rad
        speed = p[0] if math.isfinite(p[0]) else math.nan
        return cmd.reposition((ne[0], ne[1], down), speed, yaw,
                              bool(flags & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), view)
    # DO_ORBIT: p1 radius (m, sign: direction), p2 speed (m/s), p3 yaw behaviour, p4 orbits
    # (not used: the vehicle orbits until told otherwise), p5/p6 centre, p7 altitude AMSL
    center = None
    if p[4] == p[4] or p[5] == p[5]:
        center, why = _north_east(sim, p[4], p[5], "Orbit")
        if center is None:
            return _denied(why)
    if not (p[6] != p[6] or abs(p[6] - home_alt) <= MAX_RELATIVE_ALT_M):
        return _denied("Orbit denied: altitude out of range")
    down = -(p[6] - home_alt) if p[6] == p[6] else math.nan
    return cmd.orbit(p[0], p[1], p[2], center, down, view)
