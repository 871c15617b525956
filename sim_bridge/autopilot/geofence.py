"""PX4's geofence: the uploaded FENCE zones (inclusion and exclusion polygons and circles) and
the parameter fences ``GF_MAX_HOR_DIST`` (distance from home) and ``GF_MAX_VER_DIST``
(height above home), checked against the vehicle's position; what a breach does is
``GF_ACTION`` (:class:`FenceAction`), applied by the commander.

As PX4: the vehicle must be inside at least one inclusion zone when there are any, and inside
no exclusion zone; zones are horizontal shapes (no altitude). Positions NED metres from home.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Iterable

from sim_bridge.autopilot.mission_store import (
    CIRCLE_COMMANDS,
    POLYGON_COMMANDS,
    MissionCommand,
    MissionItem,
    NorthEastFromGeodetic,
)


class FenceAction(enum.IntEnum):
    """GF_ACTION: what a geofence breach does (PX4's values)."""

    NONE = 0
    WARNING = 1
    """A STATUSTEXT only."""
    HOLD = 2
    """AUTO.LOITER at the position of the breach (PX4's default)."""
    RETURN = 3
    """AUTO.RTL."""
    TERMINATE = 4
    """Flight termination: the motors are cut, the vehicle falls."""
    LAND = 5
    """AUTO.LAND where it is."""


@dataclass(frozen=True)
class FenceZone:
    """One uploaded zone, in (north, east) m from home."""

    inclusion: bool
    """True: the vehicle must be inside (one of the inclusion zones); False: never inside."""
    vertices_ne_m: tuple[tuple[float, float], ...] = ()
    """Polygon corners in order (empty for a circle)."""
    center_ne_m: tuple[float, float] = (0.0, 0.0)
    """Circle centre."""
    radius_m: float = 0.0
    """Circle radius (0 for a polygon)."""

    def contains(self, north_m: float, east_m: float) -> bool:
        if not self.vertices_ne_m:
            cn, ce = self.center_ne_m
            return math.hypot(north_m - cn, east_m - ce) <= self.radius_m
        inside = False
        pts = self.vertices_ne_m
        j = len(pts) - 1
        for i in range(len(pts)):  # even-odd ray casting along +east
            ni, ei = pts[i]
            nj, ej = pts[j]
            if (ni > north_m) != (nj > north_m):
                e_cross = ei + (north_m - ni) * (ej - ei) / (nj - ni)
                if east_m < e_cross:
                    inside = not inside
            j = i
        return inside


def zones_from_items(items: Iterable[MissionItem], to_ne: NorthEastFromGeodetic) -> list[FenceZone]:
    """The zones of a checked FENCE list (polygons: ``param1`` consecutive vertices; circles:
    ``param1`` radius). Return points are not zones."""
    zones: list[FenceZone] = []
    items = list(items)
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in POLYGON_COMMANDS:
            n = int(it.param1)
            verts = tuple(to_ne(v.lat_deg, v.lon_deg) for v in items[i:i + n])
            zones.append(FenceZone(
                it.command == MissionCommand.NAV_FENCE_POLYGON_VERTEX_INCLUSION, verts))
            i += n
            continue
        if it.command in CIRCLE_COMMANDS:
            zones.append(FenceZone(it.command == MissionCommand.NAV_FENCE_CIRCLE_INCLUSION,
                                   center_ne_m=to_ne(it.lat_deg, it.lon_deg),
                                   radius_m=float(it.param1)))
        i += 1
    return zones


@dataclass
class Geofence:
    """The zones in force, and the breach test."""

    zones: tuple[FenceZone, ...] = ()

    def breach(self, position_ned_m: tuple[float, float, float], max_hor_dist_m: float,
               max_ver_dist_m: float) -> str | None:
        """Why ``position_ned_m`` is outside the fence (a short text), or None if it is inside.
        ``max_hor_dist_m`` / ``max_ver_dist_m``: GF_MAX_HOR_DIST / GF_MAX_VER_DIST (0: none)."""
        n, e, d = position_ned_m
        if max_hor_dist_m > 0.0 and math.hypot(n, e) > max_hor_dist_m:
            return f"{math.hypot(n, e):.0f} m from home (GF_MAX_HOR_DIST {max_hor_dist_m:.0f})"
        if max_ver_dist_m > 0.0 and -d > max_ver_dist_m:
            return f"{-d:.0f} m above home (GF_MAX_VER_DIST {max_ver_dist_m:.0f})"
        if not self.zones:
            return None
        had_inclusion = inside_inclusion = False
        for z in self.zones:
            if z.inclusion:
                had_inclusion = True
                if not inside_inclusion and z.contains(n, e):
                    inside_inclusion = True
            elif z.contains(n, e):
                return "inside an exclusion zone"
        if had_inclusion and not inside_inclusion:
            return "outside the inclusion zones"
        return None
