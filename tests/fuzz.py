"""Hostile input for a running bridge, through real UDP (``bench/fuzz.py``,
``tests/e2e/test_fuzz.py``; a test helper, not part of the installed packages).

Two sockets speak to one ``udpin`` endpoint of a bridge process:

- the **partner**: a ground station that latched the endpoint first. It keeps its heartbeat
  (1 Hz), sends a probe command (COMMAND_LONG 31337, answered UNSUPPORTED) every
  ``probe_period_s`` and counts the autopilot's heartbeats and the probes' acks; *and* it
  fuzzes from its own socket — only the partner's datagrams are parsed and reach the handlers
  (a stranger's are dropped unread), so that is where a parser or handler bug would show;
- a **stranger**: another socket sending the same mix, which must take nothing (it gets no byte
  back, the partner stays the partner).

The mix (:class:`HostileDatagrams`, seeded): random bytes (now and then up to 64 KiB); valid
MAVLink 2 packets of every message the bridge handles (:data:`HANDLED_MESSAGES`), one to four
per datagram, with random and extreme field values (NaN, ±inf, ±FLT_MAX, denormals, integer
limits, out-of-range enums, command ids the bridge executes with absurd parameters, parameter
names real and random); packets of handled and unhandled ids with random payload bytes and a
correct CRC; unknown message ids; truncated, bit-flipped and wrong-CRC packets; MAVLink 1; empty
datagrams; and with signing on: wrongly signed, unsigned, replayed, stale (a new stream an hour
old), forged with the maximal timestamp, signature cut short. With a signing key the valid
packets are correctly signed, so that they reach the handlers.

The sender keeps the bridge's socket queue short (``/proc/net/udp``: what the kernel holds for
the bridge's port), so that what is measured is what the bridge handles, not what the kernel
drops, and so that the partner's probes measure the bridge, not a 4 MiB backlog.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import random
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.signing import sign_outgoing, signing_timestamp_now
from mavlink_contract.sim_reset import SIM_RESET_COMMAND, StartState, encode_sim_reset


HANDLED_MESSAGES = (
    "COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ", "PARAM_SET", "TIMESYNC", "MISSION_REQUEST_LIST", "HEARTBEAT",
    "REQUEST_DATA_STREAM", "SYSTEM_TIME", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT",
)
"""The messages the bridge dispatches to a handler (its dispatch table; tests/e2e/test_fuzz.py
checks that this list covers it)."""

EXECUTED_COMMANDS = (400, 22, 21, 20, 176, 512, 520, 511, SIM_RESET_COMMAND, 300, 224, 178, 192,
                     34, 193)
"""MAV_CMDs the bridge executes (arm/disarm, takeoff, land, RTL, set mode, request message,
autopilot capabilities, message interval, Kestrel sim reset, mission start, set mission
current, change speed, reposition, orbit, pause/continue)."""

PROBE_COMMAND = 31337
"""The partner's probe: a command no autopilot supports (answered UNSUPPORTED); the fuzz never
sends it."""

PARAM_NAMES = (
    b"MAV_SYS_ID", b"MIS_TAKEOFF_ALT", b"COM_OF_LOSS_T", b"COM_OBL_RC_ACT", b"KS_OBL_LAND_T",
    b"COM_DISARM_LAND", b"MPC_XY_VEL_MAX", b"MPC_Z_VEL_MAX_UP", b"MPC_Z_VEL_MAX_DN",
    b"MPC_TILTMAX_AIR", b"MPC_YAWRAUTO_MAX", b"MPC_LAND_SPEED", b"MPC_TKO_SPEED",
    b"RTL_RETURN_ALT", b"KS_STEP_S", b"KS_CAM_RATE", b"KS_CAM_MAX_M", b"KS_COLL_RADIUS",
    b"GF_MAX_HOR_DIST", b"SYS_HITL",
)

FLT_MAX = 3.4028234663852886e38
_EXTREME_FLOATS = (math.nan, math.inf, -math.inf, FLT_MAX, -FLT_MAX, 1e-45, -1e-45, 1.17e-38,
                   0.0, -0.0, 1.0, -1.0, 2.0, 6.0, 1e9, -1e9, 1e20, 16777217.0, 21196.0,
                   -1.0e-7, 0.5)
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
               "uint16_t": (0, 65535), "int32_t": (-2**31, 2**31 - 1),
               "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1)}
_HANDLED_CLASSES = tuple(mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{n}")]
                         for n in HANDLED_MESSAGES)
_KNOWN_IDS = tuple(sorted(mavlink.mavlink_map))
_CRC_EXTRA = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_V1_HEADER = struct.Struct("<BBBBBB")

KINDS = ("random", "valid", "random_payload", "unknown_id", "truncated", "bitflip", "bad_crc",
         "mavlink1", "empty", "bad_signature", "unsigned", "replay", "stale", "forged_future",
         "short_signature")
"""Datagram classes of the mix (the signing ones only with a key)."""


def _payload_len(cls) -> int:
    """Full payload length of a message class, extensions included."""
    return cls.unpacker.size


class HostileDatagrams:
    """A seeded stream of hostile datagrams: ``next() -> (kind, bytes)``.

    ``key``: the bridge's signing key (valid packets are then correctly signed; the signing
    kinds join the mix). ``sysid``/``compid``: the partner's ids, used by most valid packets
    (the rest have random ids)."""

    def __init__(self, seed: int, key: bytes | None = None, sysid: int = 255,
                 compid: int = 190) -> None:
        self.rng = random.Random(seed)
        self.key = key
        self.sysid, self.compid = sysid, compid
        self.seq = 0
        self.signing_ts = signing_timestamp_now()
        self.link_id = 7  # the fuzz's own signing stream (the partner's legit one is link 0)
        self._signed_sent: list[bytes] = []
        self._enc = mavlink.MAVLink(None, sysid, compid)
        weights = {"random": 14, "valid": 34, "random_payload": 10, "unknown_id": 3,
                   "truncated": 8, "bitflip": 8, "bad_crc": 5, "mavlink1": 7, "empty": 1}
        if key is not None:
            weights.update(bad_signature=4, unsigned=3, replay=2, stale=1, forged_future=1,
                           short_signature=1)
        self.kinds = list(weights)
        self.weights = list(weights.values())

    # ---------------------------------------------------------------- values
    def _float(self) -> float:
        r = self.rng.random()
        if r < 0.55:
            return self.rng.choice(_EXTREME_FLOATS)
        if r < 0.8:
            return self.rng.uniform(-1e4, 1e4)
        return struct.unpack("<f", self.rng.randbytes(4))[0]  # any bit pattern: NaN payloads too

    def _int(self, ftype: str) -> int:
        lo, hi = _INT_RANGES[ftype]
        r = self.rng.random()
        if r < 0.4:
            return self.rng.choice((lo, hi, 0, 1, hi - 1, lo + 1 if lo else 2))
        if r < 0.6:
            return self.rng.randint(max(lo, -3), min(hi, 20))
        return self.rng.randint(lo, hi)

    def _value(self, name: str, ftype: str, length: int):
        rng = self.rng
        if ftype == "char":
            if name == "param_id" and rng.random() < 0.6:
                return rng.choice(PARAM_NAMES)
            return rng.randbytes(rng.randint(0, length))
        if length:
            return [self._value(name, ftype, 0) for _ in range(length)]
        if name in ("target_system", "target_component") and rng.random() < 0.7:
            return rng.choice((0, 1))
        if name == "command":
            c = rng.choice(EXECUTED_COMMANDS) if rng.random() < 0.7 else self._int(ftype)
            return 31338 if c == PROBE_COMMAND else c
        if ftype in ("float", "double"):
            return self._float()
        return self._int(ftype)

    def _structured(self):
        """A handled message with random and extreme fields (sometimes a meaningful command:
        sim reset into OFFBOARD, arm, OFFBOARD mode, takeoff, so that setpoints act)."""
        rng = self.rng
        if rng.random() < 0.04:
            m = rng.choice((
                (SIM_RESET_COMMAND, rng.choice((1.0, 2.0, 3.0)), float(StartState.HOVER_OFFBOARD),
                 math.nan),
                (400, 1.0, 21196.0, math.nan), (176, 1.0, 6.0, 0.0), (22, math.nan, math.nan,
                                                                        math.nan)))
            return mavlink.MAVLink_command_long_message(1, 1, m[0], 0, m[1], m[2], m[3], 0.0,
                                                        0.0, 0.0, math.nan)
        cls = rng.choice(_HANDLED_CLASSES)
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # (wire order)
        args = [self._value(n, t, lengths[n]) for n, t in zip(cls.fieldnames, cls.fieldtypes)]
        return cls(*args)

    # ---------------------------------------------------------------- framing
    def _ids(self) -> tuple[int, int]:
        if self.rng.random() < 0.8:
            return self.sysid, self.compid
        return self.rng.randrange(256), self.rng.randrange(256)

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFF
        return self.seq

    def frame_v2(self, msgid: int, payload: bytes, sysid: int, compid: int, *,
                 sign: bool | None = None, key: bytes | None = None,
                 timestamp: int | None = None, link_id: int | None = None) -> bytes:
        """A MAVLink 2 packet (CRC with the id's CRC_EXTRA, or a random one for an unknown
        id); signed with ``key`` (default the fuzz's key) when ``sign`` (default: a key is
        set)."""
        key = self.key if key is None else key
        sign = (key is not None) if sign is None else sign
        payload = payload.rstrip(b"\0") or b"\0"
        header = _V2_HEADER.pack(0xFD, len(payload), 1 if sign else 0, 0, self._next_seq(),
                                 sysid, compid, msgid & 0xFFFF, msgid >> 16)
        extra = _CRC_EXTRA.get(msgid, self.rng.randrange(256))
        crc = mcrf4xx(bytes((extra,)), mcrf4xx(payload, mcrf4xx(header[1:], 0xFFFF)))
        pkt = header + payload + struct.pack("<H", crc)
        if not sign:
            return pkt
        if timestamp is None:
            self.signing_ts += 1
            timestamp = self.signing_ts
        lid = self.link_id if link_id is None else link_id
        tail = bytes((lid,)) + timestamp.to_bytes(6, "little")
        sig = hashlib.sha256(key + pkt + tail).digest()[:6]
        return pkt + tail + sig

    def frame_v1(self, msgid: int, payload: bytes, sysid: int, compid: int) -> bytes:
        header = _V1_HEADER.pack(0xFE, len(payload), self._next_seq(), sysid, compid, msgid)
        extra = _CRC_EXTRA.get(msgid, 0)
        crc = mcrf4xx(bytes((extra,)), mcrf4xx(payload, mcrf4xx(header[1:], 0xFFFF)))
        return header + payload + struct.pack("<H", crc)

    def _payload(self, msg) -> bytes:
        """The message's full payload bytes (pymavlink's generated pack, unframed)."""
        msg._pack = lambda mav, crc_extra, payload, force_mavlink1=False: payload
        try:
            return msg.pack(self._enc)
        finally:
            del msg._pack

    def valid_packet(self, **sign_kw) -> bytes:
        msg = self._structured()
        sysid, compid = self._ids()
        return self.frame_v2(msg._header.msgId, self._payload(msg), sysid, compid, **sign_kw)

    # ---------------------------------------------------------------- the mix
    def next(self) -> tuple[str, bytes]:
        rng = self.rng
        kind = rng.choices(self.kinds, self.weights)[0]
        if kind == "random":
            r = rng.random()
            n = (rng.randint(1, 600) if r < 0.97 else rng.randint(600, 8000) if r < 0.9995
                 else rng.randint(8000, 65507))
            data = rng.randbytes(n)
            if rng.random() < 0.3:
                data = rng.choice((b"\xfd", b"\xfe")) + data[1:]
        elif kind == "valid":
            data = b"".join(self.valid_packet() for _ in range(rng.choice((1, 1, 1, 2, 4))))
        elif kind == "random_payload":
            mid = (rng.choice(_HANDLED_CLASSES).id if rng.random() < 0.7
                   else rng.choice(_KNOWN_IDS))
            cls = mavlink.mavlink_map[mid]
            data = self.frame_v2(mid, rng.randbytes(rng.randint(0, _payload_len(cls))),
                                 *self._ids())
        elif kind == "unknown_id":
            mid = rng.randrange(1 << 24)
            while mid in _CRC_EXTRA:
                mid = rng.randrange(1 << 24)
            data = self.frame_v2(mid, rng.randbytes(rng.randint(1, 255)), *self._ids())
        elif kind in ("truncated", "bitflip", "bad_crc"):
            good = bytearray(self.valid_packet())
            if kind == "truncated":
                data = bytes(good[:rng.randrange(1, len(good))])
            elif kind == "bitflip":
                for _ in range(rng.choice((1, 1, 2, 3, 8))):
                    good[rng.randrange(len(good))] ^= 1 << rng.randrange(8)
                data = bytes(good)
            else:
                crc_at = 10 + good[1]
                good[crc_at] ^= rng.randrange(1, 256)
                data = bytes(good)
        elif kind == "mavlink1":
            msg = self._structured()
            data = self.frame_v1(msg._header.msgId, self._payload(msg), *self._ids())
        elif kind == "empty":
            data = b""
        elif kind == "bad_signature":
            data = self.valid_packet(key=rng.randbytes(32), link_id=rng.randrange(256))
        elif kind == "unsigned":
            data = self.valid_packet(sign=False)
        elif kind == "replay":
            if self._signed_sent:
                data = rng.choice(self._signed_sent)
            else:
                data = self.valid_packet()
        elif kind == "stale":
            data = self.valid_packet(timestamp=signing_timestamp_now() - 3600 * 100_000,
                                     link_id=rng.randrange(8, 256))
        elif kind == "forged_future":
            data = self.valid_packet(key=rng.randbytes(32), timestamp=2**48 - 1,
                                     link_id=rng.choice((0, self.link_id)))
        else:  # short_signature
            data = self.valid_packet()[:-rng.randint(1, 12)]
        if self.key is not None and kind == "valid" and len(self._signed_sent) < 64:
            self._signed_sent.append(data)
        return kind, data


# --------------------------------------------------------------------------- the partner
@dataclass
class FuzzReport:
    """What one fuzz run saw."""

    datagrams: int = 0
    """Hostile datagrams sent (partner and stranger together)."""
    from_partner: int = 0
    """Of which from the partner's own socket."""
    bytes_sent: int = 0
    by_kind: dict = field(default_factory=dict)
    wall_s: float = 0.0
    """Wall time of the fuzz phase."""
    kernel_drops: int = 0
    """Datagrams the kernel dropped at the bridge's socket (its queue full; /proc/net/udp)."""
    heartbeats: int = 0
    """Autopilot heartbeats the partner received during the fuzz."""
    max_heartbeat_gap_s: float = math.inf
    failed_acks: dict = field(default_factory=dict)
    """COMMAND_ACKs with MAV_RESULT_FAILED the partner got, by command: the bridge answers
    FAILED only when executing the command raised (a bug: absurd values must be DENIED)."""
    acks: int = 0
    """COMMAND_ACKs the partner got (its probes and its fuzzed commands)."""
    probes_sent: int = 0
    probes_answered: int = 0
    probe_latency_max_s: float = math.inf
    probe_latency_p50_s: float = math.inf
    stranger_received: int = 0
    """Datagrams the stranger got back (must be 0: the partner stays the partner)."""
    rss_kib_before: int = 0
    """Bridge VmRSS after the warm-up (the first ``warmup`` datagrams)."""
    rss_kib_after: int = 0
    rss_kib_max: int = 0
    alive: bool = False
    """The bridge process was running at the end of the fuzz."""
    hung: bool = False
    """The bridge stopped reading its socket for ``hang_s``."""
    exit_code: int | None = None
    final_check: str = ""
    """After the fuzz: a sim reset into OFFBOARD and the probe — "ok" or what failed."""
    stats: dict = field(default_factory=dict)
    """The bridge's own counters (printed on exit)."""

    @property
    def datagrams_per_s(self) -> float:
        return self.datagrams / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def rss_growth_kib(self) -> int:
        return self.rss_kib_after - self.rss_kib_before

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["datagrams_per_s"] = self.datagrams_per_s
        d["rss_growth_kib"] = self.rss_growth_kib
        return d


