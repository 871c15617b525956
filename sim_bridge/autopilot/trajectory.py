"""A reference point that flies to a target: the position setpoint (with its velocity as
feed-forward) the auto modes give the controller to take the vehicle from one place to another.

The point is a mass with a speed limit (the cruise speed, the climb and descent limits) and an
acceleration limit (``MPC_ACC_HOR``, as PX4's auto modes limit theirs): it starts where the
vehicle is, moving as the vehicle moves, steers its velocity toward the target and brakes so
as to arrive at a given speed (0: stopped). A vehicle that reaches a waypoint at speed is thus
turned onto the next leg within the acceleration limit instead of being pulled back to a line
(or thrown at a far position setpoint); once its velocity points at the target the point flies
straight. NED metres, m/s, m/s², seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sim_bridge.controller import ControllerConfig, ControlTarget

Vec3 = tuple[float, float, float]

BRAKE_MARGIN = 0.8
"""Braking is planned at this fraction of the acceleration limit: the rest is left for the
steering that a turn still needs while it brakes."""
ARRIVED_M = 0.01
"""The point is at the target when this close (and then stays there), m."""
_GAINS = ControllerConfig()
LEAD_S = (1.0 / _GAINS.xy_vel_p_1_s, 1.0 / _GAINS.xy_vel_p_1_s, 1.0 / _GAINS.z_vel_p_1_s)
"""The velocity feed-forward leads the point's velocity by its acceleration × these times (s,
per NED axis: the velocity loop's time constants, 1 / its P gain): the controller takes no
acceleration feed-forward, and without the lead a vehicle following a point that turns or
brakes at a few m/s² falls behind by metres."""


@dataclass
class PathReference:
    """A point moving from ``start`` (with velocity ``start_velocity``) to ``end`` (m NED, m/s).
    :meth:`advance` moves it on by one control period and returns the controller's target."""

    start: Vec3
    """Where the point starts (the vehicle's position), m NED."""
    end: Vec3
    """Where it goes, m NED."""
    speed_m_s: float
    """Cruise speed, m/s (capped so the vertical part stays within ``climb_max_m_s`` /
    ``descent_max_m_s``)."""
    accel_m_s2: float
    """Acceleration limit of the point, m/s²."""
    start_velocity: Vec3 = (0.0, 0.0, 0.0)
    """The point's velocity at the start (the vehicle's), m/s NED."""
    climb_max_m_s: float = math.inf
    """Largest climb rate of the point, m/s."""
    descent_max_m_s: float = math.inf
    """Largest descent rate of the point, m/s."""
    end_speed_m_s: float = 0.0
    """Speed to arrive at (a fly-through waypoint), m/s."""
    position: list = field(init=False)
    velocity: list = field(init=False)

    def __post_init__(self) -> None:
        self.position = [float(v) for v in self.start]
        self.velocity = [float(v) for v in self.start_velocity]
        self.done = False
        """The point is at the end (it stays there, still)."""
        d = [e - s for s, e in zip(self.start, self.end)]
        n = math.sqrt(sum(v * v for v in d))
        self.direction = tuple(v / n for v in d) if n > 1e-9 else (0.0, 0.0, 0.0)
        """Unit vector start → end."""

    def max_speed_m_s(self, unit: Vec3) -> float:
        """The cruise speed along ``unit`` within the climb and descent limits, m/s."""
        v = max(self.speed_m_s, 0.0)
        dz = unit[2]
        if dz < -1e-9:
            v = min(v, self.climb_max_m_s / -dz)
        elif dz > 1e-9:
            v = min(v, self.descent_max_m_s / dz)
        return v

    def advance(self, dt_s: float, yaw_rad: float = math.nan) -> ControlTarget:
        """Move the point on by ``dt_s``; the target: its position, with its velocity as
        feed-forward, heading ``yaw_rad``."""
        accel = (0.0, 0.0, 0.0)
        if not self.done and dt_s > 0.0:
            before = tuple(self.velocity)
            self._step(dt_s)
            accel = tuple((b - a) / dt_s for a, b in zip(before, self.velocity))
        vel = (0.0, 0.0, 0.0) if self.done else tuple(
            v + a * lead for v, a, lead in zip(self.velocity, accel, LEAD_S))
        return ControlTarget(position_ned_m=tuple(self.position), velocity_ned_m_s=vel,
                             yaw_rad=yaw_rad)

    def _step(self, dt: float) -> None:
        p, v, a = self.position, self.velocity, self.accel_m_s2
        d = [e - q for q, e in zip(p, self.end)]
        dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if dist <= ARRIVED_M:
            self._arrive()
            return
        u = [c / dist for c in d]
        vmax = self.max_speed_m_s(tuple(u))
        v_end = min(self.end_speed_m_s, vmax)
        cap = min(vmax, math.sqrt(v_end * v_end + 2.0 * BRAKE_MARGIN * a * dist))
        dv = [u[k] * cap - v[k] for k in range(3)]
        n = math.sqrt(dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2])
        if n > a * dt:
            dv = [c * a * dt / n for c in dv]
        for k in range(3):
            v[k] += dv[k]
        step = [v[k] * dt for k in range(3)]
        along = sum(step[k] * u[k] for k in range(3))
        if along >= dist:  # would pass the end within this period
            self._arrive(keep_speed=v_end > 0.0)
            return
        for k in range(3):
            p[k] += step[k]

    def _arrive(self, keep_speed: bool = False) -> None:
        self.position = [float(v) for v in self.end]
        if not keep_speed:
            self.velocity = [0.0, 0.0, 0.0]
        self.done = True

    @property
    def position_ned_m(self) -> Vec3:
        """Where the point is now, m NED."""
        return tuple(self.position)  # type: ignore[return-value]


def bearing_rad(frm: Vec3, to: Vec3) -> float:
    """Heading from ``frm`` to ``to`` (rad from north, clockwise), NaN when they are less than
    0.5 m apart horizontally (no meaningful direction)."""
    dn, de = to[0] - frm[0], to[1] - frm[1]
    if math.hypot(dn, de) < 0.5:
        return math.nan
    return math.atan2(de, dn)
