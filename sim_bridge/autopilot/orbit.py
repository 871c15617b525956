"""The orbit flight mode (MAV_CMD_DO_ORBIT, MAVSDK's ``action.do_orbit``): circle a centre at
a radius, a tangential speed and an altitude, with PX4's yaw behaviours.

As PX4's orbit task: the vehicle first flies straight to the nearest point of the circle at
cruise speed (heading along that line), then circles with a velocity setpoint made of the
tangential speed plus a radial correction of 1 (m/s)/m times the radius error; the radius is
clamped to [:data:`RADIUS_MIN_M`, :data:`RADIUS_MAX_M`] and the speed so that the centripetal
acceleration stays within :data:`ACCEL_MAX_M_S2`. Positive speed (or radius, on the wire)
orbits clockwise seen from above. NED metres, m/s, rad.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from sim_bridge.autopilot.trajectory import PathReference
from sim_bridge.controller import ControlTarget

RADIUS_MIN_M = 1.0
"""Smallest orbit radius, m (PX4's)."""
RADIUS_MAX_M = 1000.0
"""Largest orbit radius, m (PX4's MC_ORBIT_RAD_MAX default)."""
SPEED_MAX_M_S = 10.0
"""Largest tangential speed, m/s (PX4's), and never above MPC_XY_VEL_MAX."""
ACCEL_MAX_M_S2 = 2.0
"""Largest centripetal acceleration v²/r, m/s² (PX4's): the speed is reduced to keep it."""
DEFAULT_RADIUS_M = RADIUS_MIN_M
"""Radius when DO_ORBIT gives none and the vehicle is not orbiting yet (PX4 starts its orbit
task at its minimum radius)."""
DEFAULT_SPEED_M_S = 1.0
"""Tangential speed when DO_ORBIT gives none and the vehicle is not orbiting yet, m/s."""
RADIAL_GAIN_1_S = 1.0
"""Radial velocity per metre of radius error, (m/s)/m (PX4's orbit task)."""


class OrbitYaw(enum.IntEnum):
    """ORBIT_YAW_BEHAVIOUR: where the vehicle points while it orbits."""

    FRONT_TO_CENTER = 0
    INITIAL_HEADING = 1
    UNCONTROLLED = 2
    FRONT_TANGENT = 3
    RC_CONTROLLED = 4
    """No RC in the simulator: flown as INITIAL_HEADING."""
    UNCHANGED = 5
    """Keep the behaviour of the orbit already flown (FRONT_TO_CENTER for a new one)."""


def feasible_speed(radius_m: float, speed_m_s: float, xy_vel_max_m_s: float) -> float:
    """``speed_m_s`` (signed) limited to the vehicle's speed and to ACCEL_MAX_M_S2 at
    ``radius_m``."""
    limit = min(SPEED_MAX_M_S, xy_vel_max_m_s, math.sqrt(ACCEL_MAX_M_S2 * radius_m))
    return math.copysign(min(abs(speed_m_s), limit), speed_m_s)


@dataclass
class Orbit:
    """An orbit in progress. :meth:`target` gives the controller's target at each update."""

    center_ne_m: tuple[float, float]
    """Centre, (north, east) m from home."""
    radius_m: float
    """Radius, m (already clamped)."""
    speed_m_s: float
    """Tangential speed, m/s; positive clockwise seen from above (already limited)."""
    down_m: float
    """Altitude as NED z, m (negative above home)."""
    yaw: OrbitYaw
    """Yaw behaviour."""
    initial_yaw_rad: float
    """Heading when the orbit was commanded (INITIAL_HEADING), rad."""
    cruise_m_s: float
    """Speed of the approach to the circle, m/s (MPC_XY_CRUISE)."""
    accel_m_s2: float
    """Acceleration of the approach, m/s² (MPC_ACC_HOR)."""
    _approach: PathReference | None = field(default=None, repr=False)
    on_circle: bool = False
    """The approach is over: the vehicle is circling."""

    def target(self, position_ned_m: tuple[float, float, float],
               velocity_ned_m_s: tuple[float, float, float], dt_s: float) -> ControlTarget:
        """The target for a vehicle at ``position_ned_m`` (m NED) moving at
        ``velocity_ned_m_s`` (m/s), ``dt_s`` after the last."""
        n, e, _ = position_ned_m
        cn, ce = self.center_ne_m
        rn, re = n - cn, e - ce
        d = math.hypot(rn, re)
        if d < 1e-3:  # at the centre: no direction to the circle; take north
            rn, re, d = 1e-3, 0.0, 1e-3
        un, ue = rn / d, re / d
        if not self.on_circle:
            if self._approach is None:
                point = (cn + un * self.radius_m, ce + ue * self.radius_m, self.down_m)
                self._approach = PathReference(tuple(position_ned_m), point, self.cruise_m_s,
                                               self.accel_m_s2, start_velocity=velocity_ned_m_s)
            path = self._approach
            along = math.atan2(path.direction[1], path.direction[0]) \
                if math.hypot(path.direction[0], path.direction[1]) > 1e-6 else math.nan
            out = path.advance(dt_s, along)
            if path.done and abs(d - self.radius_m) < 0.5:
                self.on_circle = True
            return out
        v = self.speed_m_s
        # PX4 also feeds the centripetal acceleration forward; this controller takes none, and
        # the vehicle settles ~0.1 m outside the circle at 2-3 m/s (docs/mavlink.md)
        radial = RADIAL_GAIN_1_S * (self.radius_m - d)
        vn = -ue * v + radial * un
        ve = un * v + radial * ue
        yaw, yaw_rate = self._yaw(un, ue)
        return ControlTarget(position_ned_m=(math.nan, math.nan, self.down_m),
                             velocity_ned_m_s=(vn, ve, math.nan), yaw_rad=yaw,
                             yaw_rate_rad_s=yaw_rate)

    def _yaw(self, un: float, ue: float) -> tuple[float, float]:
        """Heading and yaw-rate feed-forward for the unit vector (un, ue) centre → vehicle."""
        rate = self.speed_m_s / self.radius_m
        if self.yaw in (OrbitYaw.INITIAL_HEADING, OrbitYaw.RC_CONTROLLED):
            return self.initial_yaw_rad, math.nan
        if self.yaw is OrbitYaw.UNCONTROLLED:
            return math.nan, math.nan
        if self.yaw is OrbitYaw.FRONT_TANGENT:
            s = 1.0 if self.speed_m_s >= 0 else -1.0
            return math.atan2(s * un, -s * ue), rate
        return math.atan2(-ue, -un), rate
