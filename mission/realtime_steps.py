"""``RealtimeStepper``: a real-time link as the step-by-step link the avoidance env drives.

``KestrelAvoidEnv`` flies a lockstep link: ``step(setpoint)`` advances the vehicle one
``KS_STEP_S`` and returns what that step produced. Against a vehicle in real time (``kestrel
bridge --clock realtime``, as PX4 SITL runs) the same env flies through this adapter, which
wraps the agent's own real-time ``MavlinkLink`` (nothing of the vehicle is reached any other
way):

- ``step(setpoint)`` is the link's own real-time step (``LinkConfig.step_s``: the setpoint
  streams at ``LinkConfig.setpoint_rate_hz``, as PX4 wants, while the step waits for
  ``step_s`` of the vehicle's clock); this adapter enforces the run's deadline and measures
  it — a step whose setpoint follows the previous one by more than 1.5 ``step_s`` is counted
  *late* (the link re-phased its grid), one without a new depth frame *stale*.
- ``sim_reset(...)`` streams a zero setpoint (so the stream never pauses across the reset and
  the reset vehicle holds still until the first step), then the Kestrel sim reset; a vehicle
  that refuses it sets ``reset_unsupported`` and raises as the link does.
- anything else (``get_param``, ``health``, …) is the link's.

(Until 2026-12-25 it could also pace steps itself on the agent's wall clock, for a link that
could not step in real time; every link can now, so that second path is gone.)

It also measures, per :meth:`take_period`: the intervals between the agent's successive
setpoints as sent (``step`` calls within an episode), frame latency and frame age (see
:class:`FrameClock`), late and stale steps. Assumes the vehicle's clock runs at ×1 (the
endurance bridge does).
"""
from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

from agent.link import (
    LinkConfig,
    SimResetUnsupported,
    StartState,
    StepResult,
    Stream,
    VelocitySetpoint,
)

ZERO = VelocitySetpoint()


def realtime_link_config(url: str, step_s: float) -> LinkConfig:
    """The LinkConfig of a real-time link to ``url`` (stepping ``step_s`` if it can)."""
    from agent.link import ClockMode
    extra = {"step_s": step_s}
    return LinkConfig(url=url, clock=ClockMode.REALTIME, **extra)


class RunDeadline(BaseException):
    """The run's end time passed: raised by :meth:`RealtimeStepper.step` before it sends
    anything (a BaseException, so no ``except Exception`` on the way swallows it)."""


class FrameClock:
    """Maps the agent's ``time.monotonic()`` onto the vehicle's clock (s, ×1 assumed).

    Every telemetry snapshot gives ``arrival − stamp`` = offset + that packet's latency ≥
    offset (``arrival``: when the link last received telemetry; ``stamp``: the newest
    LOCAL_POSITION_NED's ``time_boot_ms``, sent just before the camera renders at the same
    simulated instant). The offset is the minimum over the last ``window`` snapshots, so the
    fastest telemetry packet is the reference: a frame's *latency* is its arrival (link's
    ``received_wall_s``, when the last chunk was reassembled and verified) minus its capture
    time (CAMERA_IMAGE_CAPTURED ``time_boot_ms``) on that clock — render, encode, send and
    reassembly; its *age* is how old it is when the agent gets it from ``step``."""

    def __init__(self, window: int = 150) -> None:
        self._d: deque[float] = deque(maxlen=window)

    def observe(self, snapshot) -> None:
        ms = snapshot.local.time_boot_ms
        if ms and snapshot.received_wall_s > 0:
            self._d.append(snapshot.received_wall_s - ms / 1000.0)

    @property
    def offset_s(self) -> float | None:
        return min(self._d) if self._d else None

    def vehicle_time_s(self, wall_s: float) -> float | None:
        off = self.offset_s
        return None if off is None else wall_s - off


class RealtimeStepper:
    """See the module docstring. ``link``: a connected real-time ``MavlinkLink``;
    ``step_s``: wall seconds per env step (the env's ``EnvConfig.step_s`` at ×1);
    ``deadline_s``: ``time.monotonic()`` after which ``step`` raises RunDeadline.
    ``now``: the agent's wall clock (s) the intervals and the deadline are read on —
    injectable, so that a test measures on a clock it controls (time.monotonic by default)."""

    def __init__(self, link, step_s: float, deadline_s: float | None = None, *,
                 now: Callable[[], float] = time.monotonic) -> None:
        self._now = now
        self.link = link
        self.step_s = float(step_s)
        self.deadline_s = deadline_s
        self.reset_unsupported = False
        self.clock = FrameClock()
        self._lock = threading.Lock()
        self._last_send: float | None = None
        self._new_period()
        self.steps = 0
        self.late_steps = 0
        self.stale_steps = 0

    def _new_period(self) -> None:
        self._intervals: list[float] = []
        self._latency: list[float] = []
        self._age: list[float] = []

    # ------------------------------------------------------------------ what the env calls
    def sim_reset(self, seed: int | None = None, start_state: StartState = StartState.HOVER_HOLD,
                  episode: int | None = None) -> StepResult:
        self.link.start_setpoint_stream(ZERO)
        try:
            r = self.link.sim_reset(seed=seed, start_state=start_state, episode=episode)
        except SimResetUnsupported:
            self.reset_unsupported = True
            raise
        self._last_send = None
        return r

    def step(self, setpoint: VelocitySetpoint | None = None,
             timeout_s: float | None = None) -> StepResult:
        if self.deadline_s is not None and self._now() >= self.deadline_s:
            raise RunDeadline()
        t_send = self._now()
        with self._lock:
            if self._last_send is not None:
                iv = t_send - self._last_send
                self._intervals.append(iv)
                self.late_steps += iv > 1.5 * self.step_s  # the link re-phased its grid
            self.steps += 1
        self._last_send = t_send
        r = self.link.step(setpoint or ZERO, timeout_s=timeout_s)
        self._measure(r.telemetry, r.frames)
        return r

    def _measure(self, snap, frames) -> None:
        """Frame latency of ``frames`` (given to the agent now), the age of the newest of each
        stream (the one the env uses), a stale step when there is no depth frame among them."""
        self.clock.observe(snap)
        now = self._now()
        off = self.clock.offset_s
        newest = {}
        for f in frames:
            newest[f.stream] = f  # frames arrive in order: the env uses the last of each
        with self._lock:
            if off is not None:
                for f in frames:
                    self._latency.append(f.received_wall_s - (f.capture_time_s + off))
                for f in newest.values():
                    self._age.append(now - (f.capture_time_s + off))
            if not any(f.stream is Stream.DEPTH for f in frames):
                self.stale_steps += 1

    def __getattr__(self, name):  # get_param, health, telemetry, ...: the link's
        if name == "link":
            raise AttributeError(name)
        return getattr(self.link, name)

    # ------------------------------------------------------------------ for the recorder
    def swap_link(self, link) -> None:
        """Fly on ``link`` from now on (after a reconnect)."""
        self.link = link
        self._last_send = None
        self.clock = FrameClock()

    def hold_still(self) -> None:
        """Stream a zero setpoint (between episodes, before the end)."""
        try:
            self.link.start_setpoint_stream(ZERO)
        except Exception:  # noqa: BLE001, S110 - a closed link: nothing to hold
            pass

    def take_period(self) -> dict:
        """The period's measurements (lists of seconds) and the running counters; starts a
        new period."""
        with self._lock:
            out = {"intervals_s": self._intervals, "latency_s": self._latency,
                   "age_s": self._age, "steps": self.steps, "late_steps": self.late_steps,
                   "stale_steps": self.stale_steps}
            self._new_period()
        return out
