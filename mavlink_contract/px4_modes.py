"""PX4's flight-mode numbers and how HEARTBEAT.custom_mode carries them.

These are PX4's convention (``px4_custom_mode.h``), not MAVLink's: the dialect has no table
for them, so they are typed here, once, for the bridge (which speaks as a PX4) and the agent
and checks (which read and command a PX4). PX4 packs a mode into the 32-bit custom_mode as
``main << 16 | sub << 24`` (bits 0-15 are unused); DO_SET_MODE carries main in p2, sub in p3.
"""
from __future__ import annotations

import enum

__all__ = ["PX4AutoSubMode", "PX4MainMode", "PX4PosctlSubMode", "pack_custom_mode",
           "unpack_custom_mode"]


class PX4MainMode(enum.IntEnum):
    """PX4 main modes (``PX4_CUSTOM_MAIN_MODE_*``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class PX4AutoSubMode(enum.IntEnum):
    """PX4 sub modes of main mode AUTO (``PX4_CUSTOM_SUB_MODE_AUTO_*``)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    """PX4's Hold."""
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    """Return to ground station (reserved in current PX4)."""
    FOLLOW_TARGET = 8
    PRECLAND = 9


class PX4PosctlSubMode(enum.IntEnum):
    """PX4 sub modes of main mode POSCTL (``PX4_CUSTOM_SUB_MODE_POSCTL_*``)."""

    POSCTL = 0
    ORBIT = 1
    """How PX4 reports a MAV_CMD_DO_ORBIT in progress."""


def pack_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of PX4 mode (main, sub): ``main << 16 | sub << 24``."""
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def unpack_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT.custom_mode (plain ints: a number PX4 may add later
    still comes back)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
