"""The vehicle's clock modes, and how a lockstep step looks on the wire (docs/mavlink.md,
"Clocks and lockstep").

Lockstep: each ``STEP_REQUEST_MESSAGE`` addressed to the autopilot is one step of
``KS_STEP_S`` simulated seconds; the vehicle answers with one step reply that ends with
``STEP_END_MESSAGE`` stamped with the new simulated time. A sim reset's ACK is followed by a
step reply too. Nothing else is streamed in lockstep.
"""
from __future__ import annotations

import enum

from .dialect import message_id

__all__ = ["ClockMode", "STEP_END_MESSAGE", "STEP_END_MSG_ID", "STEP_REQUEST_MESSAGE",
           "STEP_REQUEST_MSG_ID"]


class ClockMode(enum.Enum):
    """How the vehicle's simulated time advances (the bridge's ``--clock``; a client must be
    configured the same)."""

    REALTIME = "realtime"
    """Simulated time follows wall time × speed; telemetry streams. What MAVSDK, MAVProxy and
    QGroundControl expect (and what a real vehicle is)."""
    LOCKSTEP = "lockstep"
    """Simulated time advances ``KS_STEP_S`` per received setpoint and stands still between;
    deterministic for a seed and a message sequence."""


STEP_REQUEST_MESSAGE = "SET_POSITION_TARGET_LOCAL_NED"
"""The message that asks for one lockstep step (its setpoint is flown for the step)."""
STEP_REQUEST_MSG_ID = message_id(STEP_REQUEST_MESSAGE)

STEP_END_MESSAGE = "SYSTEM_TIME"
"""The message that ends a step reply (its ``time_boot_ms`` = the simulated time, ms, at the
end of the step); in lockstep it is sent only as this marker."""
STEP_END_MSG_ID = message_id(STEP_END_MESSAGE)
