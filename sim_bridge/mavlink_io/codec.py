"""Packet encoding and parsing for the bridge, with optional MAVLink 2 signing.

The bridge speaks as two components of one system: the autopilot (compid 1) and the camera
(compid 100); each has its own sequence numbers. Every endpoint gets its own parser (parse
state is per byte stream).
"""

from __future__ import annotations

import hashlib
import hmac
import struct

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from mavlink_contract.signing import (SigningKeyError, load_signing_key, sign_outgoing,
                                      signing_timestamp_now)

AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
CAMERA_COMPID = mavlink.MAV_COMP_ID_CAMERA

_ENCAP_ID = mavlink.MAVLINK_MSG_ID_ENCAPSULATED_DATA
_ENCAP_CRC_EXTRA = mavlink.MAVLink_encapsulated_data_message.crc_extra
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def _payload_only(mav, crc_extra, payload, force_mavlink1=False):
    """Stands in for ``MAVLink_message._pack``: hands back the payload bytes unframed."""
    return payload

try:  # fastcrc is a dependency; pymavlink uses it too
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc missing: fall back to pymavlink's CRC
    _mcrf4xx = None


NEW_STREAM_MAX_AGE = 6_000_000
"""A new signed stream whose first timestamp is more than this behind the local timestamp
(10 µs units: 60 s) is refused, as the signing spec says."""


MAX_SIGNING_STREAMS = 64
"""The most signing streams (link id, sysid, compid) the replay table holds; a packet that
would open another one is refused (counted as ``streams_full``), as the MAVLink C library
does with its fixed table (``MAVLINK_MAX_SIGNING_STREAMS``, 16). Without a bound, a key holder
sending from random ids grew the table — and the bridge — without end (bench/fuzz.py: 2²⁴
possible streams per link id)."""


class ReplayGuard:
    """The receive side of MAVLink 2 signing for one bridge: the last accepted timestamp of
    each stream (link id, sysid, compid) and the local timestamp.

    Shared by every parser of a :class:`Codec` (every endpoint, and a parser rebuilt after an
    error), so a packet accepted once is refused everywhere afterwards. A stream's timestamp is
    recorded only after its signature verified: a forged packet changes nothing. The local
    timestamp is the clock's (never behind the newest accepted timestamp): a new stream older
    than :data:`NEW_STREAM_MAX_AGE` — a replay from an earlier run — is refused. The table holds
    at most ``max_streams`` streams; a packet that would open one more is refused.
    """

    def __init__(self, key: bytes, max_streams: int = MAX_SIGNING_STREAMS) -> None:
        self.key = key
        self.streams: dict[tuple[int, int, int], int] = {}
        self.max_streams = max_streams
        self.newest = 0
        self.bad_signature = 0
        self.replayed = 0
        self.stale_stream = 0
        self.streams_full = 0

    def local_timestamp(self) -> int:
        return max(signing_timestamp_now(), self.newest)

    def check(self, msgbuf, sysid: int, compid: int) -> bool:
        """True if the signed packet ``msgbuf`` (whole, signature last) is authentic and new."""
        if len(msgbuf) < 13:
            self.bad_signature += 1
            return False
        h = hashlib.sha256(self.key)
        h.update(msgbuf[:-6])
        if not hmac.compare_digest(h.digest()[:6], bytes(msgbuf[-6:])):
            self.bad_signature += 1
            return False
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (link_id, sysid, compid)
        last = self.streams.get(stream)
        if last is None:
            if timestamp + NEW_STREAM_MAX_AGE < self.local_timestamp():
                self.stale_stream += 1
                return False
            if len(self.streams) >= self.max_streams:
                self.streams_full += 1
                return False
        elif timestamp <= last:
            self.replayed += 1
            return False
        self.streams[stream] = timestamp
        self.newest = max(self.newest, timestamp)
        return True


class _SignedParser(mavlink.MAVLink):
    """pymavlink's parser with the signature checked by a :class:`ReplayGuard` (pymavlink
    2.4.50 records a stream's timestamp before it compares the signature, so one forged packet
    with a future timestamp would lock the real client out of its stream)."""

    def __init__(self, guard: ReplayGuard) -> None:
        super().__init__(None, 255, 0)
        self.replay_guard = guard

    def check_signature(self, msgbuf, srcSystem, srcComponent):  # pymavlink's signature
        ok = self.replay_guard.check(msgbuf, srcSystem, srcComponent)
        if ok:
            self.signing.timestamp = self.replay_guard.newest
        return ok


