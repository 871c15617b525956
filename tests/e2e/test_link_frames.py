"""Camera frames over real UDP: whole frames decode bit-exact; bad ones are dropped by reason."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from pymavlink.dialects.v20 import common as mavlink2

from agent.link import FrameDropReason, LinkConfig, Stream
from agent.link.mavlink_link import MavlinkLink
from tests.mavlink_sender import (Encoder, UdpPeer, encode_depth_png, encode_rgb_jpeg,
                                  frame_packets)

W = H = 84


@pytest.fixture
def link():
    lk = MavlinkLink(LinkConfig(url="udpin:127.0.0.1:0"))
    lk.open()
    yield lk
    lk.close()


@pytest.fixture
def peer(link):
    p = UdpPeer(link.local_address)
    yield p
    p.close()


def noisy_depth(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 20000, size=(H, W), dtype=np.uint16)  # ~28 chunks like the contract


WAIT_S = 30.0
"""How long a test waits for the link's reader thread to hand over what was sent: a bound on a
hang only (each wait returns as soon as it holds), so a busy machine cannot fail a test."""


def wait_until(pred, timeout=WAIT_S):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.005)
    return pred()


def drops(link):
    return link.health().frame_drops


def send_frame(peer, pkts):
    peer.send(b"".join(pkts))


def test_whole_depth_and_rgb_frames_decode_exactly(link, peer):
    enc = Encoder(1, 100)
    depth_mm = noisy_depth(1)
    blob = encode_depth_png(depth_mm)
    assert len(blob) > 20 * 253
    send_frame(peer, frame_packets(enc, "depth", 7, blob, W, H, time_boot_ms=4200))
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=WAIT_S)
    assert f is not None and f.index == 7 and f.time_boot_ms == 4200
    assert f.raw.dtype == np.uint16 and np.array_equal(f.raw, depth_mm)
    assert f.image.dtype == np.float32
    assert np.allclose(f.image, depth_mm.astype(np.float64) * 0.001, atol=1e-6)
    assert f.pose.q_wxyz == (1.0, 0.0, 0.0, 0.0)
    assert f.pose.lat_deg == pytest.approx(47.397742)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:, :, 0] = 200  # red
    rgb[20:40, 30:50] = (0, 0, 255)
    send_frame(peer, frame_packets(enc, "rgb", 3, encode_rgb_jpeg(rgb), W, H))
    g = link.wait_for_frame(Stream.RGB, timeout_s=WAIT_S)
    assert g is not None and g.image.shape == (H, W, 3) and g.image.dtype == np.uint8
    assert abs(int(g.image[5, 5, 0]) - 200) < 8 and g.image[5, 5, 2] < 10  # RGB order
    assert link.health().frames_ok == {Stream.DEPTH: 1, Stream.RGB: 1}
    assert not drops(link)


BAD_CASES = {
    "crc": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H,
                                            url_overrides={"crc": "deadbeef"}),
            FrameDropReason.CRC_MISMATCH),
    "missing_chunk": (lambda enc, blob: (lambda p: p[:5] + p[6:])(
        frame_packets(enc, "depth", 1, blob, W, H)), FrameDropReason.MISSING_CHUNK),
    # a frame may span datagrams: it is cut short by the next message that is not one of its
    # chunks (here the autopilot's SYSTEM_TIME in the same datagram)
    "last_chunk_missing": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H)[:-1]
                           + [Encoder(1, 1).pack(mavlink2.MAVLink_system_time_message(0, 1000))],
                           FrameDropReason.INCOMPLETE),
    "wrong_size": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H,
                                                   handshake_overrides={"size": len(blob) - 1}),
                   FrameDropReason.HANDSHAKE_MISMATCH),
    "wrong_width": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H,
                                                    handshake_overrides={"width": 64}),
                    FrameDropReason.HANDSHAKE_MISMATCH),
    "url_shape_lies": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, 64, 64),
                       FrameDropReason.SHAPE_MISMATCH),
    "wrong_packets": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H,
                                                      handshake_overrides={"packets": 3}),
                      FrameDropReason.HANDSHAKE_MISMATCH),
    "duplicated_seqnr": (lambda enc, blob: (lambda p: p[:6] + [p[5]] + p[6:])(
        frame_packets(enc, "depth", 1, blob, W, H)), FrameDropReason.DUPLICATE_CHUNK),
    "swapped_chunks": (lambda enc, blob: (lambda p: p[:5] + [p[6], p[5]] + p[7:])(
        frame_packets(enc, "depth", 1, blob, W, H)), FrameDropReason.MISSING_CHUNK),
    "duplicated_last_chunk": (lambda enc, blob: (lambda p: p + [p[-1]])(
        frame_packets(enc, "depth", 1, blob, W, H)), FrameDropReason.DUPLICATE_CHUNK),
    "index_mismatch": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H,
                                                       image_index=2),
                       FrameDropReason.INDEX_MISMATCH),
    "stream_mismatch": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H,
                                                        camera_id=2),
                        FrameDropReason.STREAM_MISMATCH),
    "bad_url": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H,
                                                url_overrides={"size": "abc"}),
                FrameDropReason.BAD_URL),
    "handshake_without_capture": (lambda enc, blob: frame_packets(enc, "depth", 1, blob,
                                                                  W, H)[1:],
                                  FrameDropReason.HANDSHAKE_WITHOUT_CAPTURE),
    "missing_handshake": (lambda enc, blob: (lambda p: p[:1] + p[2:])(
        frame_packets(enc, "depth", 1, blob, W, H)), FrameDropReason.MISSING_HANDSHAKE),
    "corrupt_png": (lambda enc, blob: frame_packets(enc, "depth", 1,
                                                    b"\x89PNG" + bytes(600), W, H),
                    FrameDropReason.DECODE_ERROR),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_frames_are_dropped_and_counted(link, peer, case):
    make, reason = BAD_CASES[case]
    enc = Encoder(1, 100)
    blob = encode_depth_png(noisy_depth(2))
    send_frame(peer, make(enc, blob))
    assert wait_until(lambda: drops(link).get(reason, 0) == 1), (case, drops(link))
    assert link.latest_frame(Stream.DEPTH) is None
    assert sum(drops(link).values()) == 1, drops(link)
    # the link keeps working: the next whole frame comes through
    good = noisy_depth(3)
    send_frame(peer, frame_packets(enc, "depth", 9, encode_depth_png(good), W, H))
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=WAIT_S)
    assert f is not None and f.index == 9 and np.array_equal(f.raw, good)


def _mtu_datagrams(pkts: list[bytes], max_bytes: int = 1472) -> list[bytes]:
    """Whole packets packed greedily into datagrams of at most ``max_bytes`` (the bridge's
    real-time packing, as PX4's)."""
    out, cur = [], b""
    for p in pkts:
        if cur and len(cur) + len(p) > max_bytes:
            out.append(cur)
            cur = b""
        cur += p
    return out + [cur]


def _telemetry(n: int = 3) -> list[bytes]:
    ap = Encoder(1, 1)
    return [ap.pack(mavlink2.MAVLink_attitude_message(1000 + i, 0, 0, 0.1, 0, 0, 0))
            for i in range(n)]


def test_frames_spanning_datagrams_are_reassembled(link, peer):
    """Real time: telemetry, a depth and an RGB frame, packed into ≤ 1,472-byte datagrams
    (frames span several; a datagram may hold the end of one frame and the start of the
    next) are reassembled whole and verified (size, packets, CRC-32)."""
    enc = Encoder(1, 100)
    depth_mm = noisy_depth(4)
    rgb = np.random.default_rng(4).integers(0, 256, (H, W, 3), dtype=np.uint8)
    pkts = (_telemetry() + frame_packets(enc, "depth", 1, encode_depth_png(depth_mm), W, H)
            + frame_packets(enc, "rgb", 1, encode_rgb_jpeg(rgb), W, H) + _telemetry(2))
    datagrams = _mtu_datagrams(pkts)
    assert len(datagrams) > 10 and max(len(d) for d in datagrams) <= 1472
    for d in datagrams:
        peer.send(d)
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=WAIT_S)
    g = link.wait_for_frame(Stream.RGB, timeout_s=WAIT_S)
    assert f is not None and f.index == 1 and np.array_equal(f.raw, depth_mm)
    assert g is not None and g.index == 1 and g.image.shape == (H, W, 3)
    assert link.health().frames_ok == {Stream.DEPTH: 1, Stream.RGB: 1}
    assert not drops(link) and link.health().parser.unparsed_bytes == 0


