"""Perception on the companion computer: the RGB person detector.

Public API: :class:`PersonDetector`, :class:`DetectorConfig`, :class:`Detection`,
:class:`DetectorWeightsError` (see :mod:`agent.perception.detector`). Training and evaluation
CLIs: ``python -m agent.perception.train_detector`` / ``python -m agent.perception.eval_detector``.
"""

from .detector import Detection, DetectorConfig, DetectorWeightsError, PersonDetector

__all__ = ["Detection", "DetectorConfig", "DetectorWeightsError", "PersonDetector"]
