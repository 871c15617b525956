"""PX4 flight modes and their MAVLink encoding.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main << 16 | sub << 24``.
"""

from __future__ import annotations

import enum


class PX4MainMode(enum.IntEnum):
    """PX4 main modes (``px4_custom_mode.h``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class PX4AutoSubMode(enum.IntEnum):
    """PX4 AUTO sub modes."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class FlightMode(enum.Enum):
    """The flight modes the simulated vehicle flies, with their PX4 (main, sub) encoding."""

    HOLD = (PX4MainMode.AUTO, PX4AutoSubMode.LOITER)
    TAKEOFF = (PX4MainMode.AUTO, PX4AutoSubMode.TAKEOFF)
    LAND = (PX4MainMode.AUTO, PX4AutoSubMode.LAND)
    RTL = (PX4MainMode.AUTO, PX4AutoSubMode.RTL)
    OFFBOARD = (PX4MainMode.OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode for this mode."""
        main, sub = self.value
        return (int(main) << 16) | (int(sub) << 24)

    @property
    def is_auto(self) -> bool:
        return self.value[0] == PX4MainMode.AUTO

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "FlightMode | None":
        """The mode for a PX4 (main, sub) pair, or None if the simulator does not fly it."""
        for mode in cls:
            m, s = mode.value
            if int(m) == main and (int(s) == sub or (mode is cls.OFFBOARD)):
                return mode
        return None


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """Split a PX4 HEARTBEAT.custom_mode into (main, sub)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE as sent in EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4
