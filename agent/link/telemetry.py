"""Typed telemetry: snapshot dataclasses (SI units, NED/FRD frames) and the tracker that
fills them from decoded pymavlink messages.

Frames: positions/velocities NED (x north, y east, z down, metres / m/s, origin = home);
attitude as roll/pitch/yaw (rad) of FRD body w.r.t. NED and body rates (rad/s, FRD).
"""
from __future__ import annotations

import dataclasses
import enum
import time
from collections import deque
from dataclasses import dataclass, field

from mavlink_contract.mav_enums import AutopilotType, LandedState, Severity, SystemStatus
from mavlink_contract.px4_modes import PX4AutoSubMode, PX4MainMode, unpack_custom_mode


# --------------------------------------------------------------------------- enums
class FlightMode(enum.Enum):
    """Autopilot-independent flight mode (PX4 names; ArduPilot copter modes mapped in)."""

    UNKNOWN = "unknown"
    MANUAL = "manual"
    ALTCTL = "altctl"
    POSCTL = "posctl"
    ACRO = "acro"
    STABILIZED = "stabilized"
    RATTITUDE = "rattitude"
    OFFBOARD = "offboard"  #: PX4 OFFBOARD; on ArduPilot the closest is GUIDED
    READY = "ready"
    TAKEOFF = "takeoff"
    HOLD = "hold"  #: PX4 AUTO.LOITER; ArduPilot LOITER
    MISSION = "mission"  #: PX4 AUTO.MISSION; ArduPilot AUTO
    RETURN_TO_LAUNCH = "rtl"
    LAND = "land"
    FOLLOW_ME = "follow_me"
    PRECISION_LAND = "precland"
    GUIDED = "guided"  #: ArduPilot GUIDED
    CIRCLE = "circle"
    DRIFT = "drift"
    SPORT = "sport"
    FLIP = "flip"
    AUTOTUNE = "autotune"
    BRAKE = "brake"
    THROW = "throw"
    GUIDED_NOGPS = "guided_nogps"
    SMART_RTL = "smart_rtl"
    OTHER = "other"  #: a mode number this table does not know


# --------------------------------------------------------------------------- mode tables
_M, _S = PX4MainMode, PX4AutoSubMode
PX4_MAIN = {_M.MANUAL: FlightMode.MANUAL, _M.ALTCTL: FlightMode.ALTCTL,
            _M.POSCTL: FlightMode.POSCTL, _M.ACRO: FlightMode.ACRO,
            _M.OFFBOARD: FlightMode.OFFBOARD, _M.STABILIZED: FlightMode.STABILIZED,
            _M.RATTITUDE: FlightMode.RATTITUDE}
"""PX4 main mode (other than AUTO) → FlightMode."""
PX4_AUTO_SUB = {_S.READY: FlightMode.READY, _S.TAKEOFF: FlightMode.TAKEOFF,
                _S.LOITER: FlightMode.HOLD, _S.MISSION: FlightMode.MISSION,
                _S.RTL: FlightMode.RETURN_TO_LAUNCH, _S.LAND: FlightMode.LAND,
                _S.FOLLOW_TARGET: FlightMode.FOLLOW_ME, _S.PRECLAND: FlightMode.PRECISION_LAND}
"""PX4 AUTO sub mode → FlightMode."""
_PX4_ENCODE = {m: (int(main), 0) for main, m in PX4_MAIN.items()}
_PX4_ENCODE.update({m: (int(_M.AUTO), int(sub)) for sub, m in PX4_AUTO_SUB.items()})
del _M, _S

ARDUCOPTER_MODES = {0: FlightMode.STABILIZED, 1: FlightMode.ACRO, 2: FlightMode.ALTCTL,
                    3: FlightMode.MISSION, 4: FlightMode.GUIDED, 5: FlightMode.HOLD,
                    6: FlightMode.RETURN_TO_LAUNCH, 7: FlightMode.CIRCLE, 9: FlightMode.LAND,
                    11: FlightMode.DRIFT, 13: FlightMode.SPORT, 14: FlightMode.FLIP,
                    15: FlightMode.AUTOTUNE, 16: FlightMode.POSCTL, 17: FlightMode.BRAKE,
                    18: FlightMode.THROW, 20: FlightMode.GUIDED_NOGPS,
                    21: FlightMode.SMART_RTL}
