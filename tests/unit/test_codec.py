"""The bridge's packet encoder is byte-identical to pymavlink's for every message it sends."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.mavlink_io.codec import Codec


def _messages():
    q = [math.cos(0.3), 0.0, 0.1, math.sin(0.3)]
    return [
        mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3),
        mavlink.MAVLink_attitude_message(1234, 0.01, -0.02, 1.5, 0.0, 0.1, -0.3),
        mavlink.MAVLink_attitude_quaternion_message(1234, *q, 0.0, 0.0, 0.0, [0.0] * 4),
        mavlink.MAVLink_local_position_ned_message(5678, 1.0, -2.0, -3.0, 0.5, 0.0, 0.0),
        mavlink.MAVLink_global_position_int_message(5678, 473977418, 85455938, 488000, 3000,
                                                    0, 0, 0, 9000),
        mavlink.MAVLink_system_time_message(1767225600000000, 1000),
        mavlink.MAVLink_system_time_message(0, 0),  # an all-zero payload keeps one byte
        mavlink.MAVLink_statustext_message(4, b"Setpoint rejected: non-finite"),
        mavlink.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190),
        mavlink.MAVLink_collision_message(0, 7, 1, 2, 0.0, 0.0, 0.0),
        mavlink.MAVLink_camera_image_captured_message(
            1000, 1767225600000000, 2, 473977418, 85455938, 488000, 3000, q, 17, 1,
            b"kestrel:frame?stream=rgb&index=17&enc=jpeg&w=160&h=160&size=3528&crc=0badf00d"),
        mavlink.MAVLink_data_transmission_handshake_message(0, 3528, 160, 160, 14, 253, 90),
        mavlink.MAVLink_encapsulated_data_message(3, bytes(range(200)) + bytes(53)),
        mavlink.MAVLink_param_value_message(b"MIS_TAKEOFF_ALT", 2.5, 9, 20, 3),
    ]


@pytest.mark.parametrize("compid_attr", ["autopilot", "camera"])
def test_fast_pack_matches_pymavlink_with_sequence_numbers(compid_attr):
    codec = Codec(sysid=1)
    ref = mavlink.MAVLink(None, 1, getattr(codec, compid_attr).srcComponent)
    enc = getattr(codec, compid_attr)
    for _ in range(20):  # wraps the 8-bit sequence number over the run below
        for m in _messages():
            want = m.pack(ref)
            ref.seq = (ref.seq + 1) & 0xFF
            assert codec.pack(m, enc) == want, m.get_type()
    # and the message object is left as it was: pymavlink still packs it the same afterwards
    m, fresh = _messages()[1], _messages()[1]
    codec.pack(m)
    r1, r2 = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 1, 1)
    assert m.pack(r1) == fresh.pack(r2) and "_pack" not in vars(m)


def _pymavlink_encapsulated(ref, data: bytes) -> bytes:
    want = b""
    for i in range(0, len(data), 253):
        chunk = data[i:i + 253].ljust(253, b"\0")
        want += mavlink.MAVLink_encapsulated_data_message(i // 253, chunk).pack(ref)
        ref.seq = (ref.seq + 1) & 0xFF
    return want


@pytest.mark.parametrize("size", [0, 1, 253, 254, 253 * 3 + 17, 253 * 300 + 100])
def test_fast_encapsulated_matches_pymavlink(size):
    """Every packet byte for byte: sequence numbers wrapping, seqnr past 255, all-zero
    chunks whose payload truncates to one or two bytes, a zero-padded last chunk."""
    rng = np.random.default_rng(size)
    data = bytearray(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
    for k in (0, 1, 2, 256, 257, 299):  # all-zero chunks (payload = seqnr bytes, truncated)
        data[k * 253:(k + 1) * 253] = bytes(len(data[k * 253:(k + 1) * 253]))
    if size > 40:
        data[-40:] = bytes(40)  # trailing zeros inside the last chunk
    data = bytes(data)
    codec = Codec(sysid=1)
    codec.camera.seq = 250
    ref = mavlink.MAVLink(None, 1, codec.camera.srcComponent)
    ref.seq = 250
    want = _pymavlink_encapsulated(ref, data)
    chunks = [data[i:i + 253] for i in range(0, len(data), 253)]
    assert codec.pack_encapsulated(chunks) == want
    assert codec.camera.seq == ref.seq
    assert codec.pack_encapsulated(chunks) == _pymavlink_encapsulated(ref, data)  # seq carries on


def test_signed_pack_goes_through_pymavlink_and_parses():
    key = bytes(range(32))
    codec = Codec(sysid=1, signing_key=key)
    data = codec.pack(_messages()[1])
    assert data[2] & 1  # signed flag
    parser = codec.parser()
    parser.signing.allow_unsigned_callback = None
    msgs = parser.parse_buffer(data)
    assert msgs and msgs[0].get_type() == "ATTITUDE"
