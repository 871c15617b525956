"""Forward pinhole camera: depth and RGB by numba ray casting, frame encoding.

Public API: :class:`CameraConfig`, :class:`Camera`, :class:`CameraFrame`,
:func:`quaternion_to_matrix`, :func:`euler_to_quaternion`, and the encoders in
:mod:`sim_bridge.camera.encode`.
"""

from .camera import Camera, CameraConfig, CameraFrame, euler_to_quaternion, quaternion_to_matrix
from .encode import decode_depth_png, decode_rgb_jpeg, encode_depth_png, encode_rgb_jpeg

__all__ = [
    "Camera", "CameraConfig", "CameraFrame", "euler_to_quaternion", "quaternion_to_matrix",
    "encode_depth_png", "decode_depth_png", "encode_rgb_jpeg", "decode_rgb_jpeg",
]
