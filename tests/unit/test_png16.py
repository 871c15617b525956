"""The depth stream's PNG writer: standard files that decode to exactly the pixels written."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from sim_bridge.camera import decode_depth_png, encode_depth_png
from sim_bridge.camera.png16 import encode_png16


@pytest.mark.parametrize("shape", [(84, 84), (1, 1), (3, 257), (120, 7)])
def test_round_trip_through_opencv_is_exact(shape):
    rng = np.random.default_rng(sum(shape))
    # smooth areas, edges, the extremes and random noise (wrap-around in the Sub filter)
    img = rng.integers(0, 65536, shape, dtype=np.uint16)
    img[: shape[0] // 2] = np.linspace(0, 20000, shape[1], dtype=np.uint16)[None, :]
    img.flat[0] = 65535
    img.flat[-1] = 0
    data = encode_png16(img)
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(b"IEND\xaeB`\x82")
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint16 and back.shape == shape
    assert np.array_equal(back, img)


def test_depth_png_keeps_millimetres_and_clips():
    depth = np.array([[0.0, 0.0004, 0.0006, 1.2345], [19.9994, 20.0, 25.0, np.inf]], np.float32)
    back = decode_depth_png(encode_depth_png(depth, 20.0))
    want = np.array([[0.0, 0.0, 0.001, 1.234], [19.999, 20.0, 20.0, 20.0]])
    assert back.dtype == np.float32 and np.allclose(back, want, atol=1e-6)


def test_rejects_what_is_not_a_16_bit_greyscale_image():
    for bad in (np.zeros((4, 4), np.uint8), np.zeros((4, 4, 3), np.uint16),
                np.zeros((0, 4), np.uint16)):
        with pytest.raises(ValueError, match="uint16"):
            encode_png16(bad)


def test_depth_mm_saturates_instead_of_wrapping():
    from sim_bridge.camera.encode import depth_to_mm
    d = np.array([[65.534, 65.535, 70.0, 99.0]], np.float32)
    assert depth_to_mm(d, 100.0).tolist() == [[65534, 65535, 65535, 65535]]
