"""Kestrel's own parameters (``KS_*``), served with PX4's through PARAM_* (PX4's encoding).

The names are the contract; the values, defaults and ranges are the vehicle's
(``sim_bridge/autopilot/params.py`` for the bridge's table).
"""
from __future__ import annotations

from typing import NamedTuple

__all__ = ["KS_CAM_MAX_M", "KS_CAM_RATE", "KS_COLL_RADIUS", "KS_MISSION_MAX", "KS_OBL_LAND_T",
           "KS_PARAMS", "KS_STEP_S", "KestrelParam"]


class KestrelParam(NamedTuple):
    """One ``KS_*`` parameter."""

    name: str
    """PARAM_VALUE.param_id (at most 16 characters)."""
    unit: str
    """Unit of the value: ``s``, ``Hz``, ``m``, or empty for a count."""
    meaning: str
    """What it sets, in one line."""


KS_STEP_S = "KS_STEP_S"
"""Simulated seconds one lockstep step advances (s)."""
KS_CAM_RATE = "KS_CAM_RATE"
"""Camera frame rate in real time, both streams (Hz; 0: no frames)."""
KS_CAM_MAX_M = "KS_CAM_MAX_M"
"""Depth camera range: depths are clipped here (m; read only)."""
KS_COLL_RADIUS = "KS_COLL_RADIUS"
"""Radius of the vehicle's collision sphere (m)."""
KS_OBL_LAND_T = "KS_OBL_LAND_T"
"""Further setpoint loss in the offboard-loss failsafe Hold before the vehicle lands (s)."""
KS_MISSION_MAX = "KS_MISSION_MAX"
"""Most items a mission, geofence or rally list may hold (a count; INT32)."""

KS_PARAMS: tuple[KestrelParam, ...] = (
    KestrelParam(KS_STEP_S, "s", "simulated time per lockstep step"),
    KestrelParam(KS_CAM_RATE, "Hz", "camera frame rate in real time (0: off)"),
    KestrelParam(KS_CAM_MAX_M, "m", "depth camera maximum range (read only)"),
    KestrelParam(KS_COLL_RADIUS, "m", "collision sphere radius of the vehicle"),
    KestrelParam(KS_OBL_LAND_T, "s", "further setpoint loss in failsafe Hold before landing"),
    KestrelParam(KS_MISSION_MAX, "", "most items a mission, geofence or rally list may hold"),
)
"""Every ``KS_*`` parameter a Kestrel vehicle publishes, with unit and meaning."""
