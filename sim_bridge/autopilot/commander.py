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

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

from mavlink_contract.mav_enums import CommandResult, Severity
from mavlink_contract.params import KS_OBL_LAND_T
from mavlink_contract.sim_reset import StartState
from sim_bridge.autopilot.geofence import FenceAction, Geofence, zones_from_items
from sim_bridge.autopilot.mission_store import MissionType
from sim_bridge.autopilot.modes import FlightMode, LandedState, PX4AutoSubMode, PX4MainMode
from sim_bridge.autopilot.navigator import LegKind, MissionNavigator
from sim_bridge.autopilot.orbit import (
    DEFAULT_RADIUS_M,
    DEFAULT_SPEED_M_S,
    RADIUS_MAX_M,
    RADIUS_MIN_M,
    Orbit,
    OrbitYaw,
    feasible_speed,
)
from sim_bridge.autopilot.params import ParamStore
from sim_bridge.autopilot.setpoints import OffboardSetpoint, SetpointLimits
from sim_bridge.autopilot.trajectory import PathReference, bearing_rad
from sim_bridge.controller import ControlTarget

NAN = float("nan")
FORCE_MAGIC = 21196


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
    navigator: MissionNavigator | None = None
    """AUTO.MISSION's navigator (it holds the stored mission); None: no missions."""
    geofence: Geofence = field(default_factory=Geofence)
    """The uploaded fence zones in force (reloaded when the FENCE list changes)."""
    _fence_version: int = -1
    _fence_breached: bool = False
    _goto: PathReference | None = None  # DO_REPOSITION's path, flown in Hold
    _orbit: Orbit | None = None
    _last_update_s: float = NAN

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
        self._goto = None
        if mode is not FlightMode.ORBIT:
            self._orbit = None
        if mode is FlightMode.MISSION and self.navigator is not None:
            self.navigator.resume()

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
        if self.mode is FlightMode.MISSION and (self.navigator is None or not self.navigator.items):
            return "mission mode without a mission"
        if self.mode is FlightMode.ORBIT:
            return "mode ORBIT is not armable"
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
        # PX4's navigator (takeoff.cpp): a suggestion below home + MIS_TAKEOFF_ALT is raised
        # to that minimum and complained about (never refused); one below the current
        # altitude keeps the current altitude; no altitude (NaN) takes MIS_TAKEOFF_ALT
        alt = altitude_above_home_m
        min_alt = float(self.params["MIS_TAKEOFF_ALT"])
        text = None
        if not math.isfinite(alt):
            if alt == alt:  # ±inf: not a suggestion anyone meant
                return CommandOutcome(CommandResult.DENIED, "Takeoff denied: altitude not finite")
            alt = min_alt
        if alt > 500.0:
            return CommandOutcome(CommandResult.DENIED, f"Takeoff denied: altitude {alt:.1f} m")
        if alt < min_alt:
            if alt < min_alt - 0.1:  # PX4: no complaint within 10 cm
                text = f"Using minimum takeoff altitude: {min_alt:.2f} m"
            alt = min_alt
        current = -float(view.position_ned_m[2])
        if alt < current:
            alt = current
            text = "Already higher than takeoff altitude"
        self._takeoff_z_m = -alt
        self._set_mode(FlightMode.TAKEOFF, view)
        self._hold_position = view.position_ned_m
        self._hold_yaw_rad = view.yaw_rad
        return CommandOutcome(CommandResult.ACCEPTED, text or f"Takeoff to {alt:.1f} m")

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
                         PX4MainMode.STABILIZED, PX4MainMode.ACRO, PX4MainMode.RATTITUDE):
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
        if sub_mode is PX4AutoSubMode.MISSION:
            return self.enter_mission(view)
        # PX4's other AUTO sub modes (RTGS, follow target, precision land) are not flown here
        return CommandOutcome(CommandResult.DENIED, f"Mode change denied: unknown AUTO sub mode {sub_i}")

    # ------------------------------------------------ missions, goto and orbit
    def _mission_missing(self) -> str | None:
        """Why there is no mission to fly (None: there is one)."""
        nav = self.navigator
        if nav is None:
            return "no mission support"
        nav.changed()
        return None if nav.items else "no mission uploaded"

    def enter_mission(self, view: VehicleView) -> CommandOutcome:
        """AUTO.MISSION (DO_SET_MODE; MAVSDK's start_mission): fly the mission from its current
        item — at once when armed, else once armed. A finished mission starts over."""
        if self.crashed:
            return CommandOutcome(CommandResult.DENIED, "Mission denied: vehicle crashed")
        why = self._mission_missing()
        if why is not None:
            return CommandOutcome(CommandResult.DENIED, f"Mission denied: {why}")
        nav = self.navigator
        if nav.finished:
            nav.restart(nav.store.start_index())
        self._set_mode(FlightMode.MISSION, view)
        return CommandOutcome(CommandResult.ACCEPTED)

    def start_mission(self, first: float, view: VehicleView) -> CommandOutcome:
        """MAV_CMD_MISSION_START: arm if needed and fly the mission, from item ``first`` when
        given (NaN or −1: the current item), as PX4 does."""
        why = self._mission_missing()
        if why is not None:
            return CommandOutcome(CommandResult.DENIED, f"Mission start denied: {why}")
        nav = self.navigator
        if first == first and first != -1:
            if not (math.isfinite(first) and first == int(first) and nav.set_current(int(first))):
                return CommandOutcome(CommandResult.DENIED,
                                      f"Mission start denied: no item {first:g}")
        elif nav.finished:
            nav.restart(nav.store.start_index())
        if not self.armed:
            armed = self.arm(True, False, view)
            if armed.result is not CommandResult.ACCEPTED:
                return armed
        return self.enter_mission(view)

    def set_mission_current(self, seq: float) -> CommandOutcome:
        """MAV_CMD_DO_SET_MISSION_CURRENT (and MISSION_SET_CURRENT): item ``seq`` is flown
        next (−1: the current one again); in AUTO.MISSION at once."""
        why = self._mission_missing()
        if why is not None:
            return CommandOutcome(CommandResult.DENIED, f"Set current denied: {why}")
        nav = self.navigator
        if seq == -1:
            seq = nav.current_seq
        if not (math.isfinite(seq) and seq == int(seq) and nav.set_current(int(seq))):
            return CommandOutcome(CommandResult.DENIED,
                                  f"Set current denied: no item {seq:g} (of {len(nav.items)})")
        return CommandOutcome(CommandResult.ACCEPTED)

    def change_speed(self, speed_type: float, speed_m_s: float) -> CommandOutcome:
        """MAV_CMD_DO_CHANGE_SPEED: the horizontal speed of missions and goto, m/s (−1: no
        change, −2: back to MPC_XY_CRUISE)."""
        if not (math.isfinite(speed_type) and speed_type in (0.0, 1.0, 2.0, 3.0)):
            return CommandOutcome(CommandResult.DENIED, "Change speed denied: bad speed type")
        if speed_m_s == -1.0 or speed_type >= 2.0:  # climb/descent speeds: not changed
            return CommandOutcome(CommandResult.ACCEPTED)
        if speed_m_s == -2.0:
            speed_m_s = NAN
        elif not (math.isfinite(speed_m_s) and speed_m_s > 0.0):
            return CommandOutcome(CommandResult.DENIED, "Change speed denied: bad speed")
        if self.navigator is not None:
            self.navigator.set_speed(speed_m_s)
        return CommandOutcome(CommandResult.ACCEPTED)

    def reposition(self, target_ned_m: tuple[float, float, float], speed_m_s: float,
                   yaw_rad: float, change_mode: bool, view: VehicleView) -> CommandOutcome:
        """MAV_CMD_DO_REPOSITION (MAVSDK's goto_location): fly to ``target_ned_m`` (m NED) at
        ``speed_m_s`` (NaN or ≤ 0: MPC_XY_CRUISE) and hold there, in AUTO.LOITER; heading
        ``yaw_rad`` (NaN: toward the target). ``change_mode``: param2's CHANGE_MODE flag — without
        it the vehicle must already be in Hold."""
        if self.crashed or not self.armed or view.landed:
            return CommandOutcome(CommandResult.DENIED, "Reposition denied: not in the air")
        if not change_mode and self.mode is not FlightMode.HOLD:
            return CommandOutcome(CommandResult.DENIED,
                                  "Reposition denied: not in Hold (param2 bit 0 unset)")
        if -target_ned_m[2] < 0.3:
            return CommandOutcome(CommandResult.DENIED, "Reposition denied: altitude below ground")
        p = self.params
        speed = speed_m_s if speed_m_s == speed_m_s and speed_m_s > 0.0 else (
            self.navigator.cruise_m_s if self.navigator is not None else p["MPC_XY_CRUISE"])
        speed = min(speed, p["MPC_XY_VEL_MAX"])
        self._set_mode(FlightMode.HOLD, view)
        if yaw_rad != yaw_rad:
            yaw_rad = bearing_rad(view.position_ned_m, target_ned_m)
        self._goto = PathReference(view.position_ned_m, tuple(target_ned_m), speed,
                                   p["MPC_ACC_HOR"], start_velocity=view.velocity_ned_m_s,
                                   climb_max_m_s=p["MPC_Z_VEL_MAX_UP"],
                                   descent_max_m_s=p["MPC_Z_VEL_MAX_DN"])
        self._hold_position = tuple(target_ned_m)
        if yaw_rad == yaw_rad:
            self._hold_yaw_rad = yaw_rad
        return CommandOutcome(CommandResult.ACCEPTED)

    def orbit(self, radius_m: float, speed_m_s: float, yaw_behaviour: float,
              center_ne_m: tuple[float, float] | None, down_m: float,
              view: VehicleView) -> CommandOutcome:
        """MAV_CMD_DO_ORBIT (MAVSDK's do_orbit): circle ``center_ne_m`` (None: the current
        centre, or a new one ``radius`` north of the vehicle, as PX4) at ``down_m`` (NaN: the
        current altitude) with PX4's defaults and limits (:mod:`sim_bridge.autopilot.orbit`).
        Radius positive: clockwise; NaN values keep the orbit being flown."""
        if self.crashed or not self.armed or view.landed:
            return CommandOutcome(CommandResult.DENIED, "Orbit denied: not in the air")
        now = self._orbit if self.mode is FlightMode.ORBIT else None
        if not (radius_m != radius_m or math.isfinite(radius_m)) or \
                not (speed_m_s != speed_m_s or math.isfinite(speed_m_s)):
            return CommandOutcome(CommandResult.DENIED, "Orbit denied: radius or speed not finite")
        if yaw_behaviour == yaw_behaviour:
            try:
                yaw = OrbitYaw(int(yaw_behaviour)) if math.isfinite(yaw_behaviour) else None
            except ValueError:
                yaw = None
            if yaw is None:
                return CommandOutcome(CommandResult.DENIED,
                                      f"Orbit denied: yaw behaviour {yaw_behaviour:g}")
        else:
            yaw = OrbitYaw.UNCHANGED
        if yaw is OrbitYaw.UNCHANGED:
            yaw = now.yaw if now is not None else OrbitYaw.FRONT_TO_CENTER
        clockwise = now.speed_m_s >= 0 if now is not None else True
        text = None
        if radius_m == radius_m:
            clockwise = radius_m > 0
            r = abs(radius_m)
            if not RADIUS_MIN_M <= r <= RADIUS_MAX_M:
                r = min(max(r, RADIUS_MIN_M), RADIUS_MAX_M)
                text = f"Orbit radius clamped to {r:g} m"
        else:
            r = now.radius_m if now is not None else DEFAULT_RADIUS_M
        v = speed_m_s if speed_m_s == speed_m_s else (
            abs(now.speed_m_s) if now is not None else DEFAULT_SPEED_M_S)
        v = v if clockwise else -v
        feasible = feasible_speed(r, v, self.params["MPC_XY_VEL_MAX"])
        if feasible != v:
            text = f"Orbit speed limited to {abs(feasible):.1f} m/s"
        n, e, d = view.position_ned_m
        if center_ne_m is None:
            center_ne_m = now.center_ne_m if now is not None else (n - r, e)
        if down_m != down_m:
            down_m = now.down_m if now is not None else d
        if -down_m < 0.3:
            return CommandOutcome(CommandResult.DENIED, "Orbit denied: altitude below ground")
        self._set_mode(FlightMode.ORBIT, view)
        self._orbit = Orbit(center_ne_m, r, feasible, down_m, yaw, view.yaw_rad,
                            self.navigator.cruise_m_s if self.navigator is not None
                            else self.params["MPC_XY_CRUISE"], self.params["MPC_ACC_HOR"])
        return CommandOutcome(CommandResult.ACCEPTED, text)

    def _check_geofence(self, view: VehicleView) -> None:
        """The fence zones (reloaded when the FENCE list changed) and GF_MAX_HOR/VER_DIST:
        on leaving them, GF_ACTION once (again only after coming back inside)."""
        nav = self.navigator
        if nav is not None and nav.store.version[MissionType.FENCE] != self._fence_version:
            self._fence_version = nav.store.version[MissionType.FENCE]
            self.geofence = Geofence(tuple(zones_from_items(
                nav.store.items(MissionType.FENCE), nav.to_ne)))
        p = self.params
        reason = self.geofence.breach(view.position_ned_m, p["GF_MAX_HOR_DIST"],
                                      p["GF_MAX_VER_DIST"])
        if reason is None:
            self._fence_breached = False
            return
        if self._fence_breached:
            return
        self._fence_breached = True
        action = FenceAction(int(p["GF_ACTION"]))
        text = f"Geofence breached: {reason}"
        if action is FenceAction.WARNING:
            self._say(Severity.WARNING, text)
        elif action is FenceAction.HOLD:
            self._say(Severity.WARNING, text + ", holding")
            self._set_mode(FlightMode.HOLD, view)
        elif action is FenceAction.RETURN:
            self._say(Severity.WARNING, text + ", returning")
            self._set_mode(FlightMode.RTL, view)
        elif action is FenceAction.LAND:
            self._say(Severity.WARNING, text + ", landing")
            self._set_mode(FlightMode.LAND, view)
        elif action is FenceAction.TERMINATE:
            self._say(Severity.CRITICAL, text + ", terminating")
            self.changed = True
            self.motors.kill()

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
        self._fence_breached = False
        self._last_update_s = NAN
        if self.navigator is not None:
            self.navigator.restart(self.navigator.store.start_index())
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
        dt = now - self._last_update_s if self._last_update_s == self._last_update_s else 0.0
        self._last_update_s = now
        nav = self.navigator
        if nav is not None:
            nav.changed()
        self._update_landed(view)
        if not self.armed:
            return None
        if not view.landed:
            self._check_geofence(view)
            if not self.armed:  # GF_ACTION terminate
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
            if now - self._failsafe.hold_since_s >= self.params[KS_OBL_LAND_T]:
                self._set_mode(FlightMode.LAND, view)
                self._say(Severity.WARNING, "Failsafe: offboard still lost, landing")

        mode = self.mode
        if mode is FlightMode.MISSION:
            return self._mission_target(view)
        if mode is FlightMode.ORBIT:
            if self._orbit is None:
                return ControlTarget.hold(self._hold_position, self._hold_yaw_rad)
            return self._orbit.target(view.position_ned_m, view.velocity_ned_m_s, dt)
        if mode is FlightMode.HOLD and self._goto is not None:
            path = self._goto
            target = path.advance(dt, self._hold_yaw_rad)
            if path.done:
                self._goto = None
            return target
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

    def _mission_target(self, view: VehicleView) -> ControlTarget:
        nav = self.navigator
        target = None if nav is None else nav.update(
            view.time_s, view.position_ned_m, view.velocity_ned_m_s, view.yaw_rad, view.landed)
        if target is None:  # the mission was cleared under the vehicle
            self._set_mode(FlightMode.HOLD, view)
            self._say(Severity.WARNING, "Mission cleared: holding")
            return ControlTarget.hold(self._hold_position, self._hold_yaw_rad)
        if nav.rtl_requested:
            nav.rtl_requested = False
            self._set_mode(FlightMode.RTL, view)
            return self._rtl_target(view)
        return target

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
            leg = self.navigator.leg_kind if (
                self.mode is FlightMode.MISSION and self.navigator is not None) else None
            if self.mode is FlightMode.TAKEOFF or leg is LegKind.TAKEOFF:
                state = LandedState.TAKEOFF
            elif self.mode is FlightMode.LAND or (self.mode is FlightMode.RTL and self._rtl_phase == 2) \
                    or leg is LegKind.DESCEND:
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
