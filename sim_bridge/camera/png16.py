"""A minimal PNG writer for 16-bit greyscale images (the depth stream), built for speed.

OpenCV's PNG encoder (libpng + zlib) spends most of an 84×84 depth frame in zlib's deflate.
This writer produces the same kind of file — a standard PNG (colour type 0, bit depth 16, no
interlace) with the "Sub" row filter — and compresses it with ISA-L's deflate (``isal``,
level 1): several times faster than OpenCV's PNG, files somewhat larger (bench/encode.py;
BENCHMARKS.md, "Frame codecs"). Without ``isal`` it falls back to the
standard library's zlib (level 1). Any PNG decoder reads the result; the bytes differ from
OpenCV's, the pixels do not (tests/unit/test_png16.py).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
from numba import njit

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


@njit(cache=True)
def _sub_filter_rows(image, rows):
    """PNG scanlines of a uint16 (H, W) image into ``rows`` (H, 2W + 1) uint8: filter byte 1
    (Sub), then each big-endian sample byte minus the same byte of the pixel to its left
    (mod 256)."""
    h, w = image.shape
    for i in range(h):
        rows[i, 0] = 1
        prev_hi = 0
        prev_lo = 0
        for j in range(w):
            v = image[i, j]
            hi = (v >> 8) & 0xFF
            lo = v & 0xFF
            rows[i, 1 + 2 * j] = (hi - prev_hi) & 0xFF
            rows[i, 2 + 2 * j] = (lo - prev_lo) & 0xFF
            prev_hi = hi
            prev_lo = lo


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png16(image: np.ndarray, level: int = 1) -> bytes:
    """uint16 (H, W) → PNG bytes (greyscale, 16 bit, Sub filter on every row)."""
    if image.dtype != np.uint16 or image.ndim != 2 or 0 in image.shape:
        raise ValueError(f"encode_png16 needs a non-empty uint16 (H, W) image, got "
                         f"{image.dtype} {image.shape}")
    h, w = image.shape
    rows = np.empty((h, 2 * w + 1), np.uint8)
    _sub_filter_rows(np.ascontiguousarray(image), rows)
    ihdr = struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0)
    return _SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", _deflate(rows.tobytes(), level)) + _IEND
