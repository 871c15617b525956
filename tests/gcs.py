"""A pymavlink ground station for tests: a real UDP link to a real bridge process.

Deliberately independent of ``agent.link`` so that the bridge's contract is checked by a
second, plain pymavlink client.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.sim_reset import SIM_RESET_COMMAND, StartState
from mission import launch
from mavlink_contract.urls import Scheme  # noqa: F401 - tests import it here
from mission.launch import LaunchConfig, free_udp_port  # noqa: F401 - tests import it here

ROOT = Path(__file__).resolve().parents[1]
NAN = float("nan")
VELOCITY_MASK = 0x05C7  # ignore position, accel, yaw; use velocity and yaw rate


class BridgeProcess:
    """``python -m sim_bridge *args`` on a free loopback port, through the one launcher
    (:class:`mission.launch.BridgeProcess`), started at once without waiting: the test's own
    client says hello (and becomes the bridge's partner). ``stop()`` (SIGTERM, then SIGKILL)
    returns the bridge's output."""

    def __init__(self, *args: str, port: int | None = None,
                 endpoint: Scheme = Scheme.UDPIN) -> None:
        self.launch = launch.BridgeProcess(LaunchConfig(args=tuple(args), port=port,
                                                        endpoint=endpoint))
        self.port = self.launch.port
        self.launch.start(wait=False)
        self.proc = self.launch.proc

    @property
    def client_url(self) -> str:
        """The URL a pymavlink client connects with (``udpout:`` for a udpin bridge)."""
        return self.launch.client_url

    @property
    def output(self) -> str:
        """What the bridge printed so far."""
        return self.launch.output

    def start_error(self, what: str = "did not answer") -> launch.BridgeStartError:
        """Stop the bridge; an error naming ``what`` went wrong and the bridge's output."""
        return self.launch.start_error(what)

    def stats(self) -> dict:
        """The counters the bridge printed when it stopped."""
        return self.launch.stats()

    def stop(self) -> str:
        self.launch.stop()
        return self.output

    def __enter__(self) -> "BridgeProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class Gcs:
    """A pymavlink client (sysid 255, compid 190) talking to the bridge at ``port``."""

    def __init__(self, port: int, *, signing_key: bytes | None = None, mavlink1: bool = False) -> None:
        if mavlink1:
            os.environ["MAVLINK20"] = ""
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
        self.conn.mav.robust_parsing = True
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
        self.mav = self.conn.mav

    def hello(self, timeout_s: float = 30.0):
        """Send heartbeats until the autopilot's heartbeat arrives (the bridge learns our port)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcComponent() == 1:
                return msg
        raise TimeoutError("no autopilot heartbeat")

    def recv(self, type_=None, timeout_s: float = 5.0, condition=None):
        return self.conn.recv_match(type=type_, blocking=True, timeout=timeout_s, condition=condition)

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def command(self, command: int, *params: float, timeout_s: float = 5.0, target_component: int = 1):
        """COMMAND_LONG with NaN in unused params (MAVSDK style); returns the COMMAND_ACK."""
        p = list(params) + [NAN] * (7 - len(params))
        self.mav.command_long_send(1, target_component, command, 0, *p)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ack = self.recv("COMMAND_ACK", timeout_s=max(0.05, deadline - time.monotonic()))
            if ack is not None and ack.command == command:
                return ack
        raise TimeoutError(f"no COMMAND_ACK for {command}")

    def set_mode(self, main: int, sub: int = 0):
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def reset(self, seed: float = NAN, start: float = float(StartState.HOVER_HOLD)):
        """Kestrel sim reset with raw p1/p2 (invalid ones too, for refusal tests); returns
        (ack, step reply)."""
        ack = self.command(SIM_RESET_COMMAND, seed, start)
        return ack, self.collect_step()

    def send_velocity(self, vx: float, vy: float, vz: float, yaw_rate: float = 0.0,
                      frame: int = mavlink.MAV_FRAME_LOCAL_NED, mask: int = VELOCITY_MASK) -> None:
        self.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, 0, 0, 0, vx, vy, vz, 0, 0, 0, 0, yaw_rate)

    def collect_step(self, timeout_s: float = 5.0) -> dict[str, list]:
        """Messages of one lockstep reply, by type, up to and including SYSTEM_TIME."""
        out: dict[str, list] = {}
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.recv(timeout_s=max(0.05, deadline - time.monotonic()))
            if msg is None:
                continue
            out.setdefault(msg.get_type(), []).append(msg)
            if msg.get_type() == "SYSTEM_TIME":
                return out
        raise TimeoutError("no SYSTEM_TIME end-of-step marker")

    def step(self, vx=0.0, vy=0.0, vz=0.0, yaw_rate=0.0, frame=mavlink.MAV_FRAME_LOCAL_NED) -> dict[str, list]:
        self.send_velocity(vx, vy, vz, yaw_rate, frame)
        return self.collect_step()

    def param(self, name: str, timeout_s: float = 3.0):
        self.mav.param_request_read_send(1, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", timeout_s, condition=f"PARAM_VALUE.param_id=='{name}'")

    def close(self) -> None:
        self.conn.close()


def position(step: dict[str, list]) -> tuple[float, float, float]:
    p = step["LOCAL_POSITION_NED"][-1]
    return p.x, p.y, p.z


def velocity(step: dict[str, list]) -> tuple[float, float, float]:
    p = step["LOCAL_POSITION_NED"][-1]
    return p.vx, p.vy, p.vz


def yaw(step: dict[str, list]) -> float:
    return step["ATTITUDE"][-1].yaw


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
