"""Wall seconds per stage of a training run, summed (bench/train.py reads them)."""
from __future__ import annotations


class StageTimers:
    """``s[name]``: wall seconds spent in stage ``name`` so far (``act``, ``env``,
    ``replay_add``, ``update``, ``eval`` …). Written by the acting thread only."""

    def __init__(self) -> None:
        self.s: dict[str, float] = {}

    def add(self, name: str, dt: float) -> None:
        self.s[name] = self.s.get(name, 0.0) + dt
