"""How a parameter's value rides in PARAM_VALUE / PARAM_SET's float field.

PX4 sends integer parameters *bytewise*: the integer's little-endian bytes reinterpreted as
the IEEE-754 float of the field (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``); ArduPilot
sends an integer's value as a float (``..._PARAM_ENCODE_C_CAST``). Both sides need the same
conversion — the bridge serves PX4's encoding, the agent and the checks read either — so it
lives here, once. Floats (REAL32) are the value itself in both encodings.
"""
from __future__ import annotations

import struct

from .mav_enums import ParamType

__all__ = ["INT_FORMATS", "int32_from_wire", "int32_to_wire", "param_from_wire",
           "param_to_wire"]

INT_FORMATS = {ParamType.UINT8: "<B", ParamType.INT8: "<b", ParamType.UINT16: "<H",
               ParamType.INT16: "<h", ParamType.UINT32: "<I", ParamType.INT32: "<i"}
"""struct formats of the integer MAV_PARAM_TYPEs that fit the field's 4 bytes."""


def param_to_wire(value, param_type: int, bytewise: bool) -> float:
    """A value → the float field. ``bytewise`` (PX4): an integer type's bytes reinterpreted
    (zero-padded to 4); else (ArduPilot) the integer as a float. REAL32: the value."""
    if param_type in INT_FORMATS:
        iv = int(value)
        if bytewise:
            raw = struct.pack(INT_FORMATS[param_type], iv).ljust(4, b"\0")
            return struct.unpack("<f", raw)[0]
        return float(iv)
    return float(value)


def param_from_wire(raw4: bytes, param_type: int, bytewise: bool):
    """The float field's 4 raw bytes (as received: a NaN's payload survives) → int (integer
    types) or float (REAL32)."""
    fmt = INT_FORMATS.get(param_type)
    f = struct.unpack("<f", raw4)[0]
    if fmt is None:
        return f
    if bytewise:
        return struct.unpack(fmt, raw4[:struct.calcsize(fmt)])[0]
    return int(round(f))


def int32_to_wire(value: int) -> float:
    """An INT32 parameter's float field in PX4's bytewise encoding."""
    return param_to_wire(value, ParamType.INT32, True)


def int32_from_wire(wire: float) -> int:
    """The INT32 that a float field carries in PX4's bytewise encoding."""
    return param_from_wire(struct.pack("<f", wire), ParamType.INT32, True)
