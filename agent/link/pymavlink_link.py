"""The main MAVLink client of the agent: pymavlink encoding, a fast datagram parser.

One ``PymavlinkLink`` talks to one autopilot (Kestrel bridge, PX4 or ArduPilot). Threads:
a reader (receives, parses, updates telemetry/frames/health, wakes waiters) and a ticker
(own HEARTBEAT at 1 Hz; the setpoint stream at ``setpoint_rate_hz`` in real-time mode).
Every wait has a timeout; a lost autopilot heartbeat raises ``LinkLost`` from waits.

UDP is parsed by hand, one datagram at a time (whole packets per datagram; a camera frame spans
several datagrams in real time, one lockstep step reply is one datagram):
framing + CRC-16 (fastcrc) + optional signature check per packet; ENCAPSULATED_DATA goes
straight to the frame assembler without building a pymavlink message; everything else is
decoded by pymavlink. Other URL kinds (tcp, serial) go through ``mavutil`` as a byte stream.
"""
from __future__ import annotations

import hashlib
import math
import select
import socket
import struct
import threading
import time
from collections import deque

from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink2

from .base import (CommandAck, CommandRejected, CommandResult, CommandTimeout, LinkError,
                   LinkLost, ParamError, SetpointFrame, SimResetUnsupported, StartState,
                   StepResult, VELOCITY_YAWRATE_TYPE_MASK, VelocitySetpoint)
from .config import ClockMode, LinkConfig
from .decode import MessageDecoder
from .frames import FrameAssembler, Stream
from .health import (HeartbeatMonitor, LinkHealth, ParserStats, SendJitter, SequenceTracker)
from .telemetry import (AutopilotType, FlightMode, TelemetrySnapshot, TelemetryTracker,
                        encode_ardupilot_copter_mode, encode_px4_mode)

NAN = float("nan")

MSG_HEARTBEAT = 0
MSG_SYSTEM_TIME = 2
MSG_PARAM_VALUE = 22
MSG_COMMAND_ACK = 77
MSG_DATA_TRANSMISSION_HANDSHAKE = 130
MSG_ENCAPSULATED_DATA = 131
MSG_COLLISION = 247
MSG_STATUSTEXT = 253
MSG_CAMERA_IMAGE_CAPTURED = 263

_TIMED = frozenset({MSG_SYSTEM_TIME, 30, 31, 32, 33})
"""Messages stamped with the vehicle's ``time_boot_ms`` (SYSTEM_TIME, ATTITUDE,
ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT): one older than the newest of its
kind (a link that reorders) is dropped, counted ``out_of_order``, so that telemetry never goes
back in time."""
REBOOT_MS = 10_000
"""A timestamp this much (ms) or more behind the newest is a vehicle that restarted, not a
reordered packet: taken, and the clock starts again from it."""

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_USER_1 = 31010  #: Kestrel sim reset
ARM_FORCE_MAGIC = 21196.0

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4

#: HEARTBEAT ``type`` values that are never an autopilot (GCS, onboard controller, gimbal,
#: ADS-B, camera, servo, ...); with autopilot INVALID (8) they are always ignored.
NON_VEHICLE_TYPES = frozenset({6, 18, 26, 27, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40,
                               41, 42, 43, 44})

_CRC_EXTRA = {mid: cls.crc_extra for mid, cls in mavlink2.mavlink_map.items()}
_SIGNING_EPOCH_S = 1420070400  # 2015-01-01, MAVLink 2 signing timestamp origin

_PARAM_INT_FMT = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
PARAM_TYPE_REAL32 = 9


def is_autopilot_heartbeat(m) -> bool:
    """True for a HEARTBEAT sent by a flight controller (not a GCS, camera, companion …)."""
    return m.autopilot != MAV_AUTOPILOT_INVALID and m.type not in NON_VEHICLE_TYPES


def param_to_wire(value, param_type: int, bytewise: bool) -> float:
    """Value → PARAM_SET float field. ``bytewise`` (PX4): integer bytes reinterpreted."""
    if param_type in _PARAM_INT_FMT:
        iv = int(value)
        if bytewise:
            raw = struct.pack(_PARAM_INT_FMT[param_type], iv).ljust(4, b"\0")
            return struct.unpack("<f", raw)[0]
        return float(iv)
    return float(value)


def param_from_wire(raw4: bytes, param_type: int, bytewise: bool):
    """PARAM_VALUE's 4 raw float bytes → int (integer types) or float."""
    fmt = _PARAM_INT_FMT.get(param_type)
    f = struct.unpack("<f", raw4)[0]
    if fmt is None:
        return f
    if bytewise:
        return struct.unpack(fmt, raw4[:struct.calcsize(fmt)])[0]
    return int(round(f))


# --------------------------------------------------------------------------- transports
def _split_hostport(rest: str) -> tuple[str, int]:
    rest = rest.lstrip("/")
    host, _, port = rest.rpartition(":")
    return host or "0.0.0.0", int(port)


