"""The env's person detector: the protocol, the default (the trained PersonDetector), and
the explicit "no detector".

A requested detector that cannot load is an error (``DetectorUnavailable``), never a silent
switch to flying without detection: a run without the person in its state must be asked for
(``detector=False``).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .errors import DetectorUnavailable

log = logging.getLogger(__name__)

WEIGHTS_PATH = Path(__file__).resolve().parents[1] / "perception" / "weights" / "person_detector.pt"
"""Where the trained person detector's weights live (what ``detector="auto"`` loads)."""


@runtime_checkable
class Detector(Protocol):
    """detect_best(rgb uint8 (h, w, 3) RGB) → a Detection (``box_px`` x0,y0,x1,y1 in RGB
    pixels, ``score`` 0..1) or None."""

    def detect_best(self, rgb: np.ndarray) -> Any: ...


class NoDetector:
    """A detector that never detects (no shaping, BB features 0): ``detector=False``."""

    def detect_best(self, rgb: np.ndarray) -> None:
        return None


def _unavailable(path: Path, cause: str) -> DetectorUnavailable:
    return DetectorUnavailable(
        f"person detector unavailable: {cause} (weights: {path}). Train or restore the "
        "weights (python -m tools.detector.train, from a checkout), or fly without detection "
        "explicitly: detector=False (kestrel fly --no-detector).")


def default_detector(num_threads: int | None = 1) -> Detector:
    """The trained PersonDetector with the weights at ``WEIGHTS_PATH`` and ``num_threads``
    torch threads (process-wide; None: torch's default).

    Raises DetectorUnavailable (naming the weights path and the cause) when the weights file
    does not exist or the detector fails to build (torch missing, corrupt weights…)."""
    path = Path(WEIGHTS_PATH)
    if not path.is_file():
        raise _unavailable(path, "no weights file")
    try:
        from agent.perception.detector import DetectorConfig, PersonDetector
        det = PersonDetector(DetectorConfig(weights_path=path, num_threads=num_threads))
    except Exception as exc:  # any failure to build is the same user error
        raise _unavailable(path, f"{type(exc).__name__}: {exc}") from exc
    log.info("person detector loaded from %s", path)
    return det


def resolve_detector(detector="auto", num_threads: int | None = 1) -> Detector:
    """``"auto"`` (or None) → ``default_detector(num_threads)`` (DetectorUnavailable if it
    cannot load); False → NoDetector; an object with ``detect_best`` → itself; anything else
    → TypeError / ValueError."""
    if detector is None:
        detector = "auto"
    if isinstance(detector, str):
        if detector != "auto":
            raise ValueError(f"detector {detector!r}: expected 'auto', False or a detector")
        return default_detector(num_threads)
    if detector is False:
        return NoDetector()
    if not hasattr(detector, "detect_best"):
        raise TypeError("detector must be 'auto', False or an object with "
                        "detect_best(rgb) -> Detection | None")
    return detector
