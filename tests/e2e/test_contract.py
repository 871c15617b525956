"""The contract of docs/mavlink.md, driven from both sides: Kestrel's agent link
(agent.link) against the real bridge process (python -m sim_bridge) over real UDP.

Each test names the contract section it holds to."""

from __future__ import annotations

import math
import os
import time

import pytest

from agent.link import ClockMode, LinkConfig, StartState, Stream, VelocitySetpoint
from agent.link.mavlink_link import MavlinkLink
from agent.link.telemetry import FlightMode
from tests.gcs import BridgeProcess, Scheme


def _link(bridge: BridgeProcess, **kw) -> MavlinkLink:
    cfg = LinkConfig(url=bridge.client_url, clock=kw.pop("clock", ClockMode.LOCKSTEP),
                     step_timeout_s=5.0, **kw)
    link = MavlinkLink(cfg)
    try:
        link.connect(timeout_s=60.0)
    except Exception as exc:
        raise bridge.start_error(f"was not heard by the link ({exc})") from exc
    return link


def _wait(pred, timeout_s: float, what: str):
    """Poll ``pred`` until true; a wall-clock ``timeout_s`` bounds the wait only."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _fly_sim(sim_ms, seconds: float) -> None:
    """Let ``seconds`` of the vehicle's simulated time pass, read from ``sim_ms()`` (the
    vehicle's own timestamps, ms); the wall-clock bound is generous slack only."""
    t0 = sim_ms()
    _wait(lambda: sim_ms() - t0 >= 1e3 * seconds, 10 * seconds + 10,
          f"{seconds} s of simulated time")


WALL_X_M = 10.0
"""North of the start, m: where the wall world's wall stands (its near face 0.2 m short)."""


@pytest.fixture(scope="module")
def wall_bridge(tmp_path_factory):
    """One lockstep bridge for the module's lockstep tests, each of which resets the vehicle
    first: a world with one wall across the way, 10 m north of the start."""
    path = tmp_path_factory.mktemp("wall") / "wall.toml"
    path.write_text(
        'name = "wall"\n[start]\nposition_ned_m = [0.0, 0.0, -1.5]\n[person]\nbehaviour = "none"\n'
        '[[obstacles]]\nkind = "box"\nname = "wall"\n'
        f'position_ne_m = [{WALL_X_M}, 0.0]\nsize_m = [0.4, 10.0, 5.0]\n'
    )
    with BridgeProcess("--world", str(path), "--clock", "lockstep") as bridge:
        yield bridge


def test_identities_reset_and_step_reply(wall_bridge):
    """Identities; Kestrel sim reset; Clocks and lockstep; Camera frames."""
    link = _link(wall_bridge)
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
        assert not r.collided  # ≈ 6 m flown: short of the wall
        h = link.health()
        assert not h.frame_drops and h.sequence_total.lost == 0
    finally:
        link.close()


def test_collision_reported_to_the_agent(wall_bridge):
    """Collisions: COLLISION with the obstacle id, STATUSTEXT, disarmed, reset clears it."""
    link = _link(wall_bridge)
    try:
        link.sim_reset(seed=0, start_state=StartState.HOVER_OFFBOARD)
        hit = None
        for _ in range(80):
            r = link.step(VelocitySetpoint.body(1.2, 0.0, 0.0))
            if r.collided:
                hit = r
                break
        assert hit is not None
        assert hit.collisions[-1].obstacle_id == 1
        assert any("Collision" in s.text for s in hit.statustexts)
        assert WALL_X_M - 1.0 < hit.telemetry.local.x_m < WALL_X_M
        r = link.step(VelocitySetpoint.body(0.0, 0.0, 0.0))
        assert r.collided and not r.telemetry.armed  # repeated while crashed
        again = link.sim_reset(seed=0, start_state=StartState.HOVER_OFFBOARD)
        assert not again.collided and again.telemetry.armed
        assert not link.step(VelocitySetpoint.body(0.0, 0.0, 0.0)).collided
    finally:
        link.close()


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


def test_realtime_offboard_with_the_mavlink_link():
    """Offboard as PX4: stream first, then OFFBOARD; the vehicle follows; stop → Hold."""
    bridge = BridgeProcess("--world", "empty", "--clock", "realtime", "--speed", "2", "--no-camera")
    link = _link(bridge, clock=ClockMode.REALTIME)
    try:
        link.arm()
        link.takeoff()
        _wait(lambda: link.telemetry().local.z_m < -2.3, 20, "takeoff above 2.3 m")
        link.start_offboard(VelocitySetpoint.ned(1.0, 0.0, 0.0))
        _fly_sim(lambda: link.telemetry().local.time_boot_ms, 3.0)
        tel = link.telemetry()
        assert tel.flight_mode is FlightMode.OFFBOARD
        assert abs(tel.local.vx_m_s - 1.0) < 0.15 and tel.local.x_m > 1.5
        link.stop_offboard()
        _wait(lambda: link.telemetry().flight_mode is FlightMode.HOLD, 10, "HOLD")
        # PX4 needs setpoints faster than 2 Hz to stay in offboard; the stream's own rate is
        # bench/ material, not a unit test's
        assert link.health().setpoint_jitter.mean_rate_hz > 2.0
    finally:
        link.close()
        bridge.stop()


def test_mavsdk_backend_flies_the_bridge():
    """The agent's MAVSDK backend (flight-control path) against the bridge on PX4 SITL-style
    ports: arm, takeoff, offboard body velocity, land."""
    from agent.link import Backend
    from agent.link.mavsdk_backend import MavsdkLink

    bridge = BridgeProcess("--world", "empty", "--speed", "2", "--no-camera",
                           endpoint=Scheme.UDPOUT)
    link = MavsdkLink(LinkConfig(url=f"udpin:0.0.0.0:{bridge.port}", backend=Backend.MAVSDK,
                                 clock=ClockMode.REALTIME))
    # the backend's snapshot carries no timestamps: the simulated clock is read from MAVSDK's
    # own attitude sample (ATTITUDE.time_boot_ms as timestamp_us)
    def sim_ms():
        return link._telemetry.attitude_euler().timestamp_us / 1e3

    try:
        try:
            link.connect(timeout_s=30.0)
        except Exception as exc:
            raise bridge.start_error(f"was not found by MAVSDK ({exc})") from exc
        link.arm()
        link.takeoff()
        _wait(lambda: link.telemetry().local.z_m < -2.3, 20, "takeoff above 2.3 m")
        x0 = link.telemetry().local.x_m
        link.start_offboard(VelocitySetpoint.body(1.0, 0.0, 0.0))
        _fly_sim(sim_ms, 3.0)
        tel = link.telemetry()
        assert tel.flight_mode is FlightMode.OFFBOARD
        assert tel.local.x_m - x0 > 1.5  # heading north at start: body forward = north
        link.stop_offboard()
        link.land()
        _wait(lambda: link.telemetry().local.z_m > -0.1, 30, "landed")
    finally:
        link.close()
        bridge.stop()
