"""``BridgeRunner``: the simulated vehicle as a supervised subprocess on a free loopback port.

The bridge listens on ``udpin:127.0.0.1:PORT`` (it latches the first client as its partner:
``wait_for_heartbeat``'s throwaway socket is that client, and closing it hands the endpoint to
the agent's link at once — docs/mavlink.md, "Endpoints and ports"); the agent
connects with ``runner.url`` = ``udpout:127.0.0.1:PORT``. mission/ starts and watches the
process only; the flight goes through the agent's link.
"""
from __future__ import annotations

from pathlib import Path

from mission.launch import (  # noqa: F401 - free_udp_port, wait_for_heartbeat: used from here
    ROOT, BridgeProcess, BridgeStartError, LaunchConfig, free_udp_port, wait_for_heartbeat)


class BridgeRunner:
    """Start, watch, restart and stop ``python -m sim_bridge`` (lockstep by default).

    The bridge renders on one thread (``--render-threads 1``), leaving a core to the agent's
    detector (BENCHMARKS.md, "The agent's env").

    Use as a context manager. ``restarts`` counts crash restarts; ``log_path`` collects the
    bridge's stdout/stderr (appended over restarts); without one, each launch writes a temp
    file that a clean stop removes.

    On Linux the bridge dies with this process (``mission.child``: ``PR_SET_PDEATHSIG``, the
    bridge gets SIGTERM): a runner killed with SIGKILL leaves no bridge behind. The signal
    comes when the *thread* that called :meth:`start` ends: start it from the main thread.
    """

    def __init__(self, world: str = "simple", seed: int = 0, *, clock: str = "lockstep",
                 extra_args: tuple[str, ...] = (), port: int | None = None,
                 log_path: str | Path | None = None, start_timeout_s: float = 180.0) -> None:
        self.world, self.seed, self.clock = str(world), int(seed), clock
        self.extra_args = tuple(extra_args)
        self.port = port or free_udp_port()
        self.start_timeout_s = start_timeout_s
        self.restarts = 0
        # without log_path the launcher keeps a temp log and removes it on a clean stop
        # (it names it in the error of a bridge that failed to start)
        self._bridge = BridgeProcess(LaunchConfig(
            args=("--world", self.world, "--seed", str(self.seed), "--clock", self.clock,
                  "--render-threads", "1", *self.extra_args),
            port=self.port, log_path=Path(log_path) if log_path else None,
            start_timeout_s=start_timeout_s, stop_timeout_s=5.0))

    @property
    def log_path(self) -> Path:
        """The bridge's stdout/stderr file (``log_path``, or the launcher's temp file)."""
        return self._bridge.log_path

    @property
    def proc(self):
        """The running (or last) ``subprocess.Popen``; None before the first start."""
        return self._bridge.proc

    @property
    def url(self) -> str:
        """The agent's link URL for this bridge."""
        return self._bridge.client_url

    @property
    def bridge_args(self) -> list[str]:
        return self._bridge.bridge_args

    @property
    def command(self) -> list[str]:
        """The bridge's command line (as a user would type it)."""
        return self._bridge.command

    @property
    def launch_command(self) -> list[str]:
        """What is run: :attr:`command` under ``mission.child`` (dies with this process)."""
        return self._bridge.launch_command

    def start(self) -> "BridgeRunner":
        """Start the process and wait until it answers a heartbeat (BridgeStartError if not)."""
        self._bridge.start()
        return self

    def alive(self) -> bool:
        """True while the process runs."""
        return self._bridge.alive()

    def ensure_running(self) -> bool:
        """Restart the bridge if it died; True when it was restarted."""
        if self.alive():
            return False
        self.restarts += 1
        self.start()
        return True

    def restart(self) -> None:
        """Stop (if running) and start again, on the same port."""
        self.stop()
        self.restarts += 1
        self.start()

    def kill(self) -> None:
        """Kill the process hard (tests: a crashed bridge)."""
        self._bridge.kill()

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code."""
        return self._bridge.stop(timeout_s)

    def log_tail(self, n_bytes: int = 2000) -> str:
        """The last ``n_bytes`` of the bridge's log (all restarts)."""
        return self._bridge.log_tail(n_bytes)

    def __enter__(self) -> "BridgeRunner":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
