"""UDP endpoints of the bridge.

URL forms (``--mavlink``):

- ``udpout:HOST:PORT`` — send to HOST:PORT from an ephemeral local port. The partner is
  fixed by the URL: only what comes from HOST:PORT is heard; anyone else is a stranger.
- ``udpin:HOST:PORT`` — bind HOST:PORT; silent until a client speaks. The first sender of
  valid MAVLink becomes the *partner* (PX4's mavlink receiver latches its partner the same
  way, ``_src_addr_initialized``): everything is sent to it, and only its datagrams are
  handled; anyone else is a stranger. The partner is given up only when it has been silent
  for ``partner_timeout_s`` (wall time: this is transport, not simulation) or when its port
  is found closed (a partner on the loopback interface: the kernel's ICMP "port unreachable",
  which nobody off the host can forge), so that a restarted client can come back.

Who may speak is :meth:`UdpEndpoint.sender_role`'s answer: a stranger's datagrams are dropped
unread (a flood costs a ``recvfrom`` per datagram, no parsing); a candidate's are parsed and
only valid MAVLink makes it the partner (:meth:`UdpEndpoint.latch`) — not garbage, not unknown
message ids (whose CRC cannot be checked), and with signing on nothing not correctly signed.

The URL itself is read by :func:`mavlink_contract.urls.parse_link_url` (``//`` after the
scheme is accepted, ``udpin://0.0.0.0:14540``; ``udp:`` is udpin; an empty host is
127.0.0.1). A query sets per-endpoint
options, ``&``-separated: ``?max_datagram=N`` — the largest UDP datagram this endpoint sends,
in bytes (280…65,507; default :data:`DEFAULT_MAX_DATAGRAM`, ``kestrel bridge
--max-datagram``); ``?partner_timeout_s=X`` — how long a ``udpin`` partner must be silent
before another sender may take its place (seconds ≥ 0; default
:data:`DEFAULT_PARTNER_TIMEOUT_S`).

Outgoing bytes are always whole MAVLink packets back to back. :meth:`UdpEndpoint.send` packs
them, in order, into datagrams of at most ``max_datagram_bytes`` as PX4 does (a packet never
spans datagrams; a camera frame may); :meth:`UdpEndpoint.send_whole` sends one datagram as
it is (the lockstep step reply, docs/mavlink.md).
"""

from __future__ import annotations

import enum
import errno
import math
import socket
import struct
import sys
from dataclasses import dataclass

from mavlink_contract.urls import LinkUrlError, Scheme, parse_link_url


MAX_UDP_DATAGRAM = 65507
"""The largest UDP payload over IPv4."""
DEFAULT_MAX_DATAGRAM = 1472
"""Default largest datagram: a 1,500-byte Ethernet MTU less the IPv4 and UDP headers (what
PX4 stays within; MAVSDK reads 2,048 bytes of a datagram and loses the rest)."""
MIN_MAX_DATAGRAM = 280
"""The smallest allowed limit: the longest MAVLink 2 packet (10 header + 255 payload +
2 CRC + 13 signature bytes), so that every packet fits a datagram."""


RECEIVE_BATCH_BYTES = 64 << 10
""":meth:`UdpEndpoint.receive` hands out at most this many bytes per call (and at least one
datagram). Parsing costs about 2 µs per byte of garbage (pymavlink's parser, byte by byte):
a batch of 1,024 datagrams of 64 KiB would hold the loop, heartbeats included, for minutes;
a batch of 64 KiB holds it for about 0.1 s (fuzz: bench/fuzz.py)."""

DEFAULT_PARTNER_TIMEOUT_S = 10.0
"""How long (wall seconds) a ``udpin`` partner must be silent before another sender of valid
MAVLink may become the partner."""
PARTNER_PROBE_INTERVAL_S = 0.1
"""A stranger speaking to an endpoint whose partner is on the loopback interface makes the
endpoint look (at most this often) whether the partner's port is still open: an empty
datagram to it, answered by the kernel with "port unreachable" when it was closed."""

