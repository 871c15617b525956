"""A real MAVSDK client (mavsdk 4.x, ctypes over MAVSDK C++) flies the bridge process the way
it flies PX4 SITL: default ports, no configuration. The trajectory is checked, not just the
return codes."""

from __future__ import annotations

import time

import pytest

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

from tests.gcs import ROOT, free_udp_port  # noqa: E402

import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402


def _wait(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def mavsdk_flight():
    port = free_udp_port()
    # the bridge sends to the port MAVSDK listens on, exactly as PX4 SITL does with 14540
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--world", "empty", "--clock", "realtime", "--speed", "2",
         "--mavlink", f"udpout:127.0.0.1:{port}", "--no-camera"],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        drone.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = drone.first_autopilot(30.0)
        assert system is not None, "MAVSDK found no autopilot"
        yield Action(system), Offboard(system), Telemetry(system)
    finally:
        drone.destroy()
        proc.terminate()
        proc.wait(timeout=10)


def _pos(tel):
    pv = tel.position_velocity_ned()
    return pv.position.north_m, pv.position.east_m, pv.position.down_m


def test_mavsdk_full_flight(mavsdk_flight):
    action, offboard, tel = mavsdk_flight
    _wait(lambda: tel.health_all_ok(), 15, "health all ok")
    assert abs(action.get_takeoff_altitude() - 2.5) < 1e-3  # read from MIS_TAKEOFF_ALT
    action.arm()
    _wait(lambda: tel.armed(), 5, "armed")
    action.takeoff()
    _wait(lambda: tel.in_air(), 10, "in air")
    _wait(lambda: abs(_pos(tel)[2] + 2.5) < 0.15, 20, "takeoff altitude 2.5 m")
    n0, e0, d0 = _pos(tel)

    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    offboard.start()
    _wait(lambda: int(tel.flight_mode()) == FlightMode.OFFBOARD, 5, "OFFBOARD mode")
    # NED velocity: 1 m/s north for 3 s of sim time (1.5 s wall at x2)
    offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    time.sleep(1.5)
    pv = tel.position_velocity_ned()
    assert abs(pv.velocity.north_m_s - 1.0) < 0.15
    assert pv.position.north_m - n0 > 1.8
    assert abs(pv.position.east_m - e0) < 0.3 and abs(pv.position.down_m - d0) < 0.3

    # body frame: turn to face east (yaw 90°), then fly "forward" → the vehicle moves east
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
    _wait(lambda: abs(tel.attitude_euler().yaw_deg - 90.0) < 3.0, 10, "yaw 90°")
    n1, e1, _ = _pos(tel)
    offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
    time.sleep(1.5)
    n2, e2, _ = _pos(tel)
    assert e2 - e1 > 1.8 and abs(n2 - n1) < 0.4

    # yaw rate 30°/s in the body frame for ~2 s sim
    offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0))
    time.sleep(0.5)
    y0 = tel.attitude_euler().yaw_deg
    time.sleep(1.0)
    y1 = tel.attitude_euler().yaw_deg
    turned = (y1 - y0 + 180.0) % 360.0 - 180.0
    assert 45.0 < turned < 75.0  # 2 s sim x 30°/s = 60°

    offboard.stop()
    _wait(lambda: int(tel.flight_mode()) == FlightMode.HOLD, 5, "HOLD after offboard stop")
    action.land()
    _wait(lambda: not tel.in_air(), 30, "landed")
    assert abs(_pos(tel)[2]) < 0.15
    _wait(lambda: not tel.armed(), 10, "auto-disarm after landing")
