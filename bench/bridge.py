"""Benchmark: the bridge's lockstep loop through real UDP MAVLink, with depth + RGB frames.

Measures, medians over repeats (the bridge in its own process, lockstep, agent period
KS_STEP_S = 0.2 s, 84×84 depth PNG16 + RGB JPEG q90 per step):
- steps/s and real-time factor (throughput, resets after collisions included) with the default
  camera (RGB 160×160, the person detector's input size) for two clients: a plain pymavlink socket that sends one setpoint and parses
  the whole reply up to SYSTEM_TIME, and the agent's own ``agent.link`` (every frame checked
  and decoded: depth float32 metres, RGB uint8); for the first, the median and p90 of single
  step round trips too;
- the bridge's own share of a step (its ``step_busy_s`` counter: physics, render, encoding,
  packing, sending), i.e. the loop rate with an infinitely fast client;
- the same loop with RGB 256×256, with depth in 5 mm units (`--depth-unit-mm 5`) and with the
  camera off;
- render ms/frame (depth + RGB, simple world) and physics steps/s (JSBSim + controller);
- the peer: PyFlyt's ``Aviary`` with an 84×84 camera (if ``pyflyt`` is installed:
  ``pip install -e .[bench]``), steps of 1/120 s per second and its real-time factor.

Prints a table with ratios to the goals (≥ 100× real time with frames; ≥ 30× PyFlyt's RTF).
Usage: ``python bench/bridge.py [--steps N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import socket
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavlink_contract.sim_reset import (SIM_RESET_COMMAND, StartState,  # noqa: E402
                                        encode_sim_reset)
from mavlink_contract.urls import Scheme  # noqa: E402
from mission.launch import BridgeProcess, LaunchConfig  # noqa: E402

STEP_S = 0.2


class _Client:
    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.settimeout(10.0)
        self.addr = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.collided = False

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)
        self.mav.seq = (self.mav.seq + 1) & 0xFF

    def until(self, mtype: str) -> tuple[int, int]:
        """Receive until a ``mtype`` message; returns (messages, bytes) received."""
        n = nbytes = 0
        while True:
            data, _ = self.sock.recvfrom(65535)
            nbytes += len(data)
            for m in self.mav.parse_buffer(data) or []:
                n += 1
                if m.get_type() == "COLLISION":
                    self.collided = True
                if m.get_type() == mtype:
                    return n, nbytes

    def hello(self) -> None:
        deadline = time.monotonic() + 60
        self.sock.settimeout(0.5)
        while time.monotonic() < deadline:
            self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            try:
                self.until("HEARTBEAT")
                break
            except socket.timeout:
                continue
        self.sock.settimeout(10.0)

    def reset(self) -> None:
        self.collided = False
        self.send(mavlink.MAVLink_command_long_message(
            1, 1, SIM_RESET_COMMAND, 0, *encode_sim_reset(0, StartState.HOVER_OFFBOARD)))
        self.until("SYSTEM_TIME")

    def step(self, k: int) -> tuple[int, int]:
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_BODY_OFFSET_NED, 0x05C7, 0, 0, 0, 1.2, 0, 0, 0, 0, 0, 0,
            0.5 if (k // 10) % 2 else -0.5))
        return self.until("SYSTEM_TIME")


def _start_bridge(endpoint: Scheme, rgb: str, camera: bool = True,
                  extra: tuple[str, ...] = ()) -> BridgeProcess:
    """A lockstep bridge on the simple world, launched without waiting: the client's own
    hello is its first contact (it becomes the partner)."""
    args = (("--world", "simple", "--clock", "lockstep", "--rgb", rgb)
            + (() if camera else ("--no-camera",)) + tuple(extra))
    return BridgeProcess(LaunchConfig(args=args, endpoint=endpoint)).start(wait=False)


def _stop_bridge(bridge: BridgeProcess) -> dict:
    """Stop the bridge (SIGTERM) and return the counters it prints on exit."""
    bridge.stop()
    return bridge.stats()


def bench_lockstep(steps: int, repeats: int, camera: bool, rgb: str = "160x160",
                   extra: tuple[str, ...] = ()) -> dict:
    """Plain pymavlink client. Median steps/s, mean messages and bytes per step reply, and
    the bridge's own busy ms per step. ``extra``: more ``kestrel bridge`` flags."""
    proc = _start_bridge(Scheme.UDPIN, rgb, camera, extra)
    port = proc.port
    rates, msgs, nbytes, step_s, resets = [], [], [], [], 0
    try:
        c = _Client(port)
        c.hello()
        c.reset()
        for _ in range(20):  # warm up (JIT, caches)
            c.step(0)
        for _ in range(repeats):
            c.reset()
            t0 = time.perf_counter()
            for k in range(steps):
                ts = time.perf_counter()
                n, b = c.step(k)
                step_s.append(time.perf_counter() - ts)
                msgs.append(n)
                nbytes.append(b)
                if c.collided:  # as an RL loop would: a new episode (reset time included)
                    c.reset()
                    resets += 1
            rates.append(steps / (time.perf_counter() - t0))
    finally:
        stats = _stop_bridge(proc)
    busy_ms = 1e3 * stats.get("step_busy_s", math.nan) / max(stats.get("steps", 0), 1)
    return dict(rate=statistics.median(rates), msgs=statistics.mean(msgs),
                bytes=statistics.mean(nbytes), busy_ms=busy_ms,
                step_median_ms=1e3 * statistics.median(step_s),
                step_p90_ms=1e3 * sorted(step_s)[int(0.9 * len(step_s))],
                resets_per_100=100.0 * resets / len(step_s))


