"""MAVLink's own numbers, read from the ``common`` dialect definition pymavlink ships.

The XML (``pymavlink/dialects/v20/common.xml`` and what it includes) is the source pymavlink's
generated ``common`` module is built from; reading it here gives the same numbers without
importing pymavlink, so that a MAVLink-free part (the bridge's simulation) may use the
contract. ``tests/e2e/test_mavlink_contract.py`` checks that both agree.
"""
from __future__ import annotations

import functools
import importlib.util
import xml.etree.ElementTree as ET
from pathlib import Path

__all__ = ["array_length", "dialect_dir", "enum_entries", "enum_value", "message_id"]

DIALECT = "common.xml"


def dialect_dir() -> Path:
    """The folder of pymavlink's MAVLink 2 dialect definitions (found, not imported)."""
    spec = importlib.util.find_spec("pymavlink")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("pymavlink is not installed: the MAVLink dialect is needed")
    return Path(list(spec.submodule_search_locations)[0]) / "dialects" / "v20"


@functools.lru_cache(maxsize=1)
def _tables() -> tuple[dict[str, dict[str, int]], dict[str, tuple[int, dict[str, str]]]]:
    """(enums: name → {entry: value}, messages: name → (id, {field: type})) of the dialect
    and its includes."""
    enums: dict[str, dict[str, int]] = {}
    messages: dict[str, tuple[int, dict[str, str]]] = {}
    folder = dialect_dir()
    todo, seen = [DIALECT], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        root = ET.parse(folder / name).getroot()
        todo.extend(i.text.strip() for i in root.findall("include") if i.text)
        for e in root.iter("enum"):
            table = enums.setdefault(e.get("name"), {})
            nxt = 0
            for x in e.findall("entry"):
                v = x.get("value")
                value = int(v, 0) if v is not None else nxt
                table[x.get("name")] = value
                nxt = value + 1
        for m in root.iter("message"):
            messages[m.get("name")] = (int(m.get("id")),
                                       {f.get("name"): f.get("type") for f in m.findall("field")})
    return enums, messages


def enum_entries(enum: str) -> dict[str, int]:
    """The entries of a dialect enum, name → value (e.g. ``MAV_RESULT_ACCEPTED`` → 0)."""
    try:
        return dict(_tables()[0][enum])
    except KeyError:
        raise KeyError(f"no enum {enum} in the MAVLink dialect") from None


def enum_value(enum: str, entry: str) -> int:
    """One entry's value (e.g. ``enum_value("MAV_CMD", "MAV_CMD_USER_1")`` → 31010)."""
    try:
        return _tables()[0][enum][entry]
    except KeyError:
        raise KeyError(f"no {entry} in the dialect's {enum}") from None


def message_id(message: str) -> int:
    """A message's id (e.g. ``SYSTEM_TIME`` → 2)."""
    try:
        return _tables()[1][message][0]
    except KeyError:
        raise KeyError(f"no message {message} in the MAVLink dialect") from None


def array_length(message: str, field: str) -> int:
    """The length of an array field (``ENCAPSULATED_DATA.data`` is ``uint8_t[253]`` → 253)."""
    try:
        typ = _tables()[1][message][1][field]
    except KeyError:
        raise KeyError(f"no field {message}.{field} in the MAVLink dialect") from None
    if "[" not in typ:
        raise ValueError(f"{message}.{field} is {typ}, not an array")
    return int(typ[typ.index("[") + 1:typ.index("]")])
