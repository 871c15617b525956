"""``RealtimeStepper``: a real-time link as the step-by-step link the avoidance env drives.

``KestrelAvoidEnv`` flies a lockstep link: ``step(setpoint)`` advances the vehicle one
``KS_STEP_S`` and returns what that step produced. Against a vehicle in real time (``kestrel
bridge --clock realtime``, as PX4 SITL runs) the same env flies through this adapter, which
wraps the agent's own real-time ``MavlinkLink`` (nothing of the vehicle is reached any other
way):

- ``step(setpoint)`` makes ``setpoint`` the link's streamed setpoint (sent at once, then
  re-sent at ``LinkConfig.setpoint_rate_hz`` by the link's ticker, as PX4 wants), waits until
  the next tick of a ``step_s``-wall-second grid (the agent's compute between steps is inside
  the period; a step that starts after its tick is counted *late* and re-phases the grid;
  with the link's own real-time steps, below, a step whose setpoint follows the previous one
  by more than 1.5 ``step_s`` is counted late),
  then returns a ``StepResult`` with the telemetry at that moment, the newest depth and RGB
  frames that arrived since the previous step (none: the env repeats its state, counted
  *stale*), the COLLISIONs and STATUSTEXTs that arrived since, and the vehicle time of the
  newest LOCAL_POSITION_NED. ``LinkLost`` when the autopilot's heartbeat is lost.
- ``sim_reset(...)`` streams a zero setpoint (so the stream never pauses across the reset and
  the reset vehicle holds still until the first step), then the Kestrel sim reset; a vehicle
  that refuses it sets ``reset_unsupported`` and raises as the link does.
- anything else (``get_param``, ``health``, …) is the link's.

Where the link steps in real time itself (``LinkConfig.step_s`` exists: ``step()`` waits for
``step_s`` of the vehicle's clock while the setpoint streams), ``step`` is the link's and this
adapter only measures and enforces the deadline (``native``); otherwise it paces steps on the
agent's wall clock as above.

It also measures, per :meth:`take_period`: the intervals between the agent's successive
setpoints as sent (``step`` calls within an episode), frame latency and frame age (see
:class:`FrameClock`), late and stale steps. Assumes the vehicle's clock runs at ×1 (the
endurance bridge does).
"""
from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from collections.abc import Callable

from agent.link import (
    LinkConfig,
    LinkLost,
    SimResetUnsupported,
    StartState,
    StepResult,
    Stream,
    VelocitySetpoint,
)

ZERO = VelocitySetpoint()


def link_steps_in_real_time() -> bool:
    """True when the agent's link can ``step()`` a real-time vehicle itself."""
    return "step_s" in {f.name for f in dataclasses.fields(LinkConfig)}


def realtime_link_config(url: str, step_s: float) -> LinkConfig:
    """The LinkConfig of a real-time link to ``url`` (stepping ``step_s`` if it can)."""
    from agent.link import ClockMode
    extra = {"step_s": step_s} if link_steps_in_real_time() else {}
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
    ``now`` and ``sleep``: the agent's wall clock (s) and how to wait on it — injectable, so
    that a test paces on a clock it controls (time.monotonic and time.sleep by default)."""

    def __init__(self, link, step_s: float, deadline_s: float | None = None,
                 native: bool | None = None, *, now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self._now = now
        self._sleep = sleep
        self.link = link
        self.step_s = float(step_s)
        self.deadline_s = deadline_s
        self.native = link_steps_in_real_time() if native is None else native
        self.reset_unsupported = False
        self.clock = FrameClock()
        self._lock = threading.Lock()
        self._tick: float | None = None
        self._last_send: float | None = None
        self._since = self._now()
        self._last_idx: dict[Stream, int] = {}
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
        self._tick = None
        self._last_send = None
        self._since = self._now()
        for f in r.frames:
            self._last_idx[f.stream] = max(self._last_idx.get(f.stream, -1), f.index)
        return r

    def step(self, setpoint: VelocitySetpoint | None = None,
             timeout_s: float | None = None) -> StepResult:
        if self.deadline_s is not None and self._now() >= self.deadline_s:
            raise RunDeadline()
        link = self.link
        t_send = self._now()
        if self.native:
            with self._lock:
                if self._last_send is not None:
                    iv = t_send - self._last_send
                    self._intervals.append(iv)
                    self.late_steps += iv > 1.5 * self.step_s  # the link re-phased its grid
                self.steps += 1
            self._last_send = t_send
            r = link.step(setpoint or ZERO, timeout_s=timeout_s)
            self._measure(r.telemetry, r.frames)
            return r
        link.start_setpoint_stream(setpoint or ZERO)
        period = self.step_s
        target = (self._tick if self._tick is not None else t_send) + period
        late = target <= t_send
        if late:
            target = t_send + period
        with self._lock:
            if self._last_send is not None:
                self._intervals.append(t_send - self._last_send)
            self.steps += 1
            self.late_steps += late
        self._last_send = t_send
        while (left := target - self._now()) > 0:
            self._sleep(min(left, 0.05))
        self._tick = target
        if link.health().link_lost:
            raise LinkLost("autopilot heartbeat lost")
        return self._result(t_send)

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

    def _result(self, t_send: float) -> StepResult:
        link = self.link
        snap = link.telemetry()
        frames = []
        for stream in (Stream.DEPTH, Stream.RGB):
            f = link.latest_frame(stream)
            if f is not None and f.index > self._last_idx.get(stream, -1):
                self._last_idx[stream] = f.index
                frames.append(f)
        self._measure(snap, frames)
        now = self._now()
        since = self._since
        self._since = now
        c = snap.last_collision
        collisions = (c,) if c is not None and c.received_wall_s > since else ()
        texts = tuple(t for t in snap.statustexts if t.received_wall_s > since)
        stamp = snap.local.time_boot_ms or snap.attitude.time_boot_ms
        return StepResult(snap, tuple(frames), collisions, texts, stamp / 1000.0, now - t_send)

    def __getattr__(self, name):  # get_param, health, telemetry, ...: the link's
        if name == "link":
            raise AttributeError(name)
        return getattr(self.link, name)

    # ------------------------------------------------------------------ for the recorder
    def swap_link(self, link) -> None:
        """Fly on ``link`` from now on (after a reconnect)."""
        self.link = link
        self._tick = None
        self._last_send = None
        self._last_idx = {}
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
