"""``kestrel proxy``: a degraded UDP link between a MAVLink client and a vehicle, seeded.

::

    kestrel bridge --clock realtime --mavlink udpin:127.0.0.1:15000 &
    kestrel proxy --listen udpin:127.0.0.1:16000 --to udpout:127.0.0.1:15000 \\
        --loss 0.2 --dup 0.05 --reorder 0.05 --jitter-ms 50 --seed 1 &
    kestrel fly --clock realtime --connect udpout:127.0.0.1:16000

The client (the agent, a ground station) talks to ``--listen``; the proxy forwards its
datagrams to ``--to`` from a socket of its own (the vehicle's ``udpin`` endpoint latches the
proxy as its partner) and the vehicle's answers back to the client (the latest sender on
``--listen``). Each datagram, in each direction, independently:

- is lost with probability ``--loss``;
- else is delivered after ``--delay-ms`` + uniform(0, ``--jitter-ms``) ms; in order with the
  datagrams before it (a FIFO, as a router's queue) unless
- with probability ``--reorder`` it is held back a further ``--reorder-ms`` (default: the
  jitter, at least 10 ms) outside the FIFO, so that the datagrams after it overtake it;
- with probability ``--dup`` a second copy follows, with its own delay.

The same seed, the same datagrams and the same timing give the same decisions (each direction
draws from its own ``random.Random``). Datagrams are never altered: a MAVLink client sees
lost, repeated and reordered datagrams, never corrupted bytes. ``--up``/``--down`` restrict the
impairment to one direction (client → vehicle, vehicle → client).

On SIGTERM/SIGINT it prints ``kestrel proxy: stopped; {json counters}`` and exits 0.
"""
from __future__ import annotations

import argparse
import heapq
import json
import math
import random
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import asdict, dataclass, field

from mavlink_contract.urls import Scheme, parse_link_url


@dataclass(frozen=True)
class Impairment:
    """What happens to each datagram of one direction."""

    loss: float = 0.0
    """Probability that a datagram is dropped (0..1)."""
    dup: float = 0.0
    """Probability that a delivered datagram is sent twice (0..1)."""
    reorder: float = 0.0
    """Probability that a datagram is held back ``reorder_ms`` outside the FIFO (0..1)."""
    delay_ms: float = 0.0
    """Fixed one-way delay (ms, ≥ 0)."""
    jitter_ms: float = 0.0
    """Extra delay, uniform in [0, jitter_ms] per datagram (ms, ≥ 0)."""
    reorder_ms: float | None = None
    """How much longer a reordered datagram is held (ms); None: max(jitter_ms, 10)."""

    def __post_init__(self) -> None:
        for name in ("loss", "dup", "reorder"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} {v!r}: must be a probability in 0..1")
        for name in ("delay_ms", "jitter_ms"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 60_000):
                raise ValueError(f"{name} {v!r}: must be 0..60000 ms")
        if self.reorder_ms is not None and not (math.isfinite(self.reorder_ms)
                                                and 0.0 <= self.reorder_ms <= 60_000):
            raise ValueError(f"reorder_ms {self.reorder_ms!r}: must be 0..60000 ms")

    @property
    def hold_ms(self) -> float:
        return max(self.jitter_ms, 10.0) if self.reorder_ms is None else self.reorder_ms

    @property
    def clean(self) -> bool:
        return not (self.loss or self.dup or self.reorder or self.delay_ms or self.jitter_ms)


@dataclass
class DirectionStats:
    """Counters of one direction."""

    received: int = 0
    """Datagrams that came in."""
    dropped: int = 0
    """Lost on purpose."""
    duplicated: int = 0
    """Sent twice."""
    reordered: int = 0
    """Held back outside the FIFO."""
    sent: int = 0
    """Datagrams sent on (copies included)."""
    send_errors: int = 0
    bytes_in: int = 0


