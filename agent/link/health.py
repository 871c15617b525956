"""Link health: MAVLink sequence-loss accounting, heartbeat age, frame drops, setpoint jitter.

Sequence accounting (per (sysid, compid) stream) keeps the set of sequence numbers that were
skipped within the last ``REORDER_WINDOW`` packets, so a late packet fills its hole instead of
looking like a 255-packet jump, and a repeated packet is a duplicate, not a loss.
"""
from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .base import FrameDropReason

REORDER_WINDOW = 64
"""How far back (packets) a late packet may arrive and still be recognised as reordered."""


@dataclass(frozen=True)
class SequenceStats:
    """Counts for one (sysid, compid) stream. ``lost`` excludes holes later filled."""

    received: int = 0
    lost: int = 0
    duplicates: int = 0
    reordered: int = 0

    @property
    def loss_fraction(self) -> float:
        """lost / (received + lost); 0 when nothing was expected."""
        n = self.received + self.lost
        return self.lost / n if n else 0.0


class _Stream:
    __slots__ = ("last", "received", "lost", "dup", "reord", "holes")

    def __init__(self, seq: int) -> None:
        self.last = seq
        self.received = 1
        self.lost = 0
        self.dup = 0
        self.reord = 0
        self.holes: set[int] = set()


class SequenceTracker:
    """Loss accounting from MAVLink 8-bit sequence numbers, done right.

    For each new packet, ``d = (seq - last) mod 256``:
    d == 0 → duplicate of the newest; 1 ≤ d < 256 - REORDER_WINDOW → forward jump, d - 1 holes
    recorded as lost; otherwise the packet is behind the newest: if it fills a hole it is a
    reordered packet (loss taken back), else a duplicate.
    """

    def __init__(self) -> None:
        self._streams: dict[int, _Stream] = {}

    def observe(self, sysid: int, compid: int, seq: int) -> None:
        """Account one packet with sequence number ``seq`` from (sysid, compid)."""
        key = (sysid << 8) | compid
        s = self._streams.get(key)
        if s is None:
            self._streams[key] = _Stream(seq)
            return
        d = (seq - s.last) & 0xFF
        if d == 1:
            s.last = seq
            s.received += 1
            if s.holes:
                s.holes.discard((seq - REORDER_WINDOW) & 0xFF)
            return
        if d == 0:
            s.dup += 1
            return
        if d < 256 - REORDER_WINDOW:
            holes = s.holes
            for k in range(1, d):
                holes.add((s.last + k) & 0xFF)
            s.lost += d - 1
            s.last = seq
            s.received += 1
            # forget holes that fell out of the window
            if holes:
                for h in list(holes):
                    if ((seq - h) & 0xFF) >= REORDER_WINDOW:
                        holes.discard(h)
            return
        # behind the newest by 256 - d packets
        if seq in s.holes:
            s.holes.discard(seq)
            s.lost -= 1
            s.reord += 1
            s.received += 1
        else:
            s.dup += 1

    def stats(self) -> dict[tuple[int, int], SequenceStats]:
        """Per-(sysid, compid) statistics."""
        return {(k >> 8, k & 0xFF): SequenceStats(s.received, s.lost, s.dup, s.reord)
                for k, s in self._streams.items()}

    def totals(self) -> SequenceStats:
        """Statistics summed over all streams."""
        r = lo = du = re = 0
        for s in self._streams.values():
            r += s.received
            lo += s.lost
            du += s.dup
            re += s.reord
        return SequenceStats(r, lo, du, re)


@dataclass(frozen=True)
class JitterStats:
    """Inter-send intervals of setpoints (seconds) over the recent window."""

    count: int = 0  #: setpoints sent in the window
    median_interval_s: float = float("nan")
    p95_interval_s: float = float("nan")
    max_interval_s: float = float("nan")
    mean_rate_hz: float = float("nan")


