"""MAVSDK 4.x (ctypes) backend for the flight-control path only.

MAVSDK cannot carry Kestrel's camera frames, cannot step a lockstep simulation, cannot send
the Kestrel sim reset and has no MAVLink 2 signing API: those raise NotSupportedByBackend.
Units as the pymavlink link (m, m/s, rad, rad/s); MAVSDK's degrees are converted here.
"""
from __future__ import annotations

import math

from mavlink_contract.urls import parse_link_url

from .base import (CommandRejected, CommandResult, CommandTimeout, LinkError, LinkLost,
                   NotSupportedByBackend, VelocitySetpoint)
from .config import ClockMode, LinkConfig
from .telemetry import (Attitude, FlightMode, GlobalPosition, LandedState, LocalPositionNed,
                        TelemetrySnapshot)

_MODES = {  # mavsdk Telemetry.FlightMode name → FlightMode
    "READY": FlightMode.READY, "TAKEOFF": FlightMode.TAKEOFF, "HOLD": FlightMode.HOLD,
    "MISSION": FlightMode.MISSION, "RETURN_TO_LAUNCH": FlightMode.RETURN_TO_LAUNCH,
    "LAND": FlightMode.LAND, "OFFBOARD": FlightMode.OFFBOARD,
    "FOLLOW_ME": FlightMode.FOLLOW_ME, "MANUAL": FlightMode.MANUAL,
    "ALTCTL": FlightMode.ALTCTL, "POSCTL": FlightMode.POSCTL, "ACRO": FlightMode.ACRO,
    "STABILIZED": FlightMode.STABILIZED, "RATTITUDE": FlightMode.RATTITUDE,
}
_RESULTS = {"COMMAND_DENIED": CommandResult.DENIED, "UNSUPPORTED": CommandResult.UNSUPPORTED,
            "FAILED": CommandResult.FAILED, "BUSY": CommandResult.TEMPORARILY_REJECTED,
            "COMMAND_DENIED_NOT_LANDED": CommandResult.DENIED,
            "COMMAND_DENIED_LANDED_STATE_UNKNOWN": CommandResult.DENIED}


