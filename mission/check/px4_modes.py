"""PX4 flight modes as HEARTBEAT.custom_mode carries them (``main << 16 | sub << 24``).

The numbers and the packing are the contract's (:mod:`mavlink_contract.px4_modes`); this
module only names the pairs the checks use and decodes a heartbeat.
"""

from __future__ import annotations

import enum

from mavlink_contract.px4_modes import PX4AutoSubMode, PX4MainMode, unpack_custom_mode


class Px4Mode(enum.Enum):
    """PX4 modes the flight checks command or expect: (main mode, sub mode)."""

    HOLD = (PX4MainMode.AUTO, PX4AutoSubMode.LOITER)
    TAKEOFF = (PX4MainMode.AUTO, PX4AutoSubMode.TAKEOFF)
    LAND = (PX4MainMode.AUTO, PX4AutoSubMode.LAND)
    RTL = (PX4MainMode.AUTO, PX4AutoSubMode.RTL)
    OFFBOARD = (PX4MainMode.OFFBOARD, 0)

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]


MAIN_MODES = {int(m): f"PX4_CUSTOM_MAIN_MODE_{m.name}" for m in PX4MainMode}
"""PX4 main mode number → PX4's constant name."""
AUTO_SUB_MODES = {int(m): f"PX4_CUSTOM_SUB_MODE_AUTO_{m.name}" for m in PX4AutoSubMode}
"""PX4 AUTO sub mode number → PX4's constant name."""


def split(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return unpack_custom_mode(custom_mode)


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
    if main == PX4MainMode.AUTO:
        sub_name = AUTO_SUB_MODES.get(sub, f"sub {sub}").removeprefix("PX4_CUSTOM_SUB_MODE_AUTO_")
        return f"{main_name}.{sub_name}"
    return main_name
