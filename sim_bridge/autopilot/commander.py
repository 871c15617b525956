"""The commander: the autopilot's state machine (arming, modes, offboard rules, failsafes).

It decides *what* the vehicle should do — a :class:`ControlTarget` for the controller, or
``None`` for "motors idle / off" — from commands, setpoints and the vehicle's state. It never
touches MAVLink encoding (that is :mod:`sim_bridge.mavlink_io`) nor physics
(:mod:`sim_bridge.vehicle`). Positions NED in metres, yaw in radians, times in simulated seconds.

Armed and crashed are not the commander's to keep: the vehicle owns them (its motors are
enabled or not, cut for good after a crash). The commander reads them from, and arms, disarms
and terminates through, its :class:`Motors` (the vehicle) — one owner, nothing copied per tick.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

from sim_bridge.autopilot.modes import FlightMode, LandedState, PX4AutoSubMode, PX4MainMode
from sim_bridge.autopilot.params import ParamStore
from sim_bridge.autopilot.setpoints import OffboardSetpoint, SetpointLimits
from sim_bridge.controller import ControlTarget

NAN = float("nan")
FORCE_MAGIC = 21196


class CommandResult(enum.IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Severity(enum.IntEnum):
    """MAV_SEVERITY values used in STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


@dataclass(frozen=True)
class CommandOutcome:
    """The answer to a command: the ACK result, an optional STATUSTEXT, ACK result_param2."""

    result: CommandResult
    text: str | None = None
    result_param2: int = 0


class VehicleView(NamedTuple):
    """What the commander needs to know about the vehicle (NED, SI). A NamedTuple: built 40
    times per simulated second, it costs a fifth of a frozen dataclass."""

    time_s: float
    """Simulated time, s."""
    position_ned_m: tuple[float, float, float]
    """Position, m NED."""
    velocity_ned_m_s: tuple[float, float, float]
    """Velocity, m/s NED."""
    yaw_rad: float
    """Heading, rad in [-π, π)."""
    landed: bool
    """The vehicle's landing detector says it is on the ground."""


class StartState(enum.IntEnum):
    """Start state of a simulator reset (MAV_CMD_USER_1 param 2)."""

    GROUND = 0
    HOVER_HOLD = 1
    HOVER_OFFBOARD = 2


class Motors(Protocol):
    """The vehicle's arming and termination switch, as the commander uses it
    (:class:`sim_bridge.vehicle.Vehicle` is one). The vehicle owns the state."""

    armed: bool
    """Motors enabled; setting it arms or disarms (refused after :meth:`kill`)."""

    @property
    def killed(self) -> bool:
        """Motors cut for good (a crash) until the vehicle's next reset."""
        ...

    def kill(self) -> None:
        """Cut the motors for good (flight termination)."""
        ...


@dataclass
class _Failsafe:
    hold_since_s: float = NAN
    """When the offboard-loss Hold began (NaN: no failsafe Hold active)."""


