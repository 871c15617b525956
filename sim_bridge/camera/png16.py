"""A minimal PNG writer for 16-bit greyscale images (the depth stream), built for speed.

OpenCV's PNG encoder (libpng + zlib) spends most of an 84×84 depth frame in zlib's deflate:
≈ 86 µs per frame, and 2–3× that inside the bridge's loop. This writer produces the same
kind of file — a standard PNG (colour type 0, bit depth 16, no interlace) with the "Sub" row
filter — and compresses it with ISA-L's deflate (``isal``, level 1): 3.8× faster than OpenCV's
PNG (2.6× than OpenCV with the same filter), files 18 % larger on average (bench/encode.py;
smaller on cluttered views, larger on plain ones). Without ``isal`` it falls back to the
standard library's zlib (level 1). Any PNG decoder reads the result; the bytes differ from
OpenCV's, the pixels do not (tests/test_png16.py).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

try:
    from isal.isal_zlib import compress as _deflate

    DEFLATE = "isal"
    """Which deflate implementation is in use: ``"isal"`` or ``"zlib"``."""
except ImportError:  # pragma: no cover - isal is a dependency; stay correct without it
    def _deflate(data: bytes, level: int = 1) -> bytes:
        return zlib.compress(data, level)

    DEFLATE = "zlib"

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png16(image: np.ndarray, level: int = 1) -> bytes:
    """uint16 (H, W) → PNG bytes (greyscale, 16 bit, Sub filter on every row)."""
    if image.dtype != np.uint16 or image.ndim != 2 or 0 in image.shape:
        raise ValueError(f"encode_png16 needs a non-empty uint16 (H, W) image, got "
                         f"{image.dtype} {image.shape}")
    h, w = image.shape
    be = image.astype(">u2").view(np.uint8).reshape(h, 2 * w)  # PNG samples are big-endian
    rows = np.empty((h, 2 * w + 1), np.uint8)
    rows[:, 0] = 1  # filter type 1 (Sub): each byte minus the byte one pixel (2 bytes) left
    rows[:, 1:3] = be[:, :2]
    np.subtract(be[:, 2:], be[:, :-2], out=rows[:, 3:])  # uint8 arithmetic wraps mod 256
    ihdr = struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0)
    return _SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", _deflate(rows.tobytes(), level)) + _IEND
