"""Perception on the companion computer: the RGB person detector.

Public API: :class:`PersonDetector`, :class:`DetectorConfig`, :class:`Detection`,
:class:`DetectorWeightsError` (see :mod:`agent.perception.detector`). Training and evaluation
are developer tools outside the package: ``python -m tools.detector.train`` /
``python -m tools.detector.evaluate`` from a checkout.
"""

from .detector import Detection, DetectorConfig, DetectorWeightsError, PersonDetector

__all__ = ["Detection", "DetectorConfig", "DetectorWeightsError", "PersonDetector"]
