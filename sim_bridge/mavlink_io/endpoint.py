"""UDP endpoints of the bridge.

URL forms (``--mavlink``):

- ``udpout:HOST:PORT`` — send to HOST:PORT from an ephemeral local port; the remote address
  follows whoever sent to us last (PX4's "partner" behaviour).
- ``udpin:HOST:PORT`` — bind HOST:PORT; send to whoever sent last (silent until then).

``//`` after the scheme is accepted (``udpin://0.0.0.0:14540``).
"""

from __future__ import annotations

import enum
import errno
import socket
from dataclasses import dataclass


class EndpointKind(enum.Enum):
    """How an endpoint finds its peer."""

    UDP_OUT = "udpout"
    UDP_IN = "udpin"


class EndpointUrlError(ValueError):
    """A malformed ``--mavlink`` URL; the message says what is wrong."""


@dataclass(frozen=True)
class EndpointUrl:
    """A parsed endpoint URL."""

    kind: EndpointKind
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> "EndpointUrl":
        scheme, sep, rest = url.partition(":")
        if not sep:
            raise EndpointUrlError(f"{url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
        try:
            kind = EndpointKind(scheme.lower())
        except ValueError:
            raise EndpointUrlError(
                f"{url!r}: unknown scheme {scheme!r} (use udpin or udpout)"
            ) from None
        rest = rest[2:] if rest.startswith("//") else rest
        host, sep, port_s = rest.rpartition(":")
        if not sep or not port_s.isdigit():
            raise EndpointUrlError(f"{url!r}: expected a port number after HOST:")
        port = int(port_s)
        if port == 0 and kind is EndpointKind.UDP_IN:
            return cls(kind, host or "127.0.0.1", 0)  # udpin on an ephemeral port
        if not 0 < port < 65536:
            raise EndpointUrlError(f"{url!r}: port {port} out of range 1-65535")
        return cls(kind, host or "127.0.0.1", port)

    def __str__(self) -> str:
        return f"{self.kind.value}:{self.host}:{self.port}"


class UdpEndpoint:
    """One non-blocking UDP socket with a (learned) peer address."""

    MAX_DATAGRAM = 65507

    def __init__(self, url: EndpointUrl) -> None:
        self.url = url
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        if url.kind is EndpointKind.UDP_IN:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((url.host, url.port))
            self.peer: tuple[str, int] | None = None
        else:
            self.sock.bind(("0.0.0.0" if url.host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
            self.peer = (url.host, url.port)
        self.sock.setblocking(False)
        self.bytes_sent = 0
        self.bytes_received = 0
        self.send_errors = 0

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        """Send one datagram to the peer (dropped silently, and counted, if there is none or the
        peer's port is closed)."""
        if self.peer is None or not data:
            return
        try:
            self.sock.sendto(data, self.peer)
            self.bytes_sent += len(data)
        except OSError as exc:  # ECONNREFUSED from a closed peer port, ENOBUFS, ...
            self.send_errors += 1
            if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN, errno.EMSGSIZE,
                                 errno.EHOSTUNREACH, errno.ENETUNREACH):
                raise

    def receive(self) -> list[tuple[bytes, tuple[str, int]]]:
        """All datagrams waiting now (non-blocking), with their senders. The caller decides
        whether a sender becomes the peer (:meth:`learn_peer`), so that garbage cannot take the
        link over."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(self.MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue
            self.bytes_received += len(data)
            out.append((data, addr))
        return out

    def learn_peer(self, addr: tuple[str, int]) -> None:
        """Send to ``addr`` from now on (it sent us valid MAVLink)."""
        self.peer = addr

    def close(self) -> None:
        self.sock.close()
