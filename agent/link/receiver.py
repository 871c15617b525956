"""What the link learns from the autopilot: each checked packet routed to where it belongs.

The parser hands over good packets; here they are filtered (the target autopilot's system
only; which component is the autopilot is learned from its first HEARTBEAT), guarded against
a delaying link (packets sent before a sim reset's ACK, timestamped telemetry older than
what is known) and routed: frame messages to the frame assembler without decoding the chunks,
everything else decoded once and folded into telemetry, parameters, the command ACK slot and
the step log. Not thread-safe: the link calls it under its lock.
"""
from __future__ import annotations

import time
from collections.abc import Callable

from mavlink_contract.clock import STEP_END_MSG_ID
from mavlink_contract.mav_enums import AutopilotType, CommandResult
from mavlink_contract.sim_reset import SIM_RESET_COMMAND

from .dialect import mavlink as mavlink2
from .config import LinkConfig
from .decode import MessageDecoder
from .frames import FrameAssembler
from .health import HeartbeatMonitor, SequenceTracker
from .params import ParamTable
from .parser import PacketParser
from .steps import StepLog
from .telemetry import TelemetryTracker

__all__ = ["NON_VEHICLE_TYPES", "REBOOT_MS", "Receiver", "is_autopilot_heartbeat"]

_HEARTBEAT = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
_PARAM_VALUE = mavlink2.MAVLINK_MSG_ID_PARAM_VALUE
_COMMAND_ACK = mavlink2.MAVLINK_MSG_ID_COMMAND_ACK
_HANDSHAKE = mavlink2.MAVLINK_MSG_ID_DATA_TRANSMISSION_HANDSHAKE
_ENCAPSULATED_DATA = mavlink2.MAVLINK_MSG_ID_ENCAPSULATED_DATA
_COLLISION = mavlink2.MAVLINK_MSG_ID_COLLISION
_STATUSTEXT = mavlink2.MAVLINK_MSG_ID_STATUSTEXT
_CAMERA_IMAGE_CAPTURED = mavlink2.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED

_TIMED = frozenset({mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT})
"""Messages stamped with the vehicle's ``time_boot_ms``: one older than the newest of its
kind (a link that reorders) is dropped, counted ``out_of_order``, so that telemetry never goes
back in time."""
REBOOT_MS = 10_000
"""A timestamp this much (ms) or more behind the newest is a vehicle that restarted, not a
reordered packet: taken, and the clock starts again from it."""
STALE_WINDOW = 64
"""Packets (mod 256) before a sim reset's ACK that are still recognised as sent before it."""

NON_VEHICLE_TYPES = frozenset(getattr(mavlink2, "MAV_TYPE_" + t) for t in (
    "GCS", "ONBOARD_CONTROLLER", "GIMBAL", "ADSB", "CAMERA", "CHARGING_STATION", "FLARM",
    "SERVO", "ODID", "BATTERY", "PARACHUTE", "LOG", "OSD", "IMU", "GPS", "WINCH",
    "ILLUMINATOR", "GRIPPER") if hasattr(mavlink2, "MAV_TYPE_" + t))
"""HEARTBEAT ``type`` values that are never an autopilot (GCS, onboard controller, gimbal,
ADS-B, camera, servo, …); with autopilot INVALID a heartbeat is never one either."""


def is_autopilot_heartbeat(m) -> bool:
    """True for a HEARTBEAT sent by a flight controller (not a GCS, camera, companion …)."""
    return m.autopilot != AutopilotType.INVALID and m.type not in NON_VEHICLE_TYPES


