"""``BridgeRunner``: the simulated vehicle as a supervised subprocess on a free loopback port.

The bridge listens on ``udpin:127.0.0.1:PORT`` (it latches the first client as its partner:
``wait_for_heartbeat``'s throwaway socket is that client, and closing it hands the endpoint to
the agent's link at once — docs/mavlink.md, "Endpoints and ports"); the agent
connects with ``runner.url`` = ``udpout:127.0.0.1:PORT``. mission/ starts and watches the
process only; the flight goes through the agent's link.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from mission import child

ROOT = Path(__file__).resolve().parents[1]


class BridgeStartError(RuntimeError):
    """The bridge process exited or never answered a heartbeat."""


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_for_heartbeat(port: int, timeout_s: float, proc: subprocess.Popen | None = None,
                       host: str = "127.0.0.1") -> bool:
    """Send GCS heartbeats to ``host:port`` until an autopilot HEARTBEAT comes back (True) or
    ``timeout_s`` passes / ``proc`` exits (False). Uses its own throwaway UDP socket."""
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
                    buf = s.recv(65536)
                    # MAVLink 2 header: magic, len, incflags, compflags, seq, sysid, compid, msgid(3)
                    if len(buf) >= 10 and buf[0] == 0xFD and buf[7:10] == b"\x00\x00\x00" \
                            and buf[6] == 1:
                        return True
            except (socket.timeout, ConnectionRefusedError, OSError):
                continue
    return False


class BridgeRunner:
    """Start, watch, restart and stop ``python -m sim_bridge`` (lockstep by default).

    The bridge renders on one thread (``--render-threads 1``), leaving a core to the agent's
    detector: with the threaded link of before this cost the env 94 vs 73 steps/s; with the
    lockstep link receiving in the caller's thread 1 and 2 render threads are within noise
    (BENCHMARKS.md, "The agent's env").

    Use as a context manager. ``restarts`` counts crash restarts; ``log_path`` collects the
    bridge's stdout/stderr (appended over restarts).

    On Linux the bridge dies with this process (``mission.child``: ``PR_SET_PDEATHSIG``, the
    bridge gets SIGTERM): a runner killed with SIGKILL leaves no bridge behind. The signal
    comes when the *thread* that called :meth:`start` ends: start it from the main thread.
    """

    def __init__(self, world: str = "simple", seed: int = 0, *, clock: str = "lockstep",
                 extra_args: tuple[str, ...] = (), port: int | None = None,
                 log_path: str | Path | None = None, start_timeout_s: float = 60.0) -> None:
        self.world, self.seed, self.clock = str(world), int(seed), clock
        self.extra_args = tuple(extra_args)
        self.port = port or free_udp_port()
        self.start_timeout_s = start_timeout_s
        self.log_path = Path(log_path) if log_path else Path(
            tempfile.gettempdir()) / f"kestrel-bridge-{self.port}.log"
        self.proc: subprocess.Popen | None = None
        self.restarts = 0
        self._log = None
        self._log_start = 0

    @property
    def url(self) -> str:
        """The agent's link URL for this bridge."""
        return f"udpout:127.0.0.1:{self.port}"

    @property
    def bridge_args(self) -> list[str]:
        return ["--world", self.world, "--seed", str(self.seed), "--clock", self.clock,
                "--mavlink", f"udpin:127.0.0.1:{self.port}", "--render-threads", "1",
                *self.extra_args]

    @property
    def command(self) -> list[str]:
        """The bridge's command line (as a user would type it)."""
        return [sys.executable, "-m", "sim_bridge", *self.bridge_args]

    @property
    def launch_command(self) -> list[str]:
        """What is run: :attr:`command` under ``mission.child`` (dies with this process)."""
        return child.command("sim_bridge", self.bridge_args, signal.SIGTERM)

    def start(self) -> "BridgeRunner":
        """Start the process and wait until it answers a heartbeat (BridgeStartError if not)."""
        if self.alive():
            return self
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab")
        self._log_start = self._log.tell()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
        self.proc = subprocess.Popen(self.launch_command, cwd=ROOT, env=env,
                                     stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT)
        if not wait_for_heartbeat(self.port, self.start_timeout_s, self.proc):
            code = self.proc.poll()
            self.stop()
            said = self._last_words()
            said = f": {said}" if said else ""
            if code is not None:
                raise BridgeStartError(f"the bridge exited (code {code}) before answering"
                                       f"{said} (log: {self.log_path})")
            raise BridgeStartError(f"the bridge did not answer within {self.start_timeout_s:g} s"
                                   f"{said} (log: {self.log_path})")
        return self

    def _last_words(self) -> str:
        """The bridge's own error from this start's output: its last ``kestrel bridge:`` line,
        else its last line."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(self._log_start)
                text = f.read().decode(errors="replace")
        except OSError:
            return ""
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        own = [ln for ln in lines if ln.startswith("kestrel bridge:")]
        return (own or lines or [""])[-1]

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc is not None and self.proc.poll() is None

    def ensure_running(self) -> bool:
        """Restart the bridge if it died; True when it was restarted."""
        if self.alive():
            return False
        self.restarts += 1
        self._close_log()
        self.start()
        return True

    def restart(self) -> None:
        """Stop (if running) and start again, on the same port."""
        self.stop()
        self.restarts += 1
        self.start()

    def kill(self) -> None:
        """Kill the process hard (tests: a crashed bridge)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code."""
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
        self._close_log()
        return code

    def log_tail(self, n_bytes: int = 2000) -> str:
        try:
            return self.log_path.read_bytes()[-n_bytes:].decode(errors="replace")
        except OSError:
            return ""

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> "BridgeRunner":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