class Codec:
    """Encoders for the autopilot and the camera, and parser factory."""

    def __init__(self, sysid: int = 1, signing_key: bytes | None = None) -> None:
        self.sysid = sysid
        self.signing_key = signing_key
        self.replay_guard = ReplayGuard(signing_key) if signing_key is not None else None
        self.autopilot = self._encoder(AUTOPILOT_COMPID)
        self.camera = self._encoder(CAMERA_COMPID)

    def _encoder(self, compid: int) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(None, self.sysid, compid)
        if self.signing_key is not None:
            sign_outgoing(mav, self.signing_key)
        return mav

    def parser(self) -> mavlink.MAVLink:
        """A parser for one byte stream. With signing on, unsigned, badly signed, replayed
        (timestamp not newer than the stream's last) and stale (a new stream more than 60 s
        behind the local clock) packets and MAVLink 1 come back as BAD_DATA ("Invalid
        signature", counted by the bridge). Every parser of this codec shares one
        :class:`ReplayGuard`, so a parser made anew after an error keeps the replay state."""
        if self.signing_key is None:
            mav = mavlink.MAVLink(None, 255, 0)
        else:
            mav = _SignedParser(self.replay_guard)
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = False
            mav.signing.timestamp = self.replay_guard.local_timestamp()
            mav.signing.allow_unsigned_callback = lambda _mav, _msgid: False
        mav.robust_parsing = True
        return mav

    def pack(self, msg, encoder: mavlink.MAVLink | None = None) -> bytes:
        """Encode a message as the autopilot (default) or the given component, advancing that
        component's sequence number (pymavlink's ``pack`` alone does not).

        Without signing, the message's own generated ``pack`` builds the payload and the
        framing (zero truncation, header, CRC) is done here: byte-identical to pymavlink
        (tests/unit/test_codec.py) at about half the cost; with signing it is pymavlink's."""
        enc = encoder or self.autopilot
        if self.signing_key is not None:
            # the outgoing timestamp follows the clock (pymavlink only adds 1 per packet): a
            # client that connects later refuses a stream more than a minute behind its clock
            enc.signing.timestamp = max(enc.signing.timestamp, signing_timestamp_now())
            data = msg.pack(enc)
        elif _mcrf4xx is None:
            data = msg.pack(enc)
        else:
            msg._pack = _payload_only  # instance attribute: the generated pack returns the payload
            try:
                payload = msg.pack(enc)
            finally:
                del msg._pack
            payload = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 zero truncation, ≥ 1 byte
            mid = msg._header.msgId  # not msg.id: STATUSTEXT has a field named "id"
            header = _HEADER.pack(0xFD, len(payload), 0, 0, enc.seq, enc.srcSystem,
                                  enc.srcComponent, mid & 0xFFFF, mid >> 16)
            crc = _mcrf4xx(bytes((msg.crc_extra,)), _mcrf4xx(payload, _mcrf4xx(header[1:], 0xFFFF)))
            data = header + payload + _CRC.pack(crc)
        enc.seq = (enc.seq + 1) & 0xFF
        enc.total_packets_sent += 1
        return data

    def pack_encapsulated(self, chunks: list[bytes]) -> bytes:
        """ENCAPSULATED_DATA packets, seqnr 0…n−1, as the camera, concatenated.

        Without signing this is a direct struct/CRC encoder, byte-identical to pymavlink's
        (tested) and about 8× faster; with signing it goes through pymavlink.
        """
        enc = self.camera
        if self.signing_key is not None or _mcrf4xx is None:
            return b"".join(
                self.pack(mavlink.MAVLink_encapsulated_data_message(i, chunk.ljust(253, b"\0")), enc)
                for i, chunk in enumerate(chunks)
            )
        out = bytearray()
        sysid, compid = enc.srcSystem, enc.srcComponent
        seq = enc.seq
        extra = bytes((_ENCAP_CRC_EXTRA,))
        for i, chunk in enumerate(chunks):
            payload = struct.pack("<H", i) + chunk
            # MAVLink 2 truncates trailing zero bytes of the payload (at least one byte stays).
            payload = payload.rstrip(b"\0") or b"\0"
            header = _HEADER.pack(0xFD, len(payload), 0, 0, seq, sysid, compid, _ENCAP_ID & 0xFFFF, _ENCAP_ID >> 16)
            crc = _mcrf4xx(extra, _mcrf4xx(payload, _mcrf4xx(header[1:], 0xFFFF)))
            out += header
            out += payload
            out += struct.pack("<H", crc)
            seq = (seq + 1) & 0xFF
        n = len(chunks)
        enc.seq = seq
        enc.total_packets_sent += n
        enc.total_bytes_sent += len(out)
        return bytes(out)


__all__ = ["Codec", "ReplayGuard", "load_signing_key", "SigningKeyError", "AUTOPILOT_COMPID", "CAMERA_COMPID", "x25crc"]