class _Direction:
    """The scheduling of one direction: a seeded RNG, a FIFO horizon, counters."""

    def __init__(self, imp: Impairment, seed: int) -> None:
        self.imp = imp
        self.rng = random.Random(seed)
        self.stats = DirectionStats()
        self._fifo_due = 0.0

    def schedule(self, now: float) -> list[tuple[float, bool]]:
        """Delivery times (monotonic s) for one datagram arriving at ``now``, and whether each
        copy is a reordered one; empty when it is lost."""
        imp, rng, st = self.imp, self.rng, self.stats
        st.received += 1
        if imp.loss and rng.random() < imp.loss:
            st.dropped += 1
            return []
        copies = 2 if imp.dup and rng.random() < imp.dup else 1
        if copies == 2:
            st.duplicated += 1
        out = []
        for _ in range(copies):
            due = now + (imp.delay_ms + (rng.uniform(0.0, imp.jitter_ms) if imp.jitter_ms
                                         else 0.0)) / 1000.0
            if imp.reorder and rng.random() < imp.reorder:
                st.reordered += 1
                out.append((due + imp.hold_ms / 1000.0, True))
                continue
            due = max(due, self._fifo_due)
            self._fifo_due = due
            out.append((due, False))
        return out


def parse_address(text: str, scheme: Scheme) -> tuple[str, int]:
    """``[SCHEME:][//]HOST:PORT`` (SCHEME ``udpin`` or ``udpout``, ``udp`` = udpin; an empty
    HOST is 127.0.0.1) → (HOST, PORT); ValueError saying why."""
    link = parse_link_url(text, default_scheme=scheme, schemes=(scheme,))
    return link.host or "127.0.0.1", link.port


@dataclass
class ProxyStats:
    """Both directions' counters (printed on exit)."""

    up: DirectionStats = field(default_factory=DirectionStats)
    """Client → vehicle."""
    down: DirectionStats = field(default_factory=DirectionStats)
    """Vehicle → client."""
    clients: int = 0
    """Distinct client addresses seen on the listening socket."""


