"""Camera frames over the image transmission protocol, reassembled by a plain pymavlink client:
every frame verifies (index, size, packets, CRC-32) and decodes to the right depth image."""

from __future__ import annotations

import urllib.parse
import zlib

import cv2
import numpy as np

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
