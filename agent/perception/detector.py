"""Single-class person detector on the RGB camera frame (a small CenterNet-style CNN).

Pipeline: RGB uint8 (H, W, 3) → resize to ``input_size``² (area interpolation) → float [0, 1]
→ :class:`PersonNet` → centre heatmap peaks (3×3 max-pool NMS) above ``score_threshold`` →
boxes from the sub-cell offset and log-size heads, scaled back to the input image's pixels.

:class:`PersonNet` is fully convolutional; the input size comes from the weights' metadata
(``input_size``: 160 for the shipped weights, 128 for older files) and it outputs at stride 4
(a 40×40 grid for a 160×160 input, 32×32 for 128×128):
``heat`` (N, 1, G, G) centre logits, ``offset`` (N, 2, G, G) sub-cell centre (x, y) in [0, 1)
cells, ``size`` (N, 2, G, G) log box (width, height) in cells.

Weights: ``weights/person_detector.pt`` next to this module (a ``torch.save`` dict with
``state_dict`` and ``meta``); nothing is downloaded. This module never imports the simulator.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

STRIDE = 4
"""Output stride of the heads, network-input pixels per grid cell."""

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "person_detector.pt"
"""The shipped weights file."""


class DetectorWeightsError(RuntimeError):
    """The detector's weights file is missing, unreadable or does not fit the network."""


@dataclass(frozen=True)
class Detection:
    """One detected person."""

    box_px: tuple[float, float, float, float]
    """(x0, y0, x1, y1) in the input image's pixels (x1, y1 exclusive edges)."""
    score: float
    """Centre-heatmap confidence in [0, 1]."""


@dataclass(frozen=True)
class DetectorConfig:
    """Run-time settings of :class:`PersonDetector`."""

    weights_path: str | os.PathLike | None = None
    """Weights file; None = the shipped ``weights/person_detector.pt``."""
    score_threshold: float | None = None
    """Minimum heatmap score of a detection in [0, 1]; None = the value stored with the weights
    (chosen on validation data at training time)."""
    max_detections: int = 5
    """Most detections returned per frame (highest scores first)."""
    num_threads: int | None = None
    """If set, ``torch.set_num_threads`` is called with it at construction (process-wide)."""


def _cbr(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class PersonNet(nn.Module):
    """CenterNet-style detector: stride-2 stem, stride-4/8/16 stages, features fused back to
    stride 4 (a small FPN) so both ~7-px and ~100-px tall persons (at 128 px) are seen.
    ``width`` scales the channel counts (16 → ~0.2 M parameters)."""

    def __init__(self, width: int = 16):
        super().__init__()
        w = width
        self.stem = _cbr(3, w, 2)
        self.s4 = nn.Sequential(_cbr(w, 2 * w, 2), _cbr(2 * w, 2 * w))
        self.s8 = nn.Sequential(_cbr(2 * w, 4 * w, 2), _cbr(4 * w, 4 * w), _cbr(4 * w, 4 * w))
        self.s16 = nn.Sequential(_cbr(4 * w, 4 * w, 2), _cbr(4 * w, 4 * w))
        self.lat8 = _cbr(8 * w, 4 * w, k=1)
        self.fuse = nn.Sequential(_cbr(6 * w, 2 * w, k=1), _cbr(2 * w, 2 * w))
        self.heat = nn.Conv2d(2 * w, 1, 1)
        self.offset = nn.Conv2d(2 * w, 2, 1)
        self.size = nn.Conv2d(2 * w, 2, 1)
        nn.init.constant_(self.heat.bias, -4.6)  # prior p ≈ 0.01 per cell

    def forward(self, x: torch.Tensor):
        """x: (N, 3, S, S) RGB in [0, 1] → (heat logits, offset, log size), each (N, ·, S/4, S/4)."""
        x = self.stem(x - 0.5)
        f4 = self.s4(x)
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        f8 = self.lat8(torch.cat([f8, F.interpolate(f16, scale_factor=2.0)], 1))
        f = self.fuse(torch.cat([f4, F.interpolate(f8, scale_factor=2.0)], 1))
        return self.heat(f), torch.sigmoid(self.offset(f)), self.size(f)


def fuse_for_inference(model: PersonNet) -> PersonNet:
    """Fold each BatchNorm into its convolution and switch to eval mode (in place)."""
    model.eval()
    for mod in model.modules():
        if isinstance(mod, nn.Sequential) and len(mod) == 3 and isinstance(mod[1], nn.BatchNorm2d):
            mod[0] = torch.nn.utils.fusion.fuse_conv_bn_eval(mod[0], mod[1])
            mod[1] = nn.Identity()
    return model


def compile_for_inference(model: PersonNet, input_size: int):
    """The fused network traced for one (1, 3, S, S) input in channels-last layout and frozen
    (weights folded in as constants): the same outputs (within float rounding, tested) for
    ~30 % less CPU per frame than eager mode on this machine (bench/detector.py). Falls back to
    the eager module where tracing is unavailable."""
    model = model.to(memory_format=torch.channels_last)
    example = torch.zeros(1, 3, input_size, input_size).contiguous(
        memory_format=torch.channels_last)
    try:
        # torch.jit is deprecated in favour of torch.compile, which on CPU needs a C++
        # toolchain at run time; tracing needs nothing and is what is measured here.
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.freeze(torch.jit.trace(model, example).eval())
    except Exception:  # noqa: BLE001 — any tracing failure: eager is correct, only slower
        return model


def preprocess(rgb: np.ndarray, input_size: int) -> torch.Tensor:
    """RGB uint8 (H, W, 3) → float32 tensor (1, 3, S, S) in [0, 1] (area-resized)."""
    if rgb.shape[0] != input_size or rgb.shape[1] != input_size:
        rgb = cv2.resize(rgb, (input_size, input_size), interpolation=cv2.INTER_AREA)
    t = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).unsqueeze(0)
    return t.float().div_(255.0)


