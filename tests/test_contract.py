"""The contract of docs/mavlink.md, driven from both sides: Kestrel's agent link
(agent.link) against the real bridge process (python -m sim_bridge) over real UDP.

Each test names the contract section it holds to."""

from __future__ import annotations

import math
import os
import time

import pytest

from agent.link import ClockMode, LinkConfig, StartState, Stream, VelocitySetpoint
from agent.link.pymavlink_link import PymavlinkLink
from agent.link.telemetry import FlightMode
from tests.gcs import BridgeProcess


def _link(bridge: BridgeProcess, **kw) -> PymavlinkLink:
    cfg = LinkConfig(url=f"udpout:127.0.0.1:{bridge.port}", clock=kw.pop("clock", ClockMode.LOCKSTEP),
                     step_timeout_s=5.0, **kw)
    link = PymavlinkLink(cfg)
    link.connect(timeout_s=60.0)
    return link


@pytest.fixture
def wall_world(tmp_path):
    path = tmp_path / "wall.toml"
    path.write_text(
        'name = "wall"\n[start]\nposition_ned_m = [0.0, 0.0, -1.5]\n[person]\nbehaviour = "none"\n'
        '[[obstacles]]\nkind = "box"\nname = "wall"\nposition_ne_m = [5.0, 0.0]\nsize_m = [0.4, 10.0, 5.0]\n'
    )
    return path


def test_identities_reset_and_step_reply():
    """Identities; Kestrel sim reset; Clocks and lockstep; Camera frames."""
    bridge = BridgeProcess("--world", "simple", "--clock", "lockstep")
    link = _link(bridge)
    try:
        assert (link.target_system, link.target_component) == (1, 1)  # the camera (100) is not taken
        first = link.sim_reset(seed=77, start_state=StartState.HOVER_OFFBOARD)
        assert first.seed == 77
        tel = first.telemetry
        assert tel.armed and tel.flight_mode is FlightMode.OFFBOARD
        assert tel.local.z_m < -1.0  # hovering at the start altitude
        d0, c0 = first.frame(Stream.DEPTH), first.frame(Stream.RGB)
        assert d0.image.shape == (84, 84) and c0.image.shape == (160, 160, 3)
        t = first.sim_time_s
        for k in range(25):
            r = link.step(VelocitySetpoint.body(1.2, 0.0, 0.0, math.pi / 6 if k % 10 < 5 else -math.pi / 6))
            assert r.sim_time_s == pytest.approx(t + 0.2, abs=1e-6)
            t = r.sim_time_s
            d, c = r.frame(Stream.DEPTH), r.frame(Stream.RGB)
            assert d.index == d0.index + k + 1 and c.index == c0.index + k + 1
            assert float(d.image.min()) >= 0.0 and float(d.image.max()) <= 20.0 + 1e-6
        assert r.telemetry.local.vx_m_s ** 2 + r.telemetry.local.vy_m_s ** 2 > 0.8 ** 2
        h = link.health()
        assert not h.frame_drops and h.sequence_total.lost == 0
    finally:
        link.close()
        bridge.stop()


def test_collision_reported_to_the_agent(wall_world):
    """Collisions: COLLISION with the obstacle id, STATUSTEXT, disarmed, reset clears it."""
    bridge = BridgeProcess("--world", str(wall_world), "--clock", "lockstep")
    link = _link(bridge)
    try:
        link.sim_reset(seed=0, start_state=StartState.HOVER_OFFBOARD)
        hit = None
        for _ in range(50):
            r = link.step(VelocitySetpoint.body(1.2, 0.0, 0.0))
            if r.collided:
                hit = r
                break
        assert hit is not None
        assert hit.collisions[-1].obstacle_id == 1
        assert any("Collision" in s.text for s in hit.statustexts)
        assert 4.0 < hit.telemetry.local.x_m < 5.0
        r = link.step(VelocitySetpoint.body(0.0, 0.0, 0.0))
        assert r.collided and not r.telemetry.armed  # repeated while crashed
        again = link.sim_reset(seed=0, start_state=StartState.HOVER_OFFBOARD)
        assert not again.collided and again.telemetry.armed
        assert not link.step(VelocitySetpoint.body(0.0, 0.0, 0.0)).collided
    finally:
        link.close()
        bridge.stop()


def test_signing_end_to_end(tmp_path):
    """Signing: the agent signs, the bridge verifies and signs back."""
    key_file = tmp_path / "key.hex"
    key_file.write_text(os.urandom(32).hex())
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--signing-key", str(key_file))
    link = _link(bridge, signing_key_path=str(key_file))
    try:
        r = link.sim_reset(seed=3, start_state=StartState.HOVER_OFFBOARD)
        assert r.seed == 3
        assert link.step(VelocitySetpoint.body(0.5, 0.0, 0.0)).frame(Stream.DEPTH) is not None
    finally:
        link.close()
        bridge.stop()


def test_realtime_offboard_with_the_pymavlink_link():
    """Offboard as PX4: stream first, then OFFBOARD; the vehicle follows; stop → Hold."""
    bridge = BridgeProcess("--world", "empty", "--clock", "realtime", "--speed", "2", "--no-camera")
    link = _link(bridge, clock=ClockMode.REALTIME)
    try:
        link.arm()
        link.takeoff()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (link.telemetry().local.z_m < -2.3):
            time.sleep(0.05)
        assert link.telemetry().local.z_m < -2.3
        link.start_offboard(VelocitySetpoint.ned(1.0, 0.0, 0.0))
        time.sleep(1.5)  # 3 s simulated
        tel = link.telemetry()
        assert tel.flight_mode is FlightMode.OFFBOARD
        assert abs(tel.local.vx_m_s - 1.0) < 0.15 and tel.local.x_m > 1.5
        link.stop_offboard()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and link.telemetry().flight_mode is not FlightMode.HOLD:
            time.sleep(0.05)
        assert link.telemetry().flight_mode is FlightMode.HOLD
        jitter = link.health().setpoint_jitter
        assert jitter.mean_rate_hz >= 10.0
    finally:
        link.close()
        bridge.stop()


def test_mavsdk_backend_flies_the_bridge():
    """The agent's MAVSDK backend (flight-control path) against the bridge on PX4 SITL-style
    ports: arm, takeoff, offboard body velocity, land."""
    from agent.link import Backend
    from agent.link.mavsdk_backend import MavsdkLink
    from tests.gcs import ROOT, free_udp_port
    import subprocess
    import sys

    port = free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--world", "empty", "--speed", "2", "--no-camera",
         "--mavlink", f"udpout:127.0.0.1:{port}"], cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = MavsdkLink(LinkConfig(url=f"udpin:0.0.0.0:{port}", backend=Backend.MAVSDK, clock=ClockMode.REALTIME))
    try:
        link.connect(timeout_s=30.0)
        link.arm()
        link.takeoff()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (link.telemetry().local.z_m < -2.3):
            time.sleep(0.1)
        assert link.telemetry().local.z_m < -2.3
        x0 = link.telemetry().local.x_m
        link.start_offboard(VelocitySetpoint.body(1.0, 0.0, 0.0))
        time.sleep(1.5)
        tel = link.telemetry()
        assert tel.flight_mode is FlightMode.OFFBOARD
        assert tel.local.x_m - x0 > 1.5  # heading north at start: body forward = north
        link.stop_offboard()
        link.land()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and link.telemetry().local.z_m < -0.1:
            time.sleep(0.1)
        assert link.telemetry().local.z_m > -0.15
    finally:
        link.close()
        proc.terminate()
        proc.wait(timeout=10)
