"""Which clock a running vehicle keeps, seen from outside: does its time advance on its own?

A vehicle in real time (``kestrel bridge`` by default, PX4 or ArduPilot SITL, a real one)
streams telemetry stamped with its boot time, which advances with the wall clock. A lockstep
bridge advances only when a setpoint steps it: idle, its clock stands still (it sends
heartbeats, no time stamps that move). ``kestrel fly --connect`` uses this to fly the vehicle
in its own mode, or to say which flag is missing when ``--clock`` disagrees.

The probe uses its own throwaway UDP socket, as :func:`mission.launch.wait_for_heartbeat`
does: it sends GCS heartbeats (a ``udpin`` vehicle latches it as its partner) and closing
it hands the vehicle's partner slot to the next client at once on this host (the kernel's
port-unreachable; docs/mavlink.md, "Endpoints and ports"). tcp and serial links are not
probed.
"""
from __future__ import annotations

import socket
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import all as mavlink

from mavlink_contract.clock import ClockMode
from mavlink_contract.urls import LinkUrl, LinkUrlError, parse_link_url

__all__ = ["ClockProbe", "probe_vehicle_clock"]

_TIMED = ("SYSTEM_TIME", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
          "GLOBAL_POSITION_INT", "HIGHRES_IMU")
"""Messages stamped with ``time_boot_ms`` (or its µs twin) a vehicle streams on its own."""


@dataclass(frozen=True)
class ClockProbe:
    """What a probe saw."""

    clock: ClockMode | None
    """REALTIME: the vehicle's time advanced on its own; LOCKSTEP: it answered heartbeats but
    its time stood still; None: nothing conclusive (no autopilot heard, or not a UDP URL)."""
    advanced_s: float
    """How far the vehicle's clock moved during the probe (vehicle s; 0 without stamps)."""
    listened_s: float
    """How long the probe listened after the first autopilot HEARTBEAT (wall s)."""


def _udp(url: str) -> LinkUrl | None:
    """``url`` parsed, if it is a UDP link; None otherwise (tcp, serial, unreadable)."""
    try:
        link = parse_link_url(url)
    except LinkUrlError:  # nothing to probe; the link itself will say what is wrong
        return None
    return link if link.scheme.is_udp else None


def probe_vehicle_clock(url: str, listen_s: float = 1.2, timeout_s: float = 10.0) -> ClockProbe:
    """Listen to the vehicle at the agent-side link ``url`` (``udpout:HOST:PORT``: send to
    it; ``udpin:HOST:PORT``: bind and wait for it) for ``listen_s`` wall seconds after its
    first HEARTBEAT (given up after ``timeout_s``), and tell its clock from the stamps."""
    link = _udp(url)
    if link is None:
        return ClockProbe(None, 0.0, 0.0)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    hb_bytes = bytes(hb.pack(mav))
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    stamps_ms: list[float] = []
    heard_at = None
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        if link.scheme.binds:  # as the agent's link binds it (agent.link.transport)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((link.host or "0.0.0.0", link.port))
            peer = None
        else:
            peer = (link.host or "127.0.0.1", link.port)
        s.settimeout(0.1)
        next_hb = 0.0
        while True:
            now = time.monotonic()
            if heard_at is not None and now - heard_at >= listen_s:
                break
            if heard_at is None and now > deadline:
                return ClockProbe(None, 0.0, 0.0)
            if peer is not None and now >= next_hb:
                try:
                    s.sendto(hb_bytes, peer)
                except OSError:
                    pass
                next_hb = now + 0.25
            try:
                data, addr = s.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            if peer is None:
                peer = addr  # a udpin vehicle-side partner: answer it with our heartbeats
            for m in parser.parse_buffer(data) or ():
                kind = m.get_type()
                if kind == "HEARTBEAT" and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                    if heard_at is None:
                        heard_at = time.monotonic()
                elif kind in _TIMED and heard_at is not None:
                    t = getattr(m, "time_boot_ms", None)
                    if t is None:
                        t = getattr(m, "time_usec", 0) / 1000.0
                    stamps_ms.append(float(t))
    listened = time.monotonic() - heard_at
    advanced = (max(stamps_ms) - min(stamps_ms)) / 1000.0 if stamps_ms else 0.0
    if advanced >= 0.25 * listened:
        return ClockProbe(ClockMode.REALTIME, advanced, listened)
    return ClockProbe(ClockMode.LOCKSTEP, advanced, listened)
