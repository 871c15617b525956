"""Step bookkeeping: which end-of-step markers, frames and events arrived, and in what order.

The reader logs every step-end marker (SYSTEM_TIME, ``mavlink_contract.clock``) with how many
frames and events had completed by then, and every COLLISION / STATUSTEXT as a numbered
event. A step marks the logs before it sends its setpoint, then finds its marker and takes
the frames and events between the two: a step's result is exactly what its reply carried.
"""
from __future__ import annotations

from collections import deque
from typing import NamedTuple

from .base import StepResult
from .telemetry import CollisionEvent, StatusText, TelemetrySnapshot

__all__ = ["Marker", "StepLog", "StepMark"]


class Marker(NamedTuple):
    """One step-end marker as the reader saw it."""

    n: int
    """Its number (1, 2, … over the link's life)."""
    time_boot_ms: int
    """The vehicle's time at the end of the step (ms)."""
    frames_n: int
    """Frames completed when it arrived (``FrameAssembler.completed_count``)."""
    events_n: int
    """Events logged when it arrived."""


class StepMark(NamedTuple):
    """Where the logs stood when a step began."""

    markers_n: int
    frames_n: int
    events_n: int
    prev_ms: int | None
    """``time_boot_ms`` of the marker that ended the previous step (None: none yet)."""


class StepLog:
    """Recent markers and events (bounded). Not thread-safe: used under the link's lock."""

    def __init__(self, markers: int = 64, events: int = 256) -> None:
        self.markers_n = 0
        self._markers: deque[Marker] = deque(maxlen=markers)
        self.events_n = 0
        self._events: deque[tuple[int, CollisionEvent | StatusText]] = deque(maxlen=events)
        self.last_marker_ms: int | None = None
        """``time_boot_ms`` of the marker the last step result ended at."""

    # -- the reader's side
    def on_marker(self, time_boot_ms: int, frames_n: int) -> None:
        self.markers_n += 1
        self._markers.append(Marker(self.markers_n, time_boot_ms, frames_n, self.events_n))

    def on_event(self, ev: CollisionEvent | StatusText) -> None:
        self.events_n += 1
        self._events.append((self.events_n, ev))

    # -- the stepper's side
    def mark(self, frames_n: int) -> StepMark:
        """The logs' position now (before a step's setpoint goes out)."""
        return StepMark(self.markers_n, frames_n, self.events_n, self.last_marker_ms)

    def _markers_after(self, markers_n: int) -> list[Marker]:
        """Markers numbered after ``markers_n``, oldest first (scanned from the newest end:
        a step waits for one or two new ones)."""
        new = []
        for e in reversed(self._markers):
            if e[0] <= markers_n:
                break
            new.append(e)
        new.reverse()
        return new

    def step_end(self, mark: StepMark) -> Marker | None:
        """The first marker after ``mark`` with a time other than the previous step's end
        (a lockstep step's reply), or None yet."""
        for e in self._markers_after(mark.markers_n):
            if e[1] != mark.prev_ms:
                return e
        return None

    def first_after(self, markers_n: int) -> Marker | None:
        """The first marker numbered after ``markers_n`` (a reset's reply), or None yet."""
        new = self._markers_after(markers_n)
        return new[0] if new else None

    def events_since(self, events_n: int, upto_n: int | None = None):
        """(collisions, statustexts) logged after ``events_n`` (up to ``upto_n``)."""
        evs = []
        for n, ev in reversed(self._events):
            if n <= events_n:
                break
            if upto_n is None or n <= upto_n:
                evs.append(ev)
        evs.reverse()
        return (tuple(ev for ev in evs if not isinstance(ev, StatusText)),
                tuple(ev for ev in evs if isinstance(ev, StatusText)))

    def result(self, end: Marker, mark: StepMark, frames: list, telemetry: TelemetrySnapshot,
               wall_s: float, seed: int | None = None) -> StepResult:
        """The StepResult of a step that began at ``mark`` and ended at marker ``end``:
        ``frames`` = the frames completed since the mark (those after the marker are left
        out); the step's end becomes the previous end for the next step."""
        self.last_marker_ms = end.time_boot_ms
        frames = tuple(frames[:max(0, end.frames_n - mark.frames_n)])
        cols, texts = self.events_since(mark.events_n, end.events_n)
        return StepResult(telemetry, frames, cols, texts, end.time_boot_ms / 1000.0, wall_s,
                          seed)