class SendJitter:
    """Records send times (time.monotonic seconds) and summarises their spacing."""

    def __init__(self, window: int = 2000) -> None:
        self._t: deque[float] = deque(maxlen=window)

    def record(self, t_s: float | None = None) -> None:
        """Note one send at ``t_s`` (default now)."""
        self._t.append(time.monotonic() if t_s is None else t_s)

    def reset(self) -> None:
        """Forget the window (e.g. when a new stream starts)."""
        self._t.clear()

    def stats(self) -> JitterStats:
        """The window's summary (numpy: 0.27 against 1.14 ms in Python for a full window of
        2,000 — the env reads the link's health every step; the same float64 values)."""
        t = np.fromiter(self._t, dtype=np.float64, count=len(self._t))
        if len(t) < 2:
            return JitterStats(count=len(t))
        iv = np.sort(np.diff(t))
        n = len(iv)
        med = iv[n // 2] if n % 2 else 0.5 * (iv[n // 2 - 1] + iv[n // 2])
        p95 = iv[min(n - 1, int(round(0.95 * (n - 1))))]
        span = t[-1] - t[0]
        return JitterStats(len(t), float(med), float(p95), float(iv[-1]),
                           float(n / span) if span > 0 else float("inf"))


@dataclass(frozen=True)
class ParserStats:
    """Counts of the wire parser: what did not become a message."""

    packets_ok: int = 0
    bad_crc: int = 0
    unparsed_bytes: int = 0  #: garbage, truncated packets, unknown message ids (bytes)
    bad_signature: int = 0
    unsigned_rejected: int = 0
    replayed: int = 0  #: signed packets whose timestamp did not increase
    decode_errors: int = 0
    #: packets the autopilot sent before a sim reset's ACK that arrived after it (late, over a
    #: reordering link): the previous episode's, dropped
    stale_after_reset: int = 0
    #: timestamped telemetry older than the newest of its kind (reordered), dropped
    out_of_order: int = 0


LINK_COUNTERS: dict[str, str] = {
    "heartbeats_received": "autopilot HEARTBEATs received",
    "heartbeat_losses": "times the link was declared lost (no autopilot packet for "
                        "heartbeat_timeout_s)",
    "packets_received": "MAVLink packets received, all (sysid, compid) streams",
    "packets_lost": "sequence numbers skipped and not filled later",
    "packets_duplicated": "packets whose sequence number was already received",
    "packets_reordered": "late packets that filled a hole (not lost)",
    "packets_parsed": "packets the wire parser accepted (CRC and, when signing, signature good)",
    "packets_bad_crc": "packets refused for a bad CRC",
    "packets_bad_signature": "signed packets refused for a bad signature",
    "packets_unsigned_rejected": "unsigned packets refused by a signing link",
    "packets_replayed": "signed packets whose timestamp did not increase, refused",
    "packets_stale_after_reset": "packets sent before a sim reset's ACK that arrived after it, "
                                 "dropped",
    "telemetry_out_of_order": "timestamped telemetry older than the newest of its kind, dropped",
    "decode_errors": "packets that parsed but did not decode into a message",
    "unparsed_bytes": "bytes that did not become a packet (garbage, truncated packets, unknown "
                      "message ids)",
    "frames_ok": "camera frames handed out whole, all streams",
    "frame_drops": "camera frames dropped, all reasons (frame_drops_<reason> each)",
    **{f"frame_drops_{r.value}": f"camera frames dropped: {r.value.replace('_', ' ')}"
       for r in FrameDropReason},
    "setpoints_sent": "setpoints sent to the autopilot",
    "commands_sent": "COMMAND_LONGs sent",
    "command_timeouts": "commands that got no COMMAND_ACK in time",
}
"""The names of :meth:`LinkHealth.counters` (in its order), each with what it counts. Every
report of link health uses these names and no others: the env's ``info["link"]`` (plus the
gauges ``link_lost`` and ``heartbeat_age_s``), ``kestrel fly``'s ``summary.json``,
``kestrel endurance``'s ``endurance.csv`` columns and ``summary.json``, the trainer's
``link/*`` TensorBoard tags. All are counts (packets, frames, messages; ``unparsed_bytes``:
bytes), cumulative since the link opened, so the counters of several links add up."""


@dataclass(frozen=True)
class LinkHealth:
    """A snapshot of the link's health."""

    connected: bool = False  #: an autopilot heartbeat was seen
    link_lost: bool = False  #: nothing from the autopilot for ``heartbeat_timeout_s``
    heartbeat_age_s: float = float("inf")  #: since the last autopilot packet (heartbeat or other)
    heartbeat_losses: int = 0  #: how many times the link was declared lost
    heartbeats_received: int = 0  #: autopilot heartbeats
    sequence: dict[tuple[int, int], SequenceStats] = field(default_factory=dict)
    sequence_total: SequenceStats = field(default_factory=SequenceStats)
    parser: ParserStats = field(default_factory=ParserStats)
    frames_ok: dict = field(default_factory=dict)  #: Stream → count of frames handed out
    frame_drops: dict = field(default_factory=dict)  #: FrameDropReason → count
    setpoint_jitter: JitterStats = field(default_factory=JitterStats)
    setpoints_sent: int = 0
    commands_sent: int = 0
    command_timeouts: int = 0

    @property
    def loss_fraction(self) -> float:
        return self.sequence_total.loss_fraction

    def counters(self) -> dict[str, int]:
        """The link's counters as one flat dict of ints, every name of :data:`LINK_COUNTERS`
        in its order (a reason that never dropped a frame reads 0)."""
        seq, p = self.sequence_total, self.parser
        drops = {getattr(r, "value", r): int(n) for r, n in self.frame_drops.items()}
        out = {"heartbeats_received": self.heartbeats_received,
               "heartbeat_losses": self.heartbeat_losses,
               "packets_received": seq.received, "packets_lost": seq.lost,
               "packets_duplicated": seq.duplicates, "packets_reordered": seq.reordered,
               "packets_parsed": p.packets_ok, "packets_bad_crc": p.bad_crc,
               "packets_bad_signature": p.bad_signature,
               "packets_unsigned_rejected": p.unsigned_rejected,
               "packets_replayed": p.replayed,
               "packets_stale_after_reset": p.stale_after_reset,
               "telemetry_out_of_order": p.out_of_order, "decode_errors": p.decode_errors,
               "unparsed_bytes": p.unparsed_bytes,
               "frames_ok": sum(self.frames_ok.values()),
               "frame_drops": sum(drops.values())}
        out.update({f"frame_drops_{r.value}": drops.get(r.value, 0) for r in FrameDropReason})
        out.update(setpoints_sent=self.setpoints_sent, commands_sent=self.commands_sent,
                   command_timeouts=self.command_timeouts)
        return {k: int(v) for k, v in out.items()}


class HeartbeatMonitor:
    """Liveness of the autopilot (seconds of ``clock``, time.monotonic by default): refreshed
    by its heartbeats (:meth:`beat`, counted) and by any other packet of it (:meth:`alive`);
    lost after more than ``timeout_s`` of silence. A test passes a clock it advances itself."""

    def __init__(self, timeout_s: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self.timeout_s = timeout_s
        self.last_s: float | None = None
        self.received = 0
        self.losses = 0
        self.lost = False

    def beat(self, t_s: float | None = None) -> None:
        self.last_s = self._clock() if t_s is None else t_s
        self.received += 1
        self.lost = False

    def alive(self, t_s: float | None = None) -> None:
        """A packet other than a heartbeat came from the autopilot: it is alive (a link that
        loses datagrams loses heartbeats too; telemetry at 20 Hz says more)."""
        if self.last_s is None:
            return  # connected only by a heartbeat
        self.last_s = self._clock() if t_s is None else t_s
        self.lost = False

    def age_s(self, now_s: float | None = None) -> float:
        if self.last_s is None:
            return float("inf")
        return (self._clock() if now_s is None else now_s) - self.last_s

    def check(self, now_s: float | None = None) -> bool:
        """Update and return ``lost`` (only after a first heartbeat was seen)."""
        if self.last_s is not None and not self.lost and self.age_s(now_s) > self.timeout_s:
            self.lost = True
            self.losses += 1
        return self.lost