def decode(heat: torch.Tensor, offset: torch.Tensor, size: torch.Tensor, threshold: float,
           max_det: int, scale_x: float, scale_y: float) -> list[Detection]:
    """Heads of ONE image (1, C, G, G) → detections in image pixels (scale = image px per
    network-input px), peaks = 3×3 local maxima of the heatmap at or above ``threshold``."""
    h = heat[0, 0].numpy()
    thr = min(max(threshold, 1e-6), 1 - 1e-6)
    logit_thr = float(np.log(thr / (1.0 - thr)))
    if float(h.max()) < logit_thr:
        return []
    peaks = (h >= cv2.dilate(h, np.ones((3, 3), np.uint8))) & (h >= logit_thr)
    ys, xs = np.nonzero(peaks)
    order = np.argsort(-h[ys, xs])[:max_det]
    off = offset[0].numpy()
    lsz = size[0].numpy()
    out = []
    for k in order:
        y, x = int(ys[k]), int(xs[k])
        cx = (x + float(off[0, y, x])) * STRIDE
        cy = (y + float(off[1, y, x])) * STRIDE
        w = float(np.exp(lsz[0, y, x])) * STRIDE
        h2 = float(np.exp(lsz[1, y, x])) * STRIDE
        score = float(1.0 / (1.0 + np.exp(-h[y, x])))
        out.append(Detection(((cx - w / 2) * scale_x, (cy - h2 / 2) * scale_y,
                              (cx + w / 2) * scale_x, (cy + h2 / 2) * scale_y), score))
    return out


def load_weights(path: str | os.PathLike) -> tuple[PersonNet, dict]:
    """Load a weights file → (fused eval-mode network, metadata dict).

    Raises :class:`DetectorWeightsError` if the file is missing, corrupt or mismatched."""
    path = Path(path)
    if not path.is_file():
        raise DetectorWeightsError(f"person-detector weights not found: {path} (train them "
                                   "with python -m tools.detector.train in a checkout)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        meta = dict(blob["meta"])
        net = PersonNet(int(meta.get("width", 16)))
        net.load_state_dict(blob["state_dict"])
    except Exception as exc:  # any unpickling / key / shape problem
        raise DetectorWeightsError(f"person-detector weights unreadable: {path}: "
                                   f"{type(exc).__name__}: {exc}") from None
    return fuse_for_inference(net), meta


class PersonDetector:
    """Finds persons in RGB frames with the shipped CNN.

    ``detect(rgb)`` → list of :class:`Detection` (highest score first); ``detect_best(rgb)`` →
    the best one or None. ``rgb``: uint8 (H, W, 3) in RGB order, any size (resized to the
    network's input, boxes mapped back to ``rgb``'s pixels).
    """

    def __init__(self, config: DetectorConfig | None = None):
        self.config = config or DetectorConfig()
        if self.config.num_threads is not None:
            torch.set_num_threads(int(self.config.num_threads))
        self.net, self.meta = load_weights(self.config.weights_path or DEFAULT_WEIGHTS)
        self.input_size = int(self.meta.get("input_size", 128))
        self._run = compile_for_inference(self.net, self.input_size)
        thr = self.config.score_threshold
        self.score_threshold = float(self.meta.get("score_threshold", 0.3) if thr is None
                                     else thr)

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        """Persons in ``rgb`` (uint8 (H, W, 3) RGB); boxes in ``rgb``'s pixels."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected uint8 (H, W, 3) RGB, got {rgb.dtype} {rgb.shape}")
        x = preprocess(rgb, self.input_size).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            heat, off, size = self._run(x)
        return decode(heat, off, size, self.score_threshold, self.config.max_detections,
                      rgb.shape[1] / self.input_size, rgb.shape[0] / self.input_size)

    def detect_best(self, rgb: np.ndarray) -> Detection | None:
        """The highest-scoring detection in ``rgb``, or None."""
        dets = self.detect(rgb)
        return dets[0] if dets else None
