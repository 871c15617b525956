"""PX4's navigator for AUTO.MISSION: flies the stored mission item by item on top of the
position/velocity controller, and says which item is current and which were reached.

Items flown (anything else is refused at upload, :mod:`sim_bridge.autopilot.mission_store`):

- NAV_WAYPOINT: fly to the point (:class:`~sim_bridge.autopilot.trajectory.PathReference`, at
  ``MPC_XY_CRUISE`` or the DO_CHANGE_SPEED speed, accelerating at ``MPC_ACC_HOR``), heading
  toward it (or param4, degrees, when given); reached within the acceptance radius
  (param2, else ``NAV_ACC_RAD``) horizontally and ``NAV_MC_ALT_RAD`` vertically, then held
  for param1 s. A fly-through waypoint (no hold) is left at a speed reduced by the turn to the
  next one.
- NAV_LOITER_TIME: as a waypoint held for param1 s; NAV_LOITER_UNLIM: held for good.
- NAV_TAKEOFF: climb straight up to the item's altitude at ``MPC_TKO_SPEED``.
- NAV_LAND: fly to the point at the current altitude (x = y = 0: land here), then descend at
  ``MPC_LAND_SPEED``; reached on touchdown.
- NAV_DELAY: hold where the vehicle is for param1 s.
- DO_CHANGE_SPEED: the horizontal speed of the following legs (param2 m/s; −2 back to
  ``MPC_XY_CRUISE``; −1 unchanged).
- NAV_RETURN_TO_LAUNCH: the mission ends and the vehicle switches to AUTO.RTL.

Started on the ground, a mission whose current item is not a takeoff first climbs to the
altitude of that item (at least ``MIS_TAKEOFF_ALT``), as PX4 does. After the last item the
vehicle holds at the last position, still in AUTO.MISSION, the mission COMPLETE. Every item
done is reported in order (:attr:`MissionNavigator.events`: MISSION_ITEM_REACHED on the wire).
NED metres, m/s, rad, simulated seconds.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from sim_bridge.autopilot.mission_store import (
    MissionCommand,
    MissionItem,
    MissionState,
    MissionStore,
    MissionType,
    NorthEastFromGeodetic,
)
from sim_bridge.autopilot.params import ParamStore
from sim_bridge.autopilot.trajectory import PathReference, Vec3, bearing_rad
from sim_bridge.controller import ControlTarget

NAN = float("nan")


class MissionEvent(enum.Enum):
    """What the navigator reports to the link."""

    CURRENT = "current"
    """The current item changed (MISSION_CURRENT)."""
    REACHED = "reached"
    """An item was done (MISSION_ITEM_REACHED)."""


class LegKind(enum.Enum):
    """What the vehicle is doing for the current item."""

    TAKEOFF = "takeoff"
    """Climbing straight up (a takeoff item, or the climb before a mission started landed)."""
    FLY = "fly"
    """Following a line to the item's position."""
    HOLD = "hold"
    """Holding a position until a time (hold time, loiter, delay; forever: NaN)."""
    DESCEND = "descend"
    """Landing."""
    DONE = "done"
    """The mission is over: holding the last position."""


@dataclass
class _Leg:
    kind: LegKind
    target_ned_m: Vec3
    yaw_rad: float = NAN
    path: PathReference | None = None
    until_s: float = NAN
    """HOLD: the time it ends (NaN: never); FLY: the hold time that follows, s."""
    then_hold_s: float = 0.0
    """FLY: how long to hold at the position once reached, s."""
    then_descend: bool = False
    """FLY: a landing item — descend once over the point."""
    reports: bool = True
    """Reaching it completes the current item (the climb before a mission does not)."""


