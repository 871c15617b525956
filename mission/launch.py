"""One way to launch the simulated vehicle: ``python -m sim_bridge`` as a child process on a
loopback UDP port.

The runner, the tests, the fuzzer and the benches all start the bridge through
:class:`BridgeProcess`: a free port, the command line, ``PYTHONPATH``, the bridge's output in a
log file (a file, not a pipe, so that a chatty bridge never blocks on a full pipe nobody
reads), a wait for its first heartbeat that says why when it dies, and a stop that sends
SIGTERM, waits, then SIGKILLs. mission/ starts and watches the process only; the flight goes
through the agent's link.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.urls import LinkUrl, Scheme
from mission import child

ROOT = Path(__file__).resolve().parents[1]

STOPPED_PREFIX = "kestrel bridge: stopped; "
"""The line the bridge prints last on a clean stop, followed by its counters as JSON."""


class BridgeStartError(RuntimeError):
    """The bridge process exited or never answered a heartbeat."""


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _is_autopilot_heartbeat(buf: bytes) -> bool:
    # MAVLink 2 header: magic, len, incflags, compflags, seq, sysid, compid, msgid(3)
    return len(buf) >= 10 and buf[0] == 0xFD and buf[7:10] == b"\x00\x00\x00" and buf[6] == 1


def wait_for_heartbeat(port: int, timeout_s: float, proc: subprocess.Popen | None = None,
                       host: str = "127.0.0.1") -> bool:
    """Send GCS heartbeats to a ``udpin`` bridge at ``host:port`` until an autopilot HEARTBEAT
    comes back (True) or ``timeout_s`` passes / ``proc`` exits (False). Uses its own throwaway
    UDP socket; closing it hands the bridge's partner slot to the next client at once (the
    kernel's port-unreachable, docs/mavlink.md "Endpoints and ports")."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    data = hb.pack(mav)
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(0.2)
        while time.monotonic() < deadline:
            if proc is not None and proc.poll() is not None:
                return False
            try:
                s.sendto(data, (host, port))
                while True:
                    if _is_autopilot_heartbeat(s.recv(65536)):
                        return True
            except (socket.timeout, ConnectionRefusedError, OSError):
                continue
    return False


def listen_for_heartbeat(port: int, timeout_s: float, proc: subprocess.Popen | None = None,
                         host: str = "127.0.0.1") -> bool:
    """Listen on ``host:port`` (where a ``udpout`` bridge sends) until an autopilot HEARTBEAT
    arrives (True) or ``timeout_s`` passes / ``proc`` exits (False); the port is free again
    on return, for the real client to bind."""
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.settimeout(0.2)
        while time.monotonic() < deadline:
            if proc is not None and proc.poll() is not None:
                return False
            try:
                if _is_autopilot_heartbeat(s.recv(65536)):
                    return True
            except (socket.timeout, OSError):
                continue
    return False


def bridge_stats(output: str) -> dict:
    """The counters a bridge prints when it stops (``kestrel bridge: stopped; {json}``); {}
    when it printed none (it was killed, or never started)."""
    lines = [ln for ln in output.splitlines() if ln.startswith(STOPPED_PREFIX)]
    return json.loads(lines[-1][len(STOPPED_PREFIX):]) if lines else {}


