"""The MAVLink dialect the agent's link frames, checks and decodes: pymavlink's ``all``.

``all`` is every dialect pymavlink ships, merged: ``common``; ``ardupilotmega`` (ArduPilot's
own messages — AHRS, MEMINFO, … — and what it includes: uAvionix, icarous, cubepilot, …);
``development`` (what PX4 builds with). A packet of any of them passes the parser's CRC
check (its CRC_EXTRA is known) and so counts in the link's sequence accounting: on
ArduPilot a dialect of ``common`` alone dropped a third of the stream as garbage and
reported its sequence numbers as lost. The messages of ``common`` have the same fields and
CRC_EXTRA in ``all`` (tests/e2e/test_link_dialect.py).
"""
from __future__ import annotations

from pymavlink.dialects.v20 import all as mavlink

__all__ = ["CRC_EXTRA", "mavlink"]

CRC_EXTRA: dict[int, int] = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}
"""CRC_EXTRA per message id, for every message of the dialect."""
