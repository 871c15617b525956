"""Camera frames over the image transmission protocol, reassembled by a plain pymavlink client:
every frame verifies (index, size, packets, CRC-32) and decodes to the right depth image."""

from __future__ import annotations

import socket
import time
import urllib.parse
import zlib

import cv2
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.sim_reset import SIM_RESET_COMMAND, StartState, encode_sim_reset

from sim_bridge.bridge import Bridge, reply_datagrams
from sim_bridge.config import BridgeConfig, ClockMode
from sim_bridge.mavlink_io.frames import FrameEncoding, FrameStream
from tests.gcs import BridgeProcess, Gcs


def _frames(reply: dict) -> list[tuple[dict, object, bytes]]:
    """(url fields, handshake, payload) per frame, in arrival order, from one step reply."""
    caps = reply["CAMERA_IMAGE_CAPTURED"]
    hss = reply["DATA_TRANSMISSION_HANDSHAKE"]
    chunks = reply["ENCAPSULATED_DATA"]
    out, k = [], 0
    for cap, hs in zip(caps, hss):
        q = dict(urllib.parse.parse_qsl(cap.file_url.split("?", 1)[1]))
        part = chunks[k:k + hs.packets]
        k += hs.packets
        assert [c.seqnr for c in part] == list(range(hs.packets))
        data = b"".join(bytes(c.data) for c in part)[: hs.size]
        out.append((q, hs, data, cap))
    return out


def test_frames_verify_and_decode():
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep")
    gcs = Gcs(bridge.port)
    try:
        gcs.hello()
        _, first = gcs.reset(seed=0, start=2)
        last_index = {}
        for reply in [first] + [gcs.step() for _ in range(3)]:
            frames = _frames(reply)
            assert [q["stream"] for q, *_ in frames] == ["depth", "rgb"]
            for q, hs, data, cap in frames:
                assert int(q["index"]) == cap.image_index
                assert int(q["size"]) == hs.size == len(data)
                assert int(q["crc"], 16) == zlib.crc32(data)
                assert cap.image_index == last_index.get(q["stream"], cap.image_index - 1) + 1
                last_index[q["stream"]] = cap.image_index
            (qd, hsd, depth_png, capd), (qr, hsr, rgb_jpg, _) = frames
            depth = cv2.imdecode(np.frombuffer(depth_png, np.uint8), cv2.IMREAD_UNCHANGED)
            assert depth.dtype == np.uint16 and depth.shape == (hsd.height, hsd.width) == (84, 84)
            depth_m = depth.astype(np.float32) * float(qd["scale"])
            # empty world, level camera 1.5 m up: sky (max range) above, ground below the horizon
            assert abs(depth_m[:30].mean() - 20.0) < 0.01
            alt = capd.relative_alt / 1000.0
            f = 84 / 2  # 90° HFOV → focal = W/2
            row = 70
            expected = alt * f / (row + 0.5 - 42)  # z-depth of the ground seen at that row
            assert abs(float(np.median(depth_m[row])) - expected) < 0.15 * expected
            rgb = cv2.imdecode(np.frombuffer(rgb_jpg, np.uint8), cv2.IMREAD_COLOR)
            assert rgb.shape == (hsr.height, hsr.width, 3)
            assert rgb[:40].mean(axis=(0, 1)).argmax() == 0  # BGR: sky is blue on top
    finally:
        gcs.close()
        bridge.stop()