class UdpProxy:
    """The proxy: :meth:`run` (blocking, until :meth:`stop`) or :meth:`start` (a thread).

    ``listen``: (host, port) the client talks to (port 0: any; see :attr:`listen_port`);
    ``to``: the vehicle's (host, port). ``up``/``down``: the impairments of each direction;
    ``tap(direction, data)``: called with every datagram as it came in (before any loss),
    ``direction`` "up" or "down" — tests use it to know what the vehicle really sent;
    ``mangle(direction, data)``: returns the datagram to schedule instead (None: drop it) —
    tests use it to corrupt or to drop chosen datagrams (the CLI never alters one)."""

    def __init__(self, listen: tuple[str, int], to: tuple[str, int], up: Impairment,
                 down: Impairment, seed: int = 0, tap=None, mangle=None) -> None:
        self.to = (socket.gethostbyname(to[0]), to[1])
        self.client_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (self.client_sock, self.vehicle_sock):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
            s.setblocking(False)
        try:
            self.client_sock.bind(listen)
        except OSError as exc:
            self.close()
            raise OSError(exc.errno, f"--listen {listen[0]}:{listen[1]}: "
                                     f"{exc.strerror or exc}") from None
        self.vehicle_sock.bind(("127.0.0.1" if self.to[0].startswith("127.") else "0.0.0.0", 0))
        master = random.Random(seed)
        self._up = _Direction(up, master.randrange(1 << 62))
        self._down = _Direction(down, master.randrange(1 << 62))
        self.stats = ProxyStats(self._up.stats, self._down.stats)
        self.client: tuple[str, int] | None = None
        self._clients: set = set()
        self._heap: list = []  # (due, n, data, direction)
        self._n = 0
        self._tap = tap
        self._mangle = mangle
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def listen_port(self) -> int:
        return self.client_sock.getsockname()[1]

    def _receive(self, sock, direction: _Direction, name: str, now: float) -> None:
        for _ in range(256):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors of earlier sends (a client gone)
                continue
            if name == "up":
                if addr not in self._clients:
                    self._clients.add(addr)
                    self.stats.clients = len(self._clients)
                self.client = addr
            elif addr != self.to:
                continue  # only the vehicle speaks on the vehicle side
            direction.stats.bytes_in += len(data)
            if self._tap is not None:
                self._tap(name, data)
            if self._mangle is not None:
                data = self._mangle(name, data)
                if data is None:
                    continue
            for due, _ in direction.schedule(now):
                self._n += 1
                heapq.heappush(self._heap, (due, self._n, data, name))

    def _deliver(self, now: float) -> None:
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, _, data, name = heapq.heappop(heap)
            if name == "up":
                sock, dest, st = self.vehicle_sock, self.to, self._up.stats
            else:
                sock, dest, st = self.client_sock, self.client, self._down.stats
            if dest is None:
                continue
            try:
                sock.sendto(data, dest)
                st.sent += 1
            except OSError:
                st.send_errors += 1

    def run(self) -> None:
        socks = [self.client_sock, self.vehicle_sock]
        while not self._stop.is_set():
            now = time.monotonic()
            self._deliver(now)
            timeout = 0.05
            if self._heap:
                timeout = min(timeout, max(0.0, self._heap[0][0] - now))
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            if self.client_sock in ready:
                self._receive(self.client_sock, self._up, "up", now)
            if self.vehicle_sock in ready:
                self._receive(self.vehicle_sock, self._down, "down", now)

    def start(self) -> "UdpProxy":
        self._thread = threading.Thread(target=self.run, name="kestrel-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def close(self) -> None:
        self.stop()
        for s in (self.client_sock, self.vehicle_sock):
            s.close()

    def __enter__(self) -> "UdpProxy":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- CLI
def _probability(flag: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: not a number") from None
        if not 0.0 <= v <= 1.0:
            raise argparse.ArgumentTypeError(f"{flag} {v:g}: must be a probability in 0..1")
        return v
    return parse


def _ms(flag: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: not a number") from None
        if not (math.isfinite(v) and 0.0 <= v <= 60_000):
            raise argparse.ArgumentTypeError(f"{flag} {v:g}: must be 0..60000 ms")
        return v
    return parse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", required=True, metavar="URL",
                   help="where the client talks to the proxy: udpin:HOST:PORT (port 0: any)")
    p.add_argument("--to", required=True, metavar="URL",
                   help="the vehicle: udpout:HOST:PORT (e.g. a bridge's udpin endpoint)")
    p.add_argument("--loss", type=_probability("--loss"), default=0.0, metavar="P",
                   help="probability a datagram is lost (default 0)")
    p.add_argument("--dup", type=_probability("--dup"), default=0.0, metavar="P",
                   help="probability a datagram is duplicated (default 0)")
    p.add_argument("--reorder", type=_probability("--reorder"), default=0.0, metavar="P",
                   help="probability a datagram is held back so that later ones overtake it "
                        "(default 0)")
    p.add_argument("--reorder-ms", type=_ms("--reorder-ms"), default=None, metavar="MS",
                   help="how long a reordered datagram is held back (default: the jitter, at "
                        "least 10 ms)")
    p.add_argument("--delay-ms", type=_ms("--delay-ms"), default=0.0, metavar="MS",
                   help="fixed one-way delay (default 0)")
    p.add_argument("--jitter-ms", type=_ms("--jitter-ms"), default=0.0, metavar="MS",
                   help="extra delay, uniform in 0..MS per datagram (default 0)")
    p.add_argument("--seed", type=int, default=0, help="seed of the impairments (default 0)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--up", action="store_true",
                       help="impair only client → vehicle (default: both directions)")
    which.add_argument("--down", action="store_true",
                       help="impair only vehicle → client")


def run(args: argparse.Namespace) -> int:
    try:
        try:
            listen = parse_address(args.listen, Scheme.UDPIN)
        except ValueError as exc:
            raise ValueError(f"--listen {exc}") from None
        try:
            to = parse_address(args.to, Scheme.UDPOUT)
        except ValueError as exc:
            raise ValueError(f"--to {exc}") from None
        imp = Impairment(args.loss, args.dup, args.reorder, args.delay_ms, args.jitter_ms,
                         args.reorder_ms)
        proxy = UdpProxy(listen, to, imp if not args.down else Impairment(),
                         imp if not args.up else Impairment(), seed=args.seed)
    except (ValueError, OSError) as exc:
        print(f"kestrel proxy: {exc}", file=sys.stderr)
        return 2
    print(f"kestrel proxy: {listen[0]}:{proxy.listen_port} <-> {to[0]}:{to[1]}; loss "
          f"{args.loss:g}, dup {args.dup:g}, reorder {args.reorder:g}, delay {args.delay_ms:g} "
          f"ms + jitter {args.jitter_ms:g} ms, seed {args.seed}", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: proxy.stop())
    try:
        proxy.run()
    except KeyboardInterrupt:
        pass
    finally:
        proxy.close()
        print("kestrel proxy: stopped; " + json.dumps(asdict(proxy.stats)), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel proxy", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
