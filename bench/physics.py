"""Physics + controller throughput of the simulated vehicle.

Prints raw JSBSim steps/s, FlightDynamics.step steps/s, physics + controller steps/s
(through :meth:`sim_bridge.vehicle.Vehicle.step` in 0.2 s control periods, as the lockstep
bridge drives it, including one VehicleState per period), µs per 1/120 s step, and the
real-time factor (simulated seconds per wall second) for hover and for a velocity manoeuvre,
the whole simulation core without MAVLink (:meth:`sim_bridge.simulation.Simulation.advance`:
commander, vehicle, world, battery and collisions, offboard velocity in the empty world), plus
the cost of a reset. Medians over several repeats.

    python bench/physics.py [--repeats 7] [--sim-seconds 20]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_bridge.controller import ControlTarget  # noqa: E402
from sim_bridge.autopilot.setpoints import OffboardSetpoint  # noqa: E402
from sim_bridge.fdm import DT_S, FlightDynamics, HOVER_THROTTLE  # noqa: E402
from sim_bridge.simulation import Simulation, SimulationConfig, StartState  # noqa: E402
from sim_bridge.vehicle import Vehicle  # noqa: E402


def _median_rate(setup, fn, steps: int, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        setup()
        t0 = time.perf_counter()
        fn()
        rates.append(steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--sim-seconds", type=float, default=20.0)
    args = ap.parse_args(argv)
    steps = int(round(args.sim_seconds / DT_S))
    period_s = 0.2
    periods = int(round(args.sim_seconds / period_s))

    fdm = FlightDynamics()
    fdm.reset((0.0, 0.0, -20.0), 0.0, airborne=True)
    run = fdm._run  # noqa: SLF001 - the raw JSBSim call, for reference

    def fdm_reset():
        fdm.reset((0.0, 0.0, -200.0), 0.0, airborne=True)

    def raw():
        for _ in range(steps):
            run()

    def fdm_only():
        h = HOVER_THROTTLE
        for _ in range(steps):
            fdm.set_motors(h, h, h, h)
            fdm.step()

    v = Vehicle()

    def v_reset():
        v.reset((0.0, 0.0, -20.0), 0.0, airborne=True)

    def hover():
        tgt = ControlTarget.hold((0.0, 0.0, -20.0), 0.0)
        for _ in range(periods):
            v.step(tgt, period_s)

    def manoeuvre():
        for k in range(periods):
            yaw = float(v.state.euler_rad[2])
            tgt = ControlTarget.body_velocity(3.0 + 2.0 * math.sin(0.3 * k),
                                              1.5 * math.cos(0.2 * k),
                                              0.5 * math.sin(0.1 * k), yaw,
                                              yaw_rate_rad_s=0.5 * math.sin(0.15 * k))
            v.step(tgt, period_s)

    sim = Simulation(SimulationConfig(world="empty", camera_enabled=False,
                                      start=StartState.HOVER_OFFBOARD))
    sim.warm_up()
    nan = math.nan

    def sim_reset():
        sim.reset(1, StartState.HOVER_OFFBOARD)

    def sim_offboard():
        for k in range(periods):
            sim.on_setpoint(OffboardSetpoint((nan, nan, nan), (1.0 + 0.5 * math.sin(0.3 * k),
                                             0.0, 0.0), True, nan, 0.3 * math.sin(0.15 * k)))
            sim.advance(period_s)

    r = args.repeats
    rows = [
        ("raw JSBSim run()", _median_rate(fdm_reset, raw, steps, r)),
        ("FlightDynamics.step (no controller)", _median_rate(fdm_reset, fdm_only, steps, r)),
        ("Vehicle.step hover (physics+controller)", _median_rate(v_reset, hover, steps, r)),
        ("Vehicle.step velocity manoeuvre", _median_rate(v_reset, manoeuvre, steps, r)),
        ("Simulation.advance offboard (whole core)", _median_rate(sim_reset, sim_offboard, steps, r)),
    ]
    resets = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        v.reset((0.0, 0.0, -5.0), 0.0, airborne=True)
        resets.append(time.perf_counter() - t0)

    print(f"{args.sim_seconds:.0f} s simulated per run at {1 / DT_S:.0f} Hz, "
          f"median of {args.repeats} (resets not timed; listed separately)")
    print(f"{'what':42s} {'steps/s':>10s} {'µs/step':>8s} {'ms/sim-s':>9s} {'× real time':>12s}")
    for name, rate in rows:
        print(f"{name:42s} {rate:10.0f} {1e6 / rate:8.2f} {1e3 / (rate * DT_S):9.2f} "
              f"{rate * DT_S:12.0f}")
    print(f"{'Vehicle.reset(airborne=True)':42s} {'':10s} {'':8s} "
          f"{1e3 * statistics.median(resets):9.2f} ms")


if __name__ == "__main__":
    main()
