"""Training (``python -m tools.detector.train``) and evaluation
(``python -m tools.detector.evaluate``) of the person detector that ``agent.perception``
ships and runs; run from a checkout's root, on a dataset exported by ``python -m
sim_bridge.dataset``."""
