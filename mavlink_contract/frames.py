"""Camera frames over MAVLink's image transmission protocol (docs/mavlink.md, "Camera frames").

One frame = CAMERA_IMAGE_CAPTURED (``camera_id`` = :class:`FrameStream`, ``image_index`` =
frame index, ``file_url`` = the frame URL below), DATA_TRANSMISSION_HANDSHAKE (``type`` = the
encoding's handshake type, ``payload`` = ``CHUNK_BYTES``, ``packets`` = ⌈size / CHUNK_BYTES⌉),
then ENCAPSULATED_DATA × packets (``seqnr`` 0…packets−1, the last one zero-padded), back to
back. The frame URL::

    kestrel:frame?stream=depth&index=I&enc=png16&w=84&h=84&size=S&crc=C[&scale=M]

``size`` is the encoded byte count, ``crc`` the CRC-32 (IEEE, zlib) of the encoded bytes as
8 hex digits, ``scale`` (depth) metres per PNG unit (default ``DEPTH_SCALE_M``).
"""
from __future__ import annotations

import enum
import re
import zlib
from typing import NamedTuple
from urllib.parse import parse_qs

from .dialect import array_length, enum_value

__all__ = ["CHUNK_BYTES", "DEPTH_SCALE_M", "FRAME_URL_PREFIX", "FrameEncoding", "FrameStream",
           "FrameUrl", "build_frame_url", "frame_packets", "parse_frame_url"]

CHUNK_BYTES = array_length("ENCAPSULATED_DATA", "data")
"""Encoded bytes per ENCAPSULATED_DATA packet (its ``data`` field, 253)."""

FRAME_URL_PREFIX = "kestrel:frame?"
"""What every Kestrel frame URL starts with; a CAMERA_IMAGE_CAPTURED whose ``file_url`` does
not start with ``kestrel:`` is a foreign camera's, not a Kestrel frame."""

DEPTH_SCALE_M = 0.001
"""Metres per depth PNG unit when the URL has no ``scale`` (millimetres)."""


class FrameStream(enum.IntEnum):
    """A camera stream; the value is CAMERA_IMAGE_CAPTURED.camera_id."""

    DEPTH = 1
    """16-bit depth, PNG (units × scale = metres), clipped at KS_CAM_MAX_M."""
    RGB = 2
    """Colour, JPEG, channel order R, G, B once decoded."""

    @property
    def camera_id(self) -> int:
        """CAMERA_IMAGE_CAPTURED.camera_id of this stream."""
        return int(self)

    @property
    def url_name(self) -> str:
        """The ``stream=`` value of the frame URL."""
        return self.name.lower()

    @property
    def encoding(self) -> "FrameEncoding":
        """The encoding frames of this stream are sent in."""
        return FrameEncoding.PNG16 if self is FrameStream.DEPTH else FrameEncoding.JPEG


class FrameEncoding(enum.Enum):
    """An encoding: its ``enc=`` value, with its DATA_TRANSMISSION_HANDSHAKE ``type``."""

    PNG16 = ("png16", enum_value("MAVLINK_DATA_STREAM_TYPE", "MAVLINK_DATA_STREAM_IMG_PNG"))
    JPEG = ("jpeg", enum_value("MAVLINK_DATA_STREAM_TYPE", "MAVLINK_DATA_STREAM_IMG_JPEG"))

    @property
    def url_name(self) -> str:
        """The ``enc=`` value of the frame URL."""
        return self.value[0]

    @property
    def handshake_type(self) -> int:
        """DATA_TRANSMISSION_HANDSHAKE.type (MAVLINK_DATA_STREAM_TYPE)."""
        return self.value[1]


_STREAMS = {s.url_name: s for s in FrameStream}
_ENCODINGS = {(FrameStream.DEPTH, "png16"): FrameEncoding.PNG16,
              (FrameStream.DEPTH, "png"): FrameEncoding.PNG16,
              (FrameStream.RGB, "jpeg"): FrameEncoding.JPEG,
              (FrameStream.RGB, "jpg"): FrameEncoding.JPEG}
