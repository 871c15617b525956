"""Turning a checked MAVLink packet into a pymavlink message object, without re-checking it.

pymavlink's ``MAVLink.decode`` re-parses the header, re-computes the CRC and re-derives the
field layout for every packet. The link's own parser (:mod:`agent.link.parser`) has already
framed the packet and checked its CRC (and signature), so :class:`MessageDecoder` only
unpacks the payload, using a layout planned once per message id. The result is the same
object pymavlink's decoder builds — same class, fields, string termination, arrays and
header — which tests/unit/test_link_decode.py checks for every message of the common dialect.
"""
from __future__ import annotations

from .dialect import mavlink as mavlink2


class _Plan:
    __slots__ = ("cls", "unpacker", "size", "index", "arrays", "strings")

    def __init__(self, cls) -> None:
        self.cls = cls
        self.unpacker = cls.unpacker
        self.size = cls.unpacker.size
        orders, lengths = cls.orders, cls.lengths
        zero = cls.unpacker.unpack(bytes(self.size))
        if sum(lengths) == len(lengths):  # no arrays: one struct item per field
            self.index = [orders[i] for i in range(len(orders))]
            self.arrays = None
            items = [zero[j] for j in self.index]
        else:  # (start, length, is_scalar) per field, in constructor order
            self.index = None
            self.arrays = []
            items = []
            for i in range(len(orders)):
                o = orders[i]
                n = lengths[o]
                tip = sum(lengths[:o])
                scalar = n == 1 or isinstance(zero[tip], bytes)
                self.arrays.append((tip, n, scalar))
                items.append(zero[tip])
        self.strings = tuple(i for i, v in enumerate(items) if isinstance(v, bytes))


class MessageDecoder:
    """Decodes checked MAVLink 2 / 1 packets of the link's dialect (:mod:`.dialect`) into
    message objects."""

    def __init__(self) -> None:
        self._plans: dict[int, _Plan] = {}

    def decode(self, msgid: int, payload, seq: int, sysid: int, compid: int,
               incompat_flags: int = 0, compat_flags: int = 0, crc: int = 0,
               signed_ok: bool = False, link_id: int | None = None, packet=None):
        """``payload``: the packet's (possibly zero-truncated) payload bytes. Raises KeyError
        for a message id outside the dialect and struct.error for a malformed payload."""
        plan = self._plans.get(msgid)
        if plan is None:
            plan = self._plans[msgid] = _Plan(mavlink2.mavlink_map[msgid])
        mlen = len(payload)
        size = plan.size
        if mlen < size:
            buf = bytes(payload) + bytes(size - mlen)
        elif mlen > size:
            buf = bytes(payload[:size])
        else:
            buf = payload
        t = plan.unpacker.unpack(buf)
        if plan.index is not None:
            fields = [t[j] for j in plan.index]
        else:
            fields = [t[tip] if scalar else list(t[tip:tip + n]) for tip, n, scalar in plan.arrays]
        for i in plan.strings:
            fields[i] = fields[i].rstrip(b"\x00")
        m = plan.cls(*fields)
        m._signed = signed_ok
        if signed_ok and link_id is not None:
            m._link_id = link_id
        if packet is not None:
            m._msgbuf = bytearray(packet)
        m._crc = crc
        m._header = mavlink2.MAVLink_header(msgid, incompat_flags, compat_flags, mlen, seq,
                                            sysid, compid)
        return m