def test_a_frame_too_large_for_one_datagram_is_dropped_and_said():
    """A frame whose datagram would pass 65,507 bytes (a large camera of a busy scene) is not
    sent, is counted, and a STATUSTEXT says why; frames that fit still go out."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    bridge = Bridge(BridgeConfig(world="empty", clock=ClockMode.LOCKSTEP, camera_enabled=False,
                                 mavlink_urls=(f"udpout:127.0.0.1:{rx.getsockname()[1]}",)))
    try:
        pose = bridge._capture_pose()
        big = bytes(np.random.default_rng(0).integers(0, 256, 70_000, dtype=np.uint8))
        assert bridge._pack_frame(FrameStream.RGB, FrameEncoding.JPEG, big, 1024, 1024, pose,
                                  None, 90) is None
        assert bridge.stats.frames_too_large == 1 and bridge.stats.frames_sent == 0
        parser = mavlink.MAVLink(None)
        texts = [m.text for m in parser.parse_buffer(rx.recv(65535)) or []
                 if m.get_type() == "STATUSTEXT"]
        assert texts and "RGB frame 72 KiB > UDP: dropped" in texts[0]  # 70,000 B + framing
        ok = bridge._pack_frame(FrameStream.RGB, FrameEncoding.JPEG, big[:60_000], 1024, 1024,
                                pose, None, 90)
        assert ok is not None and len(ok) <= 65_507 and bridge.stats.frames_sent == 1
    finally:
        bridge.close()
        rx.close()


def test_a_lockstep_reply_is_one_datagram_and_falls_back_to_parts():
    """Through a real UDP socket, a bridge process's step reply (telemetry, both frames,
    SYSTEM_TIME) arrives as a single datagram holding every packet in order; a reply too big
    for one datagram goes out part by part, each part whole."""
    bridge = BridgeProcess("--world", "simple", "--clock", "lockstep", "--seed", "4")
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)
        mav = mavlink.MAVLink(None, 255, 190)
        hello = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
        deadline = time.monotonic() + 60
        rx.settimeout(0.5)
        while True:  # until the bridge is up and has learnt this socket as its peer
            rx.sendto(hello.pack(mav), ("127.0.0.1", bridge.port))
            try:
                rx.recvfrom(65535)
                break
            except socket.timeout:
                assert time.monotonic() < deadline, "bridge did not answer"
        rx.settimeout(5.0)
        reset = mavlink.MAVLink_command_long_message(
            1, 1, SIM_RESET_COMMAND, 0, *encode_sim_reset(0, StartState.HOVER_OFFBOARD))
        rx.sendto(reset.pack(mav), ("127.0.0.1", bridge.port))
        parser = mavlink.MAVLink(None, 255, 190)

        def until_system_time():
            datagrams = []
            while True:
                data, _ = rx.recvfrom(65535)
                msgs = parser.parse_buffer(data) or []
                datagrams.append([m.get_type() for m in msgs])
                if "SYSTEM_TIME" in datagrams[-1]:
                    return datagrams

        until_system_time()  # the reset's step reply (after its COMMAND_ACK)
        for k in range(3):
            sp = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavlink.MAV_FRAME_BODY_OFFSET_NED, 0x05C7, 0, 0, 0, 1.0, 0, 0, 0, 0,
                0, 0, 0.3)
            rx.sendto(sp.pack(mav), ("127.0.0.1", bridge.port))
            *before, types = until_system_time()
            # anything before the reply's datagram is a wall-clock heartbeat or an event
            assert all(set(d) <= {"HEARTBEAT", "STATUSTEXT"} for d in before), before
            assert types[-1] == "SYSTEM_TIME" and types.count("CAMERA_IMAGE_CAPTURED") == 2
            first = types.index("CAMERA_IMAGE_CAPTURED")
            assert {"ATTITUDE", "LOCAL_POSITION_NED"} <= set(types[:first])
            assert types[first + 1] == "DATA_TRANSMISSION_HANDSHAKE"
    finally:
        rx.close()
        bridge.stop()
    small = [b"t" * 100, b"d" * 4000, b"r" * 5000, b"s" * 20]
    assert reply_datagrams(small) == [b"".join(small)]
    big = [b"t" * 100, b"d" * 30_000, b"r" * 40_000, b"s" * 20]
    assert reply_datagrams(big) == big
    edge = [b"x" * 65_000, b"y" * 507]  # exactly 65,507 bytes: still one datagram
    assert reply_datagrams(edge) == [b"".join(edge)]
    assert reply_datagrams(edge + [b"z"]) == edge + [b"z"]
