"""Packing camera frames into the MAVLink image transmission protocol (docs/mavlink.md).

One frame = CAMERA_IMAGE_CAPTURED (frame index, time, pose and a
``kestrel:frame?...`` URL with size and CRC-32), DATA_TRANSMISSION_HANDSHAKE, then
ENCAPSULATED_DATA × ⌈size/253⌉, packed back to back: one part of a lockstep step reply (one
datagram), or in real time spread over datagrams within the endpoint's limit (whole packets
each). The receiver checks all of it before handing a frame out.
"""

from __future__ import annotations

import enum
import zlib
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.mavlink_io.codec import Codec

CHUNK_BYTES = 253


class FrameStream(enum.IntEnum):
    """Camera streams; the value is CAMERA_IMAGE_CAPTURED.camera_id."""

    DEPTH = 1
    RGB = 2


class FrameEncoding(enum.Enum):
    """Encodings, with their DATA_TRANSMISSION_HANDSHAKE type."""

    PNG16 = ("png16", mavlink.MAVLINK_DATA_STREAM_IMG_PNG)
    JPEG = ("jpeg", mavlink.MAVLINK_DATA_STREAM_IMG_JPEG)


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
    """The ``file_url`` of CAMERA_IMAGE_CAPTURED for a frame (at most 205 characters)."""
    url = (f"kestrel:frame?stream={stream.name.lower()}&index={index}&enc={encoding.value[0]}"
           f"&w={width}&h={height}&size={len(data)}&crc={zlib.crc32(data) & 0xFFFFFFFF:08x}")
    if scale_m is not None:
        url += f"&scale={scale_m:g}"
    return url


def pack_frame(codec: Codec, stream: FrameStream, index: int, encoding: FrameEncoding,
               width: int, height: int, data: bytes, pose: CapturePose,
               scale_m: float | None = None, jpeg_quality: int = 0) -> bytes:
    """The packets of one frame, back to back."""
    cam = codec.camera
    packets = (len(data) + CHUNK_BYTES - 1) // CHUNK_BYTES
    captured = mavlink.MAVLink_camera_image_captured_message(
        pose.time_boot_ms, pose.time_utc_us, int(stream), pose.lat_e7, pose.lon_e7, pose.alt_mm,
        pose.relative_alt_mm, list(pose.quaternion_wxyz), index, 1,
        frame_url(stream, index, encoding, width, height, data, scale_m).encode("ascii"),
    )
    handshake = mavlink.MAVLink_data_transmission_handshake_message(
        encoding.value[1], len(data), width, height, packets, CHUNK_BYTES, jpeg_quality,
    )
    chunks = [data[i:i + CHUNK_BYTES] for i in range(0, len(data), CHUNK_BYTES)]
    return codec.pack(captured, cam) + codec.pack(handshake, cam) + codec.pack_encapsulated(chunks)