class _UdpTransport:
    """Raw UDP socket. ``udpin``: bind and reply to the last sender; ``udpout``: send to
    a fixed address from an ephemeral port."""

    datagram = True

    def __init__(self, mode: str, host: str, port: int, rcvbuf: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass
        self.follow_sender = mode == "in"
        if self.follow_sender:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((host, port))
            self.remote = None
        else:
            self.sock.bind(("0.0.0.0", 0))
            self.remote = (socket.gethostbyname(host), port)
        self.sock.settimeout(0.1)

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def recv(self, timeout_s: float | None = None):
        """One datagram as (data, addr), or None after ``timeout_s`` (default: the socket's
        0.1 s)."""
        try:
            self.sock.settimeout(0.1 if timeout_s is None else max(timeout_s, 1e-4))
            return self.sock.recvfrom(65535)
        except (socket.timeout, BlockingIOError, InterruptedError):
            return None
        except OSError:
            return None

    def recv_nowait(self):
        """A datagram already waiting, or None (a timeout of 0: Python polls for the
        socket's timeout before every receive, whatever the flags)."""
        try:
            self.sock.settimeout(0.0)
            return self.sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError, socket.timeout):
            return None
        except OSError:
            return None

    def send(self, data: bytes) -> None:
        r = self.remote
        if r is not None:
            try:
                self.sock.sendto(data, r)
            except OSError:
                pass

    def close(self) -> None:
        self.sock.close()


class _MavutilTransport:
    """Any other pymavlink URL (tcp, tcpin, serial) as a byte stream."""

    datagram = False
    follow_sender = False

    def __init__(self, url: str) -> None:
        from pymavlink import mavutil
        self.conn = mavutil.mavlink_connection(url, autoreconnect=True)
        self.remote = None

    def recv(self):
        fd = getattr(self.conn, "fd", None)
        if fd is not None:
            r, _, _ = select.select([fd], [], [], 0.1)
            if not r:
                return None
        else:
            time.sleep(0.001)
        try:
            data = self.conn.recv(65535)
        except Exception:  # noqa: BLE001 - a dropped tcp/serial link must not kill the reader
            time.sleep(0.05)
            return None
        return (bytes(data), None) if data else None

    def send(self, data: bytes) -> None:
        try:
            self.conn.write(data)
        except Exception:  # noqa: BLE001
            pass

    def close(self) -> None:
        self.conn.close()


def open_transport(cfg: LinkConfig):
    """A transport for ``cfg.url``."""
    url = cfg.url.strip()
    for prefix, mode in (("udpin:", "in"), ("udp:", "in"), ("udpout:", "out")):
        if url.startswith(prefix):
            host, port = _split_hostport(url[len(prefix):])
            return _UdpTransport(mode, host, port, cfg.udp_recv_buffer_bytes)
    return _MavutilTransport(url)


class _Writer:
    """File-like object pymavlink's encoder writes packed packets into."""

    def __init__(self, transport) -> None:
        self.transport = transport

    def write(self, data) -> None:
        self.transport.send(bytes(data))


