"""PX4 flight modes as HEARTBEAT.custom_mode carries them (``main << 16 | sub << 24``).

The numbers are pymavlink's own (``mavutil.PX4_CUSTOM_*``); this module only names the pairs
the checks use and decodes a heartbeat.
"""

from __future__ import annotations

import enum

from pymavlink import mavutil


class Px4Mode(enum.Enum):
    """PX4 modes the flight checks command or expect: (main mode, sub mode)."""

    HOLD = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER)
    TAKEOFF = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF)
    LAND = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND)
    RTL = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL)
    OFFBOARD = (mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0)

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]


MAIN_MODES = {v: k for k, v in vars(mavutil).items() if k.startswith("PX4_CUSTOM_MAIN_MODE_")}
"""PX4 main mode number → pymavlink's constant name."""
AUTO_SUB_MODES = {v: k for k, v in vars(mavutil).items() if k.startswith("PX4_CUSTOM_SUB_MODE_AUTO_")}
"""PX4 AUTO sub mode number → pymavlink's constant name."""


def split(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def is_mode(custom_mode: int | None, mode: Px4Mode) -> bool:
    """``custom_mode`` is ``mode`` (OFFBOARD: any sub mode)."""
    if custom_mode is None:
        return False
    main, sub = split(custom_mode)
    return main == mode.main and (mode is Px4Mode.OFFBOARD or sub == mode.sub)


def name(custom_mode: int | None) -> str:
    """A readable PX4 mode name (``AUTO.LOITER``, ``OFFBOARD``, …) for ``custom_mode``."""
    if custom_mode is None:
        return "unknown"
    main, sub = split(custom_mode)
    main_name = MAIN_MODES.get(main, f"main {main}").removeprefix("PX4_CUSTOM_MAIN_MODE_")
    if main == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO:
        sub_name = AUTO_SUB_MODES.get(sub, f"sub {sub}").removeprefix("PX4_CUSTOM_SUB_MODE_AUTO_")
        return f"{main_name}.{sub_name}"
    return main_name