# Linux: ICMP errors of an unconnected UDP socket are reported only with IP_RECVERR (then
# queued with the destination they concern); Python 3.11 does not name the option.
_IP_RECVERR = getattr(socket, "IP_RECVERR", 11 if sys.platform.startswith("linux") else None)
_EE_ERRNO = struct.Struct("=I")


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


class EndpointUrlError(ValueError):
    """A malformed ``--mavlink`` URL; the message says what is wrong."""


class EndpointBindError(OSError):
    """A ``udpin`` endpoint could not bind its address: the port is in use (another bridge,
    PX4 SITL, a ground station on that port), the host is not an address of this machine, or
    the port is privileged. The message names the URL, the host and the port."""

    def __init__(self, url: "EndpointUrl", exc: OSError) -> None:
        if exc.errno == errno.EADDRINUSE:
            why = (f"UDP port {url.port} on {url.host} is already in use (another kestrel "
                   f"bridge, PX4 SITL or a ground station holds it); stop it or choose "
                   f"another port")
        elif exc.errno == errno.EADDRNOTAVAIL:
            why = f"{url.host} is not an address of this machine (port {url.port})"
        elif exc.errno == errno.EACCES:
            why = f"no permission to bind port {url.port} on {url.host}"
        else:
            why = f"cannot bind port {url.port} on {url.host}: {exc.strerror or exc}"
        super().__init__(exc.errno, f"--mavlink {url}: {why}")
        self.url = url

    def __str__(self) -> str:  # the message alone, not "[Errno 98] ..."
        return self.strerror


@dataclass(frozen=True)
class EndpointUrl:
    """A parsed endpoint URL."""

    kind: Scheme
    """UDPIN or UDPOUT."""
    host: str
    port: int
    max_datagram_bytes: int | None = None
    """``?max_datagram=N``: this endpoint's datagram limit; None: the bridge's default."""
    partner_timeout_s: float | None = None
    """``?partner_timeout_s=X``: silence (wall s) after which a ``udpin`` partner may be
    replaced; None: the bridge's default (:data:`DEFAULT_PARTNER_TIMEOUT_S`)."""

    @classmethod
    def parse(cls, url: str) -> "EndpointUrl":
        url, qsep, query = url.partition("?")
        max_datagram = None
        partner_timeout = None
        if qsep:
            for item in query.split("&"):
                name, eq, value = item.partition("=")
                if name == "max_datagram" and eq:
                    if not value.isdigit():
                        raise EndpointUrlError(f"{url}?{query}: max_datagram {value!r}: "
                                               f"expected a whole number of bytes")
                    try:
                        max_datagram = check_max_datagram(int(value))
                    except ValueError as exc:
                        raise EndpointUrlError(f"{url}?{query}: {exc}") from None
                elif name == "partner_timeout_s" and eq:
                    try:
                        partner_timeout = float(value)
                    except ValueError:
                        partner_timeout = math.nan
                    if not (math.isfinite(partner_timeout) and partner_timeout >= 0):
                        raise EndpointUrlError(f"{url}?{query}: partner_timeout_s {value!r}: "
                                               f"expected seconds >= 0")
                else:
                    raise EndpointUrlError(f"{url}?{query}: unknown option {item!r} (known: "
                                           f"max_datagram=N, partner_timeout_s=X)")
        base = cls._parse_base(url)
        if max_datagram is None and partner_timeout is None:
            return base
        return cls(base.kind, base.host, base.port, max_datagram, partner_timeout)

    @classmethod
    def _parse_base(cls, url: str) -> "EndpointUrl":
        try:
            link = parse_link_url(url, schemes=(Scheme.UDPIN, Scheme.UDPOUT))
        except LinkUrlError as exc:
            raise EndpointUrlError(str(exc)) from None
        return cls(link.scheme, link.host or "127.0.0.1", link.port)

    def __str__(self) -> str:
        opts = []
        if self.max_datagram_bytes is not None:
            opts.append(f"max_datagram={self.max_datagram_bytes}")
        if self.partner_timeout_s is not None:
            opts.append(f"partner_timeout_s={self.partner_timeout_s:g}")
        opt = "?" + "&".join(opts) if opts else ""
        return f"{self.kind.value}:{self.host}:{self.port}{opt}"


