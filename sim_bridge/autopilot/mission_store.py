"""The vehicle's three stored lists of the MAVLink mission microservice — the mission, the
geofence and the rally points — and the checks an uploaded item must pass to be stored.

An item is kept as it came on the wire (:class:`MissionItem`, the fields of MISSION_ITEM_INT),
so that a download returns exactly what was uploaded; :mod:`sim_bridge.autopilot.navigator`
and :mod:`sim_bridge.autopilot.geofence` convert positions into NED metres when they use them.
The enums below are MAVLink's numbers, read from the dialect through :mod:`mavlink_contract`
(the simulation core imports no pymavlink). The MAVLink state machine that moves these items over the link is
:mod:`sim_bridge.mavlink_io.mission_protocol`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable, Iterable

from mavlink_contract.dialect import enum_entries, enum_value
from mavlink_contract.mav_enums import dialect_enum

NorthEastFromGeodetic = Callable[[float, float], "tuple[float, float]"]
"""(latitude, longitude) in degrees → (north, east) in m from home (the vehicle's own local
tangent plane, :meth:`sim_bridge.fdm.FlightDynamics.ned_from_geodetic`)."""

MAX_HOME_DISTANCE_M = 10_000.0
"""A position farther than this north or east of home is refused (the flat local tangent plane
the simulation flies in is metre-accurate within kilometres, not beyond)."""
MAX_RELATIVE_ALT_M = 10_000.0
"""An altitude more than this above (or below) home is refused, m."""
MIN_TAKEOFF_ALT_M = 0.3
"""A NAV_TAKEOFF item must climb at least this far above home, m (as the takeoff command)."""


MissionType = dialect_enum("MissionType", "MAV_MISSION_TYPE",
                           "MAV_MISSION_TYPE: which of the stored lists a transfer is about "
                           "(ALL only for MISSION_CLEAR_ALL: every list).")

STORED_TYPES = (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY)
"""The list types a transfer may upload or download."""

MissionResult = enum.IntEnum(
    "MissionResult", {name.removeprefix("MAV_MISSION_"): value
                      for name, value in enum_entries("MAV_MISSION_RESULT").items()},
    module=__name__)
MissionResult.__doc__ = "MAV_MISSION_RESULT, the ``type`` of a MISSION_ACK (MAV_MISSION_ prefix off)."

MissionState = dialect_enum("MissionState", "MISSION_STATE",
                            "MISSION_STATE, MISSION_CURRENT.mission_state.")


def _subset(cls_name: str, mav_enum: str, names: tuple[str, ...], doc: str) -> type[enum.IntEnum]:
    """An IntEnum of some entries of a dialect enum (values read from the dialect)."""
    cls = enum.IntEnum(cls_name, [(n, enum_value(mav_enum, f"{mav_enum}_{n}")) for n in names],
                       module=__name__)
    cls.__doc__ = doc
    return cls


MissionFrame = _subset(
    "MissionFrame", "MAV_FRAME",
    ("GLOBAL", "MISSION", "GLOBAL_RELATIVE_ALT", "GLOBAL_INT", "GLOBAL_RELATIVE_ALT_INT"),
    "The MAV_FRAME values a stored item may have: GLOBAL(_INT) latitude, longitude, altitude "
    "above mean sea level (m); GLOBAL_RELATIVE_ALT(_INT) altitude above home (m); MISSION no "
    "position (a command that is not about a place).")

MissionCommand = _subset(
    "MissionCommand", "MAV_CMD",
    ("NAV_WAYPOINT", "NAV_LOITER_UNLIM", "NAV_LOITER_TIME", "NAV_RETURN_TO_LAUNCH", "NAV_LAND",
     "NAV_TAKEOFF", "NAV_DELAY", "DO_CHANGE_SPEED", "NAV_FENCE_RETURN_POINT",
     "NAV_FENCE_POLYGON_VERTEX_INCLUSION", "NAV_FENCE_POLYGON_VERTEX_EXCLUSION",
     "NAV_FENCE_CIRCLE_INCLUSION", "NAV_FENCE_CIRCLE_EXCLUSION", "NAV_RALLY_POINT"),
    "The MAV_CMD values the vehicle stores (anything else is refused UNSUPPORTED).")


GLOBAL_FRAMES = frozenset({MissionFrame.GLOBAL, MissionFrame.GLOBAL_RELATIVE_ALT,
                           MissionFrame.GLOBAL_INT, MissionFrame.GLOBAL_RELATIVE_ALT_INT})
RELATIVE_ALT_FRAMES = frozenset({MissionFrame.GLOBAL_RELATIVE_ALT,
                                 MissionFrame.GLOBAL_RELATIVE_ALT_INT})


POSITIONAL_COMMANDS = frozenset({MissionCommand.NAV_WAYPOINT, MissionCommand.NAV_LOITER_UNLIM,
                                 MissionCommand.NAV_LOITER_TIME, MissionCommand.NAV_LAND,
                                 MissionCommand.NAV_TAKEOFF})
"""Mission items flown to a place (their frame must be a global one)."""
MISSION_COMMANDS = POSITIONAL_COMMANDS | {MissionCommand.NAV_RETURN_TO_LAUNCH,
                                          MissionCommand.NAV_DELAY,
                                          MissionCommand.DO_CHANGE_SPEED}
"""What a mission (type MISSION) may hold."""
POLYGON_COMMANDS = frozenset({MissionCommand.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                              MissionCommand.NAV_FENCE_POLYGON_VERTEX_EXCLUSION})
CIRCLE_COMMANDS = frozenset({MissionCommand.NAV_FENCE_CIRCLE_INCLUSION,
                             MissionCommand.NAV_FENCE_CIRCLE_EXCLUSION})
FENCE_COMMANDS = POLYGON_COMMANDS | CIRCLE_COMMANDS | {MissionCommand.NAV_FENCE_RETURN_POINT}
"""What a geofence (type FENCE) may hold."""
RALLY_COMMANDS = frozenset({MissionCommand.NAV_RALLY_POINT})
"""What the rally list (type RALLY) may hold."""
_ALLOWED = {MissionType.MISSION: MISSION_COMMANDS, MissionType.FENCE: FENCE_COMMANDS,
            MissionType.RALLY: RALLY_COMMANDS}
# "here": a takeoff or landing item without a position (x = y = 0) flies at the vehicle's own
HERE_COMMANDS = frozenset({MissionCommand.NAV_TAKEOFF, MissionCommand.NAV_LAND})


@dataclass(frozen=True)
class MissionItem:
    """One stored item, as MISSION_ITEM_INT carries it. Positions: ``x``, ``y`` latitude and
    longitude in degrees × 10⁷ (global frames), ``z`` altitude in m (above mean sea level for
    GLOBAL, above home for GLOBAL_RELATIVE_ALT); params as MAV_CMD defines them."""

    seq: int
    """Index in its list, 0…count−1."""
    frame: int
    """MAV_FRAME (see :class:`MissionFrame`)."""
    command: int
    """MAV_CMD (see :class:`MissionCommand`)."""
    current: int
    """1 for the item the mission starts at (at most one), else 0."""
    autocontinue: int
    """1: go on to the next item when this one is done (stored; the vehicle always does)."""
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    """Latitude, degrees × 10⁷ (global frames); 0 with ``y`` 0 in a takeoff or land item:
    where the vehicle is."""
    y: int
    """Longitude, degrees × 10⁷."""
    z: float
    """Altitude, m (frame-relative: AMSL or above home)."""
    mission_type: int = MissionType.MISSION
    """The list it belongs to (MAV_MISSION_TYPE)."""

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def has_position(self) -> bool:
        """Not the "here" of a takeoff or land item (x = y = 0)."""
        return not (self.x == 0 and self.y == 0 and self.command in HERE_COMMANDS)

    def altitude_above_home_m(self, home_alt_amsl_m: float) -> float:
        """``z`` as metres above home, whatever the frame."""
        if self.frame in RELATIVE_ALT_FRAMES:
            return float(self.z)
        return float(self.z) - home_alt_amsl_m


@dataclass(frozen=True)
class ItemCheck:
    """The verdict on one item (or a list): the MISSION_ACK result and why."""

    result: MissionResult
    text: str = ""
    """What is wrong, for a STATUSTEXT (empty when ACCEPTED)."""

    @property
    def ok(self) -> bool:
        return self.result is MissionResult.ACCEPTED


ACCEPTED = ItemCheck(MissionResult.ACCEPTED)


def _finite_or_nan(v: float) -> bool:
    return v != v or math.isfinite(v)


def check_item(item: MissionItem, mission_type: MissionType,
               to_ne: NorthEastFromGeodetic, home_alt_amsl_m: float) -> ItemCheck:
    """Whether ``item`` may be stored in list ``mission_type``: its command, its frame, its
    position (latitude, longitude, within :data:`MAX_HOME_DISTANCE_M` of home; a finite
    altitude) and its params. The first thing wrong decides the result."""
    try:
        cmd = MissionCommand(item.command)
    except ValueError:
        cmd = None
    if cmd is None or cmd not in _ALLOWED[mission_type]:
        return ItemCheck(MissionResult.UNSUPPORTED,
                         f"item {item.seq}: command {item.command} unsupported")
    frame = item.frame
    positional = cmd in POSITIONAL_COMMANDS or mission_type is not MissionType.MISSION
    if positional and frame not in GLOBAL_FRAMES:
        return ItemCheck(MissionResult.UNSUPPORTED_FRAME,
                         f"item {item.seq}: frame {frame} unsupported")
    if not positional and frame not in GLOBAL_FRAMES and frame != MissionFrame.MISSION:
        return ItemCheck(MissionResult.UNSUPPORTED_FRAME,
                         f"item {item.seq}: frame {frame} unsupported")
    if positional:
        where = _check_position(item, cmd, mission_type, to_ne, home_alt_amsl_m)
        if not where.ok:
            return where
    return _check_params(item, cmd)


def _check_position(item: MissionItem, cmd: MissionCommand, mission_type: MissionType,
                    to_ne: NorthEastFromGeodetic, home_alt_amsl_m: float) -> ItemCheck:
    if not item.has_position:
        pass
    elif not -900_000_000 <= item.x <= 900_000_000:
        return ItemCheck(MissionResult.INVALID_PARAM5_X, f"item {item.seq}: latitude out of range")
    elif not -1_800_000_000 <= item.y <= 1_800_000_000:
        return ItemCheck(MissionResult.INVALID_PARAM6_Y, f"item {item.seq}: longitude out of range")
    else:
        north, east = to_ne(item.lat_deg, item.lon_deg)
        if abs(north) > MAX_HOME_DISTANCE_M:
            return ItemCheck(MissionResult.INVALID_PARAM5_X,
                             f"item {item.seq}: {north / 1000:.0f} km north of home")
        if abs(east) > MAX_HOME_DISTANCE_M:
            return ItemCheck(MissionResult.INVALID_PARAM6_Y,
                             f"item {item.seq}: {east / 1000:.0f} km east of home")
    if cmd is MissionCommand.NAV_LAND:
        return ACCEPTED  # lands on the ground below, whatever z says (MAVSDK sends 0)
    if not math.isfinite(item.z):
        return ItemCheck(MissionResult.INVALID_PARAM7, f"item {item.seq}: altitude not finite")
    alt = item.altitude_above_home_m(home_alt_amsl_m)
    if mission_type is MissionType.MISSION:
        low = MIN_TAKEOFF_ALT_M if cmd is MissionCommand.NAV_TAKEOFF else 0.0
        if not low <= alt <= MAX_RELATIVE_ALT_M:
            return ItemCheck(MissionResult.INVALID_PARAM7,
                             f"item {item.seq}: altitude {alt:.1f} m above home")
    elif abs(alt) > MAX_RELATIVE_ALT_M:
        return ItemCheck(MissionResult.INVALID_PARAM7, f"item {item.seq}: altitude out of range")
    return ACCEPTED


def _check_params(item: MissionItem, cmd: MissionCommand) -> ItemCheck:
    p1, p2, p4 = item.param1, item.param2, item.param4
    bad = None
    if cmd in (MissionCommand.NAV_WAYPOINT, MissionCommand.NAV_LOITER_TIME,
               MissionCommand.NAV_DELAY):
        # hold / loiter / delay time, s (NaN: none; NAV_DELAY's −1 means a time of day)
        if not (p1 != p1 and cmd is MissionCommand.NAV_WAYPOINT) and not (
                math.isfinite(p1) and 0.0 <= p1 <= 86_400.0):
            bad = (MissionResult.INVALID_PARAM1, "time")
    if bad is None and cmd is MissionCommand.NAV_WAYPOINT and not (
            p2 != p2 or (math.isfinite(p2) and p2 >= 0.0)):
        bad = (MissionResult.INVALID_PARAM2, "acceptance radius")
    if bad is None and cmd in POSITIONAL_COMMANDS and not _finite_or_nan(p4):
        bad = (MissionResult.INVALID_PARAM4, "yaw")
    if cmd is MissionCommand.DO_CHANGE_SPEED:
        if not (math.isfinite(p1) and p1 in (0.0, 1.0, 2.0, 3.0)):
            bad = (MissionResult.INVALID_PARAM1, "speed type")
        elif not (p2 in (-1.0, -2.0) or (math.isfinite(p2) and p2 > 0.0)):
            bad = (MissionResult.INVALID_PARAM2, "speed")
    if cmd in POLYGON_COMMANDS and not (math.isfinite(p1) and p1 >= 3 and p1 == int(p1)):
        bad = (MissionResult.INVALID_PARAM1, "vertex count (at least 3)")
    if cmd in CIRCLE_COMMANDS and not (math.isfinite(p1) and 0.0 < p1 <= MAX_HOME_DISTANCE_M):
        bad = (MissionResult.INVALID_PARAM1, "circle radius")
    if bad is None:
        return ACCEPTED
    return ItemCheck(bad[0], f"item {item.seq}: bad {bad[1]}")


def check_list(items: Iterable[MissionItem], mission_type: MissionType) -> ItemCheck:
    """Checks of a whole list, once every item passed :func:`check_item`: a geofence polygon is
    ``param1`` consecutive vertices of one kind with the same ``param1``; at most one mission
    item is marked current."""
    items = list(items)
    if mission_type is MissionType.MISSION:
        if sum(1 for it in items if it.current) > 1:
            return ItemCheck(MissionResult.INVALID, "more than one item marked current")
        return ACCEPTED
    if mission_type is not MissionType.FENCE:
        return ACCEPTED
    i = 0
    while i < len(items):
        it = items[i]
        if it.command not in POLYGON_COMMANDS:
            i += 1
            continue
        n = int(it.param1)
        group = items[i:i + n]
        if len(group) < n or any(g.command != it.command or int(g.param1) != n for g in group):
            return ItemCheck(MissionResult.INVALID,
                             f"fence polygon at item {i}: {n} vertices expected")
        i += n
    return ACCEPTED


class MissionStore:
    """The three stored lists (mission, geofence, rally points), each replaced whole by an
    upload that completed (a failed transfer leaves the old list as it was, as PX4's double
    buffer does). ``version`` counts the changes of each list."""

    def __init__(self) -> None:
        self._lists: dict[MissionType, tuple[MissionItem, ...]] = {t: () for t in STORED_TYPES}
        self.version: dict[MissionType, int] = dict.fromkeys(STORED_TYPES, 0)

    def items(self, mission_type: MissionType) -> tuple[MissionItem, ...]:
        return self._lists[mission_type]

    def count(self, mission_type: MissionType) -> int:
        return len(self._lists[mission_type])

    def replace(self, mission_type: MissionType, items: Iterable[MissionItem]) -> None:
        """Store ``items`` (already checked) as the whole list ``mission_type``."""
        self._lists[mission_type] = tuple(items)
        self.version[mission_type] += 1

    def clear(self, mission_type: MissionType) -> list[MissionType]:
        """Empty one list (ALL: every list); the types cleared."""
        cleared = list(STORED_TYPES) if mission_type is MissionType.ALL else [mission_type]
        for t in cleared:
            self.replace(t, ())
        return cleared

    def start_index(self) -> int:
        """Where a new mission starts: the item uploaded as current, else 0."""
        for it in self._lists[MissionType.MISSION]:
            if it.current:
                return it.seq
        return 0
