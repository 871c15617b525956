"""Camera frames over real UDP: whole frames decode bit-exact; bad ones are dropped by reason."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from agent.link import FrameDropReason, LinkConfig, Stream
from agent.link.pymavlink_link import PymavlinkLink
from tests.mavlink_sender import (Encoder, UdpPeer, encode_depth_png, encode_rgb_jpeg,
                                  frame_packets)

W = H = 84


@pytest.fixture
def link():
    lk = PymavlinkLink(LinkConfig(url="udpin:127.0.0.1:0"))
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


def wait_until(pred, timeout=2.0):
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
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=2.0)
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
    g = link.wait_for_frame(Stream.RGB, timeout_s=2.0)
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
    "last_chunk_missing": (lambda enc, blob: frame_packets(enc, "depth", 1, blob, W, H)[:-1],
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
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=2.0)
    assert f is not None and f.index == 9 and np.array_equal(f.raw, good)


def test_frame_split_over_two_datagrams_is_dropped(link, peer):
    enc = Encoder(1, 100)
    pkts = frame_packets(enc, "depth", 1, encode_depth_png(noisy_depth(4)), W, H)
    peer.send(b"".join(pkts[:10]))
    peer.send(b"".join(pkts[10:]))
    assert wait_until(lambda: drops(link).get(FrameDropReason.INCOMPLETE) == 1)
    time.sleep(0.05)
    assert link.latest_frame(Stream.DEPTH) is None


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
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=2.0)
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
    f = link.wait_for_frame(Stream.DEPTH, timeout_s=3.0)
    assert f is not None and np.array_equal(f.raw, good)
    assert link.health().parser.unparsed_bytes > 0


def test_many_frames_in_order_latest_kept(link, peer):
    enc = Encoder(1, 100)
    imgs = {}
    for i in range(50):
        d = noisy_depth(100 + i)
        imgs[i] = d
        send_frame(peer, frame_packets(enc, "depth", i, encode_depth_png(d), W, H))
    assert wait_until(lambda: link.health().frames_ok.get(Stream.DEPTH, 0) == 50, 5.0), \
        link.health()
    f = link.latest_frame(Stream.DEPTH)
    assert f.index == 49 and np.array_equal(f.raw, imgs[49])
    # a datagram repeated by the network is not handed out twice
    send_frame(peer, frame_packets(enc, "depth", 49, encode_depth_png(imgs[49]), W, H))
    assert wait_until(lambda: drops(link).get(FrameDropReason.DUPLICATE_FRAME) == 1)