class Admission(enum.Enum):
    """Who a datagram's sender is to an endpoint (:meth:`UdpEndpoint.sender_role`)."""

    PARTNER = "partner"
    """The partner: parse and handle its datagrams."""
    CANDIDATE = "candidate"
    """May become the partner: parse its datagram; valid MAVLink makes it the partner."""
    STRANGER = "stranger"
    """Not the partner: its datagrams are dropped unread and counted."""


class UdpEndpoint:
    """One non-blocking UDP socket and its partner: the one client it talks to.

    ``max_datagram_bytes``: the limit :meth:`send` packs to, unless the URL sets its own;
    ``partner_timeout_s``: the silence after which a ``udpin`` partner may be replaced, unless
    the URL sets its own."""

    MAX_DATAGRAM = MAX_UDP_DATAGRAM

    def __init__(self, url: EndpointUrl, max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM,
                 partner_timeout_s: float = DEFAULT_PARTNER_TIMEOUT_S) -> None:
        self.url = url
        self.max_datagram_bytes = check_max_datagram(
            url.max_datagram_bytes if url.max_datagram_bytes is not None else max_datagram_bytes)
        self.partner_timeout_s = float(
            url.partner_timeout_s if url.partner_timeout_s is not None else partner_timeout_s)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        self._recverr = False
        if url.kind is Scheme.UDPIN:
            # No SO_REUSEADDR: with it a second bridge (or any program) binding the same port
            # starts without complaint and the kernel hands it the traffic. UDP has no
            # TIME_WAIT, so a bridge restarted on its port needs no reuse either.
            try:
                self.sock.bind((url.host, url.port))
            except OSError as exc:
                self.sock.close()
                raise EndpointBindError(url, exc) from None
            self.peer: tuple[str, int] | None = None
            """Where datagrams go: the partner (udpin), the URL's address (udpout)."""
            self.partner: tuple[str, int] | None = None
            """Whose datagrams are handled: the latched client (udpin), the URL's (udpout)."""
            if _IP_RECVERR is not None:
                try:  # to learn that a loopback partner's port was closed
                    self.sock.setsockopt(socket.IPPROTO_IP, _IP_RECVERR, 1)
                    self._recverr = True
                except OSError:
                    pass
        else:
            self.sock.bind(("0.0.0.0" if url.host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
            self.peer = (url.host, url.port)
            self.partner = (_resolve(url.host), url.port)
        self.sock.setblocking(False)
        self._heard_s = -math.inf  # time.monotonic() of the partner's last valid datagram
        self._probed_s = -math.inf
        self._partner_closed = False
        self.bytes_sent = 0
        self.datagrams_sent = 0
        self.bytes_received = 0
        self.send_errors = 0
        self.partners = 0
        """Senders that became the partner (udpin)."""
        self.partners_closed = 0
        """Partners given up because their port was found closed."""
        self.stranger_datagrams = 0
        """Datagrams from senders other than the partner, dropped unread."""

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    # ------------------------------------------------------------------ partner
    def sender_role(self, addr: tuple[str, int], now_s: float) -> "Admission":
        """Who ``addr`` is to this endpoint: its PARTNER; a CANDIDATE (udpin: there is no
        partner, or it has been silent for ``partner_timeout_s``, or its port was found
        closed), which becomes the partner by :meth:`latch` if its datagram holds valid
        MAVLink; or a STRANGER, whose datagrams are dropped unread (and counted).
        ``now_s``: time.monotonic()."""
        if addr == self.partner:
            return Admission.PARTNER
        if (self.url.kind is Scheme.UDPIN
                and (self.partner is None or now_s - self._heard_s >= self.partner_timeout_s
                     or self._partner_gone(now_s))):
            return Admission.CANDIDATE
        self.stranger_datagrams += 1
        return Admission.STRANGER

    def latch(self, addr: tuple[str, int], now_s: float) -> None:
        """``addr`` (a CANDIDATE that sent valid MAVLink) is the partner from now on."""
        if self.partner is not None and self._partner_closed:
            self.partners_closed += 1
        self.partner = self.peer = addr
        self._heard_s = now_s
        self._partner_closed = False
        self.partners += 1

    def heard(self, now_s: float) -> None:
        """The partner sent valid MAVLink (it is alive; a port it had closed is open again)."""
        self._heard_s = now_s
        if self._partner_closed:
            self._partner_closed = False
            self.peer = self.partner

    def _partner_gone(self, now: float) -> bool:
        """True if the partner's port was found closed: by an ICMP error that
        :meth:`receive` or :meth:`send_whole` read, or (a partner on the loopback interface)
        by an empty datagram sent now to look, at most every PARTNER_PROBE_INTERVAL_S."""
        if self._partner_closed or not self._recverr:
            return self._partner_closed
        if (self.partner[0].startswith("127.")
                and now - self._probed_s >= PARTNER_PROBE_INTERVAL_S):
            self._probed_s = now
            try:  # an empty datagram: no MAVLink client sees anything in it
                self.sock.sendto(b"", self.partner)
            except OSError:
                pass
            self._read_errors()  # on loopback the kernel has answered by now
        return self._partner_closed

    def _read_errors(self) -> None:
        """Drain the socket's ICMP error queue (IP_RECVERR): "port unreachable" for the
        partner's address marks it closed. Must run whenever errors may be queued: a
        non-empty queue makes the socket always readable."""
        while True:
            try:
                _, anc, _, dest = self.sock.recvmsg(1, 512, socket.MSG_ERRQUEUE)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            for level, kind, data in anc:
                if level == socket.IPPROTO_IP and kind == _IP_RECVERR and len(data) >= 4:
                    if (_EE_ERRNO.unpack_from(data)[0] == errno.ECONNREFUSED
                            and dest == self.partner):
                        self._partner_closed = True
                        self.peer = None  # nothing more to send to a closed port

    # ------------------------------------------------------------------ I/O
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
        for _ in (0, 1):
            try:
                self.sock.sendto(data, self.peer)
                self.bytes_sent += len(data)
                self.datagrams_sent += 1
                return
            except OSError as exc:  # ECONNREFUSED from a closed peer port, ENOBUFS, ...
                self.send_errors += 1
                if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN,
                                     errno.EMSGSIZE, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    raise
                if not (self._recverr and exc.errno == errno.ECONNREFUSED):
                    return
                # a queued ICMP error (of an earlier datagram) failed this send: read it,
                # then send once more unless it said that the peer's port is closed
                self._read_errors()
                if self.peer is None:
                    return

    def receive(self, limit: int = 1024,
                max_bytes: int = RECEIVE_BATCH_BYTES) -> list[tuple[bytes, tuple[str, int]]]:
        """The datagrams waiting now (non-blocking, at most ``limit`` of them and, past the
        first, at most ``max_bytes`` in all: a flood is taken in bounded batches, and the loop
        gets back to its heartbeat between them), with their senders. Whether one is read at
        all is :meth:`sender_role`'s decision; only valid MAVLink makes a partner
        (:meth:`latch`), so that garbage cannot take the link over."""
        out = []
        total = 0
        while len(out) < limit and total < max_bytes:
            try:
                data, addr = self.sock.recvfrom(self.MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                if self._recverr:
                    self._read_errors()
                continue
            self.bytes_received += len(data)
            total += len(data)
            out.append((data, addr))
        if not out and self._recverr:
            self._read_errors()  # woken by a queued error alone
        return out

    def close(self) -> None:
        self.sock.close()


def _resolve(host: str) -> str:
    """The IPv4 address datagrams to ``host`` come back from (0.0.0.0 is this host)."""
    if host in ("0.0.0.0", ""):
        return "127.0.0.1"
    try:
        return socket.gethostbyname(host)
    except OSError:
        return host
