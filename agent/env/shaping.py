"""Depth shaping with the detected person's box, and the box features of the reward.

Images: depth float32 metres (H, W) from the depth camera; RGB uint8 (h, w, 3). Both cameras
share the pose and the horizontal FOV (docs/mavlink.md), so a box in RGB pixels maps to depth
pixels by scaling x by W/w and y by H/h.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .config import ShapingRule

Box = tuple[float, float, float, float]
"""(x0, y0, x1, y1) pixels, x right, y down, x1/y1 exclusive."""


@dataclass(frozen=True)
class BoxFeatures:
    """Reward features of the person's box (0 for both without a detection)."""

    bb_distance: float  #: box centre's distance from the image centre / half diagonal, 0..1
    bb_penalty: float  #: sqrt(box area / image area), 0..1: ≈ proportional to 1/distance


NO_BOX = BoxFeatures(0.0, 0.0)


def scale_box(box: Box, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> Box:
    """``box`` in an image of shape ``src_hw`` → the same box in an image of ``dst_hw``."""
    sy, sx = dst_hw[0] / src_hw[0], dst_hw[1] / src_hw[1]
    x0, y0, x1, y1 = box
    return (x0 * sx, y0 * sy, x1 * sx, y1 * sy)


def _pixel_slice(box: Box, hw: tuple[int, int]) -> tuple[slice, slice] | None:
    h, w = hw
    x0, y0 = max(0, int(math.floor(box[0]))), max(0, int(math.floor(box[1])))
    x1, y1 = min(w, int(math.ceil(box[2]))), min(h, int(math.ceil(box[3])))
    if x1 <= x0 or y1 <= y0:
        return None
    return slice(y0, y1), slice(x0, x1)


def shape_depth(depth_m: np.ndarray, box: Box | None, factor: float,
                rule: ShapingRule = ShapingRule.FILL_NEAR) -> np.ndarray:
    """Depth (m, (H, W)) with the person's ``box`` (depth pixels) made to look closer.

    FILL_NEAR: inside the box d' = min(d, factor · p20(d_box)); SCALE: d' = factor · d.
    Outside the box, and without a box, the depth is unchanged (a copy is returned).
    """
    out = np.array(depth_m, dtype=np.float32, copy=True)
    if box is None:
        return out
    sl = _pixel_slice(box, out.shape)
    if sl is None:
        return out
    roi = out[sl]
    if rule is ShapingRule.SCALE:
        roi *= factor
    else:
        near = float(np.percentile(roi, 20))
        np.minimum(roi, factor * near, out=roi)
    return out


def normalise_depth(depth_m: np.ndarray, max_depth_m: float,
                    hw: tuple[int, int] = (84, 84)) -> np.ndarray:
    """Depth (m) → float32 state of shape ``hw`` in [0, 1] (0 = at the camera, 1 = max_depth_m
    or farther; non-finite pixels count as far)."""
    d = np.nan_to_num(np.asarray(depth_m, np.float32), nan=max_depth_m, posinf=max_depth_m,
                      neginf=0.0)
    if d.shape != tuple(hw):
        d = cv2.resize(d, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)
    s = d * np.float32(1.0 / max_depth_m)
    np.clip(s, 0.0, 1.0, out=s)
    return s.astype(np.float32, copy=False)


def box_features(box: Box | None, image_hw: tuple[int, int]) -> BoxFeatures:
    """``BB_distance`` and ``BB_penalty`` of ``box`` (pixels of an image of shape image_hw).

    BB_distance = |centre − image centre| / half diagonal (0 at the centre, 1 in a corner).
    BB_penalty = sqrt(box area / image area) (clipped to the image): a box's side grows as
    1/distance, so the penalty does too; 0 without a box.
    """
    if box is None:
        return NO_BOX
    h, w = image_hw
    x0, y0 = max(0.0, box[0]), max(0.0, box[1])
    x1, y1 = min(float(w), box[2]), min(float(h), box[3])
    if x1 <= x0 or y1 <= y0:
        return NO_BOX
    cx, cy = 0.5 * (x0 + x1) / w - 0.5, 0.5 * (y0 + y1) / h - 0.5
    dist = min(1.0, math.hypot(cx, cy) / math.hypot(0.5, 0.5))
    pen = min(1.0, math.sqrt((x1 - x0) * (y1 - y0) / (w * h)))
    return BoxFeatures(float(dist), float(pen))
