"""Telemetry messages built from the vehicle state and the commander (PX4 flavour).

Every builder takes the current :class:`sim_bridge.fdm.VehicleState` (SI, NED) and returns a
pymavlink message; the bridge decides when to send which (see docs/mavlink.md for rates).

Timestamps come from ``time_s``, the bridge's simulated clock (seconds since boot, never
reset, the clock of SYSTEM_TIME, camera captures and TIMESYNC) — never from the state's own
``time_s``, which is the vehicle's episode time and restarts at every sim reset.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot.commander import Commander
from sim_bridge.battery import Battery

HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_AMSL_M = 488.0

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK


def _base_mode(cmd: Commander) -> int:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if cmd.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if cmd.mode.is_guided:
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    return base


def system_status(cmd: Commander, airborne: bool) -> int:
    if cmd.crashed:
        return mavlink.MAV_STATE_FLIGHT_TERMINATION
    if cmd.armed and airborne:
        return mavlink.MAV_STATE_ACTIVE
    return mavlink.MAV_STATE_STANDBY


def heartbeat(cmd: Commander, airborne: bool):
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, _base_mode(cmd),
        cmd.mode.custom_mode, system_status(cmd, airborne), 3,
    )


def camera_heartbeat():
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3,
    )


def sys_status(cmd: Commander, battery: Battery, prearm_ok: bool):
    health = SENSORS | (PREARM_CHECK if prearm_ok else 0)
    return mavlink.MAVLink_sys_status_message(
        SENSORS | PREARM_CHECK, SENSORS | PREARM_CHECK, health, 250,
        int(battery.voltage_v * 1000), int(battery.hover_current_a * 100 if cmd.armed else 50),
        int(battery.remaining * 100), 0, 0, 0, 0, 0, 0,
    )


def extended_sys_state(cmd: Commander):
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_MC, int(cmd.landed_state))


def attitude(state, time_s: float):
    r, p, y = state.euler_rad.tolist()  # Python floats: numpy scalars are slow in arithmetic
    wr, wp, wy = state.body_rates_frd_rad_s.tolist()
    return mavlink.MAVLink_attitude_message(_ms(time_s), r, p, y, wr, wp, wy)


def attitude_quaternion(state, time_s: float):
    w, x, y, z = state.quaternion_wxyz.tolist()
    wr, wp, wy = state.body_rates_frd_rad_s.tolist()
    return mavlink.MAVLink_attitude_quaternion_message(_ms(time_s), w, x, y, z, wr, wp, wy, [0.0] * 4)


def local_position_ned(state, time_s: float):
    x, y, z = state.position_ned_m.tolist()
    vx, vy, vz = state.velocity_ned_m_s.tolist()
    return mavlink.MAVLink_local_position_ned_message(_ms(time_s), x, y, z, vx, vy, vz)


def global_position_int(state, time_s: float):
    vx, vy, vz = state.velocity_ned_m_s.tolist()
    hdg = math.degrees(float(state.euler_rad[2])) % 360.0
    return mavlink.MAVLink_global_position_int_message(
        _ms(time_s), int(round(state.lat_deg * 1e7)), int(round(state.lon_deg * 1e7)),
        int(round(state.alt_amsl_m * 1000)), int(round(-float(state.position_ned_m[2]) * 1000)),
        _cms(vx), _cms(vy), _cms(vz), int(hdg * 100) % 36000,
    )


def altitude(state, time_s: float):
    amsl = state.alt_amsl_m
    rel = -float(state.position_ned_m[2])
    return mavlink.MAVLink_altitude_message(
        _us(time_s), amsl, amsl, HOME_ALT_AMSL_M + rel, rel, rel, -1.0,
    )


def gps_raw_int(state, time_s: float):
    vx, vy, _ = state.velocity_ned_m_s.tolist()
    cog = int(math.degrees(math.atan2(vy, vx)) % 360 * 100) if math.hypot(vx, vy) > 0.2 else 65535
    return mavlink.MAVLink_gps_raw_int_message(
        _us(time_s), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(state.lat_deg * 1e7)),
        int(round(state.lon_deg * 1e7)), int(round(state.alt_amsl_m * 1000)), 80, 120,
        int(math.hypot(vx, vy) * 100), cog, 10,
    )


def battery_status(battery: Battery, armed: bool):
    cells = [int(battery.voltage_v / 4 * 1000)] * 4 + [65535] * 6
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
        int(battery.hover_current_a * 100 if armed else 50), int(battery.consumed_mah), -1,
        int(battery.remaining * 100),
    )


def home_position(time_s: float):
    return mavlink.MAVLink_home_position_message(
        int(HOME_LAT_DEG * 1e7), int(HOME_LON_DEG * 1e7), int(HOME_ALT_AMSL_M * 1000),
        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, _us(time_s),
    )


def system_time(time_s: float, epoch_us: int):
    return mavlink.MAVLink_system_time_message(epoch_us + _us(time_s), _ms(time_s))


def autopilot_version(sysid: int):
    caps = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    )
    version = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # 1.15.0 release, as PX4 encodes it
    return mavlink.MAVLink_autopilot_version_message(
        caps, version, 0, 0, 0, [ord(c) for c in "kestrel\0"], [0] * 8, [0] * 8, 0, 0,
        0x4B535452_00000000 | sysid, [0] * 18,
    )


def collision(obstacle_id: int):
    return mavlink.MAVLink_collision_message(
        mavlink.MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT, obstacle_id, mavlink.MAV_COLLISION_ACTION_REPORT,
        mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH, 0.0, 0.0, 0.0,
    )


def statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text.encode("utf-8")[:50], 0, 0)


def _ms(t_s: float) -> int:
    return int(round(t_s * 1000.0)) & 0xFFFFFFFF


def _us(t_s: float) -> int:
    return int(round(t_s * 1e6))


def _cms(v: float) -> int:
    return max(-32768, min(32767, int(round(v * 100))))
