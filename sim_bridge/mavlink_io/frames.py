"""Packing camera frames into the MAVLink image transmission protocol (docs/mavlink.md).

One frame = CAMERA_IMAGE_CAPTURED (frame index, time, pose and a
``kestrel:frame?...`` URL with size and CRC-32), DATA_TRANSMISSION_HANDSHAKE, then
ENCAPSULATED_DATA × ⌈size/253⌉, packed back to back: one part of a lockstep step reply (one
datagram), or in real time spread over datagrams within the endpoint's limit (whole packets
each). The receiver checks all of it before handing a frame out.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.frames import (CHUNK_BYTES, FrameEncoding, FrameStream, FrameUrl,
                                     build_frame_url, frame_packets)
from sim_bridge.mavlink_io.codec import Codec

__all__ = ["CHUNK_BYTES", "CapturePose", "FrameEncoding", "FrameStream", "frame_url",
           "pack_frame"]


@dataclass(frozen=True)
class CapturePose:
    """Where the frame was taken: simulated time, geodetic position, attitude (NED → FRD)."""

    time_boot_ms: int
    time_utc_us: int
    lat_e7: int
    lon_e7: int
    alt_mm: int
    relative_alt_mm: int
    quaternion_wxyz: tuple[float, float, float, float]


def frame_url(stream: FrameStream, index: int, encoding: FrameEncoding, width: int, height: int,
              data: bytes, scale_m: float | None) -> str:
    """The ``file_url`` of CAMERA_IMAGE_CAPTURED for encoded frame ``data``."""
    return build_frame_url(FrameUrl(stream, index, encoding, width, height, len(data),
                                    zlib.crc32(data), scale_m))


def pack_frame(codec: Codec, stream: FrameStream, index: int, encoding: FrameEncoding,
               width: int, height: int, data: bytes, pose: CapturePose,
               scale_m: float | None = None, jpeg_quality: int = 0) -> bytes:
    """The packets of one frame, back to back."""
    cam = codec.camera
    packets = frame_packets(len(data))
    captured = mavlink.MAVLink_camera_image_captured_message(
        pose.time_boot_ms, pose.time_utc_us, int(stream), pose.lat_e7, pose.lon_e7, pose.alt_mm,
        pose.relative_alt_mm, list(pose.quaternion_wxyz), index, 1,
        frame_url(stream, index, encoding, width, height, data, scale_m).encode("ascii"),
    )
    handshake = mavlink.MAVLink_data_transmission_handshake_message(
        encoding.handshake_type, len(data), width, height, packets, CHUNK_BYTES, jpeg_quality,
    )
    chunks = [data[i:i + CHUNK_BYTES] for i in range(0, len(data), CHUNK_BYTES)]
    return codec.pack(captured, cam) + codec.pack(handshake, cam) + codec.pack_encapsulated(chunks)