def _udp_queue(port: int) -> tuple[int, int] | None:
    """(rx_queue bytes, drops) of the UDP socket bound to ``port`` (/proc/net/udp), or None."""
    tag = f":{port:04X} "
    try:
        with open("/proc/net/udp") as f:
            next(f)
            for line in f:
                parts = line.split()
                if (parts[1] + " ").endswith(tag):
                    return int(parts[4].split(":")[1], 16), int(parts[-1])
    except (OSError, StopIteration, ValueError, IndexError):
        return None
    return None


def rss_kib(pid: int) -> int:
    """VmRSS of process ``pid`` in KiB (0 if unreadable)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


class _Partner:
    """The legitimate ground station: heartbeats, probes, and a light reader of what comes back
    (only HEARTBEAT and COMMAND_ACK are looked at, by their framing)."""

    def __init__(self, dest, key: bytes | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = dest
        self.mav = mavlink.MAVLink(None, 255, 190)
        if key is not None:
            sign_outgoing(self.mav, key)
        self.heartbeat_times: list[float] = []
        self.acks: list[tuple[float, int, int]] = []  # (time, command, result)
        self.received = 0

    def send_msg(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def heartbeat(self) -> None:
        self.send_msg(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def command(self, command: int, *p: float) -> None:
        p = list(p) + [math.nan] * (7 - len(p))
        self.send_msg(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))

    def read(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.received += 1
            now = time.monotonic()
            i, n = 0, len(data)
            while i + 10 <= n and data[i] == 0xFD:
                plen = data[i + 1]
                end = i + 12 + plen + (13 if data[i + 2] & 1 else 0)
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                if msgid == 0 and data[i + 6] == 1:
                    self.heartbeat_times.append(now)
                elif msgid == 77:
                    pl = bytes(data[i + 10:i + 10 + plen]).ljust(3, b"\0")
                    self.acks.append((now, pl[0] | (pl[1] << 8), pl[2]))
                i = end

    def wait_ack(self, command: int, timeout_s: float, resend=None) -> int | None:
        """The result of the next ACK of ``command`` within ``timeout_s`` (None if none)."""
        deadline = time.monotonic() + timeout_s
        start = len(self.acks)
        next_send = 0.0
        while time.monotonic() < deadline:
            if resend is not None and time.monotonic() >= next_send:
                resend()
                next_send = time.monotonic() + 0.5
            self.read()
            for _, c, r in self.acks[start:]:
                if c == command:
                    return r
            time.sleep(0.005)
        return None

    def close(self) -> None:
        self.sock.close()


def run_fuzz(port: int, datagrams: int, *, pid: int | None = None, seed: int = 0,
             key: bytes | None = None, partner_share: float = 0.5, warmup: int | None = None,
             probe_period_s: float = 0.25, probe_timeout_s: float = 3.0,
             max_queue_bytes: int = 256 << 10, hang_s: float = 10.0,
             progress=None) -> FuzzReport:
    """Fuzz the bridge listening on ``udpin:127.0.0.1:port`` (nobody else may have spoken to
    it yet: the partner must latch first) with ``datagrams`` hostile datagrams, a share
    ``partner_share`` of them from the partner's socket. ``pid``: the bridge's process, for
    its RSS and whether it lives. ``warmup``: datagrams before the "before" RSS sample (default
    5 % of the run, at least 2,000). ``progress(sent)``: called now and then."""
    dest = ("127.0.0.1", port)
    rep = FuzzReport()
    partner = _Partner(dest, key)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    stranger.setblocking(False)
    gen = HostileDatagrams(seed, key)
    warmup = max(2000, datagrams // 20) if warmup is None else warmup
    try:
        # the partner latches the endpoint
        deadline = time.monotonic() + 60.0
        while not partner.heartbeat_times:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no heartbeat from the bridge on port {port}")
            partner.heartbeat()
            time.sleep(0.1)
            partner.read()
        partner.heartbeat_times.clear()
        base = _udp_queue(port)
        drops0 = base[1] if base else 0
        t0 = time.monotonic()
        next_hb = t0
        next_probe = t0
        probe = {"sent_at": None}
        latencies: list[float] = []
        seen = [0]

        def take_acks() -> None:
            partner.read()
            for t, c, r in partner.acks[seen[0]:]:
                rep.acks += 1
                if r == 4:
                    rep.failed_acks[c] = rep.failed_acks.get(c, 0) + 1
                if c == PROBE_COMMAND and probe["sent_at"] is not None:
                    latencies.append(t - probe["sent_at"])
                    rep.probes_answered += 1
                    probe["sent_at"] = None
            seen[0] = len(partner.acks)

        last_drain = t0  # when the bridge's queue was last seen below the limit
        sent = 0
        rng = random.Random(seed ^ 0x5EED)
        while sent < datagrams:
            now = time.monotonic()
            if now >= next_hb:
                partner.heartbeat()
                next_hb = now + 1.0
            take_acks()
            if probe["sent_at"] is not None and now - probe["sent_at"] > probe_timeout_s:
                probe["sent_at"] = None  # unanswered: probes_sent - probes_answered
            if probe["sent_at"] is None and now >= next_probe:
                partner.command(PROBE_COMMAND)
                rep.probes_sent += 1
                probe["sent_at"] = now
                next_probe = now + probe_period_s
            q = _udp_queue(port)
            if q is not None and q[0] > max_queue_bytes:
                if now - last_drain > hang_s:
                    rep.hung = True
                    break
                if pid is not None and not _alive(pid):
                    break
                time.sleep(0.0005)
                continue
            last_drain = now
            for _ in range(32):
                kind, data = gen.next()
                if rng.random() < partner_share:
                    partner.sock.sendto(data, dest)
                    rep.from_partner += 1
                else:
                    stranger.sendto(data, dest)
                rep.by_kind[kind] = rep.by_kind.get(kind, 0) + 1
                rep.bytes_sent += len(data)
                sent += 1
                if pid is not None and sent == warmup:
                    rep.rss_kib_before = rss_kib(pid)
            if pid is not None and sent % 4096 < 32:
                rep.rss_kib_max = max(rep.rss_kib_max, rss_kib(pid))
                if not _alive(pid):
                    break
            if progress is not None and sent % 50_000 < 32:
                progress(sent)
        rep.datagrams = sent
        # let the bridge finish its queue, then the last probe
        settle = time.monotonic() + hang_s
        while time.monotonic() < settle:
            take_acks()
            q = _udp_queue(port)
            if q is None or q[0] == 0:
                break
            time.sleep(0.005)
        rep.wall_s = time.monotonic() - t0
        end = _udp_queue(port)
        rep.kernel_drops = (end[1] - drops0) if end else 0
        deadline = time.monotonic() + probe_timeout_s
        while time.monotonic() < deadline:
            take_acks()  # the answers to the last of the fuzz, and to the last probe
            if probe["sent_at"] is None and time.monotonic() > deadline - probe_timeout_s + 0.3:
                break
            time.sleep(0.005)
        t_end = time.monotonic()
        beats = partner.heartbeat_times
        gaps = [b - a for a, b in zip([t0, *beats], [*beats, t_end])]
        rep.heartbeats = len(beats)
        rep.max_heartbeat_gap_s = max(gaps) if gaps else math.inf
        if latencies:
            latencies.sort()
            rep.probe_latency_max_s = latencies[-1]
            rep.probe_latency_p50_s = latencies[len(latencies) // 2]
        if pid is not None:
            rep.rss_kib_after = rss_kib(pid)
            rep.rss_kib_max = max(rep.rss_kib_max, rep.rss_kib_after)
            rep.alive = _alive(pid)
        # the vehicle can still be put back into a known state, and answers
        partner.heartbeat()
        res = partner.wait_ack(SIM_RESET_COMMAND, 10.0, resend=lambda: partner.command(
            SIM_RESET_COMMAND, *encode_sim_reset(1, StartState.HOVER_OFFBOARD)))
        answer = partner.wait_ack(PROBE_COMMAND, 5.0,
                                  resend=lambda: partner.command(PROBE_COMMAND))
        if res != 0:
            rep.final_check = f"sim reset answered {res}"
        elif answer != 3:
            rep.final_check = f"probe answered {answer}"
        else:
            rep.final_check = "ok"
        try:
            while True:
                stranger.recv(65535)
                rep.stranger_received += 1
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            pass
    finally:
        partner.close()
        stranger.close()
    return rep


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] not in "ZX"
    except (OSError, IndexError):
        return False


# --------------------------------------------------------------------------- a bridge
def fuzz_bridge(datagrams: int, *, bridge_args: tuple[str, ...] = (), seed: int = 0,
                signing: bool = False, tmp_dir: str | Path | None = None,
                **kw) -> FuzzReport:
    """Start ``python -m sim_bridge --mavlink udpin:127.0.0.1:PORT *bridge_args`` (with a
    fresh signing key when ``signing``), fuzz it (:func:`run_fuzz`), stop it with SIGTERM and
    read its counters. The report says whether it lived, its exit code and its counters."""
    from mission.launch import BridgeProcess, LaunchConfig, free_udp_port
    port = free_udp_port()
    args = list(bridge_args)
    key = None
    key_file = None
    if signing:
        key = random.Random(seed).randbytes(32)
        d = Path(tmp_dir) if tmp_dir else Path(os.environ.get("TMPDIR", "/tmp"))
        key_file = d / f"kestrel-fuzz-key-{port}.hex"
        key_file.write_text(key.hex())
        args += ["--signing-key", str(key_file)]
    # no wait for a heartbeat: the fuzzer's own hello is the bridge's first contact
    bridge = BridgeProcess(LaunchConfig(args=tuple(args), port=port, stop_timeout_s=20.0))
    bridge.start(wait=False)
    try:
        rep = run_fuzz(port, datagrams, pid=bridge.proc.pid, seed=seed, key=key, **kw)
        rep.alive = rep.alive and bridge.alive()
    finally:
        code = bridge.stop()
        out = bridge.output
        if key_file is not None:
            key_file.unlink(missing_ok=True)
    rep.exit_code = code
    rep.stats = bridge_stats(out)
    rep.stats.setdefault("_output_tail", out[-3000:] if not rep.stats else "")
    return rep


def bridge_stats(output: str) -> dict:
    """The counters a bridge prints when it stops (``kestrel bridge: stopped; {json}``)."""
    from mission.launch import bridge_stats as parse
    return parse(output)
