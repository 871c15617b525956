"""``Pacer``: a fixed-period schedule read against a clock its caller owns.

The link's ticker sends its own HEARTBEAT and (in real time) the setpoint stream on two of
these, reading ``time.monotonic``; the schedule itself takes the time as an argument, so that
what it does with a late or stalled caller is tested on made-up times, not on how busy the
machine running the test is.
"""
from __future__ import annotations

__all__ = ["Pacer"]


class Pacer:
    """Ticks every ``period_s`` seconds, the first at ``first_s``.

    :meth:`due` is asked at ``now_s``: a tick is due once its time came; it books the next
    one ``period_s`` after the tick it took, so a caller that wakes a little late keeps the
    grid (the rate does not drift below 1 / ``period_s``); a caller more than a period late
    gets one tick, and the grid starts again from ``now_s`` (no burst of catch-up ticks).
    Never more than one tick per call, so never more ticks than 1 + elapsed / ``period_s``.
    """

    __slots__ = ("next_s", "period_s")

    def __init__(self, period_s: float, first_s: float = 0.0) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, not {period_s!r}")
        self.period_s = float(period_s)
        self.next_s = float(first_s)
        """When the next tick is due."""

    def due(self, now_s: float) -> bool:
        """True when a tick is due at ``now_s`` (and take it: book the next one)."""
        if now_s < self.next_s:
            return False
        self.next_s += self.period_s
        if self.next_s < now_s:
            self.next_s = now_s + self.period_s
        return True

    def restart(self, now_s: float) -> None:
        """A tick was sent out of turn at ``now_s``: the next one is a period after it."""
        self.next_s = now_s + self.period_s
