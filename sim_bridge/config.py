"""Configuration of a bridge process."""

from __future__ import annotations

from dataclasses import dataclass, field

from mavlink_contract.clock import ClockMode
from sim_bridge.camera import CameraConfig
from sim_bridge.mavlink_io.endpoint import DEFAULT_MAX_DATAGRAM, DEFAULT_PARTNER_TIMEOUT_S

PX4_SITL_URLS = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")


@dataclass
class BridgeConfig:
    """Everything a bridge needs to start."""

    world: str = "simple"
    """World: ``empty``, ``simple``, ``complex`` or the path of a TOML/JSON world file."""
    seed: int = 0
    """World seed; episode *k* after it uses a seed derived from (seed, k)."""
    clock: ClockMode = ClockMode.REALTIME
    """Clock mode."""
    speed: float = 1.0
    """Real-time speed factor (simulated seconds per wall second); real-time clock only."""
    mavlink_urls: tuple[str, ...] = PX4_SITL_URLS
    """Endpoints (``udpout:HOST:PORT`` / ``udpin:HOST:PORT``); all traffic goes to all."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Camera resolution, field of view and range."""
    signing_key_path: str | None = None
    """MAVLink 2 signing key file (32 raw bytes or 64 hex characters); None: no signing."""
    sysid: int = 1
    """MAVLink system id of the vehicle."""
    params: dict[str, float] = field(default_factory=dict)
    """PX4 parameter overrides at start (name → value)."""
    start_airborne: bool = False
    """Start hovering (armed, Hold) instead of on the ground; lockstep training starts this way."""
    control_rate_hz: float = 40.0
    """Rate of the commander, world (person) and collision updates; physics runs at 120 Hz."""
    camera_enabled: bool = True
    """Render and send camera frames."""
    max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM
    """Largest UDP datagram an endpoint sends, bytes (280…65,507), unless its URL sets
    ``?max_datagram=N``: MAVLink packets are packed whole into datagrams up to this size, so a
    camera frame spans several. The lockstep step reply alone goes as one datagram when it fits
    65,507 bytes (docs/mavlink.md)."""
    partner_timeout_s: float = DEFAULT_PARTNER_TIMEOUT_S
    """Wall seconds a ``udpin`` endpoint's partner (the first client that spoke valid MAVLink)
    must be silent before another client may take its place, unless its URL sets
    ``?partner_timeout_s=X``. Transport, not simulation: nothing in a lockstep reply depends
    on it."""
