"""Test helpers speaking real MAVLink over real UDP: frame datagrams built per
docs/mavlink.md ('Camera frames') and a tiny scripted PX4-flavoured autopilot."""
from __future__ import annotations

import math
import socket
import threading
import time
import zlib

import cv2
import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavlink_contract.param_encoding import int32_to_wire
from mavlink_contract.px4_modes import PX4AutoSubMode, PX4MainMode, pack_custom_mode
from mavlink_contract.sim_reset import SIM_RESET_COMMAND

CHUNK = 253


class Encoder:
    """pymavlink encoder for one (sysid, compid); ``pack(msg) -> bytes``."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.mav = mavlink2.MAVLink(None, sysid, compid)

    def pack(self, msg) -> bytes:
        return bytes(msg.pack(self.mav))


def encode_depth_png(depth_mm: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", depth_mm.astype(np.uint16))
    assert ok
    return buf.tobytes()


def encode_rgb_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def frame_packets(enc: Encoder, stream: str, index: int, blob: bytes, w: int, h: int,
                  time_boot_ms: int = 1000, url_overrides: dict | None = None,
                  handshake_overrides: dict | None = None, image_index: int | None = None,
                  camera_id: int | None = None) -> list[bytes]:
    """The packets of one frame, exactly per the contract (overrides make bad ones)."""
    crc = zlib.crc32(blob)
    q = dict(stream=stream, index=str(index), enc="png16" if stream == "depth" else "jpeg",
             w=str(w), h=str(h), size=str(len(blob)), crc=f"{crc:08x}")
    if stream == "depth":
        q["scale"] = "0.001"
    q.update(url_overrides or {})
    url = "kestrel:frame?" + "&".join(f"{k}={v}" for k, v in q.items())
    cam = 1 if stream == "depth" else 2
    pkts = [enc.pack(mavlink2.MAVLink_camera_image_captured_message(
        time_boot_ms, int(time.time() * 1e6), camera_id or cam, 473977420, 85455940, 490000,
        2000, [1.0, 0.0, 0.0, 0.0], index if image_index is None else image_index, 1,
        url.encode()))]
    packets = -(-len(blob) // CHUNK)
    hs = dict(type=5 if stream == "depth" else 0, size=len(blob), width=w, height=h,
              packets=packets, payload=CHUNK, jpg_quality=90)
    hs.update(handshake_overrides or {})
    pkts.append(enc.pack(mavlink2.MAVLink_data_transmission_handshake_message(
        hs["type"], hs["size"], hs["width"], hs["height"], hs["packets"], hs["payload"],
        hs["jpg_quality"])))
    for s in range(packets):
        chunk = blob[s * CHUNK:(s + 1) * CHUNK].ljust(CHUNK, b"\0")
        pkts.append(enc.pack(mavlink2.MAVLink_encapsulated_data_message(s, chunk)))
    return pkts


class UdpPeer:
    """A UDP socket on 127.0.0.1 that sends raw datagrams to ``dest``."""

    def __init__(self, dest) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.dest = dest

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def close(self) -> None:
        self.sock.close()


class FakeAutopilot:
    """A scripted PX4-flavoured autopilot (sysid 1, compid 1) on a real UDP socket.

    ``results[command]`` = MAV_RESULT to answer (default ACCEPTED), or None to stay silent;
    ``silent_first[command]`` = how many attempts to ignore before answering.
    Records every SET_POSITION_TARGET_LOCAL_NED (monotonic time, msg) and every command.
    """

    def __init__(self, link_addr, sysid: int = 1, autopilot: int = 12,
                 heartbeat_hz: float = 5.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.dest = link_addr
        self.enc = Encoder(sysid, 1)
        self.autopilot = autopilot
        self.heartbeat_hz = heartbeat_hz
        self.results: dict[int, int | None] = {}
        self.silent_first: dict[int, int] = {}
        self.params: dict[str, tuple[float, int]] = {}
        self.setpoints: list[tuple[float, object]] = []
        self.commands: list[tuple[float, object]] = []
        self.custom_mode = pack_custom_mode(PX4MainMode.AUTO, PX4AutoSubMode.LOITER)
        self.base_mode = 1
        self.heartbeats = True
        self.lockstep_replies = False  #: answer each setpoint with a contract step reply
        self.sim_time_ms = 0
        self.frame_index = 0
        self.cam = Encoder(sysid, 100)
        self._depth_blob = encode_depth_png(
            np.random.default_rng(0).integers(0, 20000, (84, 84), dtype=np.uint16))
        self._rgb_blob = encode_rgb_jpeg(np.full((84, 84, 3), 120, np.uint8))
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._rx = mavlink2.MAVLink(None)
        self._rx.robust_parsing = True
        self._threads = [threading.Thread(target=self._hb_loop, daemon=True),
                         threading.Thread(target=self._rx_loop, daemon=True)]
        for t in self._threads:
            t.start()

    def send(self, msg) -> None:
        self.sock.sendto(self.enc.pack(msg), self.dest)

    def heartbeat_msg(self):
        return mavlink2.MAVLink_heartbeat_message(2, self.autopilot, self.base_mode,
                                                  self.custom_mode, 3, 3)

    def _hb_loop(self) -> None:
        while not self._stop.wait(1.0 / self.heartbeat_hz):
            if self.heartbeats:
                self.send(self.heartbeat_msg())

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            for m in self._rx.parse_buffer(data) or []:
                self._handle(m)

    def _handle(self, m) -> None:
        t = m.get_type()
        now = time.monotonic()
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            with self.lock:
                self.setpoints.append((now, m))
            if self.lockstep_replies:
                self.sim_time_ms += 200
                self.step_reply()
        elif t == "COMMAND_LONG":
            with self.lock:
                self.commands.append((now, m))
                n_seen = sum(1 for _, c in self.commands if c.command == m.command)
            if n_seen <= self.silent_first.get(m.command, 0):
                return
            res = self.results.get(m.command, 0)
            if res is None:
                return
            if m.command == 176 and res == 0:
                self.custom_mode = pack_custom_mode(int(m.param2),
                                                    int(m.param3) if m.param3 == m.param3 else 0)
            seed = int(m.param1) if m.command == SIM_RESET_COMMAND and m.param1 == m.param1 else 0
            self.send(mavlink2.MAVLink_command_ack_message(m.command, res, 0, seed,
                                                           m.get_srcSystem(),
                                                           m.get_srcComponent()))
            if m.command == SIM_RESET_COMMAND and res == 0:
                self.step_reply()
        elif t == "PARAM_REQUEST_READ":
            self._param_value(m.param_id)
        elif t == "PARAM_SET":
            name = m.param_id
            if name in self.params:
                self.params[name] = (m.param_value, m.param_type)
            self._param_value(name)

    def step_reply(self) -> None:
        """Telemetry, a depth and an RGB frame (one datagram each), then SYSTEM_TIME: the
        layout of a step reply too large for one datagram (the real bridge sends the default
        reply as one; tests/e2e/test_link_bridge.py covers that one against it)."""
        e = self.enc
        tb = self.sim_time_ms
        tele = b"".join(e.pack(x) for x in (
            mavlink2.MAVLink_attitude_message(tb, 0.01, 0.02, 0.03, 0, 0, 0.1),
            mavlink2.MAVLink_attitude_quaternion_message(tb, 1, 0, 0, 0, 0, 0, 0),
            mavlink2.MAVLink_local_position_ned_message(tb, 1.0, 2.0, -3.0, 0.5, 0, 0),
            mavlink2.MAVLink_global_position_int_message(tb, 473977420, 85455940, 491000,
                                                         3000, 50, 0, 0, 9000),
            mavlink2.MAVLink_altitude_message(tb * 1000, 3, 491, 3, 3, 3, 3),
            mavlink2.MAVLink_extended_sys_state_message(0, 2)))
        self.sock.sendto(tele, self.dest)
        for stream, blob in (("depth", self._depth_blob), ("rgb", self._rgb_blob)):
            self.sock.sendto(b"".join(frame_packets(self.cam, stream, self.frame_index, blob,
                                                    84, 84, time_boot_ms=tb)), self.dest)
        self.frame_index += 1
        self.send(mavlink2.MAVLink_system_time_message(0, tb))

    def _param_value(self, name: str) -> None:
        if name not in self.params:
            return
        v, ptype = self.params[name]
        idx = sorted(self.params).index(name)
        self.send(mavlink2.MAVLink_param_value_message(name.encode(), v, ptype,
                                                       len(self.params), idx))

    def setpoint_times(self) -> list[float]:
        with self.lock:
            return [t for t, _ in self.setpoints]

    def command_times(self, command: int) -> list[float]:
        with self.lock:
            return [t for t, c in self.commands if c.command == command]

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        self.sock.close()


px4_int32_as_float = int32_to_wire
"""PX4 bytewise encoding of an INT32 parameter into the float field (the contract's)."""


NAN = math.nan
