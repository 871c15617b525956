"""Benchmark: the bridge's lockstep loop through real UDP MAVLink, with depth + RGB frames.

Measures, medians over repeats:
- lockstep control steps/s and real-time factor (agent period KS_STEP_S = 0.2 s, 84×84 depth
  PNG + 256×256 RGB JPEG per step), bridge in its own process, client = plain pymavlink
  socket that sends one setpoint and parses the reply up to SYSTEM_TIME;
- the same with the camera off (physics + MAVLink only);
- render ms/frame (depth + RGB, simple world) and physics steps/s (JSBSim + controller);
- the peer: PyFlyt's ``Aviary`` with an 84×84 camera (if ``pyflyt`` is installed:
  ``pip install -e .[bench]``), steps of 1/120 s per second and its real-time factor.

Prints a table with ratios to the goals (≥ 100× real time with frames; ≥ 30× PyFlyt's RTF).
Usage: ``python bench/bridge.py [--steps N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mission.runner import free_udp_port  # noqa: E402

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
        self.send(mavlink.MAVLink_command_long_message(1, 1, 31010, 0, 0, 2, float("nan"), 0, 0, 0, 0))
        self.until("SYSTEM_TIME")

    def step(self, k: int) -> tuple[int, int]:
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_BODY_OFFSET_NED, 0x05C7, 0, 0, 0, 1.2, 0, 0, 0, 0, 0, 0,
            0.5 if (k // 10) % 2 else -0.5))
        return self.until("SYSTEM_TIME")


def bench_lockstep(steps: int, repeats: int, camera: bool, rgb: str = "256x256") -> tuple[float, float, float]:
    """Median steps/s, and mean messages and bytes per step reply."""
    port = free_udp_port()
    args = [sys.executable, "-m", "sim_bridge", "--world", "simple", "--clock", "lockstep",
            "--mavlink", f"udpin:127.0.0.1:{port}", "--rgb", rgb] + ([] if camera else ["--no-camera"])
    proc = subprocess.Popen(args, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rates, msgs, nbytes = [], [], []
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
                n, b = c.step(k)
                msgs.append(n)
                nbytes.append(b)
                if c.collided:  # as an RL loop would: a new episode (reset time included)
                    c.reset()
            rates.append(steps / (time.perf_counter() - t0))
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    return statistics.median(rates), statistics.mean(msgs), statistics.mean(nbytes)


def bench_lockstep_link(steps: int, repeats: int, rgb: str) -> tuple[float, float]:
    """The same loop flown by the agent's own client, ``agent.link`` (CRC-32-verified,
    decoded frames: depth float32 metres, RGB uint8). Median steps/s and the client's CPU
    ms per step."""
    from agent.link import ClockMode, LinkConfig, StartState, VelocitySetpoint
    from agent.link.pymavlink_link import PymavlinkLink

    port = free_udp_port()
    args = [sys.executable, "-m", "sim_bridge", "--world", "simple", "--clock", "lockstep",
            "--mavlink", f"udpout:127.0.0.1:{port}", "--rgb", rgb]
    proc = subprocess.Popen(args, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rates, cpu = [], []
    try:
        link = PymavlinkLink(LinkConfig(url=f"udpin:127.0.0.1:{port}", clock=ClockMode.LOCKSTEP))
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
        proc.terminate()
        proc.wait(timeout=10)
    return statistics.median(rates), statistics.median(cpu)


def bench_render(repeats: int) -> tuple[float, float]:
    from sim_bridge.camera import Camera, CameraConfig, euler_to_quaternion
    from sim_bridge.world import World, load_world

    world = World(load_world("simple", 0), 0)
    cam = Camera(CameraConfig())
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

    with_cam, msgs, nbytes = bench_lockstep(args.steps, args.repeats, camera=True)
    small, _, small_bytes = bench_lockstep(args.steps, args.repeats, camera=True, rgb="128x128")
    no_cam, _, _ = bench_lockstep(args.steps, args.repeats, camera=False)
    render_ms, _ = bench_render(args.repeats)
    physics = bench_physics(args.repeats)
    pyflyt = bench_pyflyt(5.0, 3)

    rtf_cam = with_cam * STEP_S
    print(f"# bench/bridge.py — {platform.node()} ({os.cpu_count()} cores), {time.strftime('%Y-%m-%d')}")
    print(f"{'measure':58s} {'value':>12s}  {'ratio':>16s}")
    print(f"{'lockstep steps/s, depth 84x84 + RGB 256x256 frames':58s} {with_cam:12.1f}")
    print(f"{'  real-time factor (x 0.2 s per step)':58s} {rtf_cam:12.1f}x {rtf_cam / 100:12.2f} of goal 100x")
    print(f"{'  MAVLink messages / bytes per step reply (mean)':58s} {msgs:12.1f} {nbytes:12.0f} B")
    print(f"{'lockstep steps/s, depth 84x84 + RGB 128x128 frames':58s} {small:12.1f}")
    print(f"{'  real-time factor':58s} {small * STEP_S:12.1f}x {small * STEP_S / 100:12.2f} of goal 100x")
    print(f"{'  bytes per step reply (mean)':58s} {small_bytes:12.0f} B")
    print(f"{'lockstep steps/s, camera off':58s} {no_cam:12.1f}")
    print(f"{'  real-time factor':58s} {no_cam * STEP_S:12.1f}x")
    print(f"{'render ms/frame (depth + RGB, simple world)':58s} {render_ms:12.3f}")
    print(f"{'physics + controller steps/s (1/120 s)':58s} {physics:12.0f}")
    print(f"{'  real-time factor':58s} {physics / 120:12.1f}x")
    if pyflyt is None:
        print(f"{'PyFlyt Aviary 84x84 camera':58s} {'not installed':>12s}  (pip install -e .[bench])")
    else:
        pf_rtf = pyflyt / 120
        print(f"{'PyFlyt Aviary 84x84 camera, steps/s (1/120 s)':58s} {pyflyt:12.1f}")
        print(f"{'  PyFlyt real-time factor':58s} {pf_rtf:12.2f}x")
        print(f"{'Kestrel lockstep RTF / PyFlyt RTF':58s} {rtf_cam / pf_rtf:12.1f}x {rtf_cam / pf_rtf / 30:12.2f} of goal 30x")


if __name__ == "__main__":
    main()