class Receiver:
    """The receive side of one link: the parser and everything it fills."""

    def __init__(self, cfg: LinkConfig, key: bytes | None, *,
                 heartbeat_clock: Callable[[], float] = time.monotonic) -> None:
        self._source_system = cfg.source_system_id
        self._signing = key is not None
        self.parser = PacketParser(self._on_packet, key, cfg.accept_unsigned_rx)
        self.counters = dict(decode_errors=0, stale_after_reset=0, out_of_order=0)
        self.sequence = SequenceTracker()
        self.heartbeat = HeartbeatMonitor(cfg.heartbeat_timeout_s, clock=heartbeat_clock)
        self.telemetry = TelemetryTracker(cfg.max_statustexts)
        self.frames = FrameAssembler()
        self.params = ParamTable()
        self.steps = StepLog()
        self._decoder = MessageDecoder()
        self.target_system: int | None = cfg.target_system_id or None
        self.target_component: int | None = None
        self.autopilot_type: int = AutopilotType.INVALID
        self.foreign_heartbeats = 0
        self.pending_command: int | None = None
        """The command whose COMMAND_ACK is awaited (None: none)."""
        self.ack: tuple | None = None
        """(COMMAND_ACK message, StepMark when it arrived) for ``pending_command``."""
        self.sim_ms: int | None = None
        """The vehicle's newest ``time_boot_ms`` seen."""
        self._newest_ms: dict[int, int] = {}  # msgid → newest time_boot_ms taken
        self._reset_seq: int | None = None  # sequence number of the last sim reset's ACK
        self._src_ok: int | None = None
        self._alive = False
        self._observe = self.sequence.observe  # bound once: called for every packet
        self._on_chunk = self.frames.on_chunk

    def feed(self, data: bytes, datagram: bool) -> int | None:
        """Parse and route received data (a datagram, or a byte-stream chunk). Returns the
        sysid of a valid packet from the target system (any system before one is known) in
        it, else None."""
        self._src_ok = None
        self._alive = False
        self.parser.feed(data, datagram)
        if datagram:
            self.frames.end_of_datagram()
        if self._alive:
            self.heartbeat.alive()
        return self._src_ok

    def parser_counters(self) -> dict[str, int]:
        """The parser's counters and the routing's (decode errors, stale, out of order)."""
        return {**self.parser.counters, **self.counters}

    def _on_packet(self, msgid: int, sysid: int, compid: int, seq: int, pkt, payload) -> None:
        self._observe(sysid, compid, seq)
        target = self.target_system
        if target is not None and sysid != target:
            return
        self._src_ok = sysid
        if compid == self.target_component:
            self._alive = True
            if self._reset_seq is not None and self._stale(seq):
                return
        if msgid == _ENCAPSULATED_DATA:
            if len(payload) >= 2:
                self._on_chunk(payload[0] | (payload[1] << 8), payload[2:])
            else:  # a zero-truncated MAVLink 2 payload
                self._on_chunk(payload[0] if payload else 0, b"")
        else:
            self._dispatch(msgid, pkt, sysid, compid, seq, payload)

    def _stale(self, seq: int) -> bool:
        """After a sim reset's COMMAND_ACK (sequence number ``_reset_seq``): True for a packet
        the autopilot sent *before* that ACK (up to STALE_WINDOW packets before it, mod 256),
        which a delaying or reordering link delivered late — it describes the previous
        episode (its COLLISION, its mode, its position) and is dropped, counted. The window
        closes once packets STALE_WINDOW or more after the ACK arrive (the 8-bit sequence
        would wrap)."""
        d = (seq - self._reset_seq) & 0xFF
        if d >= 256 - STALE_WINDOW:
            self.counters["stale_after_reset"] += 1
            return True
        if d >= STALE_WINDOW:
            self._reset_seq = None
        return False

    def _dispatch(self, msgid: int, pkt, sysid: int, compid: int, seq: int, payload) -> None:
        frames = self.frames
        plen = pkt[1]
        if pkt[0] == 0xFD:
            end_crc = 10 + plen
            inc, compat = pkt[2], pkt[3]
            signed = bool(inc & 1) and self._signing  # the parser checked the signature
            link_id = pkt[end_crc + 2] if signed else None
        else:
            end_crc = 6 + plen
            inc = compat = 0
            signed = False
            link_id = None
        try:
            m = self._decoder.decode(msgid, payload, seq, sysid, compid, inc, compat,
                                     pkt[end_crc] | (pkt[end_crc + 1] << 8), signed, link_id,
                                     pkt)
        except Exception:  # noqa: BLE001 - struct errors, a message id outside the dialect
            self.counters["decode_errors"] += 1
            return
        if msgid == _CAMERA_IMAGE_CAPTURED:
            frames.on_capture(m, sysid, compid)
            return
        if msgid == _HANDSHAKE:
            frames.on_handshake(m)
            return
        frames.on_other()
        if msgid == _HEARTBEAT:
            self._on_heartbeat(m, sysid, compid)
            return
        if self.target_component is not None and compid != self.target_component:
            return  # other components of the vehicle (camera …): only frames are taken
        if msgid == _COMMAND_ACK:
            self._on_ack(m, seq)
            return
        if msgid == _PARAM_VALUE:
            self.params.on_value(m, payload)
            return
        if msgid in _TIMED:
            t = m.time_boot_ms
            last = self._newest_ms.get(msgid)
            if last is not None and 0 < last - t < REBOOT_MS:
                self.counters["out_of_order"] += 1  # older than what we have: reordered
                return
            self._newest_ms[msgid] = t
            sim = self.sim_ms
            if sim is None or t > sim or sim - t >= REBOOT_MS:
                self.sim_ms = t
        tm = self.telemetry
        tm.update(m)
        if msgid == STEP_END_MSG_ID:
            self.steps.on_marker(m.time_boot_ms, frames.completed_count)
        elif msgid == _COLLISION:
            self.steps.on_event(tm.snapshot().last_collision)
        elif msgid == _STATUSTEXT:
            self.steps.on_event(tm.snapshot().statustexts[-1])

    def _on_ack(self, m, seq: int) -> None:
        if (getattr(m, "target_system", 0) not in (0, self._source_system)
                or m.command != self.pending_command):
            return
        self.ack = (m, self.steps.mark(self.frames.completed_count))
        if m.command == SIM_RESET_COMMAND and m.result == CommandResult.ACCEPTED:
            # what the autopilot sent before this ACK is the previous episode's
            self._reset_seq = seq
            if self.sim_ms is not None:
                self.frames.min_capture_ms = self.sim_ms
            self.telemetry.forget_mode()  # until the reset vehicle's first heartbeat

    def _on_heartbeat(self, m, sysid: int, compid: int) -> None:
        if not is_autopilot_heartbeat(m):
            self.foreign_heartbeats += 1
            return
        if self.target_component is None:
            if self.target_system is not None and sysid != self.target_system:
                self.foreign_heartbeats += 1
                return
            self.target_system = sysid
            self.target_component = compid
        elif (sysid, compid) != (self.target_system, self.target_component):
            self.foreign_heartbeats += 1
            return
        self.autopilot_type = m.autopilot
        self.heartbeat.beat()
        self.telemetry.update(m)
