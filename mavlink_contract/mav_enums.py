"""Typed views of MAVLink's own enums, built from the ``common`` dialect's enum tables.

No value here is typed by hand: each IntEnum is generated from the dialect (:mod:`.dialect`;
member names without the enum's prefix), so the bridge and the agent read the numbers the
dialect defines. The only additions are named below with the reason.
"""
from __future__ import annotations

import enum

from .dialect import enum_entries

__all__ = ["AutopilotType", "CommandResult", "LandedState", "ParamType", "Severity",
           "SystemStatus", "dialect_enum"]


def dialect_enum(cls_name: str, mav_enum: str, doc: str,
                 extra: dict[str, int] | None = None) -> type[enum.IntEnum]:
    """An IntEnum named ``cls_name`` with the members of the dialect's enum ``mav_enum``
    (``MAV_RESULT_ACCEPTED`` → ``ACCEPTED``). ``extra``: members the installed dialect may
    lack (added only when neither the name nor the value is there already)."""
    prefix = mav_enum + "_"
    members: dict[str, int] = {}
    for name, value in enum_entries(mav_enum).items():
        members[name[len(prefix):] if name.startswith(prefix) else name] = value
    for name, value in (extra or {}).items():
        if name not in members and value not in members.values():
            members[name] = value
    cls = enum.IntEnum(cls_name, sorted(members.items(), key=lambda kv: kv[1]),
                       module=__name__)
    cls.__doc__ = doc
    return cls


CommandResult = dialect_enum(
    "CommandResult", "MAV_RESULT",
    "MAV_RESULT of a COMMAND_ACK. UNKNOWN (255) is not MAVLink's: the agent's name for a value "
    "outside this table (and the MAVSDK backend's for any other failure).",
    # newer MAVLink than pymavlink 2.4's common.xml: a PX4 or ArduPilot may send them already
    extra={"CANCELLED": 6, "COMMAND_UNSUPPORTED_MAV_FRAME": 9, "UNKNOWN": 255})

Severity = dialect_enum("Severity", "MAV_SEVERITY", "MAV_SEVERITY of a STATUSTEXT.")

LandedState = dialect_enum("LandedState", "MAV_LANDED_STATE",
                           "MAV_LANDED_STATE of EXTENDED_SYS_STATE.")

SystemStatus = dialect_enum("SystemStatus", "MAV_STATE", "MAV_STATE of HEARTBEAT.system_status.")

AutopilotType = dialect_enum("AutopilotType", "MAV_AUTOPILOT",
                             "MAV_AUTOPILOT of HEARTBEAT.autopilot.")

ParamType = dialect_enum("ParamType", "MAV_PARAM_TYPE",
                         "MAV_PARAM_TYPE of PARAM_VALUE / PARAM_SET.")
