"""Packet encoding and parsing for the bridge, with optional MAVLink 2 signing.

The bridge speaks as two components of one system: the autopilot (compid 1) and the camera
(compid 100); each has its own sequence numbers. Every endpoint gets its own parser (parse
state is per byte stream).
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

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


class SigningKeyError(ValueError):
    """A signing key file that is not 32 raw bytes or 64 hex characters."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a MAVLink 2 signing key: 32 raw bytes, or 64 hexadecimal characters."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key {p}: {exc.strerror}") from None
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    raise SigningKeyError(f"signing key {p}: expected 32 raw bytes or 64 hex characters, got {len(raw)} bytes")


def _signing_timestamp() -> int:
    """MAVLink signing timestamp: 10 µs units since 2015-01-01."""
    return int((time.time() - 1420070400) * 100_000)


class Codec:
    """Encoders for the autopilot and the camera, and parser factory."""

    def __init__(self, sysid: int = 1, signing_key: bytes | None = None) -> None:
        self.sysid = sysid
        self.signing_key = signing_key
        self.autopilot = self._encoder(AUTOPILOT_COMPID)
        self.camera = self._encoder(CAMERA_COMPID)

    def _encoder(self, compid: int) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(None, self.sysid, compid)
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 0
            mav.signing.timestamp = _signing_timestamp()
        return mav

    def parser(self) -> mavlink.MAVLink:
        """A parser for one byte stream. With signing on, unsigned, badly signed and MAVLink 1
        packets come back as BAD_DATA (and are counted by the bridge)."""
        mav = mavlink.MAVLink(None, 255, 0)
        mav.robust_parsing = True
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = False
            mav.signing.allow_unsigned_callback = lambda _mav, _msgid: False
        return mav

    def pack(self, msg, encoder: mavlink.MAVLink | None = None) -> bytes:
        """Encode a message as the autopilot (default) or the given component, advancing that
        component's sequence number (pymavlink's ``pack`` alone does not).

        Without signing, the message's own generated ``pack`` builds the payload and the
        framing (zero truncation, header, CRC) is done here: byte-identical to pymavlink
        (tests/test_codec.py) at about half the cost; with signing it is pymavlink's."""
        enc = encoder or self.autopilot
        if self.signing_key is not None or _mcrf4xx is None:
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


__all__ = ["Codec", "load_signing_key", "SigningKeyError", "AUTOPILOT_COMPID", "CAMERA_COMPID", "x25crc"]