_ARDU_ENCODE = {m: n for n, m in ARDUCOPTER_MODES.items()}
_ARDU_ENCODE[FlightMode.OFFBOARD] = 4  # offboard control on ArduPilot = GUIDED


def decode_px4_mode(custom_mode: int) -> FlightMode:
    """PX4 ``custom_mode`` (main << 16 | sub << 24) → FlightMode."""
    main, sub = unpack_custom_mode(custom_mode)
    if main == PX4MainMode.AUTO:
        return PX4_AUTO_SUB.get(sub, FlightMode.OTHER)
    return PX4_MAIN.get(main, FlightMode.OTHER if main else FlightMode.UNKNOWN)


def encode_px4_mode(mode: FlightMode) -> tuple[int, int]:
    """FlightMode → PX4 (main, sub) for DO_SET_MODE p2/p3; ValueError if PX4 has none."""
    if mode is FlightMode.GUIDED:
        mode = FlightMode.OFFBOARD
    try:
        return _PX4_ENCODE[mode]
    except KeyError:
        raise ValueError(f"PX4 has no mode for {mode}") from None


def decode_ardupilot_copter_mode(custom_mode: int) -> FlightMode:
    """ArduCopter mode number → FlightMode."""
    return ARDUCOPTER_MODES.get(custom_mode, FlightMode.OTHER)


def encode_ardupilot_copter_mode(mode: FlightMode) -> int:
    """FlightMode → ArduCopter mode number (OFFBOARD maps to GUIDED)."""
    try:
        return _ARDU_ENCODE[mode]
    except KeyError:
        raise ValueError(f"ArduCopter has no mode for {mode}") from None


def decode_mode(autopilot: int, base_mode: int, custom_mode: int) -> FlightMode:
    """Flight mode from a HEARTBEAT, by the autopilot type that sent it."""
    if not base_mode & 1:  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return FlightMode.UNKNOWN
    if autopilot == AutopilotType.ARDUPILOTMEGA:
        return decode_ardupilot_copter_mode(custom_mode)
    return decode_px4_mode(custom_mode)


# --------------------------------------------------------------------------- snapshots
@dataclass(frozen=True)
class Attitude:
    """Vehicle attitude: FRD body w.r.t. NED. Angles rad, rates rad/s."""

    roll_rad: float = float("nan")
    pitch_rad: float = float("nan")
    yaw_rad: float = float("nan")
    rollspeed_rad_s: float = float("nan")
    pitchspeed_rad_s: float = float("nan")
    yawspeed_rad_s: float = float("nan")
    q_wxyz: tuple[float, float, float, float] | None = None  #: from ATTITUDE_QUATERNION
    time_boot_ms: int = 0


@dataclass(frozen=True)
class LocalPositionNed:
    """Position (m) and velocity (m/s) in the local NED frame (origin = home)."""

    x_m: float = float("nan")
    y_m: float = float("nan")
    z_m: float = float("nan")
    vx_m_s: float = float("nan")
    vy_m_s: float = float("nan")
    vz_m_s: float = float("nan")
    time_boot_ms: int = 0


