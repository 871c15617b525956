"""End-to-end: the link against the real bridge (``python -m sim_bridge``) in a subprocess."""
from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import pytest

from agent.link import ClockMode, LinkConfig, StartState, Stream, VelocitySetpoint
from agent.link.mavlink_link import MavlinkLink
from tests.gcs import BridgeProcess, Scheme


def _lockstep_bridge(*bridge_args: str) -> BridgeProcess:
    """``python -m sim_bridge`` in lockstep, sending to the port a link listens on (udpin)."""
    return BridgeProcess("--clock", "lockstep", *bridge_args, endpoint=Scheme.UDPOUT)


@pytest.fixture(scope="module")
def bridge():
    """The default lockstep bridge, shared: each test connects a new link and resets first."""
    with _lockstep_bridge() as b:
        yield b


@contextlib.contextmanager
def _linked(bridge: BridgeProcess, **link_config):
    """A connected link (udpin) to ``bridge``; closed on exit, leaving the port free."""
    link = MavlinkLink(LinkConfig(url=bridge.client_url, clock=ClockMode.LOCKSTEP,
                                    step_timeout_s=5.0, **link_config))
    try:
        try:
            link.connect(timeout_s=60.0)
        except Exception as exc:
            raise bridge.start_error(f"was not heard by the link ({exc})") from exc
        yield link
    finally:
        link.close()


@pytest.mark.timeout(120)
def test_lockstep_reset_and_steps_against_the_bridge(bridge):
    with _linked(bridge) as link:
        assert (link.target_system, link.target_component) == (1, 1)
        obs = link.sim_reset(seed=1, start_state=StartState.HOVER_OFFBOARD)
        assert obs.seed == 1
        assert obs.frame(Stream.DEPTH) is not None and obs.frame(Stream.RGB) is not None
        t_prev = obs.sim_time_s
        for _ in range(10):
            r = link.step(VelocitySetpoint.body(0.5, 0.0, 0.0))
            assert r.sim_time_s == pytest.approx(t_prev + 0.2, abs=1e-3)
            t_prev = r.sim_time_s
            assert {f.stream for f in r.frames} == {Stream.DEPTH, Stream.RGB}
        h = link.health()
        assert not h.frame_drops and h.sequence_total.lost == 0


@pytest.mark.timeout(120)
def test_lockstep_link_receives_in_the_callers_thread_and_survives_idle_time(bridge):
    """In lockstep over UDP the link runs no reader thread: waits receive. Heartbeats that
    queued while the agent was busy for longer than the heartbeat timeout are read before the
    link judges the heartbeat, so an idle agent does not see a false LinkLost."""
    with _linked(bridge, heartbeat_timeout_s=1.5) as link:
        assert [t.name for t in threading.enumerate() if t.name == "kestrel-link-reader"] == []
        link.sim_reset(seed=3, start_state=StartState.HOVER_OFFBOARD)
        hb_before = link.health().heartbeats_received
        time.sleep(3.5)  # "busy": nobody reads the socket; the bridge keeps sending 1 Hz heartbeats
        h = link.health()  # drains what queued, then judges
        assert not h.link_lost and h.heartbeats_received >= hb_before + 2
        r = link.step(VelocitySetpoint.body(0.5, 0.0, 0.0))
        assert {f.stream for f in r.frames} == {Stream.DEPTH, Stream.RGB}
        time.sleep(3.5)
        t_before = r.sim_time_s
        r = link.step(VelocitySetpoint.body(0.5, 0.0, 0.0))  # straight into a step: no LinkLost
        assert r.sim_time_s == pytest.approx(t_before + 0.2, abs=1e-3)


@pytest.mark.timeout(120)
def test_depth_unit_option_reaches_the_link_through_the_frame_scale():
    """``--depth-unit-mm 5``: the depth PNG carries 5 mm units, the frame's URL says so, and the
    link's metres are units × 0.005 (sky and far pixels at the 20 m clip read 4000 units)."""
    with _lockstep_bridge("--depth-unit-mm", "5") as coarse, _linked(coarse) as link:
        link.sim_reset(seed=3, start_state=StartState.HOVER_OFFBOARD)
        r = link.step(VelocitySetpoint.body(0.5, 0.0, 0.0))
        depth = r.frame(Stream.DEPTH)
        assert depth is not None and depth.raw is not None
        assert int(depth.raw.max()) == 4000  # 20 m / 5 mm
        assert np.array_equal(depth.image, depth.raw.astype(np.float32) * np.float32(0.005))
        assert 0.0 < float(depth.image.min()) < 20.0