"""(stream, ``enc=``) pairs a receiver accepts: each stream has one encoding, ``png`` and
``jpg`` are read as aliases."""
_PLAIN_QUERY = re.compile(r"[A-Za-z0-9_.=&-]+")


class FrameUrl(NamedTuple):
    """What a frame URL says about its frame."""

    stream: FrameStream
    index: int
    """Per-stream frame index (= CAMERA_IMAGE_CAPTURED.image_index)."""
    encoding: FrameEncoding
    width: int
    """Pixels."""
    height: int
    """Pixels."""
    size_bytes: int
    """Encoded bytes."""
    crc32: int
    """CRC-32 (IEEE, zlib) of the encoded bytes."""
    scale_m: float | None = None
    """Depth: metres per PNG unit; None: not in the URL (``DEPTH_SCALE_M`` applies)."""

    @classmethod
    def of(cls, stream: FrameStream, index: int, width: int, height: int, data: bytes,
           scale_m: float | None = None) -> "FrameUrl":
        """The URL fields of encoded frame ``data`` (size and CRC-32 computed)."""
        return cls(stream, index, stream.encoding, width, height, len(data),
                   zlib.crc32(data) & 0xFFFFFFFF, scale_m)

    @property
    def packets(self) -> int:
        """ENCAPSULATED_DATA packets the frame takes."""
        return frame_packets(self.size_bytes)

    @property
    def metres_per_unit(self) -> float:
        """Depth: metres per PNG unit (the URL's ``scale`` or its default); RGB: 1."""
        if self.scale_m is not None:
            return self.scale_m
        return DEPTH_SCALE_M if self.stream is FrameStream.DEPTH else 1.0


def frame_packets(size_bytes: int) -> int:
    """ENCAPSULATED_DATA packets for ``size_bytes`` encoded bytes (⌈size / CHUNK_BYTES⌉)."""
    return -(-size_bytes // CHUNK_BYTES)


def build_frame_url(u: FrameUrl) -> str:
    """The ``file_url`` of CAMERA_IMAGE_CAPTURED for a frame (ASCII, at most 205 characters
    for any int32 fields)."""
    url = (f"{FRAME_URL_PREFIX}stream={u.stream.url_name}&index={u.index}"
           f"&enc={u.encoding.url_name}&w={u.width}&h={u.height}&size={u.size_bytes}"
           f"&crc={u.crc32 & 0xFFFFFFFF:08x}")
    if u.scale_m is not None:
        url += f"&scale={u.scale_m:g}"
    return url


def parse_frame_url(url: str) -> FrameUrl | None:
    """The fields of a frame URL; None when it is malformed: another prefix, a field missing
    or without ``=``, an unknown stream or an encoding the stream is not sent in, a CRC that is
    not 8 hex digits, a negative index, a size, width, height or scale that is not > 0."""
    if not url.startswith(FRAME_URL_PREFIX):
        return None
    query = url[len(FRAME_URL_PREFIX):]
    try:
        if _PLAIN_QUERY.fullmatch(query):  # no escapes: a split is what parse_qs would do
            q = {}
            for part in query.split("&"):
                k, sep, v = part.partition("=")
                if not sep:
                    return None  # strict parsing: a field without '='
                if v and k not in q:
                    q[k] = v
        else:
            q = {k: v[0] for k, v in parse_qs(query, strict_parsing=True,
                                               keep_blank_values=False).items()}
        stream = _STREAMS[q["stream"]]
        encoding = _ENCODINGS.get((stream, q["enc"]))
        if encoding is None:
            return None
        crc_s = q["crc"]
        if len(crc_s) != 8:
            return None
        scale_s = q.get("scale")
        u = FrameUrl(stream, int(q["index"]), encoding, int(q["w"]), int(q["h"]),
                     int(q["size"]), int(crc_s, 16),
                     None if scale_s is None else float(scale_s))
    except (KeyError, ValueError):
        return None
    if u.index < 0 or u.width <= 0 or u.height <= 0 or u.size_bytes <= 0:
        return None
    if u.scale_m is not None and not u.scale_m > 0:
        return None
    return u
