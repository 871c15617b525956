"""Builders of controller targets for the autopilot's modes (NED, SI units).

The one place that knows how the commander's intents map onto
:class:`sim_bridge.controller.ControlTarget`; NaN means "not controlled" per field.
"""

from __future__ import annotations

from sim_bridge.controller import ControlTarget

NAN = float("nan")


def hold(position_ned_m: tuple[float, float, float], yaw_rad: float) -> ControlTarget:
    """Hold a position and heading."""
    return offboard(position_ned_m, (NAN, NAN, NAN), yaw_rad, NAN)


def climb(x_m: float, y_m: float, z_target_m: float, speed_m_s: float, yaw_rad: float) -> ControlTarget:
    """Hold x, y and climb (or descend) to ``z_target_m`` at no more than ``speed_m_s``."""
    return ControlTarget(position_ned_m=(x_m, y_m, z_target_m), yaw_rad=yaw_rad,
                         climb_rate_max_m_s=speed_m_s, descent_rate_max_m_s=speed_m_s)


def descend(x_m: float, y_m: float, speed_m_s: float, yaw_rad: float) -> ControlTarget:
    """Hold x, y and descend at ``speed_m_s`` (landing)."""
    return offboard((x_m, y_m, NAN), (NAN, NAN, speed_m_s), yaw_rad, NAN)


def offboard(position_ned_m, velocity_ned_m_s, yaw_rad: float, yaw_rate_rad_s: float) -> ControlTarget:
    """A general target: position (NaN axes free), velocity feed-forward, yaw or yaw rate."""
    return ControlTarget(
        position_ned_m=tuple(position_ned_m),
        velocity_ned_m_s=tuple(velocity_ned_m_s),
        yaw_rad=yaw_rad,
        yaw_rate_rad_s=yaw_rate_rad_s,
    )
