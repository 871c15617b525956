"""Where the link's bytes go: a raw UDP socket, or a pymavlink connection for anything else.

A transport sends whole packets and receives either datagrams (UDP: each is parsed on its
own, whole packets only) or chunks of a byte stream (tcp, serial: a packet may span chunks).
"""
from __future__ import annotations

import select
import socket
import time

from mavlink_contract.urls import LinkUrl, Scheme, parse_link_url

__all__ = ["PacketWriter", "StreamTransport", "UdpTransport", "open_transport"]

MAX_DATAGRAM_BYTES = 65535
"""Receive buffer per datagram: a lockstep step reply is one datagram of up to 64 KiB."""


class UdpTransport:
    """Raw UDP socket. ``udpin``: bind (an empty host: all interfaces) and reply to the last
    sender; ``udpout``: send to a fixed address from an ephemeral port."""

    datagram = True

    def __init__(self, url: LinkUrl, rcvbuf: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass
        self.follow_sender = url.scheme is Scheme.UDPIN
        if self.follow_sender:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((url.host or "0.0.0.0", url.port))
            self.remote = None
        else:
            self.sock.bind(("0.0.0.0", 0))
            self.remote = (socket.gethostbyname(url.host or "127.0.0.1"), url.port)
        self.sock.settimeout(0.1)

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def recv(self, timeout_s: float | None = None):
        """One datagram as (data, addr), or None after ``timeout_s`` (default: the socket's
        0.1 s)."""
        try:
            self.sock.settimeout(0.1 if timeout_s is None else max(timeout_s, 1e-4))
            return self.sock.recvfrom(MAX_DATAGRAM_BYTES)
        except (socket.timeout, BlockingIOError, InterruptedError):
            return None
        except OSError:
            return None

    def recv_nowait(self):
        """A datagram already waiting, or None (a timeout of 0: Python polls for the
        socket's timeout before every receive, whatever the flags)."""
        try:
            self.sock.settimeout(0.0)
            return self.sock.recvfrom(MAX_DATAGRAM_BYTES)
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


class StreamTransport:
    """A pymavlink URL of a byte stream (tcp, tcpin, serial)."""

    datagram = False
    follow_sender = False

    def __init__(self, url: str) -> None:
        from pymavlink import mavutil
        self.conn = mavutil.mavlink_connection(url, autoreconnect=True)
        self.remote = None

    def recv(self, timeout_s: float | None = None):
        """Bytes that arrived as (data, None), or None after ``timeout_s`` (default 0.1 s)."""
        fd = getattr(self.conn, "fd", None)
        if fd is not None:
            r, _, _ = select.select([fd], [], [], 0.1 if timeout_s is None else timeout_s)
            if not r:
                return None
        else:
            time.sleep(0.001)
        try:
            data = self.conn.recv(MAX_DATAGRAM_BYTES)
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


def open_transport(url: str, udp_recv_buffer_bytes: int):
    """A transport for a link URL (see ``LinkConfig.url``; ValueError for one that cannot be
    read): ``udpin:``/``udp:`` bind, ``udpout:`` send to; tcp and serial go through
    ``mavutil.mavlink_connection``."""
    link = parse_link_url(url)
    if link.scheme.is_udp:
        return UdpTransport(link, udp_recv_buffer_bytes)
    return StreamTransport(link.pymavlink())


class PacketWriter:
    """File-like object pymavlink's encoder writes packed packets into."""

    def __init__(self, transport) -> None:
        self.transport = transport

    def write(self, data) -> None:
        self.transport.send(bytes(data))
