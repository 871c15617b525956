"""The bridge's two loops, on top of its MAVLink adapter (:class:`sim_bridge.bridge.Bridge`).

- :func:`run_lockstep`: simulated time advances ``KS_STEP_S`` per setpoint received and is
  answered by its step reply — as fast as the client goes, the same bytes for the same seed
  and messages whatever its pace; only the heartbeats between steps follow the wall clock.
- :func:`run_realtime`: simulated time follows wall time × ``speed``, one control update at a
  time; telemetry and frames stream at their intervals.

Idle time goes to loading the next reset's JSBSim instance (≈ 2.7 ms, see
:meth:`sim_bridge.simulation.Simulation.prepare_reset`).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from sim_bridge.bridge import Bridge

SPARE_LOAD_WALL_S = 0.006
"""Real time: the JSBSim instance for the next reset is loaded (≈ 2.7 ms) only when at least
this much wall time is left before the next control update."""
IDLE_POLL_S = 0.1
"""Lockstep: how long one wait for input lasts when no step is pending, wall s (heartbeats
are checked between waits)."""
REALTIME_MAX_POLL_S = 0.05
"""Real time: the longest wait for input between control updates, wall s."""


def run_lockstep(bridge: "Bridge") -> None:
    """Steps on request until ``bridge.stop()``."""
    sim = bridge.sim
    bridge.wall_heartbeat()
    while not bridge.stopping:
        bridge.poll(0.0 if bridge.steps_requested else IDLE_POLL_S)
        bridge.flush_events()
        while bridge.steps_requested > 0:
            bridge.step()
        bridge.wall_heartbeat()
        bridge.tick_protocols()
        if not sim.reset_prepared:
            # The client is busy with a reply: load what the next reset needs (≈ 2.7 ms
            # out of every reset), unless input is already waiting.
            bridge.poll(0.0)
            if bridge.steps_requested == 0:
                sim.prepare_reset()


def run_realtime(bridge: "Bridge", speed: float) -> None:
    """Simulated time at ``speed`` × wall time until ``bridge.stop()``."""
    sim = bridge.sim
    dt = 1.0 / sim.config.control_rate_hz
    speed = max(speed, 1e-3)
    t0_wall = time.monotonic()
    t0_sim = sim.time_s
    bridge.wall_heartbeat()
    while not bridge.stopping:
        target_sim = t0_sim + (time.monotonic() - t0_wall) * speed
        behind = 0
        while sim.time_s + dt <= target_sim + 1e-9:
            bridge.update()
            behind += 1
            if behind > 20 * speed + 20:  # far behind (debugger, suspend): skip, don't spiral
                t0_sim, t0_wall = sim.time_s, time.monotonic()
                break
        if behind:
            bridge.stream_telemetry()
        bridge.wall_heartbeat()
        bridge.tick_protocols()
        next_sim = sim.time_s + dt
        wait = (next_sim - t0_sim) / speed - (time.monotonic() - t0_wall)
        if wait > SPARE_LOAD_WALL_S and sim.prepare_reset():
            continue  # idle time went to the next reset's JSBSim load
        bridge.poll(min(max(wait, 0.0), REALTIME_MAX_POLL_S))
        bridge.flush_events()
