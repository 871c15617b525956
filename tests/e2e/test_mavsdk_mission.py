"""MAVSDK-Python (mavsdk 4.x) flies a mission, a goto and an orbit against the bridge process
as against PX4 SITL: the bridge's defaults (real time ×1, camera on), MAVSDK on the offboard
port as PX4 SITL's 14540 (here a free port), MAVSDK's own Mission and Action plugins unchanged.

A pymavlink monitor on a second endpoint sees the same traffic and records what MAVSDK does not
hand out: MISSION_ITEM_REACHED in order, with the vehicle's reported LOCAL_POSITION_NED at that
moment. Durations are the vehicle's simulated time (telemetry timestamps)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, OrbitYawBehavior
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.telemetry import Telemetry

from tests.gcs import ROOT, free_udp_port
from tests.mission_client import HOME_ALT_AMSL_M, latlon_of, mavlink2_gcs


class Monitor(threading.Thread):
    """A MAVLink 2 client that keeps its endpoint (heartbeats) and records the autopilot's
    LOCAL_POSITION_NED, MISSION_ITEM_REACHED (with the position reported next) and
    HEARTBEAT custom modes."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.gcs = mavlink2_gcs(port)
        self.lock = threading.Lock()
        self.position = None
        self.reached: list[tuple[int, object]] = []
        self._pending: list[int] = []
        self.modes: list[int] = []
        self.stop = threading.Event()

    def run(self) -> None:
        last_hb = 0.0
        while not self.stop.is_set():
            if time.monotonic() - last_hb > 0.5:
                self.gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
                last_hb = time.monotonic()
            msg = self.gcs.recv(None, 0.1)
            if msg is None or msg.get_srcComponent() != 1:
                continue
            t = msg.get_type()
            with self.lock:
                if t == "LOCAL_POSITION_NED":
                    self.position = msg
                    for seq in self._pending:
                        self.reached.append((seq, msg))
                    self._pending = []
                elif t == "MISSION_ITEM_REACHED":
                    self._pending.append(msg.seq)
                elif t == "HEARTBEAT":
                    if not self.modes or self.modes[-1] != msg.custom_mode:
                        self.modes.append(msg.custom_mode)

    def pos(self):
        with self.lock:
            p = self.position
        return (p.x, p.y, p.z, p.time_boot_ms / 1000) if p is not None else None


def _wait(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            value = pred()
        except AttributeError:
            value = None
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def flight():
    port, mon_port = free_udp_port(), free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--world", "empty",
         "--mavlink", f"udpout:127.0.0.1:{port}", "--mavlink", f"udpin:127.0.0.1:{mon_port}"],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True,
    )
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    mon = Monitor(mon_port)
    try:
        mon.start()
        drone.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = drone.first_autopilot(30.0)
        assert system is not None, "MAVSDK found no autopilot"
        yield Action(system), Mission(system), Telemetry(system), mon
    finally:
        mon.stop.set()
        drone.destroy()
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        mon.join(2)
        mon.gcs.close()
        print(out)
        assert "Traceback" not in out


def _item(north: float, east: float, alt: float, *, speed=float("nan"), fly_through=True,
          radius=float("nan")) -> MissionItem:
    x, y = latlon_of(north, east)
    return MissionItem(latitude_deg=x * 1e-7, longitude_deg=y * 1e-7, relative_altitude_m=alt,
                       speed_m_s=speed, is_fly_through=fly_through, acceptance_radius_m=radius)


def test_mavsdk_uploads_starts_a_mission_then_goes_to_a_point_and_orbits(flight):
    action, mission, tel, mon = flight
    _wait(lambda: tel.health_all_ok(), 20, "health ok")
    plan = [_item(6, 0, 5, speed=4.0, radius=1.5), _item(6, 6, 5, fly_through=False, radius=1.0),
            _item(0, 6, 4, radius=1.5)]
    mission.upload_mission(MissionPlan(plan))
    down = mission.download_mission().mission_items
    assert len(down) == len(plan)
    for sent, got in zip(plan, down):
        assert got.latitude_deg == pytest.approx(sent.latitude_deg, abs=2e-7)
        assert got.longitude_deg == pytest.approx(sent.longitude_deg, abs=2e-7)
        assert got.relative_altitude_m == pytest.approx(sent.relative_altitude_m)
        assert got.acceptance_radius_m == pytest.approx(sent.acceptance_radius_m)
        assert got.is_fly_through == sent.is_fly_through
    assert down[0].speed_m_s == pytest.approx(4.0)

    action.arm()
    mission.start_mission()
    _wait(lambda: mon.modes and mon.modes[-1] == (4 << 16 | 4 << 24), 5, "AUTO.MISSION")
    _wait(mission.is_mission_finished, 90, "the mission to finish")
    progress = mission.mission_progress()
    assert (progress.current, progress.total) == (3, 3)
    # the monitor is a second endpoint: it files the last MISSION_ITEM_REACHED with the
    # LOCAL_POSITION_NED after it, which can come a moment after MAVSDK saw the mission finish
    _wait(lambda: len(mon.reached) >= 4, 5, "the monitor to record the last item reached")
    with mon.lock:
        reached = list(mon.reached)
    # MAVSDK's items on the wire: waypoint, its DO_CHANGE_SPEED, waypoint, waypoint
    assert [seq for seq, _ in reached] == [0, 1, 2, 3]
    for seq, (n, e, alt), radius in ((0, (6, 0, 5), 1.5), (2, (6, 6, 5), 1.0), (3, (0, 6, 4), 1.5)):
        p = dict(reached)[seq]
        assert math.hypot(p.x - n, p.y - e) <= radius + 0.4, (seq, p.x, p.y)  # + 1/20 s of flight
        assert abs(-p.z - alt) <= 0.8 + 0.2, (seq, p.z)

    # goto: AUTO.LOITER, fly there, hold
    x, y = latlon_of(-4.0, 6.0)
    action.goto_location(x * 1e-7, y * 1e-7, HOME_ALT_AMSL_M + 5.0, 0.0)
    _wait(lambda: mon.pos() and math.hypot(mon.pos()[0] + 4.0, mon.pos()[1] - 6.0) < 0.3
          and abs(mon.pos()[2] + 5.0) < 0.3, 30, "arrival at the goto point")
    assert mon.modes[-1] == (4 << 16 | 3 << 24)  # AUTO.LOITER

    # orbit: 4 m around a centre 4 m north of the vehicle, 2 m/s, nose to the centre
    x, y = latlon_of(0.0, 6.0)
    action.do_orbit(4.0, 2.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, x * 1e-7, y * 1e-7,
                    HOME_ALT_AMSL_M + 5.0)
    _wait(lambda: mon.modes[-1] == (3 << 16 | 1 << 24), 5, "the orbit mode (POSCTL, ORBIT)")
    t0 = mon.pos()[3]
    _wait(lambda: mon.pos()[3] - t0 >= 2.0, 10, "2 s of simulated time")  # onto the circle
    radii, t1 = [], mon.pos()[3]
    while mon.pos()[3] - t1 < 6.0:
        n, e, _, _ = mon.pos()
        radii.append(math.hypot(n, e - 6.0))
        time.sleep(0.1)
    assert len(radii) > 20 and max(abs(r - 4.0) for r in radii) < 0.5, (min(radii), max(radii))
