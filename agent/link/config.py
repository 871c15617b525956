"""Configuration of the agent's MAVLink link (one dataclass, validated on creation)."""
from __future__ import annotations

import enum
from dataclasses import dataclass

from mavlink_contract.clock import ClockMode
from mavlink_contract.signing import load_signing_key

__all__ = ["Backend", "ClockMode", "LinkConfig"]


class Backend(enum.Enum):
    """Which client library carries the link."""

    PYMAVLINK = "pymavlink"  #: full link: flight control, telemetry, camera frames, lockstep
    MAVSDK = "mavsdk"  #: flight-control path only (no frames, no lockstep, no signing)


@dataclass
class LinkConfig:
    """Everything the link needs to reach an autopilot (Kestrel bridge, PX4 or ArduPilot)."""

    url: str = "udpin:0.0.0.0:14540"
    """Link URL, read by :func:`mavlink_contract.urls.parse_link_url`: ``udpin:HOST:PORT``
    (bind, an empty HOST all interfaces; reply to the last sender), ``udpout:HOST:PORT`` (send
    to HOST:PORT), ``udp:`` (= udpin), MAVSDK's ``udpin://HOST:PORT`` spellings too;
    ``tcp:HOST:PORT``, ``tcpin:HOST:PORT`` or a serial device ``/dev/ttyX[,BAUD]`` /
    ``serial:///dev/ttyX:BAUD`` go through ``mavutil.mavlink_connection``."""

    source_system_id: int = 1
    """MAVLink system id of this companion (1 = same vehicle as the autopilot, as PX4 expects
    of an onboard computer; 255 for a ground-station-like client)."""

    source_component_id: int = 191
    """MAVLink component id of this companion (191 MAV_COMP_ID_ONBOARD_COMPUTER, 190 for a
    GCS-like client)."""

    target_system_id: int = 0
    """System id of the autopilot to fly; 0 = learn it from the first autopilot HEARTBEAT."""

    clock: ClockMode = ClockMode.REALTIME
    """Clock mode of the vehicle (must match the bridge's ``--clock``): REALTIME streams
    setpoints from a background thread at ``setpoint_rate_hz``; LOCKSTEP sends one per
    ``step()`` (each is one simulation step) and streams nothing."""

    connect_timeout_s: float = 10.0
    """Seconds ``connect()`` waits for the autopilot's first HEARTBEAT."""

    heartbeat_timeout_s: float = 3.0
    """Seconds without a packet from the autopilot — its HEARTBEAT or anything else it sends
    (telemetry, acks) — after which the link is declared lost. Heartbeats alone come at 1 Hz:
    on a link that loses 20 % of its datagrams, three in a row go missing about once every
    two minutes, which is not a lost vehicle."""

    heartbeat_period_s: float = 1.0
    """Seconds between this companion's own HEARTBEATs (MAVLink asks for 1 Hz)."""

    setpoint_rate_hz: float = 20.0
    """Rate of the background setpoint stream in REALTIME mode (PX4 needs > 2 Hz; >= 10)."""

    offboard_prestream_s: float = 0.5
    """Seconds of setpoint streaming before OFFBOARD is requested (PX4's rule)."""

    command_timeout_s: float = 1.0
    """Seconds to wait for the COMMAND_ACK of one attempt of a command."""

    command_retries: int = 3
    """Extra attempts of a command after the first one timed out (total = 1 + retries)."""

    sim_reset_timeout_s: float = 10.0
    """Seconds to wait for the ACK of a Kestrel sim reset (rebuilding a world takes time), all
    attempts together."""

    sim_reset_retries: int = 4
    """Extra attempts of a sim reset that names its world (a seed), evenly spread over
    ``sim_reset_timeout_s``: a lost command or ACK is resent (the same reset twice is the same
    world). A reset without a seed is sent once (again, it would draw another world)."""

    step_timeout_s: float = 2.0
    """Seconds a ``step()`` may take before LinkLost: lockstep, the wait for the end-of-step
    SYSTEM_TIME (a lost reply ends here, never in a hang); real time, the wait for the
    vehicle's clock to advance ``step_s``."""

    step_s: float = 0.2
    """REALTIME: vehicle seconds one ``step()`` spans (the env's ``step_s``; in lockstep the
    vehicle's KS_STEP_S decides)."""

    param_timeout_s: float = 1.0
    """Seconds to wait for the PARAM_VALUE answering one PARAM_REQUEST_READ / PARAM_SET."""

    param_retries: int = 3
    """Extra attempts of a parameter read or write after a timeout."""

    backend: Backend = Backend.PYMAVLINK
    """Client library that carries the link (see ``Backend``)."""

    signing_key_path: str | None = None
    """Path of a MAVLink 2 signing key file (32 raw bytes or 64 hex characters); None = off."""

    signing_link_id: int = 0
    """Link id (0-255) put into our signatures."""

    accept_unsigned_rx: bool = False
    """With signing on: accept unsigned incoming packets anyway (default: reject and count)."""

    udp_recv_buffer_bytes: int = 4 * 1024 * 1024
    """SO_RCVBUF asked for the UDP socket (frames arrive in bursts)."""

    max_statustexts: int = 64
    """How many recent STATUSTEXTs the telemetry keeps."""

    jitter_window: int = 2000
    """How many recent setpoint send times the jitter statistics use."""

    def __post_init__(self) -> None:
        if isinstance(self.backend, str):
            self.backend = Backend(self.backend)
        if isinstance(self.clock, str):
            self.clock = ClockMode(self.clock)
        for name in ("source_system_id", "source_component_id", "signing_link_id"):
            v = getattr(self, name)
            if not 0 <= int(v) <= 255:
                raise ValueError(f"{name} must be 0..255, got {v}")
        if not 0 <= self.target_system_id <= 255:
            raise ValueError("target_system_id must be 0..255")
        for name in ("connect_timeout_s", "heartbeat_timeout_s", "heartbeat_period_s",
                     "setpoint_rate_hz", "command_timeout_s", "step_timeout_s",
                     "param_timeout_s", "sim_reset_timeout_s", "step_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.command_retries < 0 or self.param_retries < 0 or self.sim_reset_retries < 0:
            raise ValueError("retries must be >= 0")
        if not self.url:
            raise ValueError("url is empty")

    def load_signing_key(self) -> bytes | None:
        """The 32-byte signing key from ``signing_key_path`` (raw or hex), or None when off.
        Raises ``mavlink_contract.signing.SigningKeyError`` (a ValueError) for a file that
        cannot be read or holds no key."""
        if not self.signing_key_path:
            return None
        return load_signing_key(self.signing_key_path)