def test_a_lost_middle_datagram_drops_the_frame_and_counts_it(link, peer):
    enc = Encoder(1, 100)
    datagrams = _mtu_datagrams(frame_packets(enc, "depth", 1, encode_depth_png(noisy_depth(5)),
                                             W, H))
    assert len(datagrams) >= 4
    for k, d in enumerate(datagrams):
        if k != 2:  # lost in the network
            peer.send(d)
    assert wait_until(lambda: drops(link).get(FrameDropReason.MISSING_CHUNK) == 1), drops(link)
    time.sleep(0.05)
    assert link.latest_frame(Stream.DEPTH) is None and sum(drops(link).values()) == 1
    # the link keeps working: the next frame, spanning datagrams too, comes through
    good = noisy_depth(6)
    for d in _mtu_datagrams(frame_packets(enc, "depth", 2, encode_depth_png(good), W, H)):
        peer.send(d)
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=WAIT_S)
    assert f is not None and f.index == 2 and np.array_equal(f.raw, good)


def test_a_lost_last_datagram_drops_the_frame_at_the_next_message(link, peer):
    enc = Encoder(1, 100)
    datagrams = _mtu_datagrams(frame_packets(enc, "depth", 1, encode_depth_png(noisy_depth(7)),
                                             W, H))
    for d in datagrams[:-1]:
        peer.send(d)
    time.sleep(0.05)
    assert link.latest_frame(Stream.DEPTH) is None and not drops(link)  # still pending
    peer.send(b"".join(_telemetry(1)))  # the next real-time datagram: telemetry
    assert wait_until(lambda: drops(link).get(FrameDropReason.INCOMPLETE) == 1), drops(link)
    assert link.latest_frame(Stream.DEPTH) is None