# --------------------------------------------------------------------------- the link
class PymavlinkLink:
    """MAVLink client for one autopilot. See the module docstring; public methods below.

    Usage: ``link = PymavlinkLink(cfg); link.connect(); link.arm(); ...; link.close()``
    (also a context manager).
    """

    def __init__(self, config: LinkConfig | None = None) -> None:
        self.config = cfg = config or LinkConfig()
        self._cv = threading.Condition()
        self._send_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._transport = None
        self._key = cfg.load_signing_key()
        # receive side
        self._dec = MessageDecoder()
        self._leftover = b""
        self._seq = SequenceTracker()
        self._hb = HeartbeatMonitor(cfg.heartbeat_timeout_s)
        self._tm = TelemetryTracker(cfg.max_statustexts)
        self._frames = FrameAssembler()
        self._pstats = dict(packets_ok=0, bad_crc=0, unparsed_bytes=0, bad_signature=0,
                            unsigned_rejected=0, replayed=0, decode_errors=0,
                            stale_after_reset=0, out_of_order=0)
        self._reset_seq: int | None = None  # seq of the last sim reset's ACK (see _stale)
        self._newest_ms: dict[int, int] = {}  # msgid → newest time_boot_ms taken (see _dispatch)
        self._sim_ms: int | None = None  # the vehicle's newest time_boot_ms seen
        self._rt_target_ms: int | None = None  # real-time step(): where the last one ended
        self._sig_ts: dict[tuple[int, int, int], int] = {}
        self.target_system: int | None = cfg.target_system_id or None
        self.target_component: int | None = None
        self.autopilot_type: int = AutopilotType.INVALID
        self._foreign_heartbeats = 0
        self._pending_cmd: int | None = None
        self._ack = None  # (msg, systime_n, frame_n, event_n)
        self._params: dict[str, tuple[bytes, int, int, int]] = {}
        self._param_gen = 0
        self._param_types: dict[str, int] = {}
        self._systime_n = 0
        self._systime_log: deque = deque(maxlen=64)  # (n, time_boot_ms, frame_n, event_n)
        self._event_n = 0
        self._events: deque = deque(maxlen=256)  # (n, CollisionEvent | StatusText)
        self._last_marker_ms: int | None = None
        self._pump = False  # True: no reader thread, waits receive (lockstep over UDP)
        self._step_timed_out = False  # lockstep: the last step() timed out
        # send side
        self._mav = None
        self._setpoint = VelocitySetpoint()
        self._streaming = False
        self._next_sp_s = 0.0
        self._jitter = SendJitter(cfg.jitter_window)
        self._setpoints_sent = 0
        self._commands_sent = 0
        self._command_timeouts = 0
        self._boot_s = time.monotonic()

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the transport and start the reader and ticker threads (no waiting)."""
        if self._transport is not None:
            return
        self._transport = open_transport(self.config)
        cfg = self.config
        self._mav = mavlink2.MAVLink(_Writer(self._transport), cfg.source_system_id,
                                     cfg.source_component_id)
        if self._key is not None:
            s = self._mav.signing
            s.secret_key = self._key
            s.sign_outgoing = True
            s.link_id = cfg.signing_link_id
            s.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 100000)
        self._stop.clear()
        # Lockstep over UDP: the calling thread receives while it waits (see _wait): nothing
        # arrives between steps that cannot wait in the socket, and it saves a thread
        # hand-off per datagram (bench/bridge.py: link CPU per step −40 %).
        self._pump = cfg.clock is ClockMode.LOCKSTEP and self._transport.datagram
        threads = [("kestrel-link-ticker", self._ticker)]
        if not self._pump:
            threads.insert(0, ("kestrel-link-reader", self._reader))
        for name, fn in threads:
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def connect(self, timeout_s: float | None = None) -> None:
        """Open, then wait for the autopilot's HEARTBEAT (ignoring cameras, GCSs, companions)
        and learn its system/component id. Raises LinkLost on timeout."""
        self.open()
        timeout = self.config.connect_timeout_s if timeout_s is None else timeout_s
        with self._cv:
            ok = self._wait(lambda: self.target_component is not None, timeout)
        if not ok:
            raise LinkLost(f"no autopilot HEARTBEAT on {self.config.url} within {timeout} s")

    def close(self) -> None:
        """Stop the threads and close the transport (idempotent)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def __enter__(self) -> "PymavlinkLink":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def local_address(self):
        """(host, port) of the UDP socket (useful with ``udpin:127.0.0.1:0``)."""
        return self._transport.local_address if self._transport is not None else None

    @property
    def connected(self) -> bool:
        return self.target_component is not None

    # ------------------------------------------------------------------ reader side
    def _reader(self) -> None:
        tr = self._transport
        cv = self._cv
        while not self._stop.is_set():
            got = tr.recv()
            with cv:
                self._take(got)
                cv.notify_all()

    def _take(self, got) -> None:
        """Feed one received (data, addr) (or None after a receive timeout); holds _cv."""
        tr = self._transport
        if got is not None:
            data, addr = got
            src = self._feed(data, tr.datagram)
            if src is not None and tr.follow_sender and addr is not None:
                tr.remote = addr
        self._hb.check()

    def _drain(self) -> None:
        """Pump mode: feed every datagram already waiting in the socket (holds _cv)."""
        if self._pump and self._transport is not None:
            recv = self._transport.recv_nowait
            while (got := recv()) is not None:
                self._take(got)

    def _feed(self, data: bytes, datagram: bool):
        """Parse a datagram (or stream chunk). Returns the sysid of a valid packet from the
        target system (or any system before one is known), else None."""
        if self._leftover:
            data = self._leftover + data
            self._leftover = b""
        mv = memoryview(data)
        n = len(data)
        i = 0
        ps = self._pstats
        key = self._key
        frames = self._frames
        seq_obs = self._seq.observe
        target = self.target_system
        src_ok = None
        alive = False
        while i < n:
            b0 = data[i]
            if b0 == 0xFD:
                if i + 12 > n:
                    if not datagram:
                        self._leftover = bytes(data[i:])
                    else:
                        ps["unparsed_bytes"] += n - i
                    break
                plen = data[i + 1]
                inc = data[i + 2]
                signed = inc & 1
                end_crc = i + 10 + plen
                end = end_crc + 2 + (13 if signed else 0)
                if end > n:
                    if not datagram:
                        self._leftover = bytes(data[i:])
                        break
                    ps["unparsed_bytes"] += 1
                    i += 1
                    continue
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                extra = _CRC_EXTRA.get(msgid)
                if extra is None or inc & 0xFE:
                    ps["unparsed_bytes"] += 1
                    i += 1
                    continue
                crc = mcrf4xx(bytes((extra,)), mcrf4xx(mv[i + 1:end_crc]))
                if crc != (data[end_crc] | (data[end_crc + 1] << 8)):
                    ps["bad_crc"] += 1
                    i += 1
                    continue
                sysid = data[i + 5]
                compid = data[i + 6]
                if key is not None and not self._check_signature(mv, i, end, signed, sysid,
                                                                 compid):
                    i = end
                    continue
                seq_obs(sysid, compid, data[i + 4])
                ps["packets_ok"] += 1
                if target is None or sysid == target:
                    src_ok = sysid
                    if compid == self.target_component:
                        alive = True
                        if self._reset_seq is not None and self._stale(data[i + 4]):
                            i = end
                            continue
                    if msgid == MSG_ENCAPSULATED_DATA:
                        if plen >= 2:
                            frames.on_chunk(data[i + 10] | (data[i + 11] << 8),
                                            mv[i + 12:end_crc])
                        else:
                            frames.on_chunk(data[i + 10] if plen else 0, b"")
                    else:
                        self._dispatch(msgid, data[i:end], sysid, compid, mv[i + 10:end_crc])
                        target = self.target_system
                i = end
            elif b0 == 0xFE:
                if i + 8 > n:
                    if not datagram:
                        self._leftover = bytes(data[i:])
                    else:
                        ps["unparsed_bytes"] += n - i
                    break
                plen = data[i + 1]
                end_crc = i + 6 + plen
                end = end_crc + 2
                if end > n:
                    if not datagram:
                        self._leftover = bytes(data[i:])
                        break
                    ps["unparsed_bytes"] += 1
                    i += 1
                    continue
                msgid = data[i + 5]
                extra = _CRC_EXTRA.get(msgid)
                if extra is None:
                    ps["unparsed_bytes"] += 1
                    i += 1
                    continue
                crc = mcrf4xx(bytes((extra,)), mcrf4xx(mv[i + 1:end_crc]))
                if crc != (data[end_crc] | (data[end_crc + 1] << 8)):
                    ps["bad_crc"] += 1
                    i += 1
                    continue
                if key is not None and not self.config.accept_unsigned_rx:
                    ps["unsigned_rejected"] += 1
                    i = end
                    continue
                sysid = data[i + 3]
                compid = data[i + 4]
                seq_obs(sysid, compid, data[i + 2])
                ps["packets_ok"] += 1
                if target is None or sysid == target:
                    src_ok = sysid
                    if compid == self.target_component:
                        alive = True
                        if self._reset_seq is not None and self._stale(data[i + 2]):
                            i = end
                            continue
                    if msgid == MSG_ENCAPSULATED_DATA:
                        frames.on_chunk(data[i + 6] | (data[i + 7] << 8), mv[i + 8:end_crc])
                    else:
                        self._dispatch(msgid, data[i:end], sysid, compid, mv[i + 6:end_crc])
                        target = self.target_system
                i = end
            else:
                j1 = data.find(b"\xfd", i)
                j2 = data.find(b"\xfe", i)
                j = min(j for j in (j1, j2, n) if j >= 0)
                ps["unparsed_bytes"] += j - i
                i = j
        if datagram:
            frames.end_of_datagram()
        if alive:
            self._hb.alive()
        return src_ok

    def _stale(self, seq: int) -> bool:
        """After a sim reset's COMMAND_ACK (sequence number ``_reset_seq``): True for a packet
        the autopilot sent *before* that ACK (up to 64 packets before it, mod 256), which a
        delaying or reordering link delivered late — it describes the previous episode
        (its COLLISION, its mode, its position) and is dropped, counted. The window closes
        once packets 64 or more after the ACK arrive (the 8-bit sequence would wrap)."""
        d = (seq - self._reset_seq) & 0xFF
        if d >= 192:
            self._pstats["stale_after_reset"] += 1
            return True
        if d >= 64:
            self._reset_seq = None
        return False

    def _check_signature(self, mv, i, end, signed, sysid, compid) -> bool:
        ps = self._pstats
        if not signed:
            if self.config.accept_unsigned_rx:
                return True
            ps["unsigned_rejected"] += 1
            return False
        sig = bytes(mv[end - 6:end])
        h = hashlib.sha256(self._key)
        h.update(mv[i:end - 6])
        if h.digest()[:6] != sig:
            ps["bad_signature"] += 1
            return False
        link_id = mv[end - 13]
        ts = int.from_bytes(mv[end - 12:end - 6], "little")
        k = (link_id, sysid, compid)
        last = self._sig_ts.get(k)
        if last is not None and ts <= last:
            ps["replayed"] += 1
            return False
        self._sig_ts[k] = ts
        return True

    def _dispatch(self, msgid: int, pkt, sysid: int, compid: int, payload) -> None:
        frames = self._frames
        try:
            if pkt[0] == 0xFD:
                plen = pkt[1]
                signed = bool(pkt[2] & 1) and self._key is not None  # _feed checked it
                m = self._dec.decode(msgid, payload, pkt[4], sysid, compid, pkt[2], pkt[3],
                                     pkt[10 + plen] | (pkt[11 + plen] << 8), signed,
                                     pkt[12 + plen] if signed else None, pkt)
            else:
                plen = pkt[1]
                m = self._dec.decode(msgid, payload, pkt[2], sysid, compid,
                                     crc=pkt[6 + plen] | (pkt[7 + plen] << 8), packet=pkt)
        except Exception:  # noqa: BLE001 - struct errors, a message id outside the dialect
            self._pstats["decode_errors"] += 1
            return
        if msgid == MSG_CAMERA_IMAGE_CAPTURED:
            frames.on_capture(m, sysid, compid)
            return
        if msgid == MSG_DATA_TRANSMISSION_HANDSHAKE:
            frames.on_handshake(m)
            return
        frames.on_other()
        if msgid == MSG_HEARTBEAT:
            self._on_heartbeat(m, sysid, compid)
            return
        if self.target_component is not None and compid != self.target_component:
            return  # other components of the vehicle (camera …): only frames are taken
        if msgid == MSG_COMMAND_ACK:
            ts = getattr(m, "target_system", 0)
            if ts in (0, self.config.source_system_id) and m.command == self._pending_cmd:
                self._ack = (m, self._systime_n, frames.completed_count, self._event_n)
                if m.command == MAV_CMD_USER_1 and m.result == CommandResult.ACCEPTED:
                    # what the autopilot sent before this ACK is the previous episode's
                    self._reset_seq = pkt[4] if pkt[0] == 0xFD else pkt[2]
                    if self._sim_ms is not None:
                        frames.min_capture_ms = self._sim_ms
                    self._tm.forget_mode()  # until the reset vehicle's first heartbeat
            return
        if msgid == MSG_PARAM_VALUE:
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            raw = bytes(payload[0:4]).ljust(4, b"\0")
            self._params[name] = (raw, m.param_type, m.param_index, m.param_count)
            self._param_types[name] = m.param_type
            self._param_gen += 1
            return
        if msgid in _TIMED:
            t = m.time_boot_ms
            last = self._newest_ms.get(msgid)
            if last is not None and 0 < last - t < REBOOT_MS:
                self._pstats["out_of_order"] += 1  # older than what we have: reordered
                return
            self._newest_ms[msgid] = t
            sim = self._sim_ms
            if sim is None or t > sim or sim - t >= REBOOT_MS:
                self._sim_ms = t
        self._tm.update(m)
        if msgid == MSG_SYSTEM_TIME:
            self._systime_n += 1
            self._systime_log.append((self._systime_n, m.time_boot_ms,
                                      frames.completed_count, self._event_n))
        elif msgid == MSG_COLLISION or msgid == MSG_STATUSTEXT:
            snap = self._tm.snapshot()
            ev = snap.last_collision if msgid == MSG_COLLISION else snap.statustexts[-1]
            self._event_n += 1
            self._events.append((self._event_n, ev))

    def _on_heartbeat(self, m, sysid: int, compid: int) -> None:
        if not is_autopilot_heartbeat(m):
            self._foreign_heartbeats += 1
            return
        if self.target_component is None:
            if self.target_system is not None and sysid != self.target_system:
                self._foreign_heartbeats += 1
                return
            self.target_system = sysid
            self.target_component = compid
        elif (sysid, compid) != (self.target_system, self.target_component):
            self._foreign_heartbeats += 1
            return
        self.autopilot_type = m.autopilot
        self._hb.beat()
        self._tm.update(m)

    # ------------------------------------------------------------------ ticker / sending
    def _ticker(self) -> None:
        cfg = self.config
        next_hb = time.monotonic()
        period_sp = 1.0 / cfg.setpoint_rate_hz
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb += cfg.heartbeat_period_s
                if next_hb < now:
                    next_hb = now + cfg.heartbeat_period_s
            wake = next_hb
            if self._streaming and cfg.clock is ClockMode.REALTIME:
                with self._send_lock:
                    if now >= self._next_sp_s:
                        self._send_setpoint_locked(self._setpoint)
                        self._next_sp_s += period_sp
                        if self._next_sp_s < now:
                            self._next_sp_s = now + period_sp
                    wake = min(wake, self._next_sp_s)
            delay = wake - time.monotonic()
            if delay > 0:
                self._stop.wait(min(delay, 0.05))

    def _send_heartbeat(self) -> None:
        with self._send_lock:
            self._mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                                     MAV_STATE_ACTIVE)

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._boot_s) * 1000) & 0xFFFFFFFF

    def _send_setpoint_locked(self, sp: VelocitySetpoint) -> None:
        self._mav.set_position_target_local_ned_send(
            self._boot_ms(), self.target_system or 0, self.target_component or 0,
            int(sp.frame), VELOCITY_YAWRATE_TYPE_MASK, 0.0, 0.0, 0.0,
            sp.vx_m_s, sp.vy_m_s, sp.vz_m_s, 0.0, 0.0, 0.0, 0.0, sp.yaw_rate_rad_s)
        self._jitter.record()
        self._setpoints_sent += 1

    def send_setpoint(self, sp: VelocitySetpoint) -> None:
        """Send one setpoint now (real time: also re-phases the stream)."""
        with self._send_lock:
            self._send_setpoint_locked(sp)
            self._next_sp_s = time.monotonic() + 1.0 / self.config.setpoint_rate_hz

    def send_message(self, msg) -> None:
        """Send any pymavlink message object (advanced use)."""
        with self._send_lock:
            self._mav.send(msg)

    # ------------------------------------------------------------------ waiting helpers
    def _raise_if_lost(self) -> None:
        if self._hb.lost:
            raise LinkLost(f"autopilot heartbeat lost ({self._hb.age_s():.1f} s old)")

    def _wait(self, predicate, timeout_s: float):
        """Wait (holding self._cv) until predicate() is truthy; returns its value or None on
        timeout; raises LinkLost when the heartbeat is lost."""
        deadline = time.monotonic() + timeout_s
        pump = self._pump
        while True:
            if pump:
                self._drain()
            v = predicate()
            if v:
                return v
            self._raise_if_lost()
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            if pump:
                self._take(self._transport.recv(min(left, 0.1)))
            else:
                self._cv.wait(left)

    # ------------------------------------------------------------------ commands
    def command_long(self, command: int, p1: float = NAN, p2: float = NAN, p3: float = NAN,
                     p4: float = NAN, p5: float = NAN, p6: float = NAN, p7: float = NAN,
                     timeout_s: float | None = None, retries: int | None = None) -> CommandAck:
        """Send COMMAND_LONG (NaN in unused params) and wait for its COMMAND_ACK, resending
        up to ``retries`` times. IN_PROGRESS extends the wait. Raises CommandRejected,
        CommandTimeout or LinkLost."""
        return self._command(command, (p1, p2, p3, p4, p5, p6, p7), timeout_s, retries)[0]

    def _command(self, command, params, timeout_s=None, retries=None):
        cfg = self.config
        timeout = cfg.command_timeout_s if timeout_s is None else timeout_s
        attempts = 1 + (cfg.command_retries if retries is None else retries)
        if self.target_component is None:
            raise LinkError("not connected: call connect() first")
        with self._cmd_lock:
            for attempt in range(attempts):
                with self._cv:
                    self._pending_cmd = command
                    self._ack = None
                with self._send_lock:
                    self._mav.command_long_send(self.target_system, self.target_component,
                                                command, attempt & 0xFF, *params)
                self._commands_sent += 1
                with self._cv:
                    got = self._wait_ack(timeout)
                    if got is not None:
                        self._pending_cmd = None
                        m = got[0]
                        try:
                            res = CommandResult(m.result)
                        except ValueError:
                            res = CommandResult.UNKNOWN
                        if res is not CommandResult.ACCEPTED:
                            raise CommandRejected(command, res, self._last_text())
                        ack = CommandAck(command, res, getattr(m, "progress", 0),
                                         getattr(m, "result_param2", 0), attempt + 1)
                        return ack, got
            with self._cv:
                self._pending_cmd = None
            self._command_timeouts += 1
            raise CommandTimeout(command, attempts)

    def _wait_ack(self, timeout: float):
        while True:
            got = self._wait(lambda: self._ack, timeout)
            if got is None:
                return None
            if got[0].result == CommandResult.IN_PROGRESS:
                self._ack = None
                continue
            return got

    def _last_text(self) -> str:
        t = self._tm.recent_statustexts()
        return t[-1].text if t else ""

    def arm(self, force: bool = False) -> None:
        """Arm (COMPONENT_ARM_DISARM p1=1; p2=21196 when ``force``)."""
        self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, 1.0, ARM_FORCE_MAGIC if force else NAN)

    def disarm(self, force: bool = False) -> None:
        """Disarm (refused in the air unless ``force``)."""
        self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, ARM_FORCE_MAGIC if force else NAN)

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot_type == AutopilotType.ARDUPILOTMEGA

    def set_mode(self, mode: FlightMode) -> None:
        """DO_SET_MODE with the autopilot's custom mode (PX4 main/sub, ArduCopter number)."""
        if self.is_ardupilot:
            self.command_long(MAV_CMD_DO_SET_MODE, 1.0, float(encode_ardupilot_copter_mode(mode)))
        else:
            main, sub = encode_px4_mode(mode)
            self.command_long(MAV_CMD_DO_SET_MODE, 1.0, float(main), float(sub))

    def hold(self) -> None:
        """Hold position (PX4 AUTO.LOITER, ArduPilot LOITER)."""
        self.set_mode(FlightMode.HOLD)

    def takeoff(self, relative_altitude_m: float | None = None) -> None:
        """NAV_TAKEOFF. PX4 reads p7 as AMSL: converted from home when known, else NaN
        (→ MIS_TAKEOFF_ALT). ArduPilot: GUIDED first, p7 relative (default 2.5 m)."""
        if self.is_ardupilot:
            self.set_mode(FlightMode.GUIDED)
            alt = 2.5 if relative_altitude_m is None else relative_altitude_m
            self.command_long(MAV_CMD_NAV_TAKEOFF, p7=float(alt))
            return
        p7 = NAN
        if relative_altitude_m is not None:
            g = self.telemetry().global_position
            home_amsl = g.alt_amsl_m - g.relative_alt_m
            if math.isfinite(home_amsl):
                p7 = home_amsl + relative_altitude_m
        self.command_long(MAV_CMD_NAV_TAKEOFF, p7=p7)

    def land(self) -> None:
        """NAV_LAND at the current position."""
        self.command_long(MAV_CMD_NAV_LAND)

    def return_to_launch(self) -> None:
        self.command_long(MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def set_message_interval(self, message_id: int, interval_us: float) -> None:
        """SET_MESSAGE_INTERVAL: µs between messages; 0 = default rate, -1 = off."""
        self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id), float(interval_us))

    def request_message(self, message_id: int) -> None:
        """REQUEST_MESSAGE: ask for one message now."""
        self.command_long(MAV_CMD_REQUEST_MESSAGE, float(message_id))

    # ------------------------------------------------------------------ offboard
    def set_velocity_body(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                          yaw_rate_rad_s: float = 0.0,
                          frame: SetpointFrame = SetpointFrame.BODY_OFFSET_NED) -> None:
        """Body-frame velocity (m/s, forward/right/down) and yaw rate (rad/s). Real time:
        sent now and streamed; lockstep: stored for the next ``step()``."""
        self._set_setpoint(VelocitySetpoint(forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s,
                                            frame))

    def set_velocity_ned(self, north_m_s: float, east_m_s: float, down_m_s: float,
                         yaw_rate_rad_s: float = 0.0) -> None:
        """Local NED velocity (m/s) and yaw rate (rad/s); see ``set_velocity_body``."""
        self._set_setpoint(VelocitySetpoint.ned(north_m_s, east_m_s, down_m_s, yaw_rate_rad_s))

    def _set_setpoint(self, sp: VelocitySetpoint) -> None:
        self._setpoint = sp
        if self.config.clock is ClockMode.REALTIME:
            if not self._streaming:
                self._jitter.reset()
            self._streaming = True
            self.send_setpoint(sp)

    def start_setpoint_stream(self, setpoint: VelocitySetpoint | None = None) -> None:
        """Begin streaming ``setpoint`` (default: the current one) at ``setpoint_rate_hz``."""
        if self.config.clock is not ClockMode.REALTIME:
            raise LinkError("setpoint streaming is real-time only; use step() in lockstep")
        self._set_setpoint(setpoint or self._setpoint)

    def stop_setpoint_stream(self) -> None:
        self._streaming = False

    @property
    def streaming(self) -> bool:
        return self._streaming

    def start_offboard(self, setpoint: VelocitySetpoint | None = None) -> None:
        """Enter OFFBOARD the PX4 way: stream setpoints first (real time: for
        ``offboard_prestream_s``; lockstep: one step), then DO_SET_MODE OFFBOARD
        (ArduPilot: GUIDED). On refusal the stream is stopped and the error re-raised."""
        sp = setpoint or VelocitySetpoint()
        if self.config.clock is ClockMode.LOCKSTEP:
            self._setpoint = sp
            self.step(sp)
        else:
            self.start_setpoint_stream(sp)
            deadline = time.monotonic() + self.config.offboard_prestream_s
            with self._cv:
                while (left := deadline - time.monotonic()) > 0:
                    self._raise_if_lost()
                    self._cv.wait(left)
        try:
            self.set_mode(FlightMode.OFFBOARD)
        except LinkError:
            self._streaming = False
            raise

    def stop_offboard(self) -> None:
        """Leave OFFBOARD into Hold, then stop the setpoint stream."""
        self.hold()
        self._streaming = False

    # ------------------------------------------------------------------ lockstep
    def step(self, setpoint: VelocitySetpoint | None = None,
             timeout_s: float | None = None) -> StepResult:
        """One step of the vehicle with ``setpoint`` (default: the current one).

        Lockstep: send exactly one setpoint and block until the end-of-step SYSTEM_TIME (a
        SYSTEM_TIME whose time differs from the previous marker's). A reply that never comes
        (lost, or the vehicle stopped) raises LinkLost after ``timeout_s`` (default
        ``step_timeout_s``) naming the timeout — never a hang; the next step first drops what
        is still waiting, so that a late reply is not taken for its own.

        Real time: make ``setpoint`` the streamed one (sent now, then at
        ``setpoint_rate_hz``) and wait until the vehicle's clock (the newest ``time_boot_ms``
        of its telemetry) has advanced ``step_s`` past the previous step's end — the steps
        keep a ``step_s`` grid of vehicle time, at any ``--speed``; a step that starts after
        its end re-phases the grid — then return the telemetry at that moment with the frames
        completed and the COLLISIONs / STATUSTEXTs received during the step. A vehicle clock
        that does not get there within ``timeout_s`` raises LinkLost.

        Raises LinkLost on timeout or when the autopilot has been silent for
        ``heartbeat_timeout_s``."""
        if self.config.clock is ClockMode.REALTIME:
            return self._step_realtime(setpoint, timeout_s)
        sp = setpoint or self._setpoint
        self._setpoint = sp
        timeout = self.config.step_timeout_s if timeout_s is None else timeout_s
        with self._cv:
            if self._step_timed_out:
                self._drain()  # a reply that came after its step timed out is not this one's
                self._step_timed_out = False
            mark_n = self._systime_n
            mark_f = self._frames.completed_count
            mark_e = self._event_n
            prev_ms = self._last_marker_ms
        t0 = time.perf_counter()
        self.send_setpoint(sp)
        with self._cv:
            def marker():
                for e in self._systime_log:
                    if e[0] > mark_n and e[1] != prev_ms:
                        return e
                return None
            e = self._wait(marker, timeout)
            if e is None:
                self._step_timed_out = True
                raise LinkLost(f"lockstep step: no reply (end-of-step SYSTEM_TIME) within "
                               f"{timeout:g} s (step_timeout_s): the setpoint or its reply was "
                               f"lost, or the vehicle stopped stepping")
            return self._result(e, mark_f, mark_e, time.perf_counter() - t0)

    def _step_realtime(self, setpoint: VelocitySetpoint | None,
                       timeout_s: float | None) -> StepResult:
        sp = setpoint or self._setpoint
        timeout = self.config.step_timeout_s if timeout_s is None else timeout_s
        step_ms = int(round(self.config.step_s * 1000))
        with self._cv:
            self._raise_if_lost()
            now = self._sim_ms
            if now is None:  # nothing timestamped from the vehicle yet: wait for it
                self._wait(lambda: self._sim_ms is not None, timeout)
                now = self._sim_ms
                if now is None:
                    raise LinkLost(f"real-time step: no timestamped telemetry within "
                                   f"{timeout:g} s")
            prev = self._rt_target_ms
            target = prev + step_ms if prev is not None and prev + step_ms > now else now + step_ms
            mark_f = self._frames.completed_count
            mark_e = self._event_n
        t0 = time.perf_counter()
        self._set_setpoint(sp)
        with self._cv:
            ok = self._wait(lambda: self._sim_ms >= target, timeout)
            if not ok:
                raise LinkLost(f"real-time step: the vehicle's clock did not reach "
                               f"{target / 1000:.3f} s within {timeout:g} s (at "
                               f"{self._sim_ms / 1000:.3f} s): telemetry stopped")
            self._rt_target_ms = target
            frames = tuple(self._frames.completed_since(mark_f))
            evs = [ev for n, ev in self._events if n > mark_e]
            return StepResult(self._tm.snapshot(), frames,
                              tuple(ev for ev in evs if not hasattr(ev, "severity")),
                              tuple(ev for ev in evs if hasattr(ev, "severity")),
                              self._sim_ms / 1000.0, time.perf_counter() - t0)

    def _result(self, e, mark_f: int, mark_e: int, wall_s: float, seed=None) -> StepResult:
        self._last_marker_ms = e[1]
        frames = tuple(self._frames.completed_since(mark_f)[:max(0, e[2] - mark_f)])
        evs = [ev for n, ev in self._events if mark_e < n <= e[3]]
        cols = tuple(ev for ev in evs if not hasattr(ev, "severity"))
        texts = tuple(ev for ev in evs if hasattr(ev, "severity"))
        return StepResult(self._tm.snapshot(), frames, cols, texts, e[1] / 1000.0, wall_s, seed)

    def sim_reset(self, seed: int | None = None, start_state: StartState = StartState.HOVER,
                  episode: int | None = None) -> StepResult:
        """Kestrel sim reset (MAV_CMD_USER_1): rebuild the world for ``seed`` (None = next
        of the sequence), put the vehicle in ``start_state``; returns the first observation
        (telemetry + one frame per stream, up to the SYSTEM_TIME after the ACK).
        Raises SimResetUnsupported on a real autopilot."""
        cfg = self.config
        p1 = float(seed) if seed is not None else NAN
        p3 = float(episode) if episode is not None else NAN
        # a resent reset is the same reset only when it names its world (seed); without one it
        # would draw the next world of the sequence again: one attempt then
        retries = cfg.sim_reset_retries if seed is not None else 0
        realtime = cfg.clock is ClockMode.REALTIME
        if realtime and start_state is StartState.HOVER_OFFBOARD:
            # the vehicle is in OFFBOARD from the reset on: the stream must not pause (PX4
            # leaves OFFBOARD after COM_OF_LOSS_T without setpoints); it holds still
            self.start_setpoint_stream(VelocitySetpoint())
        t0 = time.perf_counter()
        try:
            ack, got = self._command(MAV_CMD_USER_1, (p1, float(int(start_state)), p3, NAN,
                                                      NAN, NAN, NAN),
                                     timeout_s=cfg.sim_reset_timeout_s / (1 + retries),
                                     retries=retries)
        except CommandRejected as exc:
            if exc.result in (CommandResult.UNSUPPORTED, CommandResult.UNKNOWN):
                raise SimResetUnsupported() from exc
            raise
        _, mark_n, mark_f, mark_e = got
        with self._cv:
            self._tm.clear_collision()
            e = self._wait(lambda: next((x for x in self._systime_log if x[0] > mark_n), None),
                           self.config.step_timeout_s)
            if e is None:
                raise LinkLost("sim reset acknowledged but no SYSTEM_TIME followed")
            r = self._result(e, mark_f, mark_e, time.perf_counter() - t0, ack.result_param2)
        if start_state is StartState.HOVER_OFFBOARD:
            self._setpoint = VelocitySetpoint()
        with self._cv:
            self._rt_target_ms = None  # real time: the next step starts a new grid
        return r

    # ------------------------------------------------------------------ params
    @property
    def _bytewise(self) -> bool:
        return not self.is_ardupilot

    def get_param(self, name: str, timeout_s: float | None = None):
        """Read a parameter (int for integer types, float otherwise)."""
        cfg = self.config
        timeout = cfg.param_timeout_s if timeout_s is None else timeout_s
        for _ in range(1 + cfg.param_retries):
            with self._cv:
                self._params.pop(name, None)
            with self._send_lock:
                self._mav.param_request_read_send(self.target_system or 0,
                                                  self.target_component or 0,
                                                  name.encode("ascii"), -1)
            with self._cv:
                got = self._wait(lambda: self._params.get(name), timeout)
            if got is not None:
                raw, ptype, _, _ = got
                return param_from_wire(raw, ptype, self._bytewise)
        raise ParamError(f"parameter {name!r}: no PARAM_VALUE")

    def set_param(self, name: str, value, param_type: int | None = None,
                  timeout_s: float | None = None):
        """Write a parameter and check the echoed PARAM_VALUE; returns the new value.
        ``param_type`` (MAV_PARAM_TYPE) defaults to the type learned by an earlier read."""
        cfg = self.config
        if param_type is None:
            param_type = self._param_types.get(name)
            if param_type is None:
                self.get_param(name)
                param_type = self._param_types[name]
        wire = param_to_wire(value, param_type, self._bytewise)
        timeout = cfg.param_timeout_s if timeout_s is None else timeout_s
        for _ in range(1 + cfg.param_retries):
            with self._cv:
                self._params.pop(name, None)
            with self._send_lock:
                self._mav.param_set_send(self.target_system or 0, self.target_component or 0,
                                         name.encode("ascii"), wire, param_type)
            with self._cv:
                got = self._wait(lambda: self._params.get(name), timeout)
            if got is not None:
                actual = param_from_wire(got[0], got[1], self._bytewise)
                want = param_from_wire(struct.pack("<f", wire), param_type, self._bytewise)
                if actual != want:
                    raise ParamError(f"parameter {name!r} not set: asked {value}, is {actual}"
                                     f" ({self._last_text()})")
                return actual
        raise ParamError(f"parameter {name!r}: no PARAM_VALUE after PARAM_SET")

    # ------------------------------------------------------------------ queries
    def telemetry(self) -> TelemetrySnapshot:
        """The latest telemetry snapshot."""
        with self._cv:
            self._drain()
            return self._tm.snapshot()

    def latest_frame(self, stream: Stream):
        """The newest whole, verified frame of ``stream`` (frames.Stream), or None."""
        with self._cv:
            self._drain()
            return self._frames.latest(stream)

    def wait_for_frame(self, stream: Stream, after_index: int = -1,
                       timeout_s: float = 2.0):
        """Wait for a frame of ``stream`` with index > ``after_index``; None on timeout."""
        with self._cv:
            def newer():
                f = self._frames.latest(stream)
                return f if f is not None and f.index > after_index else None
            return self._wait(newer, timeout_s)

    def health(self) -> LinkHealth:
        """A snapshot of link health."""
        with self._cv:
            self._drain()
            self._hb.check()
            return LinkHealth(
                connected=self.target_component is not None, link_lost=self._hb.lost,
                heartbeat_age_s=self._hb.age_s(), heartbeat_losses=self._hb.losses,
                heartbeats_received=self._hb.received, sequence=self._seq.stats(),
                sequence_total=self._seq.totals(), parser=ParserStats(**self._pstats),
                frames_ok=dict(self._frames.ok), frame_drops=dict(self._frames.drops),
                setpoint_jitter=self._jitter.stats(), setpoints_sent=self._setpoints_sent,
                commands_sent=self._commands_sent, command_timeouts=self._command_timeouts)

