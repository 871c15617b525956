"""Parameters over MAVLink (PARAM_REQUEST_READ / PARAM_SET → PARAM_VALUE), PX4 or ArduPilot.

PX4 sends integer parameters *bytewise* in PARAM_VALUE's float field (the integer's bytes
reinterpreted); ArduPilot sends their value as a float. Values are kept as the 4 raw bytes
they arrived in and decoded by type when asked for.
"""
from __future__ import annotations

import struct
from collections.abc import Callable

from mavlink_contract.param_encoding import param_from_wire, param_to_wire

from .base import ParamError

__all__ = ["ParamClient", "ParamTable", "param_from_wire", "param_to_wire"]

class ParamTable:
    """The PARAM_VALUEs received: by name, the 4 raw value bytes, type, index and count (the
    latest of each, until a request clears it); and every type learned."""

    def __init__(self) -> None:
        self._values: dict[str, tuple[bytes, int, int, int]] = {}
        self.types: dict[str, int] = {}

    def on_value(self, m, payload) -> None:
        """A decoded PARAM_VALUE ``m`` and its payload bytes (param_value is the first 4)."""
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
        raw = bytes(payload[0:4]).ljust(4, b"\0")
        self._values[name] = (raw, m.param_type, m.param_index, m.param_count)
        self.types[name] = m.param_type

    def forget(self, name: str) -> None:
        """Drop the value of ``name`` (before asking for it again)."""
        self._values.pop(name, None)

    def get(self, name: str):
        """(raw4, type, index, count) of ``name`` since it was last forgotten, or None."""
        return self._values.get(name)


class ParamClient:
    """Reads and writes parameters with retries.

    ``send_read(name)`` and ``send_set(name, wire_value, type)`` put the request on the wire;
    ``wait(predicate, timeout_s)`` waits until the reader made ``predicate()`` truthy and
    returns its value (None on timeout); ``lock`` guards ``table``; ``bytewise()`` says how
    integers travel; ``last_text()`` is the vehicle's latest STATUSTEXT (for errors)."""

    def __init__(self, table: ParamTable, lock, send_read: Callable[[str], None],
                 send_set: Callable[[str, float, int], None],
                 wait: Callable, bytewise: Callable[[], bool],
                 last_text: Callable[[], str]) -> None:
        self.table = table
        self._lock = lock
        self._send_read = send_read
        self._send_set = send_set
        self._wait = wait
        self._bytewise = bytewise
        self._last_text = last_text

    def get(self, name: str, timeout_s: float, retries: int):
        """The value of ``name`` (int for integer types, float otherwise); ParamError when no
        PARAM_VALUE came after 1 + ``retries`` requests of ``timeout_s`` each."""
        table = self.table
        for _ in range(1 + retries):
            with self._lock:
                table.forget(name)
            self._send_read(name)
            with self._lock:
                got = self._wait(lambda: table.get(name), timeout_s)
            if got is not None:
                raw, ptype, _, _ = got
                return param_from_wire(raw, ptype, self._bytewise())
        raise ParamError(f"parameter {name!r}: no PARAM_VALUE")

    def set(self, name: str, value, param_type: int | None, timeout_s: float, retries: int):
        """Write ``name`` and check the echoed PARAM_VALUE; returns the new value. The type
        defaults to the one learned by an earlier read (read first if unknown)."""
        table = self.table
        if param_type is None:
            param_type = table.types.get(name)
            if param_type is None:
                self.get(name, timeout_s, retries)
                param_type = table.types[name]
        bytewise = self._bytewise()
        wire = param_to_wire(value, param_type, bytewise)
        for _ in range(1 + retries):
            with self._lock:
                table.forget(name)
            self._send_set(name, wire, param_type)
            with self._lock:
                got = self._wait(lambda: table.get(name), timeout_s)
            if got is not None:
                actual = param_from_wire(got[0], got[1], bytewise)
                want = param_from_wire(struct.pack("<f", wire), param_type, bytewise)
                if actual != want:
                    raise ParamError(f"parameter {name!r} not set: asked {value}, is {actual}"
                                     f" ({self._last_text()})")
                return actual
        raise ParamError(f"parameter {name!r}: no PARAM_VALUE after PARAM_SET")
