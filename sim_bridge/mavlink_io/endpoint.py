"""UDP endpoints of the bridge.

URL forms (``--mavlink``):

- ``udpout:HOST:PORT`` — send to HOST:PORT from an ephemeral local port; the remote address
  follows whoever sent to us last (PX4's "partner" behaviour).
- ``udpin:HOST:PORT`` — bind HOST:PORT; send to whoever sent last (silent until then).

``//`` after the scheme is accepted (``udpin://0.0.0.0:14540``). A query sets per-endpoint
options: ``?max_datagram=N`` — the largest UDP datagram this endpoint sends, in bytes
(280…65,507; default :data:`DEFAULT_MAX_DATAGRAM`, ``kestrel bridge --max-datagram``).

Outgoing bytes are always whole MAVLink packets back to back. :meth:`UdpEndpoint.send` packs
them, in order, into datagrams of at most ``max_datagram_bytes`` as PX4 does (a packet never
spans datagrams; a camera frame may); :meth:`UdpEndpoint.send_whole` sends one datagram as
it is (the lockstep step reply, docs/mavlink.md).
"""

from __future__ import annotations

import enum
import errno
import socket
from dataclasses import dataclass


MAX_UDP_DATAGRAM = 65507
"""The largest UDP payload over IPv4."""
DEFAULT_MAX_DATAGRAM = 1472
"""Default largest datagram: a 1,500-byte Ethernet MTU less the IPv4 and UDP headers (what
PX4 stays within; MAVSDK reads 2,048 bytes of a datagram and loses the rest)."""
MIN_MAX_DATAGRAM = 280
"""The smallest allowed limit: the longest MAVLink 2 packet (10 header + 255 payload +
2 CRC + 13 signature bytes), so that every packet fits a datagram."""


def check_max_datagram(value: int, what: str = "max_datagram") -> int:
    """``value`` if it is an allowed datagram limit, else ValueError saying why (TypeError
    for a non-integer)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{what} {value!r}: expected an integer number of bytes")
    if not MIN_MAX_DATAGRAM <= value <= MAX_UDP_DATAGRAM:
        raise ValueError(f"{what} {value}: must be {MIN_MAX_DATAGRAM}..{MAX_UDP_DATAGRAM} bytes "
                         f"(a MAVLink packet is up to {MIN_MAX_DATAGRAM} bytes; UDP carries at "
                         f"most {MAX_UDP_DATAGRAM})")
    return value


def packet_datagrams(data: bytes, max_bytes: int) -> list[bytes]:
    """Split ``data`` — whole MAVLink 1/2 packets back to back — into datagrams of at most
    ``max_bytes``, greedily and in order, never inside a packet. ValueError when ``data`` is not
    whole packets (a bug in the caller: the bridge only sends what it packed)."""
    n = len(data)
    if n <= max_bytes:
        return [data] if n else []
    out = []
    start = i = 0
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 3 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        elif magic == 0xFE and i + 2 <= n:
            size = 8 + data[i + 1]
        else:
            raise ValueError(f"not a MAVLink packet at byte {i} of {n}")
        end = i + size
        if end > n:
            raise ValueError(f"MAVLink packet at byte {i} ends past the data ({end} > {n})")
        if end - start > max_bytes and i > start:
            out.append(data[start:i])
            start = i
        i = end
    out.append(data[start:])
    return out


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
    max_datagram_bytes: int | None = None
    """``?max_datagram=N``: this endpoint's datagram limit; None: the bridge's default."""

    @classmethod
    def parse(cls, url: str) -> "EndpointUrl":
        url, qsep, query = url.partition("?")
        max_datagram = None
        if qsep:
            for item in query.split("&"):
                name, eq, value = item.partition("=")
                if name != "max_datagram" or not eq:
                    raise EndpointUrlError(
                        f"{url}?{query}: unknown option {item!r} (known: max_datagram=N)")
                if not value.isdigit():
                    raise EndpointUrlError(
                        f"{url}?{query}: max_datagram {value!r}: expected a whole number of bytes")
                try:
                    max_datagram = check_max_datagram(int(value))
                except ValueError as exc:
                    raise EndpointUrlError(f"{url}?{query}: {exc}") from None
        base = cls._parse_base(url)
        if max_datagram is None:
            return base
        return cls(base.kind, base.host, base.port, max_datagram)

    @classmethod
    def _parse_base(cls, url: str) -> "EndpointUrl":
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
        opt = "" if self.max_datagram_bytes is None else f"?max_datagram={self.max_datagram_bytes}"
        return f"{self.kind.value}:{self.host}:{self.port}{opt}"


class UdpEndpoint:
    """One non-blocking UDP socket with a (learned) peer address.

    ``max_datagram_bytes``: the limit :meth:`send` packs to, unless the URL sets its own."""

    MAX_DATAGRAM = MAX_UDP_DATAGRAM

    def __init__(self, url: EndpointUrl, max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM) -> None:
        self.url = url
        self.max_datagram_bytes = check_max_datagram(
            url.max_datagram_bytes if url.max_datagram_bytes is not None else max_datagram_bytes)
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
        self.datagrams_sent = 0
        self.bytes_received = 0
        self.send_errors = 0

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        """Send ``data`` (whole MAVLink packets) to the peer in datagrams of at most
        ``max_datagram_bytes``, packets in order and never split (PX4's packing)."""
        if self.peer is None or not data:
            return
        if len(data) <= self.max_datagram_bytes:
            self.send_whole(data)
            return
        for datagram in packet_datagrams(data, self.max_datagram_bytes):
            self.send_whole(datagram)

    def send_whole(self, data: bytes) -> None:
        """Send ``data`` as one datagram to the peer, whatever ``max_datagram_bytes`` (dropped
        silently, and counted, if there is none or the peer's port is closed)."""
        if self.peer is None or not data:
            return
        try:
            self.sock.sendto(data, self.peer)
            self.bytes_sent += len(data)
            self.datagrams_sent += 1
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