def test_chunks_of_the_next_frame_filling_a_lost_gap_fail_the_crc(link, peer):
    """The datagram lost holds the tail of frame A and the capture, handshake and first chunks
    of frame B, so that B's remaining chunks carry exactly the seqnrs A still waits for (the
    image transmission protocol has no image id): A looks complete, and the CRC-32 refuses it.
    Nothing of either frame is handed out; the next frame is."""
    enc = Encoder(1, 100)
    a_blob = encode_depth_png(noisy_depth(8))
    a_blob += bytes(-len(a_blob) % 253)  # no zero padding in A's last chunk: the CRC decides
    a = frame_packets(enc, "depth", 1, a_blob, W, H)
    b = frame_packets(enc, "depth", 2, encode_depth_png(noisy_depth(9)), W, H)
    na, nb, k = len(a) - 2, len(b) - 2, 10
    assert nb >= na > k
    peer.send(b"".join(a[:2 + k]))  # A: capture, handshake, chunks 0..k-1
    # lost: A's chunks k.., B's capture, handshake and chunks 0..k-1
    peer.send(b"".join(b[2 + k:]))  # B's chunks k..: seqnrs k.. as A expects
    good = noisy_depth(10)
    peer.send(b"".join(frame_packets(enc, "depth", 3, encode_depth_png(good), W, H)))
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=WAIT_S)
    assert f is not None and f.index == 3 and np.array_equal(f.raw, good)
    assert drops(link) == {FrameDropReason.CRC_MISMATCH: 1}, drops(link)
    assert link.health().frames_ok == {Stream.DEPTH: 1}


