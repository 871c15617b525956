"""A real MAVSDK client (mavsdk 4.x, ctypes over MAVSDK C++) flies the bridge process the way
it flies PX4 SITL: default ports, no configuration, the defaults a user runs (real time at ×1,
camera on — so the camera frames stream beside the telemetry MAVSDK needs). The trajectory is
checked, not just the return codes, and durations are counted on the vehicle's simulated clock
(ATTITUDE's time_boot_ms, which MAVSDK hands out as ``timestamp_us``)."""

from __future__ import annotations

import threading
import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

from tests.gcs import BridgeProcess, Scheme


class Watch:
    """The latest value of each subscribed telemetry field, filled by MAVSDK's callbacks."""

    FIELDS = ("position", "position_velocity_ned", "attitude_euler", "armed", "flight_mode",
              "health", "in_air", "landed_state")

    def __init__(self, tel: Telemetry) -> None:
        self._lock = threading.Lock()
        self._v: dict[str, object] = {}
        self.counts = dict.fromkeys(self.FIELDS, 0)
        for name in self.FIELDS:
            getattr(tel, f"subscribe_{name}")(self._setter(name))

    def _setter(self, name: str):
        def cb(value, _user_data):
            with self._lock:
                self._v[name] = value
                self.counts[name] += 1
        return cb

    def __getattr__(self, name: str):
        if name not in Watch.FIELDS:
            raise AttributeError(name)
        with self._lock:
            return self._v.get(name)

    def sim_s(self) -> float:
        """Simulated time of the newest ATTITUDE, s (0 before the first)."""
        a = self.attitude_euler
        return a.timestamp_us * 1e-6 if a is not None else 0.0

    def pos(self) -> tuple[float, float, float]:
        p = self.position_velocity_ned.position
        return p.north_m, p.east_m, p.down_m


def _wait(pred, timeout_s: float, what: str, w: Watch | None = None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            value = pred()
        except AttributeError:  # a field not received yet
            value = None
        if value:
            return value
        time.sleep(0.02)
    extra = f"; MAVSDK saw {w.counts}, mode {w.flight_mode}, in_air {w.in_air}" if w else ""
    raise AssertionError(f"timed out waiting for {what}{extra}")


def _fly_sim(w: Watch, seconds: float) -> None:
    """Let ``seconds`` of simulated time pass, on the vehicle's clock (the wall-clock bound is
    slack for a loaded machine only: at ×1 the same, normally)."""
    t0 = w.sim_s()
    _wait(lambda: w.sim_s() - t0 >= seconds, 10 * seconds + 10, f"{seconds} s of sim time", w)


@pytest.fixture
def mavsdk_flight():
    # the bridge sends to the port MAVSDK listens on, exactly as PX4 SITL does with 14540; the
    # bridge's defaults otherwise (real time ×1, camera on)
    bridge = BridgeProcess("--world", "empty", endpoint=Scheme.UDPOUT)
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        drone.add_any_connection(f"udpin://0.0.0.0:{bridge.port}")
        system = drone.first_autopilot(30.0)
        if system is None:
            raise bridge.start_error("was not found by MAVSDK within 30 s")
        tel = Telemetry(system)
        yield Action(system), Offboard(system), tel, Watch(tel)
    finally:
        drone.destroy()
        print(bridge.stop())


def test_mavsdk_full_flight_with_camera_on(mavsdk_flight, capfd):
    action, offboard, tel, w = mavsdk_flight
    _wait(lambda: w.health.is_armable and w.health.is_local_position_ok, 15, "health ok", w)
    assert tel.health_all_ok()
    assert w.landed_state == LandedState.ON_GROUND and w.in_air is False
    assert abs(action.get_takeoff_altitude() - 2.5) < 1e-3  # read from MIS_TAKEOFF_ALT
    action.arm()
    _wait(lambda: w.armed, 5, "armed", w)
    action.takeoff()
    _wait(lambda: w.in_air, 10, "in air", w)
    _wait(lambda: abs(w.pos()[2] + 2.5) < 0.15, 20, "takeoff altitude 2.5 m", w)
    _wait(lambda: w.landed_state == LandedState.IN_AIR, 5, "landed state IN_AIR", w)
    assert w.position.relative_altitude_m == pytest.approx(2.5, abs=0.2)
    n0, e0, d0 = w.pos()

    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    offboard.start()
    _wait(lambda: int(w.flight_mode) == FlightMode.OFFBOARD, 5, "OFFBOARD mode", w)
    # NED velocity: 1 m/s north for 3 s of sim time
    offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    _fly_sim(w, 3.0)
    pv = w.position_velocity_ned
    assert abs(pv.velocity.north_m_s - 1.0) < 0.15
    assert pv.position.north_m - n0 > 1.8
    assert abs(pv.position.east_m - e0) < 0.3 and abs(pv.position.down_m - d0) < 0.3

    # turn to face east (yaw 90°), then fly "forward" in the body frame → the vehicle moves east
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
    _wait(lambda: abs(w.attitude_euler.yaw_deg - 90.0) < 3.0, 10, "yaw 90°", w)
    n1, e1, _ = w.pos()
    offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
    _fly_sim(w, 3.0)
    n2, e2, _ = w.pos()
    assert e2 - e1 > 1.8 and abs(n2 - n1) < 0.4

    # yaw rate 30°/s in the body frame: 2 s of sim time after 1 s to spin up → ~60°
    offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0))
    _fly_sim(w, 1.0)
    y0, t0 = w.attitude_euler.yaw_deg, w.sim_s()
    _fly_sim(w, 2.0)
    a = w.attitude_euler
    turned = (a.yaw_deg - y0 + 180.0) % 360.0 - 180.0
    rate = turned / (a.timestamp_us * 1e-6 - t0)
    assert 25.0 < rate < 35.0, (turned, rate)

    offboard.stop()
    _wait(lambda: int(w.flight_mode) == FlightMode.HOLD, 5, "HOLD after offboard stop", w)
    action.land()
    _wait(lambda: w.landed_state == LandedState.LANDING, 5, "landing", w)
    _wait(lambda: not w.in_air, 30, "landed", w)
    _wait(lambda: w.landed_state == LandedState.ON_GROUND, 5, "on ground", w)
    assert abs(w.pos()[2]) < 0.15
    _wait(lambda: not w.armed, 10, "auto-disarm after landing", w)
    assert all(w.counts.values()), w.counts
    log = capfd.readouterr()
    assert "timed out" not in log.out + log.err  # MAVSDK never lost the vehicle's heartbeat