class MissionNavigator:
    """Flies the mission of ``store`` (type MISSION). The commander calls :meth:`update` at
    every control update in AUTO.MISSION and reads :attr:`events`, :attr:`current_seq`,
    :attr:`rtl_requested`."""

    def __init__(self, params: ParamStore, store: MissionStore, to_ne: NorthEastFromGeodetic,
                 home_alt_amsl_m: float) -> None:
        self.params = params
        self.store = store
        self.to_ne = to_ne
        """(lat, lon) degrees → (north, east) m from home."""
        self._home_alt_m = home_alt_amsl_m
        self.events: list[tuple[MissionEvent, int]] = []
        """Reports not yet sent, in order (the link drains it)."""
        self.current_seq = 0
        """Index of the current item."""
        self.reached_seq = -1
        """Index of the last item done (−1: none yet)."""
        self.finished = False
        """Every item is done."""
        self.started = False
        """The mission has been flown (in AUTO.MISSION) since it was loaded or restarted."""
        self.rtl_requested = False
        """A NAV_RETURN_TO_LAUNCH item was reached: the commander switches to AUTO.RTL."""
        self._version = store.version[MissionType.MISSION]
        self._leg: _Leg | None = None
        self._last_target_ned_m: Vec3 | None = None  # where the last leg flew to
        self._speed_m_s = NAN  # DO_CHANGE_SPEED; NaN: MPC_XY_CRUISE
        self._last_time_s = NAN

    # --------------------------------------------------------------- the mission
    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self.store.items(MissionType.MISSION)

    @property
    def leg_kind(self) -> LegKind | None:
        """What the vehicle does for the current item (None: not started yet)."""
        return self._leg.kind if self._leg is not None else None

    def changed(self) -> bool:
        """The stored mission was replaced since this navigator last looked: it starts over
        (at the item uploaded as current). True if so."""
        version = self.store.version[MissionType.MISSION]
        if version == self._version:
            return False
        self._version = version
        self.restart(self.store.start_index())
        return True

    def restart(self, seq: int = 0) -> None:
        """Back to the start: item ``seq`` current, nothing reached, not started."""
        self.reached_seq = -1
        self.started = False
        self._speed_m_s = NAN
        self._go_to(seq)

    def set_current(self, seq: int) -> bool:
        """Make item ``seq`` current (it is flown next, from where the vehicle is). False if
        there is no such item."""
        if not 0 <= seq < len(self.items):
            return False
        self._go_to(seq)
        return True

    def _go_to(self, seq: int) -> None:
        self.finished = False
        self.rtl_requested = False
        self._leg = None
        self._last_target_ned_m = None
        self.current_seq = seq
        if self.items:  # nothing to report without a mission
            self.events.append((MissionEvent.CURRENT, seq))

    def set_speed(self, speed_m_s: float) -> None:
        """DO_CHANGE_SPEED: the horizontal speed of the legs from now on, m/s (NaN: back to
        MPC_XY_CRUISE)."""
        self._speed_m_s = speed_m_s

    @property
    def cruise_m_s(self) -> float:
        """The horizontal speed legs are flown at now, m/s."""
        return self._cruise_m_s()

    def resume(self) -> None:
        """AUTO.MISSION entered: the current item is flown from where the vehicle is now."""
        self._leg = None
        self._last_time_s = NAN

    def state(self, in_mission_mode: bool) -> MissionState:
        """MISSION_CURRENT.mission_state."""
        if not self.items:
            return MissionState.NO_MISSION
        if self.finished:
            return MissionState.COMPLETE
        if not self.started:
            return MissionState.NOT_STARTED
        return MissionState.ACTIVE if in_mission_mode else MissionState.PAUSED

    # ------------------------------------------------------------------- flying
    def update(self, now_s: float, position_ned_m: Vec3, velocity_ned_m_s: Vec3, yaw_rad: float,
               landed: bool) -> ControlTarget | None:
        """The target for this control update (None: no mission to fly)."""
        items = self.items
        if not items:
            return None
        dt = 0.0 if self._last_time_s != self._last_time_s else max(0.0, now_s - self._last_time_s)
        self._last_time_s = now_s
        self.started = True
        for _ in range(len(items) + 1):  # DO items are done at once; a bound, not a loop
            if self._leg is None:
                if self.finished:  # hold the last item's position (on the ground if landed)
                    n, e, d = self._last_target_ned_m or position_ned_m
                    self._leg = _Leg(LegKind.DONE, (n, e, 0.0) if landed else (n, e, d))
                else:
                    self._leg = self._activate(items[self.current_seq], position_ned_m,
                                               velocity_ned_m_s, yaw_rad, landed, now_s)
            if self._leg is not None:
                break
        leg = self._leg
        if leg is None:
            return ControlTarget.hold(position_ned_m)
        return self._fly(leg, now_s, dt, position_ned_m, landed)

    def _complete(self, now_s: float) -> None:
        """The current item is done: report it and make the next one current."""
        seq = self.current_seq
        self.reached_seq = seq
        self.events.append((MissionEvent.REACHED, seq))
        if self._leg is not None and self._leg.kind is not LegKind.DONE:
            self._last_target_ned_m = self._leg.target_ned_m
        self._leg = None
        if seq + 1 < len(self.items):
            self.current_seq = seq + 1
            self.events.append((MissionEvent.CURRENT, seq + 1))
        else:
            self.finished = True
            self.events.append((MissionEvent.CURRENT, seq))  # the state is COMPLETE now

    def _cruise_m_s(self) -> float:
        v = self._speed_m_s if self._speed_m_s == self._speed_m_s else self.params["MPC_XY_CRUISE"]
        return min(v, self.params["MPC_XY_VEL_MAX"])

    def position_of(self, item: MissionItem, here_ned_m: Vec3) -> Vec3:
        """An item's position, m NED (a takeoff or land item without one: ``here_ned_m``)."""
        if item.has_position:
            n, e = self.to_ne(item.lat_deg, item.lon_deg)
        else:
            n, e = here_ned_m[0], here_ned_m[1]
        return (n, e, -item.altitude_above_home_m(self._home_alt_m))

    def _activate(self, item: MissionItem, pos: Vec3, vel: Vec3, yaw: float, landed: bool,
                  now_s: float) -> _Leg | None:
        """The leg that flies ``item`` from ``pos`` (None: the item was done at once)."""
        cmd = item.command
        if cmd == MissionCommand.DO_CHANGE_SPEED:
            if item.param1 in (0.0, 1.0):  # air or ground speed: the horizontal cruise speed
                if item.param2 == -2.0:
                    self._speed_m_s = NAN
                elif item.param2 > 0.0:
                    self._speed_m_s = float(item.param2)
            self._complete(now_s)
            return None
        if cmd == MissionCommand.NAV_RETURN_TO_LAUNCH:
            self._complete(now_s)
            self.finished = True
            self.rtl_requested = True
            return _Leg(LegKind.DONE, pos)
        if cmd == MissionCommand.NAV_DELAY:
            return _Leg(LegKind.HOLD, pos, until_s=now_s + float(item.param1))
        if cmd == MissionCommand.NAV_TAKEOFF:
            target = self.position_of(item, pos)
            return _Leg(LegKind.TAKEOFF, (pos[0], pos[1], target[2]), _yaw_of(item))
        target = self.position_of(item, pos)
        if cmd == MissionCommand.NAV_LAND:
            over = (target[0], target[1], pos[2])
            if math.hypot(over[0] - pos[0], over[1] - pos[1]) <= self._acceptance_m(item):
                return _Leg(LegKind.DESCEND, (pos[0], pos[1], 0.0), _yaw_of(item))
            return self._fly_leg(item, pos, vel, over, then_descend=True)
        if landed:  # PX4: a mission started on the ground takes off first
            alt = max(-target[2], self.params["MIS_TAKEOFF_ALT"])
            return _Leg(LegKind.TAKEOFF, (pos[0], pos[1], -alt), yaw, reports=False)
        hold = NAN if cmd == MissionCommand.NAV_LOITER_UNLIM else (
            float(item.param1) if item.param1 == item.param1 else 0.0)
        return self._fly_leg(item, pos, vel, target, then_hold_s=hold)

    def _fly_leg(self, item: MissionItem, pos: Vec3, vel: Vec3, target: Vec3, *,
                 then_hold_s: float = 0.0, then_descend: bool = False) -> _Leg:
        p = self.params
        yaw = _yaw_of(item)
        if yaw != yaw:
            yaw = bearing_rad(pos, target)
        path = PathReference(pos, target, self._cruise_m_s(), p["MPC_ACC_HOR"],
                             start_velocity=vel, climb_max_m_s=p["MPC_Z_VEL_MAX_UP"],
                             descent_max_m_s=p["MPC_Z_VEL_MAX_DN"])
        if then_hold_s == 0.0 and not then_descend:
            path.end_speed_m_s = self._fly_through_speed(path)
        return _Leg(LegKind.FLY, target, yaw, path, then_hold_s=then_hold_s,
                    then_descend=then_descend)

    def _fly_through_speed(self, path: PathReference) -> float:
        """Speed to pass a fly-through waypoint at: the cruise speed times the cosine of the
        turn onto the next leg (0 for a turn of 90° or more, or no next waypoint)."""
        nxt = None
        for it in self.items[self.current_seq + 1:]:
            if it.command in (MissionCommand.NAV_WAYPOINT, MissionCommand.NAV_LOITER_TIME,
                              MissionCommand.NAV_LOITER_UNLIM):
                nxt = self.position_of(it, path.end)
                break
            if it.command != MissionCommand.DO_CHANGE_SPEED:
                return 0.0
        if nxt is None:
            return 0.0
        d = [b - a for a, b in zip(path.end, nxt)]
        n = math.sqrt(sum(v * v for v in d))
        if n < 1e-6:
            return 0.0
        cos_turn = sum(u * v / n for u, v in zip(path.direction, d))
        return max(0.0, cos_turn) * path.max_speed_m_s(path.direction)

    def _acceptance_m(self, item: MissionItem) -> float:
        r = item.param2 if item.command == MissionCommand.NAV_WAYPOINT else NAN
        return float(r) if r == r and r > 0.0 else self.params["NAV_ACC_RAD"]

    def _fly(self, leg: _Leg, now_s: float, dt: float, pos: Vec3, landed: bool) -> ControlTarget:
        p = self.params
        kind = leg.kind
        tx, ty, tz = leg.target_ned_m
        if kind is LegKind.DONE:
            return ControlTarget.hold(leg.target_ned_m, leg.yaw_rad)
        if kind is LegKind.TAKEOFF:
            if pos[2] <= tz + p["NAV_MC_ALT_RAD"]:
                if leg.reports:
                    self._complete(now_s)
                else:
                    self._leg = None
                return ControlTarget.hold((tx, ty, tz), leg.yaw_rad)
            return ControlTarget.takeoff(tx, ty, -tz, p["MPC_TKO_SPEED"], leg.yaw_rad)
        if kind is LegKind.DESCEND:
            if landed:
                self._complete(now_s)
                return ControlTarget.land(tx, ty, p["MPC_LAND_SPEED"], leg.yaw_rad)
            return ControlTarget.land(tx, ty, p["MPC_LAND_SPEED"], leg.yaw_rad)
        if kind is LegKind.HOLD:
            if leg.until_s == leg.until_s and now_s >= leg.until_s:
                self._complete(now_s)
            return ControlTarget.hold(leg.target_ned_m, leg.yaw_rad)
        # FLY
        assert leg.path is not None
        target = leg.path.advance(dt, leg.yaw_rad)
        item = self.items[self.current_seq]
        horizontal = math.hypot(pos[0] - tx, pos[1] - ty)
        if horizontal <= self._acceptance_m(item) and abs(pos[2] - tz) <= p["NAV_MC_ALT_RAD"]:
            if leg.then_descend:
                self._leg = _Leg(LegKind.DESCEND, (tx, ty, 0.0), leg.yaw_rad)
            elif leg.then_hold_s == 0.0:
                self._complete(now_s)
            else:
                self._leg = _Leg(LegKind.HOLD, leg.target_ned_m, leg.yaw_rad,
                                 until_s=now_s + leg.then_hold_s)  # NaN: for good
        return target


def _yaw_of(item: MissionItem) -> float:
    """An item's heading param (param4, degrees) in rad, NaN when not given."""
    y = item.param4
    return math.radians(y) if y == y else NAN