@dataclass(frozen=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT in SI: degrees, metres AMSL / above home, m/s NED, heading deg."""

    lat_deg: float = float("nan")
    lon_deg: float = float("nan")
    alt_amsl_m: float = float("nan")
    relative_alt_m: float = float("nan")
    vn_m_s: float = float("nan")
    ve_m_s: float = float("nan")
    vd_m_s: float = float("nan")
    heading_deg: float = float("nan")
    time_boot_ms: int = 0


@dataclass(frozen=True)
class Battery:
    """Battery state: volts, amperes, remaining fraction 0..1 (nan = unknown)."""

    voltage_v: float = float("nan")
    current_a: float = float("nan")
    remaining_frac: float = float("nan")


@dataclass(frozen=True)
class CollisionEvent:
    """A COLLISION (247) report. ``obstacle_id``: 0 ground, 1… obstacles, 1000 the person."""

    obstacle_id: int
    src: int
    action: int
    threat_level: int
    time_to_minimum_delta_s: float
    altitude_minimum_delta_m: float
    horizontal_minimum_delta_m: float
    received_wall_s: float


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT line with its severity and arrival time (time.monotonic seconds)."""

    severity: Severity
    text: str
    received_wall_s: float


@dataclass(frozen=True)
class TelemetrySnapshot:
    """Everything the link knows about the vehicle at one instant (immutable copy)."""

    armed: bool = False
    flight_mode: FlightMode = FlightMode.UNKNOWN
    base_mode: int = 0
    custom_mode: int = 0
    autopilot: int = AutopilotType.INVALID
    vehicle_type: int = 0
    system_status: SystemStatus = SystemStatus.UNINIT
    landed_state: LandedState = LandedState.UNDEFINED
    attitude: Attitude = field(default_factory=Attitude)
    local: LocalPositionNed = field(default_factory=LocalPositionNed)
    global_position: GlobalPosition = field(default_factory=GlobalPosition)
    altitude_local_m: float = float("nan")  #: ALTITUDE.altitude_local (m, up)
    battery: Battery = field(default_factory=Battery)
    sim_time_s: float = float("nan")  #: SYSTEM_TIME.time_boot_ms / 1000 (simulated time)
    sim_time_boot_ms: int = -1
    collided: bool = False  #: a COLLISION arrived since the last reset
    last_collision: CollisionEvent | None = None
    statustexts: tuple[StatusText, ...] = ()  #: most recent last
    received_wall_s: float = 0.0  #: time.monotonic() of the latest telemetry message


# --------------------------------------------------------------------------- tracker
class TelemetryTracker:
    """Folds decoded pymavlink messages (from the autopilot's system) into a snapshot.

    Not thread-safe by itself: the link calls ``update`` from its reader thread under its lock.
    """

    def __init__(self, max_statustexts: int = 64) -> None:
        self._s = TelemetrySnapshot()
        self._d: dict = {}
        self._texts: deque[StatusText] = deque(maxlen=max_statustexts)
        self.collision_count = 0
        self._handlers = {
            "HEARTBEAT": self._heartbeat, "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._quat, "LOCAL_POSITION_NED": self._local,
            "GLOBAL_POSITION_INT": self._global, "ALTITUDE": self._altitude,
            "EXTENDED_SYS_STATE": self._ext, "BATTERY_STATUS": self._battery,
            "SYS_STATUS": self._sys_status, "SYSTEM_TIME": self._system_time,
            "COLLISION": self._collision, "STATUSTEXT": self._statustext,
        }
        self._att = Attitude()

    def update(self, msg) -> None:
        """Fold one decoded message in (unknown types are ignored)."""
        h = self._handlers.get(msg.get_type())
        if h is not None:
            h(msg)
            self._d["received_wall_s"] = time.monotonic()

    def snapshot(self) -> TelemetrySnapshot:
        """An immutable copy of the current state."""
        if self._d:
            self._s = _replace(self._s, self._d)
            self._d = {}
        return self._s

    def forget_mode(self) -> None:
        """The vehicle's mode is unknown until its next HEARTBEAT (after a sim reset: the
        heartbeat that said the old mode is no longer true, and the one with the new mode may
        have been lost on the way)."""
        self._d["flight_mode"] = FlightMode.UNKNOWN

    def clear_collision(self) -> None:
        """Forget the collision state (after a sim reset)."""
        self._d["collided"] = False
        self._d["last_collision"] = None

    def recent_statustexts(self) -> tuple[StatusText, ...]:
        return tuple(self._texts)

    # -- handlers
    def _heartbeat(self, m) -> None:
        d = self._d
        d["armed"] = bool(m.base_mode & 128)
        d["base_mode"] = m.base_mode
        d["custom_mode"] = m.custom_mode
        d["autopilot"] = m.autopilot
        d["vehicle_type"] = m.type
        d["flight_mode"] = decode_mode(m.autopilot, m.base_mode, m.custom_mode)
        try:
            d["system_status"] = SystemStatus(m.system_status)
        except ValueError:
            d["system_status"] = SystemStatus.UNINIT

    def _attitude(self, m) -> None:
        a = self._d.get("attitude", self._s.attitude)
        self._d["attitude"] = Attitude(m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed,
                                       m.yawspeed, a.q_wxyz, m.time_boot_ms)

    def _quat(self, m) -> None:
        a = self._d.get("attitude", self._s.attitude)
        self._d["attitude"] = Attitude(a.roll_rad, a.pitch_rad, a.yaw_rad, a.rollspeed_rad_s,
                                       a.pitchspeed_rad_s, a.yawspeed_rad_s,
                                       (m.q1, m.q2, m.q3, m.q4), m.time_boot_ms)

    def _local(self, m) -> None:
        self._d["local"] = LocalPositionNed(m.x, m.y, m.z, m.vx, m.vy, m.vz, m.time_boot_ms)

    def _global(self, m) -> None:
        hdg = float("nan") if m.hdg == 65535 else m.hdg / 100.0
        self._d["global_position"] = GlobalPosition(
            m.lat * 1e-7, m.lon * 1e-7, m.alt / 1000.0, m.relative_alt / 1000.0,
            m.vx / 100.0, m.vy / 100.0, m.vz / 100.0, hdg, m.time_boot_ms)

    def _altitude(self, m) -> None:
        self._d["altitude_local_m"] = m.altitude_local

    def _ext(self, m) -> None:
        try:
            self._d["landed_state"] = LandedState(m.landed_state)
        except ValueError:
            self._d["landed_state"] = LandedState.UNDEFINED

    def _battery(self, m) -> None:
        volts = [v for v in m.voltages if v != 65535]
        voltage = sum(volts) / 1000.0 if volts else float("nan")
        cur = m.current_battery / 100.0 if m.current_battery != -1 else float("nan")
        rem = m.battery_remaining / 100.0 if m.battery_remaining >= 0 else float("nan")
        self._d["battery"] = Battery(voltage, cur, rem)

    def _sys_status(self, m) -> None:
        b = self._d.get("battery", self._s.battery)
        if b.voltage_v != b.voltage_v and m.voltage_battery != 65535:
            rem = m.battery_remaining / 100.0 if m.battery_remaining >= 0 else b.remaining_frac
            cur = m.current_battery / 100.0 if m.current_battery != -1 else b.current_a
            self._d["battery"] = Battery(m.voltage_battery / 1000.0, cur, rem)

    def _system_time(self, m) -> None:
        self._d["sim_time_boot_ms"] = m.time_boot_ms
        self._d["sim_time_s"] = m.time_boot_ms / 1000.0

    def _collision(self, m) -> None:
        ev = CollisionEvent(m.id, m.src, m.action, m.threat_level, m.time_to_minimum_delta,
                            m.altitude_minimum_delta, m.horizontal_minimum_delta,
                            time.monotonic())
        self.collision_count += 1
        self._d["collided"] = True
        self._d["last_collision"] = ev

    def _statustext(self, m) -> None:
        text = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
        try:
            sev = Severity(m.severity)
        except ValueError:
            sev = Severity.DEBUG
        self._texts.append(StatusText(sev, text.rstrip("\x00"), time.monotonic()))
        self._d["statustexts"] = tuple(self._texts)


def _replace(snap: TelemetrySnapshot, changes: dict) -> TelemetrySnapshot:
    return dataclasses.replace(snap, **changes)
