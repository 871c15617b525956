"""The link's message decoder builds the same objects as pymavlink's, for every message of
the link's dialect — common, ArduPilot's and PX4's — (random payloads, truncated ones, strings,
arrays)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agent.link.decode import MessageDecoder
from agent.link.dialect import mavlink as mavlink2  # all: common, ArduPilot, PX4


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b and type(a) is type(b)


def _packet(mav, cls, payload: bytes) -> bytearray:
    """Frame ``payload`` (already truncated) as a MAVLink 2 packet with pymavlink's CRC."""
    msg = cls.__new__(cls)
    mavlink2.MAVLink_message.__init__(msg, cls.id, cls.msgname)
    return bytearray(mavlink2.MAVLink_message._pack(msg, mav, cls.crc_extra, payload))


@pytest.mark.parametrize("trial", range(4))
def test_every_message_of_the_dialect_decodes_like_pymavlink(trial):
    rng = np.random.default_rng(trial)
    dec, ref = MessageDecoder(), mavlink2.MAVLink(None)
    mav = mavlink2.MAVLink(None, 7, 42)
    mav.seq = 200 + trial
    checked = 0
    for msgid, cls in sorted(mavlink2.mavlink_map.items()):
        size = cls.unpacker.size
        payload = bytes(rng.integers(0, 256, size, dtype=np.uint8))
        if trial % 2:  # zero tail: MAVLink 2 truncates it on the wire
            cut = int(rng.integers(1, size + 1))
            payload = payload[:cut] + bytes(size - cut)
        wire = payload.rstrip(b"\0") or b"\0"
        pkt = _packet(mav, cls, wire)
        want = ref.decode(bytearray(pkt))
        got = dec.decode(msgid, memoryview(pkt)[10:-2], pkt[4], pkt[5], pkt[6], pkt[2], pkt[3],
                         pkt[-2] | (pkt[-1] << 8), packet=pkt)
        assert type(got) is type(want)
        for name in want.get_fieldnames():
            assert _same(getattr(got, name), getattr(want, name)), (want.get_type(), name)
        assert (got.get_srcSystem(), got.get_srcComponent(), got.get_seq(), got.get_msgId()) == \
            (7, 42, 200 + trial, msgid)
        assert got.get_crc() == want.get_crc() and got.get_msgbuf() == want.get_msgbuf()
        checked += 1
    assert checked == len(mavlink2.mavlink_map) > 300


def test_unknown_id_raises():
    dec = MessageDecoder()
    with pytest.raises(KeyError):
        dec.decode(999_999, b"\x01", 0, 1, 1)