class MavsdkLink:
    """Flight control through MAVSDK: connect, arm, takeoff, offboard velocity, land."""

    def __init__(self, config: LinkConfig | None = None) -> None:
        self.config = config or LinkConfig()
        if self.config.signing_key_path:
            raise NotSupportedByBackend("MAVSDK 4.1 has no MAVLink 2 signing API; use the "
                                        "pymavlink backend or turn signing off")
        if self.config.clock is ClockMode.LOCKSTEP:
            raise NotSupportedByBackend("MAVSDK cannot step a lockstep simulation (it streams "
                                        "setpoints at 20 Hz itself); use the pymavlink backend")
        self._mavsdk = None
        self._system = None

    def connect(self, timeout_s: float | None = None) -> None:
        try:
            from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        except ImportError:
            raise NotSupportedByBackend("the MAVSDK backend needs MAVSDK-Python, an optional "
                                        "dependency: pip install 'kestrel[mavsdk]'") from None
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry
        timeout = self.config.connect_timeout_s if timeout_s is None else timeout_s
        url = parse_link_url(self.config.url).mavsdk()  # ValueError before MAVSDK starts
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(
            ComponentType.GROUND_STATION))
        res = self._mavsdk.add_any_connection(url)
        if res != ConnectionResult.SUCCESS:
            raise LinkError(f"MAVSDK could not open {self.config.url}: {res.name}")
        self._system = self._mavsdk.first_autopilot(timeout)
        if self._system is None:
            raise LinkLost(f"MAVSDK found no autopilot on {self.config.url} in {timeout} s")
        self._action = Action(self._system)
        self._offboard = Offboard(self._system)
        self._telemetry = Telemetry(self._system)

    def close(self) -> None:
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
            self._system = None

    def __enter__(self) -> "MavsdkLink":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- error mapping
    def _call(self, command: int, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:  # ActionError / OffboardError carry .result
            res = getattr(exc, "result", None)
            name = getattr(res, "name", "")
            if name == "TIMEOUT":
                raise CommandTimeout(command, 1) from exc
            if name in ("NO_SYSTEM", "CONNECTION_ERROR"):
                raise LinkLost(f"MAVSDK: {name}") from exc
            if res is not None:
                raise CommandRejected(command, _RESULTS.get(name, CommandResult.UNKNOWN),
                                      str(exc)) from exc
            raise

    # -- flight control
    def arm(self, force: bool = False) -> None:
        self._call(400, self._action.arm_force if force else self._action.arm)

    def disarm(self, force: bool = False) -> None:
        self._call(400, self._action.kill if force else self._action.disarm)

    def takeoff(self, relative_altitude_m: float | None = None) -> None:
        if relative_altitude_m is not None:
            self._call(22, self._action.set_takeoff_altitude, float(relative_altitude_m))
        self._call(22, self._action.takeoff)

    def land(self) -> None:
        self._call(21, self._action.land)

    def hold(self) -> None:
        self._call(176, self._action.hold)

    def return_to_launch(self) -> None:
        self._call(20, self._action.return_to_launch)

    def set_mode(self, mode: FlightMode) -> None:
        if mode is FlightMode.HOLD:
            return self.hold()
        if mode is FlightMode.LAND:
            return self.land()
        if mode is FlightMode.RETURN_TO_LAUNCH:
            return self.return_to_launch()
        if mode is FlightMode.OFFBOARD:
            return self.start_offboard()
        raise NotSupportedByBackend(f"MAVSDK backend cannot enter {mode}")

    def start_offboard(self, setpoint: VelocitySetpoint | None = None) -> None:
        """MAVSDK streams the last setpoint at 20 Hz itself; one must be set before start."""
        self._apply(setpoint or VelocitySetpoint())
        self._call(176, self._offboard.start)

    def stop_offboard(self) -> None:
        self._call(176, self._offboard.stop)

    def set_velocity_body(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                          yaw_rate_rad_s: float = 0.0) -> None:
        self._apply(VelocitySetpoint.body(forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s))

    def set_velocity_ned(self, north_m_s: float, east_m_s: float, down_m_s: float,
                         yaw_rate_rad_s: float = 0.0) -> None:
        """NED velocity. MAVSDK's NED setpoint takes a yaw *angle*, not a rate: a non-zero
        yaw rate is refused; the yaw is held at the current heading."""
        if yaw_rate_rad_s:
            raise NotSupportedByBackend("MAVSDK's NED velocity setpoint has no yaw rate; use "
                                        "set_velocity_body")
        self._apply(VelocitySetpoint.ned(north_m_s, east_m_s, down_m_s, 0.0))

    def _apply(self, sp: VelocitySetpoint) -> None:
        from mavsdk.plugins.offboard import VelocityBodyYawspeed, VelocityNedYaw
        if sp.frame in (1, 7):
            yaw_deg = math.degrees(self.telemetry().attitude.yaw_rad)
            if not math.isfinite(yaw_deg):
                yaw_deg = 0.0
            self._call(84, self._offboard.set_velocity_ned,
                       VelocityNedYaw(sp.vx_m_s, sp.vy_m_s, sp.vz_m_s, yaw_deg))
        else:
            self._call(84, self._offboard.set_velocity_body,
                       VelocityBodyYawspeed(sp.vx_m_s, sp.vy_m_s, sp.vz_m_s,
                                            math.degrees(sp.yaw_rate_rad_s)))

    def telemetry(self) -> TelemetrySnapshot:
        """Position/velocity NED, attitude, armed, flight mode, landed state from MAVSDK."""
        t = self._telemetry
        pv = t.position_velocity_ned()
        e = t.attitude_euler()
        p = t.position()
        mode = _MODES.get(t.flight_mode().name, FlightMode.UNKNOWN)
        try:
            landed = LandedState[t.landed_state().name.replace("TAKING_OFF", "TAKEOFF")]
        except KeyError:
            landed = LandedState.UNDEFINED
        return TelemetrySnapshot(
            armed=bool(t.armed()), flight_mode=mode, landed_state=landed,
            attitude=Attitude(math.radians(e.roll_deg), math.radians(e.pitch_deg),
                              math.radians(e.yaw_deg)),
            local=LocalPositionNed(pv.position.north_m, pv.position.east_m, pv.position.down_m,
                                   pv.velocity.north_m_s, pv.velocity.east_m_s,
                                   pv.velocity.down_m_s),
            global_position=GlobalPosition(p.latitude_deg, p.longitude_deg,
                                           p.absolute_altitude_m, p.relative_altitude_m))

    # -- what MAVSDK cannot do
    def step(self, *a, **k):
        raise NotSupportedByBackend("lockstep step() needs the pymavlink backend")

    def sim_reset(self, *a, **k):
        raise NotSupportedByBackend("sim_reset() needs the pymavlink backend")

    def latest_frame(self, *a, **k):
        raise NotSupportedByBackend("MAVSDK cannot carry Kestrel camera frames (its "
                                    "ENCAPSULATED_DATA is not exposed); use pymavlink")

    wait_for_frame = latest_frame
