"""Facts about the vehicle that several checks share, gathered once, when first asked for.

Checks never rely on another check having run (``--only`` runs one alone): each asks
:class:`Facts` for what it needs, and the first to ask pays for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.param_encoding import int32_from_wire
from mission.check.link import VehicleLink, param_name

OBSERVE_WALL_S = 3.2
"""How long the passive look at the vehicle's traffic lasts (three or four heartbeats)."""
PARAM_QUIET_S = 1.0
"""PARAM_REQUEST_LIST: the list is over when no new PARAM_VALUE came for this long (wall s)."""
PARAM_RETRY_ROUNDS = 3
"""Rounds of PARAM_REQUEST_READ by index for missing parameters (QGroundControl retries)."""
CLOCK_LOOK_S = 1.5
"""How long a Kestrel vehicle's stamps are watched to tell real time from lockstep, wall s."""
HASH_INDEX = 65535
"""PARAM_VALUE.param_index of PX4's ``_HASH_CHECK`` value (index −1 as uint16): not a parameter."""


@dataclass
class Observation:
    """A few seconds of the vehicle's traffic, looked at without asking anything."""

    wall_s: float
    """How long it lasted, wall s."""
    heartbeat_wall_s: list[float] = field(default_factory=list)
    """Arrival times (the link's clock, s) of the autopilot's HEARTBEATs."""
    heartbeats: list = field(default_factory=list)
    """The autopilot's HEARTBEAT messages."""
    magic: dict[int, int] = field(default_factory=dict)
    """First byte of the autopilot's packets (0xFD MAVLink 2, 0xFE MAVLink 1) → count."""
    types: set[str] = field(default_factory=set)
    """Message types from any component of the vehicle."""


@dataclass
class ParamTable:
    """The vehicle's parameter list as PARAM_REQUEST_LIST (and retries by index) gave it."""

    count: int
    """param_count the vehicle announced (the first PARAM_VALUE's)."""
    counts_seen: set[int]
    """Every param_count seen (a consistent vehicle sends one)."""
    by_index: dict[int, tuple[str, float, int]]
    """index → (name, wire value, MAV_PARAM_TYPE)."""
    retried: list[int]
    """Indices that had to be asked for again by index."""

    @property
    def missing(self) -> list[int]:
        return [i for i in range(self.count) if i not in self.by_index]

    def index_of(self, name: str) -> int | None:
        for i, (n, _, _) in self.by_index.items():
            if n == name:
                return i
        return None


class Facts:
    """Lazily gathered, cached facts about the vehicle on ``link``."""

    def __init__(self, link: VehicleLink) -> None:
        self.link = link
        self._observation: Observation | None = None
        self._params: ParamTable | None = None
        self._version = None
        self._version_asked = False
        self._kestrel: bool | None = None
        self._clock = None

    @property
    def heartbeat(self):
        """The vehicle's first autopilot HEARTBEAT."""
        return self.link.first_heartbeat

    @property
    def is_px4(self) -> bool:
        return int(self.heartbeat.autopilot) == mavlink.MAV_AUTOPILOT_PX4

    def observation(self) -> Observation:
        """:data:`OBSERVE_WALL_S` of passive listening (the first caller pays)."""
        if self._observation is None:
            link = self.link
            obs = Observation(OBSERVE_WALL_S)
            for msg in link.messages(OBSERVE_WALL_S):
                if msg.get_srcSystem() != link.target_system:
                    continue
                obs.types.add(msg.get_type())
                if not link.from_autopilot(msg):
                    continue
                first = msg.get_msgbuf()[0]
                obs.magic[first] = obs.magic.get(first, 0) + 1
                if msg.get_type() == "HEARTBEAT":
                    obs.heartbeat_wall_s.append(link.clock())
                    obs.heartbeats.append(msg)
            self._observation = obs
        return self._observation

    def autopilot_version(self):
        """AUTOPILOT_VERSION via MAV_CMD_REQUEST_MESSAGE (None if it never came)."""
        if not self._version_asked:
            self._version_asked = True
            ack = self.link.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                    [mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION])
            if ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED:
                self._version = self.link.wait_for("AUTOPILOT_VERSION", 2.0)
        return self._version

    @property
    def bytewise_params(self) -> bool:
        """INT32 parameters travel bytewise in the float (PX4; else C-cast, as ArduPilot)."""
        version = self._version
        if version is not None:
            return bool(version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
        return self.is_px4

    def decode(self, wire: float, param_type: int) -> float:
        """A PARAM_VALUE's number as the parameter's value."""
        if param_type == mavlink.MAV_PARAM_TYPE_INT32 and self.bytewise_params:
            return float(int32_from_wire(wire))
        return float(wire)

    def params(self) -> ParamTable:
        """The whole list: PARAM_REQUEST_LIST, then missing indices by PARAM_REQUEST_READ."""
        if self._params is None:
            self._params = self._fetch_params()
        return self._params

    def _fetch_params(self) -> ParamTable:
        link = self.link
        table = ParamTable(count=-1, counts_seen=set(), by_index={}, retried=[])

        def take(msg) -> bool:
            if msg.param_index == HASH_INDEX:
                return False
            table.counts_seen.add(int(msg.param_count))
            if table.count < 0:
                table.count = int(msg.param_count)
            new = msg.param_index not in table.by_index
            table.by_index[int(msg.param_index)] = (param_name(msg), msg.param_value,
                                                    int(msg.param_type))
            return new

        link.mav.param_request_list_send(link.target_system, link.target_component)
        last_new = link.clock()
        while link.clock() - last_new < PARAM_QUIET_S:
            if table.count >= 0 and len(table.by_index) >= table.count:
                break
            msg = link.wait_for("PARAM_VALUE", PARAM_QUIET_S)
            if msg is not None and take(msg):
                last_new = link.clock()
        for _ in range(PARAM_RETRY_ROUNDS):
            missing = table.missing
            if not missing or table.count < 0:
                break
            for index in missing:
                table.retried.append(index)
                msg = link.param_read(index=index, timeout_s=1.0)
                if msg is not None:
                    take(msg)
        return table

    def kestrel(self) -> bool:
        """The vehicle says it is Kestrel's simulator: it has the ``KS_STEP_S`` parameter."""
        if self._kestrel is None:
            from mavlink_contract.params import KS_STEP_S

            if self._params is not None:
                self._kestrel = self._params.index_of(KS_STEP_S) is not None
            else:
                self._kestrel = self.link.param_read(KS_STEP_S, timeout_s=1.5) is not None
        return self._kestrel

    def clock_mode(self):
        """The vehicle's ClockMode: LOCKSTEP for a Kestrel simulator whose clock stands still
        while nobody steps it (no stamped telemetry streams), else REALTIME (a real vehicle)."""
        from mavlink_contract.clock import ClockMode

        if self._clock is None:
            self._clock = ClockMode.REALTIME
            if self.kestrel():
                stamps = set()
                for msg in self.link.messages(CLOCK_LOOK_S):
                    if self.link.from_autopilot(msg) and hasattr(msg, "time_boot_ms"):
                        stamps.add(int(msg.time_boot_ms))
                        if len(stamps) >= 3:
                            break
                if len(stamps) < 3:
                    self._clock = ClockMode.LOCKSTEP
        return self._clock

    def param_value(self, name: str, timeout_s: float = 2.0) -> float | None:
        """The current value of ``name`` (read by name; decoded), or None."""
        msg = self.link.param_read(name, timeout_s=timeout_s)
        return None if msg is None else self.decode(msg.param_value, int(msg.param_type))
