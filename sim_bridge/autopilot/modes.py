"""The flight modes the simulated vehicle flies, with their PX4 encoding.

PX4's mode numbers and its packing into HEARTBEAT.custom_mode are the contract's
(:mod:`mavlink_contract.px4_modes`); this module names the subset the vehicle flies.
"""

from __future__ import annotations

import enum

from mavlink_contract.mav_enums import LandedState
from mavlink_contract.px4_modes import (PX4AutoSubMode, PX4MainMode, PX4PosctlSubMode,
                                        pack_custom_mode)

__all__ = ["PX4_POSCTL_SUB_ORBIT", "FlightMode", "LandedState", "PX4AutoSubMode", "PX4MainMode"]

PX4_POSCTL_SUB_ORBIT = PX4PosctlSubMode.ORBIT
"""PX4's POSCTL sub mode for its orbit (``PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT``)."""


class FlightMode(enum.Enum):
    """The flight modes the simulated vehicle flies, with their PX4 (main, sub) encoding."""

    HOLD = (PX4MainMode.AUTO, PX4AutoSubMode.LOITER)
    TAKEOFF = (PX4MainMode.AUTO, PX4AutoSubMode.TAKEOFF)
    LAND = (PX4MainMode.AUTO, PX4AutoSubMode.LAND)
    RTL = (PX4MainMode.AUTO, PX4AutoSubMode.RTL)
    MISSION = (PX4MainMode.AUTO, PX4AutoSubMode.MISSION)
    OFFBOARD = (PX4MainMode.OFFBOARD, 0)
    ORBIT = (PX4MainMode.POSCTL, PX4_POSCTL_SUB_ORBIT)
    """Entered only by MAV_CMD_DO_ORBIT (PX4 reports its orbit as this POSCTL sub mode)."""

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode for this mode."""
        return pack_custom_mode(*self.value)

    @property
    def is_guided(self) -> bool:
        """Flown by the autopilot from commands or setpoints (HEARTBEAT's GUIDED and AUTO
        flags): the AUTO modes, OFFBOARD and the orbit."""
        return self.value[0] in (PX4MainMode.AUTO, PX4MainMode.OFFBOARD) or self is FlightMode.ORBIT

