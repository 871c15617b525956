"""The MAVLink-free simulation core (sim_bridge.simulation): no MAVLink in it, one clock,
reset(seed, start), crashes, each piece of state with one owner; and JSBSim that never
prints to the process' console nor swaps its streams."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import threading

import numpy as np
import pytest

from sim_bridge.autopilot.commander import Commander
from sim_bridge.autopilot.modes import FlightMode
from sim_bridge.autopilot.setpoints import OffboardSetpoint
from sim_bridge.fdm import FlightDynamics
from sim_bridge.simulation import GROUND_COLLISION_ID, Simulation, SimulationConfig, StartState
from tests.gcs import ROOT

NAN = math.nan


def _velocity(vx: float, vy: float = 0.0, vz: float = 0.0, yaw_rate: float = 0.0,
              body: bool = True) -> OffboardSetpoint:
    return OffboardSetpoint((NAN, NAN, NAN), (vx, vy, vz), body, NAN, yaw_rate)


def test_the_simulation_imports_no_mavlink():
    """Imported alone (a fresh interpreter), sim_bridge.simulation brings in neither pymavlink
    nor anything of sim_bridge.mavlink_io."""
    code = ("import json, sys; import sim_bridge.simulation; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('pymavlink', "
            "'sim_bridge.mavlink_io', 'sim_bridge.bridge', 'mavsdk', 'agent')))))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1]) == []


def _fly(sim: Simulation, steps: int) -> list[tuple]:
    trace = []
    for k in range(steps):
        sim.on_setpoint(_velocity(1.5, 0.3 * math.sin(k / 3), -0.1, 0.4 * math.cos(k / 4)))
        sim.advance(0.2)
        s = sim.state
        trace.append((sim.time_s, *s.position_ned_m.tolist(), *s.euler_rad.tolist()))
    return trace


def test_reset_repeats_an_episode_bit_for_bit_and_the_clock_goes_on():
    cfg = SimulationConfig(world="simple", seed=7, camera_enabled=False)
    a, b = Simulation(cfg), Simulation(cfg)
    assert a.reset(42, StartState.HOVER_OFFBOARD) == 42 and a.episode == 1
    b.reset(42, StartState.HOVER_OFFBOARD)
    run_a, run_b = _fly(a, 12), _fly(b, 12)
    assert run_a == run_b
    t = a.time_s
    assert t == pytest.approx(12 * 0.2)
    a.reset(42, StartState.HOVER_OFFBOARD)  # the same episode again, later on the clock
    assert a.time_s == t and a.episode_time_s == 0.0 and a.episode == 2
    again = _fly(a, 12)
    assert [r[1:] for r in again] == [r[1:] for r in run_a]
    assert again[0][0] == pytest.approx(t + 0.2)
    # None: the next seed of the sequence; the episode index recorded as given
    seed = a.reset(None, StartState.GROUND, episode=10)
    assert a.episode == 10 and seed != 42 and not a.vehicle.armed
    assert a.reset(None) != seed  # (episode 11's seed)


def test_armed_and_crashed_have_one_owner_the_vehicle():
    sim = Simulation(SimulationConfig(world="empty", camera_enabled=False))
    cmd, vehicle = sim.commander, sim.vehicle
    names = {f.name for f in dataclasses.fields(Commander)}
    assert "armed" not in names and "crashed" not in names  # nothing to copy per tick
    assert not cmd.armed and not vehicle.armed
    assert cmd.arm(True, False, sim.view()).text == "Armed"
    assert vehicle.armed  # at once, not at the next tick
    assert cmd.takeoff(3.0, sim.view()).result == 0
    sim.advance(6.0)
    assert cmd.mode is FlightMode.HOLD and sim.state.position_ned_m[2] < -2.5
    vehicle.disarm()  # whoever switches the motors off: the commander sees it
    assert not cmd.armed
    sim.reset(1, StartState.HOVER_OFFBOARD)
    assert cmd.armed and vehicle.armed and cmd.mode is FlightMode.OFFBOARD


def test_a_dive_into_the_ground_is_a_crash_the_commander_and_vehicle_agree_on():
    sim = Simulation(SimulationConfig(world="empty", camera_enabled=False))
    sim.reset(3, StartState.HOVER_OFFBOARD)
    crashes = []
    for _ in range(40):
        sim.on_setpoint(_velocity(0.8, 0.0, 3.0))
        crashes += sim.advance(0.2)
        if crashes:
            break
    assert len(crashes) == 1
    crash = crashes[0]
    assert crash.collision_id == GROUND_COLLISION_ID == sim.collision_id
    assert crash.what.startswith("ground at")
    assert sim.crashed and sim.vehicle.killed and sim.commander.crashed
    assert not sim.commander.armed and not sim.vehicle.armed
    assert sim.commander.events[-1][1] == f"Collision: {crash.what}"
    assert sim.advance(1.0) == []  # a crashed vehicle does not crash again
    denied = sim.commander.arm(True, True, sim.view())
    assert denied.result == 2 and not sim.vehicle.armed  # not even forced
    sim.reset(3, StartState.HOVER_HOLD)
    assert not sim.crashed and sim.collision_id is None and sim.vehicle.armed


def test_render_at_the_vehicle_or_a_given_pose():
    sim = Simulation(SimulationConfig(world="simple", seed=2))
    sim.reset(5, StartState.HOVER_HOLD)
    here = sim.render()
    s = sim.state
    assert np.array_equal(here.depth_m, sim.render(s.position_ned_m, s.quaternion_wxyz).depth_m)
    there = sim.render(np.array((0.0, 0.0, -30.0)), np.array((1.0, 0.0, 0.0, 0.0)))
    assert not np.array_equal(here.depth_m, there.depth_m)


# ------------------------------------------------------------------ JSBSim stays quiet
def test_loading_and_resetting_the_f450_prints_nothing(capfd):
    capfd.readouterr()
    fdm = FlightDynamics()
    for airborne in (True, False, True):
        fdm.reset((0.0, 0.0, -2.0), 0.3, airborne=airborne)
    fdm.prepare_spare()
    fdm.reset((1.0, 0.0, 0.0), 0.0)
    worker = threading.Thread(target=lambda: FlightDynamics().reset((0.0, 0.0, -1.0), 0.0, True))
    worker.start()  # another thread: JSBSim's logger is per thread
    worker.join()
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_a_reset_leaves_the_process_streams_alone(capfd):
    """Another thread printing while the vehicle resets is heard, every line, and sees the
    same sys.stdout / sys.stderr throughout (nothing is swapped, no fd redirected)."""
    stdout, stderr = sys.stdout, sys.stderr
    seen: set[tuple[int, int]] = set()
    stop = threading.Event()
    n = [0]

    def chatter():
        while not stop.is_set():
            seen.add((id(sys.stdout), id(sys.stderr)))
            print(f"tick {n[0]}", flush=True)
            n[0] += 1

    capfd.readouterr()
    t = threading.Thread(target=chatter)
    t.start()
    try:
        fdm = FlightDynamics()
        for k in range(6):
            fdm.reset((0.0, 0.0, -2.0), 0.1 * k, airborne=bool(k % 2))
    finally:
        stop.set()
        t.join()
    out, err = capfd.readouterr()
    assert err == ""
    assert out.splitlines() == [f"tick {i}" for i in range(n[0])] and n[0] > 0
    assert seen == {(id(stdout), id(stderr))}
    assert sys.stdout is stdout and sys.stderr is stderr