@dataclass
class Commander:
    """PX4-like mode logic. Call :meth:`update` once per control update.

    ``motors``: the vehicle's arming switch (see :class:`Motors`); :attr:`armed` and
    :attr:`crashed` are read from it."""

    params: ParamStore
    motors: Motors
    mode: FlightMode = FlightMode.HOLD
    landed_state: LandedState = LandedState.ON_GROUND
    setpoint: OffboardSetpoint | None = None
    setpoint_time_s: float = -math.inf
    events: list[tuple[Severity, str]] = field(default_factory=list)
    changed: bool = False
    _hold_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _hold_yaw_rad: float = 0.0
    _takeoff_z_m: float = -2.5
    _landed_since_s: float = NAN
    _rtl_phase: int = 0
    _was_airborne: bool = False
    _failsafe: _Failsafe = field(default_factory=_Failsafe)

    @property
    def armed(self) -> bool:
        """The vehicle's motors are enabled (owned by :attr:`motors`)."""
        return self.motors.armed

    @property
    def crashed(self) -> bool:
        """The vehicle crashed: motors cut, FLIGHT_TERMINATION until a reset (owned by
        :attr:`motors`)."""
        return self.motors.killed

    # ---------------------------------------------------------------- helpers
    def _say(self, severity: Severity, text: str) -> None:
        self.events.append((severity, text))

    def _set_mode(self, mode: FlightMode, view: VehicleView) -> None:
        if mode is not self.mode:
            self.mode = mode
            self.changed = True
        if mode in (FlightMode.HOLD, FlightMode.LAND):
            self._hold_position = view.position_ned_m
            self._hold_yaw_rad = view.yaw_rad
        if mode is FlightMode.RTL:
            self._rtl_phase = 0
            self._hold_yaw_rad = view.yaw_rad
        if mode is not FlightMode.HOLD:
            self._failsafe.hold_since_s = NAN

    def _set_armed(self, armed: bool) -> None:
        if armed != self.motors.armed:
            self.motors.armed = armed
            self.changed = True

    def limits(self) -> SetpointLimits:
        p = self.params
        return SetpointLimits(
            xy_vel_max_m_s=p["MPC_XY_VEL_MAX"],
            z_vel_max_up_m_s=p["MPC_Z_VEL_MAX_UP"],
            z_vel_max_dn_m_s=p["MPC_Z_VEL_MAX_DN"],
            yaw_rate_max_rad_s=math.radians(p["MPC_YAWRAUTO_MAX"]),
        )

    def setpoint_fresh(self, now_s: float) -> bool:
        """A setpoint arrived within COM_OF_LOSS_T."""
        return self.setpoint is not None and now_s - self.setpoint_time_s <= self.params["COM_OF_LOSS_T"]

    def prearm_ok(self, view: VehicleView) -> str | None:
        """None if arming is allowed, else the name of the failed check."""
        if self.crashed:
            return "vehicle crashed: reset the simulator"
        if not view.landed:
            return "not landed"
        if self.mode is FlightMode.LAND or self.mode is FlightMode.RTL:
            return f"mode {self.mode.name} is not armable"
        if self.mode is FlightMode.OFFBOARD and not self.setpoint_fresh(view.time_s):
            return "offboard mode without setpoints"
        return None

    # --------------------------------------------------------------- commands
    def arm(self, arm: bool, force: bool, view: VehicleView) -> CommandOutcome:
        if arm:
            if self.armed:
                return CommandOutcome(CommandResult.ACCEPTED)
            failed = self.prearm_ok(view)
            if failed is not None and not (force and not self.crashed):
                return CommandOutcome(CommandResult.DENIED, f"Arming denied: {failed}")
            self._set_armed(True)
            self._landed_since_s = view.time_s
            self._was_airborne = False
            self._hold_position = view.position_ned_m
            self._hold_yaw_rad = view.yaw_rad
            return CommandOutcome(CommandResult.ACCEPTED, "Armed")
        if not self.armed:
            return CommandOutcome(CommandResult.ACCEPTED)
        if not view.landed and not force:
            return CommandOutcome(CommandResult.DENIED, "Disarming denied: not landed")
        self._set_armed(False)
        return CommandOutcome(CommandResult.ACCEPTED, "Disarmed")

    def takeoff(self, altitude_above_home_m: float, view: VehicleView) -> CommandOutcome:
        if self.crashed:
            return CommandOutcome(CommandResult.DENIED, "Takeoff denied: vehicle crashed")
        if not self.armed:
            return CommandOutcome(CommandResult.DENIED, "Takeoff denied: not armed")
        alt = altitude_above_home_m
        if not math.isfinite(alt):
            alt = self.params["MIS_TAKEOFF_ALT"]
        if not (0.3 <= alt <= 500.0):
            return CommandOutcome(CommandResult.DENIED, f"Takeoff denied: altitude {alt:.1f} m")
        self._takeoff_z_m = -alt
        self._set_mode(FlightMode.TAKEOFF, view)
        self._hold_position = view.position_ned_m
        self._hold_yaw_rad = view.yaw_rad
        return CommandOutcome(CommandResult.ACCEPTED, f"Takeoff to {alt:.1f} m")

    def land(self, view: VehicleView) -> CommandOutcome:
        if not self.armed:
            return CommandOutcome(CommandResult.DENIED, "Land denied: not armed")
        self._set_mode(FlightMode.LAND, view)
        return CommandOutcome(CommandResult.ACCEPTED)

    def return_to_launch(self, view: VehicleView) -> CommandOutcome:
        if not self.armed:
            return CommandOutcome(CommandResult.DENIED, "RTL denied: not armed")
        self._set_mode(FlightMode.RTL, view)
        return CommandOutcome(CommandResult.ACCEPTED)

    def hold(self, view: VehicleView) -> CommandOutcome:
        self._set_mode(FlightMode.HOLD, view)
        return CommandOutcome(CommandResult.ACCEPTED)

    def set_mode(self, base_mode: float, main: float, sub: float, view: VehicleView) -> CommandOutcome:
        """DO_SET_MODE with PX4 custom modes (p1 base mode, p2 main, p3 sub)."""
        if not all(math.isfinite(v) for v in (base_mode, main)):
            return CommandOutcome(CommandResult.DENIED, "Mode change denied: invalid parameters")
        if not int(base_mode) & 1:
            return CommandOutcome(CommandResult.DENIED, "Mode change denied: custom mode flag not set")
        main_i = int(main)
        sub_i = int(sub) if math.isfinite(sub) else 0
        try:
            main_mode = PX4MainMode(main_i)
        except ValueError:
            return CommandOutcome(CommandResult.DENIED, f"Mode change denied: unknown main mode {main_i}")
        if main_mode in (PX4MainMode.MANUAL, PX4MainMode.ALTCTL, PX4MainMode.POSCTL,
                         PX4MainMode.STABILIZED, PX4MainMode.ACRO):
            return CommandOutcome(CommandResult.DENIED, f"Mode change denied: {main_mode.name} needs RC")
        if main_mode is PX4MainMode.OFFBOARD:
            if self.crashed:
                return CommandOutcome(CommandResult.DENIED, "Mode change denied: vehicle crashed")
            if not self.setpoint_fresh(view.time_s):
                return CommandOutcome(CommandResult.DENIED, "Mode change denied: no offboard setpoints")
            self._set_mode(FlightMode.OFFBOARD, view)
            return CommandOutcome(CommandResult.ACCEPTED)
        try:
            sub_mode = PX4AutoSubMode(sub_i)
        except ValueError:
            return CommandOutcome(CommandResult.DENIED, f"Mode change denied: unknown AUTO sub mode {sub_i}")
        if sub_mode is PX4AutoSubMode.LOITER or sub_mode is PX4AutoSubMode.READY:
            return self.hold(view)
        if sub_mode is PX4AutoSubMode.TAKEOFF:
            return self.takeoff(NAN, view)
        if sub_mode is PX4AutoSubMode.LAND:
            return self.land(view)
        if sub_mode is PX4AutoSubMode.RTL:
            return self.return_to_launch(view)
        return CommandOutcome(CommandResult.DENIED, "Mode change denied: no mission loaded")

    def on_setpoint(self, setpoint: OffboardSetpoint, now_s: float) -> None:
        self.setpoint = setpoint
        self.setpoint_time_s = now_s

    def crash(self, text: str) -> None:
        """A collision: flight termination — the motors cut for good (disarmed),
        FLIGHT_TERMINATION until the vehicle's reset."""
        if not self.crashed:
            self.changed = True
            self._say(Severity.CRITICAL, f"Collision: {text}")
        elif self.armed:
            self.changed = True
        self.motors.kill()

    def reset(self, start: StartState, view: VehicleView) -> None:
        """Back to a fresh vehicle in ``start``, after the vehicle itself was reset (which
        clears its crash and arms it for a start in the air)."""
        self.setpoint = None
        self.setpoint_time_s = -math.inf
        self._failsafe.hold_since_s = NAN
        self._landed_since_s = NAN
        self.mode = FlightMode.HOLD
        self._set_mode(FlightMode.HOLD, view)
        self._set_armed(start is not StartState.GROUND)
        self._was_airborne = start is not StartState.GROUND
        self.landed_state = LandedState.ON_GROUND if start is StartState.GROUND else LandedState.IN_AIR
        if start is StartState.HOVER_OFFBOARD:
            self.setpoint = OffboardSetpoint((NAN, NAN, NAN), (0.0, 0.0, 0.0), False, NAN, 0.0)
            self.setpoint_time_s = view.time_s
            self.mode = FlightMode.OFFBOARD
        self.changed = True

    # ----------------------------------------------------------------- update
    def update(self, view: VehicleView) -> ControlTarget | None:
        """Advance the mode logic to ``view.time_s``; the controller's target (None when
        disarmed: the vehicle's motors are off anyway)."""
        now = view.time_s
        self._update_landed(view)
        if not self.armed:
            return None

        if self.mode is FlightMode.OFFBOARD and not self.setpoint_fresh(now):
            action = int(self.params["COM_OBL_RC_ACT"])
            if action == 4:
                self._set_mode(FlightMode.LAND, view)
                self._say(Severity.WARNING, "Failsafe: offboard setpoints lost, landing")
            else:
                self._set_mode(FlightMode.HOLD, view)
                self._failsafe.hold_since_s = now
                self._say(Severity.WARNING, "Failsafe: offboard setpoints lost, holding")
        if self.mode is FlightMode.HOLD and self._failsafe.hold_since_s == self._failsafe.hold_since_s:
            if now - self._failsafe.hold_since_s >= self.params["KS_OBL_LAND_T"]:
                self._set_mode(FlightMode.LAND, view)
                self._say(Severity.WARNING, "Failsafe: offboard still lost, landing")

        mode = self.mode
        if mode is FlightMode.HOLD:
            if view.landed and self.landed_state is LandedState.ON_GROUND:
                x, y, _ = view.position_ned_m  # armed on the ground: idle until told to climb
                return ControlTarget.hold((x, y, 0.0), self._hold_yaw_rad)
            return ControlTarget.hold(self._hold_position, self._hold_yaw_rad)
        if mode is FlightMode.TAKEOFF:
            x, y, _ = self._hold_position
            if view.position_ned_m[2] <= self._takeoff_z_m + 0.1:
                self._set_mode(FlightMode.HOLD, view)
                self._hold_position = (x, y, self._takeoff_z_m)
                self._say(Severity.INFO, "Takeoff complete")
                return ControlTarget.hold(self._hold_position, self._hold_yaw_rad)
            return ControlTarget.takeoff(x, y, -self._takeoff_z_m, self.params["MPC_TKO_SPEED"], self._hold_yaw_rad)
        if mode is FlightMode.LAND:
            x, y, _ = self._hold_position
            return ControlTarget.land(x, y, self.params["MPC_LAND_SPEED"], self._hold_yaw_rad)
        if mode is FlightMode.RTL:
            return self._rtl_target(view)
        # OFFBOARD
        sp = self.setpoint
        assert sp is not None
        vel = sp.velocity_ned_m_s(view.yaw_rad)
        yaw_rate = sp.yaw_rate_rad_s
        if sp.yaw_rad != sp.yaw_rad and yaw_rate != yaw_rate:
            yaw_rate = 0.0
        return ControlTarget(sp.position_ned_m, vel, sp.yaw_rad, yaw_rate)

    def _rtl_target(self, view: VehicleView) -> ControlTarget:
        x, y, z = view.position_ned_m
        rtl_z = -self.params["RTL_RETURN_ALT"]
        if self._rtl_phase == 0:  # climb
            if z <= rtl_z + 0.2:
                self._rtl_phase = 1
            else:
                return ControlTarget.takeoff(self._hold_position[0], self._hold_position[1], -rtl_z,
                                             self.params["MPC_Z_VEL_MAX_UP"], self._hold_yaw_rad)
        if self._rtl_phase == 1:  # fly home at altitude
            if math.hypot(x, y) < 0.3:
                self._rtl_phase = 2
            else:
                return ControlTarget.hold((0.0, 0.0, min(z, rtl_z)), self._hold_yaw_rad)
        return ControlTarget.land(0.0, 0.0, self.params["MPC_LAND_SPEED"], self._hold_yaw_rad)

    def _update_landed(self, view: VehicleView) -> None:
        now = view.time_s
        previous = self.landed_state
        if view.landed:
            state = LandedState.ON_GROUND
            if self.armed and self._landed_since_s != self._landed_since_s:
                self._landed_since_s = now
        else:
            self._landed_since_s = NAN
            if self.mode is FlightMode.TAKEOFF:
                state = LandedState.TAKEOFF
            elif self.mode is FlightMode.LAND or (self.mode is FlightMode.RTL and self._rtl_phase == 2):
                state = LandedState.LANDING
            else:
                state = LandedState.IN_AIR
        self.landed_state = state
        if state is not previous:
            self.changed = True
        # Auto-disarm: COM_DISARM_LAND seconds after landing from flight; 10 s (PX4's
        # COM_DISARM_PRFLT) when armed on the ground and never taken off.
        if not view.landed and self.armed:
            self._was_airborne = True
        delay = self.params["COM_DISARM_LAND"]
        if not (self.armed and view.landed and delay >= 0 and self._landed_since_s == self._landed_since_s):
            return
        if self.mode is FlightMode.TAKEOFF or (self.mode is FlightMode.OFFBOARD and self.setpoint_fresh(now)):
            self._landed_since_s = now
            return
        limit = delay if self._was_airborne else max(delay, 10.0)
        if now - self._landed_since_s >= limit:
            self._set_armed(False)
            self._was_airborne = False
            self._say(Severity.INFO, "Landing detected: disarmed")
            if self.mode is not FlightMode.HOLD:
                self._set_mode(FlightMode.HOLD, view)