@dataclass(frozen=True)
class LaunchConfig:
    """How to launch one bridge process."""

    args: tuple[str, ...] = ()
    """``kestrel bridge`` options other than ``--mavlink`` (world, clock, seed, camera ...)."""
    port: int | None = None
    """The loopback UDP port of the link; None: a free one is picked."""
    endpoint: Scheme = Scheme.UDPIN
    """The bridge's own ``--mavlink`` scheme, which says which side binds the port: UDPIN — the
    bridge binds PORT and latches the first client that speaks (``udpout:HOST:PORT``); UDPOUT —
    the bridge sends to PORT, where the client listens (PX4 SITL's way; MAVSDK's
    ``udpin://0.0.0.0:PORT``). Only these two: the loopback link is UDP."""
    host: str = "127.0.0.1"
    """The address of the link (loopback)."""
    log_path: Path | None = None
    """Where the bridge's stdout and stderr go (appended over restarts); None: a temporary
    file, removed when the process is stopped (its text stays in :attr:`BridgeProcess.output`)."""
    die_with_parent: bool = True
    """Run under ``mission.child`` so that the bridge gets SIGTERM when the thread that
    started it ends (Linux; a killed runner leaves no bridge behind). False for a ``root``
    checkout that may predate ``mission.child``."""
    root: Path = field(default=ROOT)
    """The checkout whose ``sim_bridge`` runs (working directory, first on ``PYTHONPATH``)."""
    start_timeout_s: float = 180.0
    """How long :meth:`BridgeProcess.wait_ready` waits for the first heartbeat, wall s (a
    fresh clone compiles numba kernels first: tens of seconds alone, over 60 s when several
    bridges compile at once on a loaded 2-core machine, as `kestrel compare --jobs 2` did)."""
    stop_timeout_s: float = 10.0
    """How long :meth:`BridgeProcess.stop` waits after SIGTERM (and again after SIGKILL), wall s."""

    def __post_init__(self) -> None:
        if self.endpoint not in (Scheme.UDPIN, Scheme.UDPOUT):
            raise ValueError(f"LaunchConfig.endpoint = {self.endpoint}: the loopback link is "
                             "UDP, udpin or udpout")


