"""Wire hash: SHA-256 of every byte a lockstep bridge sends for a fixed seed and a fixed
sequence of messages — the check that a refactoring or an optimisation changed nothing on the
wire ("same bytes for the same inputs", BENCHMARKS.md).

A bridge process (``python -m sim_bridge --clock lockstep``, camera on) on a free loopback
port is driven through real UDP by a plain socket client with a fixed plan of about 800 steps:
sim resets of every start state (ground, hover in Hold, hover in Offboard), body- and
local-frame velocity setpoints, setpoints the bridge rejects, arming, takeoff, land, RTL,
parameter reads and writes (one changes the controller's limits), message requests,
SET_MESSAGE_INTERVAL off and back, TIMESYNC, a command the bridge does not support; and the
crashes the flight leads to (obstacles, the person, the ground), each followed by a reset, as
an RL loop does.

What is hashed: every datagram received, in order, except the 1 Hz wall-clock heartbeats the
bridge sends between steps (their number and place depend on the client's pace). Those
heartbeats advance the sequence numbers of what follows, so each packet's sequence number and
CRC (which covers it) are masked before hashing — after checking them: every packet's CRC is
verified, and the sequence numbers of each component run on without a gap, heartbeats
included. The client waits for each exchange's last reply before it sends the next message, so
the bytes do not depend on its pace.

Usage: ``python bench/wire_hash.py [--root DIR] [--steps 800] [--seed 11] [--world simple]``
(``--root``: the checkout whose ``sim_bridge`` is started, e.g. a ``git worktree`` of an older
commit). Prints the hash and what was exchanged.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import socket
import struct
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavlink_contract.sim_reset import SIM_RESET_COMMAND  # noqa: E402
from mission.launch import BridgeProcess, LaunchConfig  # noqa: E402

try:
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - fastcrc is a dependency
    _crc16 = None

NAN = math.nan
SIM_RESET = SIM_RESET_COMMAND  # p1 seed, p2 start state, p3 episode (raw: NaN seeds are sent)
BODY = mavlink.MAV_FRAME_BODY_OFFSET_NED
LOCAL = mavlink.MAV_FRAME_LOCAL_NED
VELOCITY_MASK = 0x05C7
SYSTEM_TIME_ID = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT
TIMESYNC_ID = mavlink.MAVLINK_MSG_ID_TIMESYNC
ACK_ID = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
COLLISION_ID = mavlink.MAVLINK_MSG_ID_COLLISION
STATUSTEXT_ID = mavlink.MAVLINK_MSG_ID_STATUSTEXT


def _packets(datagram: bytes) -> list[bytes]:
    """The MAVLink 2 packets of a datagram (the bridge sends nothing else)."""
    out, i = [], 0
    while i < len(datagram):
        if datagram[i] != 0xFD:
            raise ValueError(f"not a MAVLink 2 packet at byte {i}")
        n = 12 + datagram[i + 1] + (13 if datagram[i + 2] & 1 else 0)
        out.append(datagram[i:i + n])
        i += n
    return out


def _msg_id(p: bytes) -> int:
    return p[7] | p[8] << 8 | p[9] << 16


def _crc_ok(p: bytes) -> bool:
    if _crc16 is None:
        return True
    cls = mavlink.mavlink_map.get(_msg_id(p))
    if cls is None:
        return False
    n = 10 + p[1]
    crc = _crc16(bytes((cls.crc_extra,)), _crc16(p[1:n], 0xFFFF))
    return struct.unpack_from("<H", p, n)[0] == crc


class Recorder:
    """Receives the bridge's datagrams, checks and masks them, feeds the hash."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.dest = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.sha = hashlib.sha256()
        self.next_seq: dict[int, int] = {}
        self.datagrams = self.packets = self.nbytes = self.heartbeats = 0
        self.crashes = self.steps = self.exchanges = 0
        self._barrier = 0
        self.texts: dict[str, int] = {}
        """STATUSTEXT text → count (what the plan made the bridge say: its coverage)."""

    # ---------------------------------------------------------------- receive
    def _take(self, datagram: bytes) -> list[bytes]:
        pk = _packets(datagram)
        for p in pk:
            if not _crc_ok(p):
                raise AssertionError(f"bad CRC on message id {_msg_id(p)}")
            compid = p[6]
            want = self.next_seq.get(compid)
            if want is not None and p[4] != want:
                raise AssertionError(f"component {compid}: sequence {p[4]}, expected {want}")
            self.next_seq[compid] = (p[4] + 1) & 0xFF
        wall_hb = len(pk) == 2 and all(_msg_id(p) == HEARTBEAT_ID for p in pk) \
            and [p[6] for p in pk] == [1, 100]
        if wall_hb:
            self.heartbeats += 1
            return []
        masked = bytearray()
        for p in pk:
            q = bytearray(p)
            q[4] = 0  # sequence number
            n = 10 + p[1]
            q[n:n + 2] = b"\0\0"  # CRC (covers the sequence number)
            masked += q
        for p in pk:
            if _msg_id(p) == STATUSTEXT_ID:
                text = p[11:10 + p[1]].split(b"\0")[0].decode("utf-8", "replace")
                self.texts[text] = self.texts.get(text, 0) + 1
        self.sha.update(struct.pack("<I", len(masked)))
        self.sha.update(masked)
        self.datagrams += 1
        self.packets += len(pk)
        self.nbytes += len(datagram)
        return pk

    def until(self, done) -> list[bytes]:
        """Receive until ``done(packet)`` is true for a packet; the packets received."""
        self.sock.settimeout(20.0)
        got = []
        deadline = time.monotonic() + 30.0
        while True:
            if time.monotonic() > deadline:  # the wall heartbeats keep coming: no timeout
                ids = [_msg_id(p) for p in got]
                raise TimeoutError(f"exchange {self.exchanges}: no end in 30 s; got ids {ids}")
            data, _ = self.sock.recvfrom(65535)
            for p in self._take(data):
                got.append(p)
                if done(p):
                    return got

    # ------------------------------------------------------------------- send
    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def hello(self) -> None:
        """Heartbeats until the bridge answers (it latches this socket as its partner); then
        drain what came before the first exchange (not hashed: its amount depends on time)."""
        deadline = time.monotonic() + 120
        self.sock.settimeout(0.5)
        while True:
            self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            try:
                data, _ = self.sock.recvfrom(65535)
                break
            except socket.timeout:
                if time.monotonic() > deadline:
                    raise TimeoutError("the bridge did not answer") from None
        pk = _packets(data)
        self.sock.setblocking(False)
        time.sleep(0.3)
        while True:
            try:
                more, _ = self.sock.recvfrom(65535)
                pk += _packets(more)
            except BlockingIOError:
                break
        for p in pk:
            self.next_seq[p[6]] = (p[4] + 1) & 0xFF

    def step(self, vx, vy, vz, yaw_rate, frame=BODY) -> bool:
        """One setpoint, its step reply; True if the reply reports a collision."""
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, VELOCITY_MASK, 0, 0, 0, vx, vy, vz, 0, 0, 0, 0, yaw_rate))
        got = self.until(lambda p: _msg_id(p) == SYSTEM_TIME_ID)
        self.steps += 1
        self.exchanges += 1
        return any(_msg_id(p) == COLLISION_ID for p in got)

    def reset(self, seed, start: int) -> None:
        """A sim reset: its ACK and its step reply."""
        self.send(mavlink.MAVLink_command_long_message(1, 1, SIM_RESET, 0, seed, start, NAN,
                                                       NAN, NAN, NAN, NAN))
        self.until(lambda p: _msg_id(p) == SYSTEM_TIME_ID)
        self.exchanges += 1

    def other(self, msg) -> None:
        """Any message that is not a step, followed by a TIMESYNC barrier: everything the
        bridge says about ``msg`` arrives before the barrier's answer."""
        self._barrier += 1
        ts1 = 1_000_000 + self._barrier
        self.send(msg)
        self.send(mavlink.MAVLink_timesync_message(0, ts1))
        marker = struct.pack("<q", ts1)

        def done(p: bytes) -> bool:
            return _msg_id(p) == TIMESYNC_ID and p[10:10 + p[1]].ljust(16, b"\0")[8:16] == marker

        self.until(done)
        self.exchanges += 1

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [NAN] * (7 - len(params))
        self.other(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))