def test_corrupted_chunk_bytes_fail_mavlink_crc_and_drop_frame(link, peer):
    enc = Encoder(1, 100)
    pkts = frame_packets(enc, "depth", 1, encode_depth_png(noisy_depth(5)), W, H)
    bad = bytearray(pkts[8])
    bad[40] ^= 0xFF
    pkts[8] = bytes(bad)
    send_frame(peer, pkts)
    assert wait_until(lambda: drops(link).get(FrameDropReason.MISSING_CHUNK) == 1), drops(link)
    assert link.health().parser.bad_crc >= 1
    assert link.latest_frame(Stream.DEPTH) is None


def test_interleaved_garbage_is_skipped_and_counted(link, peer):
    enc = Encoder(1, 100)
    good = noisy_depth(6)
    pkts = frame_packets(enc, "depth", 4, encode_depth_png(good), W, H)
    rng = np.random.default_rng(0)
    mixed = []
    for p in pkts:
        mixed.append(p)
        mixed.append(bytes(rng.integers(0, 256, 17, dtype=np.uint8)).replace(b"\xfd", b"\x00")
                     .replace(b"\xfe", b"\x00"))
    send_frame(peer, mixed)
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=WAIT_S)
    # every real packet survives its garbage neighbours: the frame is whole and verified
    assert f is not None and np.array_equal(f.raw, good)
    assert link.health().parser.unparsed_bytes >= 17 * len(pkts) - 17


def test_garbage_with_fake_markers_never_yields_a_wrong_frame(link, peer):
    enc = Encoder(1, 100)
    pkts = frame_packets(enc, "depth", 4, encode_depth_png(noisy_depth(7)), W, H)
    pkts[10] = b"\xfd\x20\x00\x00" + os.urandom(40)  # a fake header swallowing a chunk
    send_frame(peer, pkts)
    assert wait_until(lambda: sum(drops(link).values()) >= 1)
    assert link.latest_frame(Stream.DEPTH) is None


def test_random_bytes_do_not_crash(link, peer):
    rng = np.random.default_rng(42)
    for _ in range(300):
        peer.send(bytes(rng.integers(0, 256, int(rng.integers(1, 1500)), dtype=np.uint8)))
    for _ in range(100):  # random bytes right after real headers
        peer.send(b"\xfd" + bytes(rng.integers(0, 256, 300, dtype=np.uint8)))
    enc = Encoder(1, 100)
    good = noisy_depth(8)
    send_frame(peer, frame_packets(enc, "depth", 11, encode_depth_png(good), W, H))
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=WAIT_S)
    assert f is not None and np.array_equal(f.raw, good)
    assert link.health().parser.unparsed_bytes > 0


def test_many_frames_in_order_latest_kept(link, peer):
    enc = Encoder(1, 100)
    imgs = {}
    for i in range(50):
        d = noisy_depth(100 + i)
        imgs[i] = d
        send_frame(peer, frame_packets(enc, "depth", i, encode_depth_png(d), W, H))
    assert wait_until(lambda: link.health().frames_ok.get(Stream.DEPTH, 0) == 50), \
        link.health()
    f = link.latest_frame(Stream.DEPTH)
    assert f.index == 49 and np.array_equal(f.raw, imgs[49])
    # a datagram repeated by the network is not handed out twice
    send_frame(peer, frame_packets(enc, "depth", 49, encode_depth_png(imgs[49]), W, H))
    assert wait_until(lambda: drops(link).get(FrameDropReason.DUPLICATE_FRAME) == 1)