class BridgeProcess:
    """A ``python -m sim_bridge`` child process on a loopback UDP port.

    ``start()`` launches it (and by default waits for its first heartbeat); ``stop()`` sends
    SIGTERM, waits ``stop_timeout_s``, then SIGKILLs. It may be started again after a stop,
    on the same port (the log is appended). Use as a context manager.
    """

    def __init__(self, config: LaunchConfig = LaunchConfig()) -> None:
        self.config = config
        self.port = config.port or free_udp_port(config.host)
        self.proc: subprocess.Popen | None = None
        self._temp_log = config.log_path is None
        self.log_path = Path(config.log_path) if config.log_path else self._new_temp_log()
        self._log = None
        self._log_start = 0
        self._output = ""

    def _new_temp_log(self) -> Path:
        fd, name = tempfile.mkstemp(prefix=f"kestrel-bridge-{self.port}-", suffix=".log")
        os.close(fd)
        return Path(name)

    # ------------------------------------------------------------------ names
    @property
    def mavlink_url(self) -> str:
        """The bridge's own ``--mavlink`` URL."""
        return str(LinkUrl(self.config.endpoint, self.config.host, self.port))

    @property
    def client_url(self) -> str:
        """The URL a pymavlink client (e.g. the agent's link) connects with."""
        other = Scheme.UDPOUT if self.config.endpoint is Scheme.UDPIN else Scheme.UDPIN
        return str(LinkUrl(other, self.config.host, self.port))

    @property
    def bridge_args(self) -> list[str]:
        """The bridge's options, ``--mavlink`` included."""
        return ["--mavlink", self.mavlink_url, *self.config.args]

    @property
    def command(self) -> list[str]:
        """The bridge's command line (as a user would type it)."""
        return [sys.executable, "-m", "sim_bridge", *self.bridge_args]

    @property
    def launch_command(self) -> list[str]:
        """What is run: :attr:`command`, under ``mission.child`` when ``die_with_parent``."""
        if not self.config.die_with_parent:
            return self.command
        return child.command("sim_bridge", self.bridge_args, signal.SIGTERM)

    # ------------------------------------------------------------------ life
    def start(self, wait: bool = True) -> "BridgeProcess":
        """Launch the process (if it is not running); with ``wait``, :meth:`wait_ready`."""
        if not self.alive():
            self._close_log()
            if self._temp_log and not self.log_path.exists():
                self.log_path = self._new_temp_log()
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, "ab")
            self._log_start = self._log.tell()
            self._output = ""
            root = Path(self.config.root)
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join(
                p for p in (str(root), env.get("PYTHONPATH")) if p)
            self.proc = subprocess.Popen(self.launch_command, cwd=root, env=env,
                                         stdin=subprocess.DEVNULL, stdout=self._log,
                                         stderr=subprocess.STDOUT)
        if wait:
            self.wait_ready()
        return self

    def wait_ready(self, timeout_s: float | None = None) -> None:
        """Wait until the bridge sends a heartbeat; BridgeStartError (with the bridge's last
        words and log) if it exits first or stays silent for ``timeout_s`` (default
        ``start_timeout_s``). A ``udpin`` bridge is probed with GCS heartbeats from a
        throwaway socket; for a ``udpout`` one the port is listened on, then freed."""
        timeout_s = self.config.start_timeout_s if timeout_s is None else timeout_s
        probe = (wait_for_heartbeat if self.config.endpoint is Scheme.UDPIN
                 else listen_for_heartbeat)
        if not probe(self.port, timeout_s, self.proc, self.config.host):
            raise self.start_error(f"did not answer within {timeout_s:g} s")

    def start_error(self, what: str = "did not answer") -> BridgeStartError:
        """A BridgeStartError for a bridge that failed to come up (the caller's own wait, e.g.
        a client's connect, timed out): stops the process and names its exit code, its own
        last error line and its log."""
        code = self.proc.poll() if self.proc is not None else None
        self.stop()
        said = self.last_words()
        said = f": {said}" if said else ""
        if code is not None:
            head = f"the bridge exited (code {code}) before answering{said}"
        else:
            head = f"the bridge {what}{said}"
        if not self._temp_log:  # one line for a CLI; the whole log is in the named file
            return BridgeStartError(f"{head} (log: {self.log_path})")
        return BridgeStartError(f"{head}\n--- its output ---\n{self.output[-3000:]}")

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL the process (tests: a crashed bridge)."""
        if self.alive():
            self.proc.kill()
            self.proc.wait(self.config.stop_timeout_s)

    def stop(self, timeout_s: float | None = None) -> int | None:
        """SIGTERM, wait ``timeout_s`` (default ``stop_timeout_s``), then SIGKILL; returns
        the exit code (None if never started). The output stays in :attr:`output`."""
        timeout_s = self.config.stop_timeout_s if timeout_s is None else timeout_s
        code = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout_s)
            code = self.proc.returncode
        if self._log is not None:
            self._close_log()
            self._output = self._read_output()
            if self._temp_log:
                self.log_path.unlink(missing_ok=True)
        return code

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    # ------------------------------------------------------------------ output
    def _read_output(self) -> str:
        try:
            with open(self.log_path, "rb") as f:
                f.seek(self._log_start)
                return f.read().decode(errors="replace")
        except OSError:
            return ""

    @property
    def output(self) -> str:
        """What this launch printed (stdout and stderr), so far while it runs."""
        return self._read_output() if self._log is not None else self._output

    def last_words(self) -> str:
        """The bridge's own error from this launch's output: its last ``kestrel bridge:``
        line, else its last line."""
        lines = [ln.strip() for ln in self.output.splitlines() if ln.strip()]
        own = [ln for ln in lines if ln.startswith("kestrel bridge:")]
        return (own or lines or [""])[-1]

    def log_tail(self, n_bytes: int = 2000) -> str:
        """The last ``n_bytes`` of the whole log (all launches)."""
        if self._temp_log:
            return self.output[-n_bytes:]
        try:
            return self.log_path.read_bytes()[-n_bytes:].decode(errors="replace")
        except OSError:
            return ""

    def stats(self) -> dict:
        """The counters the bridge printed when it stopped ({} before, or if it was killed)."""
        return bridge_stats(self.output)

    def __enter__(self) -> "BridgeProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