def fly(rec: Recorder, steps: int) -> None:
    """The fixed plan (see the module docstring)."""
    cmd = rec.command
    # -- on the ground: refusals, arming, takeoff, offboard, land, RTL
    rec.reset(3, 0)
    cmd(mavlink.MAV_CMD_NAV_TAKEOFF)  # denied: not armed
    cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 2)  # denied: param1 must be 0 or 1
    cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 488.0 + 2.0)
    for k in range(25):
        rec.step(0.0, 0.0, 0.0, 0.0, LOCAL)
    cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)  # offboard: setpoints are streaming
    for k in range(20):
        rec.step(1.0, 0.2, -0.1, 0.3 * math.sin(k / 3))
    cmd(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    for k in range(10):
        rec.step(0.0, 0.0, 0.0, 0.0)
    cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)  # denied: not landed
    cmd(mavlink.MAV_CMD_NAV_LAND)
    for k in range(80):  # down, landed, auto-disarmed
        rec.step(0.0, 0.0, 0.0, 0.0)
    cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    # -- parameters, requests, intervals, an unsupported command
    rec.other(mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_XY_VEL_MAX", -1))
    rec.other(mavlink.MAVLink_param_request_read_message(1, 1, b"KS_NO_SUCH", -1))
    rec.other(mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 8.0,
                                                mavlink.MAV_PARAM_TYPE_REAL32))
    rec.other(mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 8.0,
                                                mavlink.MAV_PARAM_TYPE_INT32))  # wrong type
    rec.other(mavlink.MAVLink_param_request_list_message(1, 1))
    cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)  # unsupported
    cmd(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ALTITUDE, -1)
    cmd(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500)  # unsupported
    rec.other(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    # -- lockstep training: hover starts, crashes, resets
    seed = 20
    rec.reset(seed, 2)
    k = 0
    episode_steps = 0
    while rec.steps < steps:
        k += 1
        episode_steps += 1
        vx = 2.5 + 1.5 * math.sin(k / 7)
        vy = 0.8 * math.sin(k / 5)
        vz = 0.15 * math.sin(k / 11)
        yr = 0.9 * math.cos(k / 6)
        frame = BODY
        if k % 97 == 5:
            vx = NAN  # rejected
        elif k % 131 == 7:
            frame = 99  # rejected: unknown frame
        elif 3 <= k % 89 <= 12:
            vx, vz = 0.5, 3.0  # dive: a ground crash
        elif k % 61 == 0:
            frame = LOCAL
        collided = rec.step(vx, vy, vz, yr, frame)
        rec.crashes += collided
        if collided or episode_steps >= 120:  # a new episode, as an RL loop would
            seed += 1
            episode_steps = 0
            start = 2 if seed % 5 else 1
            rec.reset(seed if seed % 7 else NAN, start)  # NaN: the bridge's next episode seed
            if start == 1:
                cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)  # denied until setpoints stream
                rec.step(0.0, 0.0, 0.0, 0.0)
                cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
        if k == 300:
            cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ALTITUDE, 0)
            rec.other(mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 12.0,
                                                        mavlink.MAV_PARAM_TYPE_REAL32))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=str(ROOT), help="checkout whose sim_bridge runs")
    ap.add_argument("--steps", type=int, default=800)
    ap.add_argument("--seed", type=int, default=11, help="the bridge's --seed")
    ap.add_argument("--world", default="simple")
    ap.add_argument("--texts", action="store_true", help="list the STATUSTEXTs received")
    args = ap.parse_args(argv)
    root = Path(args.root).resolve()
    # another checkout may predate mission.child: run its bridge plainly
    bridge = BridgeProcess(LaunchConfig(
        args=("--world", args.world, "--seed", str(args.seed), "--clock", "lockstep"),
        root=root, die_with_parent=False, stop_timeout_s=20.0)).start(wait=False)
    rec = Recorder(bridge.port)
    t0 = time.perf_counter()
    try:
        rec.hello()
        fly(rec, args.steps)
    finally:
        rec.sock.close()
        bridge.stop()
    out = bridge.output
    wall = time.perf_counter() - t0
    if "Traceback" in out:
        print(out, file=sys.stderr)
    print(f"wire_hash {root}: world {args.world} seed {args.seed}, {rec.steps} steps, "
          f"{rec.exchanges} exchanges, {rec.crashes} crashes, {rec.datagrams} datagrams, "
          f"{rec.packets} packets, {rec.nbytes} bytes, {rec.heartbeats} wall heartbeats skipped, "
          f"{wall:.1f} s")
    if args.texts:
        for text, n in sorted(rec.texts.items()):
            print(f"  {n:4d} x {text}")
    print(f"sha256 {rec.sha.hexdigest()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
