"""The link's MAVLink framing: v1 and v2 packets out of datagrams or a byte stream, checked.

Per packet: framing, CRC-16 (fastcrc, with the CRC_EXTRA of :mod:`.dialect`: common,
ArduPilot's and PX4's messages), and with a signing key
the MAVLink 2 signature (compared in constant time) and its replay protection (a timestamp must grow per
(link id, sysid, compid)). Each good packet goes to a callback as memoryviews into the
received data; nothing is decoded here. What is not a good packet is counted.
"""
from __future__ import annotations

import hashlib
import hmac
from collections.abc import Callable

from fastcrc.crc16 import mcrf4xx
from .dialect import CRC_EXTRA as _CRC_EXTRA

__all__ = ["PacketCallback", "PacketParser", "SignatureVerifier"]

_MAGIC_V2 = 0xFD
_MAGIC_V1 = 0xFE
_SIGNATURE_BYTES = 13  # link id, 6-byte timestamp, 6-byte truncated SHA-256

PacketCallback = Callable[[int, int, int, int, memoryview, memoryview], None]
"""``on_packet(msgid, sysid, compid, seq, packet, payload)``: ``packet`` is the whole packet
(header to CRC, and signature), ``payload`` its (possibly zero-truncated) payload; both are
views of the received data, valid during the call."""


class SignatureVerifier:
    """MAVLink 2 signature check with replay protection, for one secret key."""

    def __init__(self, key: bytes) -> None:
        self.key = key
        self._last_ts: dict[tuple[int, int, int], int] = {}

    def check(self, mv: memoryview, i: int, end: int, sysid: int, compid: int) -> str | None:
        """None for a packet (``mv[i:end]``, signed) with a good signature and a timestamp
        newer than the last of its (link id, sysid, compid); else the counter to bump:
        ``bad_signature`` or ``replayed``."""
        h = hashlib.sha256(self.key)
        h.update(mv[i:end - 6])
        if not hmac.compare_digest(h.digest()[:6], bytes(mv[end - 6:end])):
            return "bad_signature"
        k = (mv[end - 13], sysid, compid)
        ts = int.from_bytes(mv[end - 12:end - 6], "little")
        last = self._last_ts.get(k)
        if last is not None and ts <= last:
            return "replayed"
        self._last_ts[k] = ts
        return None


class PacketParser:
    """Finds and checks packets; hands each good one to ``on_packet``.

    ``key``: the signing key (None: signing off, every packet with a good CRC is taken);
    with a key, unsigned packets (MAVLink 1 included) are rejected unless
    ``accept_unsigned``. ``counters``: packets_ok, bad_crc, unparsed_bytes (garbage,
    truncated packets, unknown message ids; bytes), bad_signature, unsigned_rejected,
    replayed. Not thread-safe.
    """

    def __init__(self, on_packet: PacketCallback, key: bytes | None = None,
                 accept_unsigned: bool = False) -> None:
        self._on_packet = on_packet
        self._verifier = SignatureVerifier(key) if key is not None else None
        self._accept_unsigned = accept_unsigned
        self._leftover = b""
        self.counters = dict(packets_ok=0, bad_crc=0, unparsed_bytes=0, bad_signature=0,
                             unsigned_rejected=0, replayed=0)

    def feed(self, data: bytes, datagram: bool) -> None:
        """Parse ``data``: one whole datagram (``datagram``: a packet cut at its end is
        garbage) or the next chunk of a byte stream (a packet cut at its end waits for the
        next chunk)."""
        if self._leftover:
            data = self._leftover + data
            self._leftover = b""
        mv = memoryview(data)
        n = len(data)
        i = 0
        ps = self.counters
        verifier = self._verifier
        on_packet = self._on_packet
        while i < n:
            b0 = data[i]
            if b0 == _MAGIC_V2:
                hdr = 10
            elif b0 == _MAGIC_V1:
                hdr = 6
            else:
                j1 = data.find(b"\xfd", i)
                j2 = data.find(b"\xfe", i)
                j = min(j for j in (j1, j2, n) if j >= 0)
                ps["unparsed_bytes"] += j - i
                i = j
                continue
            if i + hdr + 2 > n:  # not even a header and a CRC
                if datagram:
                    ps["unparsed_bytes"] += n - i
                else:
                    self._leftover = bytes(data[i:])
                break
            plen = data[i + 1]
            end_crc = i + hdr + plen
            if hdr == 10:
                inc = data[i + 2]
                signed = inc & 1
                end = end_crc + 2 + (_SIGNATURE_BYTES if signed else 0)
            else:
                inc = signed = 0
                end = end_crc + 2
            if end > n:
                if not datagram:
                    self._leftover = bytes(data[i:])
                    break
                ps["unparsed_bytes"] += 1
                i += 1
                continue
            if hdr == 10:
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                at = i + 4  # seq, sysid, compid
            else:
                msgid = data[i + 5]
                at = i + 2
            extra = _CRC_EXTRA.get(msgid)
            if extra is None or inc & 0xFE:  # unknown message, or incompatibility flags
                ps["unparsed_bytes"] += 1
                i += 1
                continue
            crc = mcrf4xx(bytes((extra,)), mcrf4xx(mv[i + 1:end_crc]))
            if crc != (data[end_crc] | (data[end_crc + 1] << 8)):
                ps["bad_crc"] += 1
                i += 1
                continue
            if verifier is not None:
                if signed:
                    bad = verifier.check(mv, i, end, data[at + 1], data[at + 2])
                    if bad is not None:
                        ps[bad] += 1
                        i = end
                        continue
                elif not self._accept_unsigned:
                    ps["unsigned_rejected"] += 1
                    i = end
                    continue
            ps["packets_ok"] += 1
            on_packet(msgid, data[at + 1], data[at + 2], data[at], mv[i:end], mv[i + hdr:end_crc])
            i = end
