"""Frame encoding for the MAVLink image stream (docs/mavlink.md, 'Camera frames').

Depth → 16-bit greyscale PNG in millimetres by default (``scale`` 0.001 m per unit; another
unit with ``CameraConfig.depth_unit_m``), clipped to the
camera's maximum range (written by :mod:`sim_bridge.camera.png16`); RGB → JPEG (OpenCV
``imencode``; input is RGB order, OpenCV's BGR is handled here). Decode helpers return the same layouts (for tests and receivers).
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from .png16 import encode_png16

DEPTH_SCALE_M = 0.001
"""Default metres per unit of the encoded 16-bit depth PNG (millimetres;
``CameraConfig.depth_unit_m`` chooses another)."""


@njit(cache=True)
def _depth_units(depth, max_depth, unit_m, out):
    md = np.float32(max_depth)
    scale = np.float32(unit_m)
    h, w = depth.shape
    for i in range(h):
        for j in range(w):
            x = depth[i, j]
            if not x <= md:  # NaN, +inf, beyond range
                x = md
            elif x < 0.0:
                x = np.float32(0.0)
            v = np.rint(x / scale)  # float32 arithmetic, round half to even
            out[i, j] = 65535 if v > 65535.0 else np.uint16(v)


def depth_to_units(depth_m: np.ndarray, max_depth_m: float,
                   unit_m: float = DEPTH_SCALE_M) -> np.ndarray:
    """Depth (H, W) metres → uint16 units of ``unit_m`` metres: NaN and +inf read
    ``max_depth_m``, values are clipped to [0, max_depth_m] and rounded half to even in
    float32; the 16-bit encoding saturates at 65535 units (65.535 m in millimetres)."""
    d = np.asarray(depth_m, dtype=np.float32)
    out = np.empty(d.shape, np.uint16)
    _depth_units(d, float(max_depth_m), float(unit_m), out)
    return out


def depth_to_mm(depth_m: np.ndarray, max_depth_m: float) -> np.ndarray:
    """:func:`depth_to_units` in millimetres."""
    return depth_to_units(depth_m, max_depth_m, DEPTH_SCALE_M)


def encode_depth_png(depth_m: np.ndarray, max_depth_m: float,
                     unit_m: float = DEPTH_SCALE_M) -> bytes:
    """Depth (H, W) float metres → 16-bit PNG bytes (units of ``unit_m``, clipped at
    max_depth_m)."""
    return encode_png16(depth_to_units(depth_m, max_depth_m, unit_m))


def decode_depth_png(data: bytes, unit_m: float = DEPTH_SCALE_M) -> np.ndarray:
    """16-bit PNG bytes (units of ``unit_m`` metres) → depth (H, W) float32 metres."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise ValueError("not a 16-bit greyscale PNG")
    return img.astype(np.float32) * np.float32(unit_m)


def encode_rgb_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """RGB (H, W, 3) uint8 → JPEG bytes at ``quality`` (1–100)."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)  # much cheaper than rgb[..., ::-1] (BENCHMARKS.md)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("cv2.imencode failed for the RGB JPEG")
    return buf.tobytes()


def decode_rgb_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes → RGB (H, W, 3) uint8."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("not a decodable JPEG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