def bench_lockstep_link(steps: int, repeats: int, rgb: str = "160x160") -> dict:
    """The same loop flown by the agent's own client, ``agent.link`` (CRC-32-verified,
    decoded frames: depth float32 metres, RGB uint8). Median steps/s and the client's CPU
    ms per step."""
    from agent.link import ClockMode, LinkConfig, StartState, VelocitySetpoint
    from agent.link.mavlink_link import MavlinkLink

    proc = _start_bridge(Scheme.UDPOUT, rgb)
    rates, cpu = [], []
    try:
        link = MavlinkLink(LinkConfig(url=proc.client_url, clock=ClockMode.LOCKSTEP))
        try:
            link.connect(60)
            link.sim_reset(1, StartState.HOVER_OFFBOARD)
            for _ in range(20):
                link.step(VelocitySetpoint.body(1.2, 0.0, 0.0, 0.5))
            for r in range(repeats):
                link.sim_reset(2 + r, StartState.HOVER_OFFBOARD)
                t0, c0 = time.perf_counter(), time.process_time()
                for k in range(steps):
                    res = link.step(VelocitySetpoint.body(1.2, 0.0, 0.0, 0.5 if (k // 10) % 2 else -0.5))
                    if len(res.frames) != 2:
                        raise RuntimeError(f"step {k}: {len(res.frames)} frames, expected 2")
                    if res.collisions:
                        link.sim_reset(None, StartState.HOVER_OFFBOARD)
                rates.append(steps / (time.perf_counter() - t0))
                cpu.append((time.process_time() - c0) / steps * 1e3)
        finally:
            link.close()
    finally:
        _stop_bridge(proc)
    return dict(rate=statistics.median(rates), client_cpu_ms=statistics.median(cpu))


def bench_render(repeats: int) -> tuple[float, float]:
    from sim_bridge.camera import euler_to_quaternion
    from sim_bridge.simulation import Simulation, SimulationConfig

    sim = Simulation(SimulationConfig(world="simple", seed=0))
    world, cam = sim.world, sim.camera
    pos = world.start.position_ned_m
    q = euler_to_quaternion(0.0, 0.0, world.start.yaw_rad)
    cam.render(world, pos, q)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(50):
            cam.render(world, pos, q)
        times.append((time.perf_counter() - t0) / 50 * 1e3)
    return statistics.median(times), 0.0


def bench_physics(repeats: int) -> float:
    from sim_bridge.controller import ControlTarget
    from sim_bridge.vehicle import Vehicle

    v = Vehicle()
    v.reset((0.0, 0.0, -2.0), 0.0, airborne=True)
    target = ControlTarget.velocity((1.0, 0.5, 0.0), 0.3)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        v.step(target, 5.0)
        rates.append(600 / (time.perf_counter() - t0))
    return statistics.median(rates)


def bench_pyflyt(seconds: float, repeats: int) -> float | None:
    try:
        import numpy as np
        from PyFlyt.core import Aviary
    except Exception:  # noqa: BLE001 - optional peer
        return None
    rates = []
    for _ in range(repeats):
        env = Aviary(start_pos=np.array([[0.0, 0.0, 1.0]]), start_orn=np.array([[0.0, 0.0, 0.0]]),
                     render=False, drone_type="quadx",
                     drone_options=dict(use_camera=True, camera_resolution=(84, 84)))
        env.set_mode(6)
        env.set_setpoint(0, np.array([1.0, 0.0, 0.0, 1.0]))
        n = int(seconds * 120)
        t0 = time.perf_counter()
        for _ in range(n):
            env.step()
        rates.append(n / (time.perf_counter() - t0))
        env.disconnect()
    return statistics.median(rates)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    main_run = bench_lockstep(args.steps, args.repeats, camera=True)
    link_run = bench_lockstep_link(args.steps, args.repeats)
    big = bench_lockstep(args.steps, args.repeats, camera=True, rgb="256x256")
    no_cam = bench_lockstep(args.steps, args.repeats, camera=False)
    coarse = bench_lockstep(args.steps, args.repeats, camera=True, extra=("--depth-unit-mm", "5"))
    render_ms, _ = bench_render(args.repeats)
    physics = bench_physics(args.repeats)
    pyflyt = bench_pyflyt(5.0, 3)

    def rtf(rate: float) -> float:
        return rate * STEP_S

    rows = [
        ("lockstep steps/s, depth 84x84 + RGB 160x160, pymavlink client", main_run["rate"], ""),
        ("  real-time factor (x 0.2 s per step)", rtf(main_run["rate"]),
         f"{rtf(main_run['rate']) / 100:.2f} of goal 100x"),
        ("  MAVLink messages / bytes per step reply (mean)", main_run["msgs"], f"{main_run['bytes']:.0f} B"),
        ("  step round trip, median ms (p90 in the note)", main_run["step_median_ms"],
         f"{STEP_S * 1e3 / main_run['step_median_ms']:.1f}x at the median; p90 "
         f"{main_run['step_p90_ms']:.2f} ms; {main_run['resets_per_100']:.1f} resets per 100 steps"),
        ("  bridge ms per step to a ready reply (physics, render, encode)", main_run["busy_ms"],
         f"{1e3 / main_run['busy_ms'] * STEP_S:.1f}x bridge-side RTF"),
        ("lockstep steps/s, same, agent.link client (frames decoded)", link_run["rate"], ""),
        ("  real-time factor", rtf(link_run["rate"]), f"{rtf(link_run['rate']) / 100:.2f} of goal 100x"),
        ("  client CPU ms per step", link_run["client_cpu_ms"], ""),
        ("lockstep steps/s, depth 84x84 + RGB 256x256, pymavlink client", big["rate"], ""),
        ("  real-time factor", rtf(big["rate"]), f"{big['bytes']:.0f} B per reply"),
        ("lockstep steps/s, depth in 5 mm units, pymavlink client", coarse["rate"], ""),
        ("  real-time factor", rtf(coarse["rate"]),
         f"{coarse['msgs']:.1f} messages, {coarse['bytes']:.0f} B per reply"),
        ("lockstep steps/s, camera off, pymavlink client", no_cam["rate"], ""),
        ("  real-time factor", rtf(no_cam["rate"]), ""),
        ("render ms/frame (depth 84x84 + RGB 160x160, simple world)", render_ms, ""),
        ("physics + controller steps/s (1/120 s)", physics, f"{physics / 120:.1f}x real time"),
    ]
    if pyflyt is not None:
        pf_rtf = pyflyt / 120
        rows += [("PyFlyt Aviary 84x84 camera, steps/s (1/120 s)", pyflyt, f"{pf_rtf:.2f}x real time"),
                 ("Kestrel lockstep RTF / PyFlyt RTF (pymavlink client)", rtf(main_run["rate"]) / pf_rtf,
                  f"{rtf(main_run['rate']) / pf_rtf / 30:.2f} of goal 30x"),
                 ("Kestrel lockstep RTF / PyFlyt RTF (agent.link client)", rtf(link_run["rate"]) / pf_rtf,
                  f"{rtf(link_run['rate']) / pf_rtf / 30:.2f} of goal 30x")]
    print(f"# bench/bridge.py — {platform.node()} ({os.cpu_count()} cores), {time.strftime('%Y-%m-%d')}, "
          f"median of {args.repeats} x {args.steps} steps")
    print(f"{'measure':64s} {'value':>10s}  ratio / note")
    for name, value, note in rows:
        print(f"{name:64s} {value:10.2f}  {note}")
    if pyflyt is None:
        print(f"{'PyFlyt Aviary 84x84 camera':64s} {'not installed':>10s}  (pip install -e .[bench])")


if __name__ == "__main__":
    main()
