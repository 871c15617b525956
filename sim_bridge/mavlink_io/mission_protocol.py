"""The MAVLink mission microservice, vehicle side: uploads, downloads, clearing and the current
item of the three lists the simulation stores (mission, geofence, rally points), as PX4's
mission manager does it (docs/mavlink.md, "Missions, geofence, goto and orbit").

- Upload: MISSION_COUNT → MISSION_REQUEST_INT for each item → MISSION_ITEM_INT (or the legacy
  MISSION_ITEM) → MISSION_ACK. Each item is checked as it arrives
  (:func:`sim_bridge.autopilot.mission_store.check_item`); the first bad one ends the upload
  with its MAV_MISSION_RESULT and a STATUSTEXT, and the stored list stays as it was. A request
  that gets no item is repeated every ``retry_timeout_s``; after ``retries`` repeats the upload
  is given up: MISSION_ACK OPERATION_CANCELLED.
- Download: MISSION_REQUEST_LIST → MISSION_COUNT → MISSION_REQUEST_INT (or MISSION_REQUEST) →
  MISSION_ITEM_INT (MISSION_ITEM) … → the client's MISSION_ACK.
- MISSION_CLEAR_ALL → MISSION_ACK; MISSION_SET_CURRENT → MISSION_CURRENT.
- One transfer at a time: while one runs, another system or component that starts one (or
  clears a list) is refused with MISSION_ACK DENIED and a STATUSTEXT (PX4 answers ERROR; DENIED
  is the spec's result for it). The partner itself restarting (a new MISSION_COUNT or
  MISSION_REQUEST_LIST) abandons its old transfer.

Timeouts count wall seconds: this is transport, like the endpoint's partner timeout; in
lockstep a repeated request goes out between steps, never inside a step reply. The handlers
return the messages to send; the bridge sends them.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.params import KS_MISSION_MAX
from sim_bridge.autopilot.commander import CommandResult, Severity
from sim_bridge.autopilot.mission_store import (
    GLOBAL_FRAMES,
    STORED_TYPES,
    MissionItem,
    MissionResult,
    MissionState,
    MissionType,
    check_item,
    check_list,
)
from sim_bridge.autopilot.modes import FlightMode
from sim_bridge.mavlink_io import telemetry as tm
from sim_bridge.simulation import Simulation

log = logging.getLogger(__name__)

UINT16_MAX = 0xFFFF
"""MISSION_CURRENT.total when there is no mission (PX4)."""
INT32_MAX = 0x7FFFFFFF


class MissionMode(enum.IntEnum):
    """MISSION_CURRENT.mission_mode."""

    UNKNOWN = 0
    IN_MISSION_MODE = 1
    SUSPENDED = 2


@dataclass(frozen=True)
class MissionProtocolConfig:
    """Timing of the vehicle's side of the mission protocol (wall clock: transport)."""

    retry_timeout_s: float = 0.5
    """An upload's MISSION_REQUEST_INT that got no item is sent again after this long, s
    (PX4's MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT)."""
    retries: int = 5
    """Repeats of one request before the upload is given up (MISSION_ACK OPERATION_CANCELLED)."""
    download_timeout_s: float = 5.0
    """A download whose client says nothing for this long is dropped, s (PX4's protocol
    timeout)."""


class TransferState(enum.Enum):
    IDLE = "idle"
    UPLOAD = "upload"
    """Receiving a list from the partner (PX4's GETLIST)."""
    DOWNLOAD = "download"
    """Sending a list to the partner (PX4's SENDLIST)."""


@dataclass
class _Transfer:
    state: TransferState = TransferState.IDLE
    partner: tuple[int, int] = (0, 0)
    """(sysid, compid) of the client."""
    mission_type: MissionType = MissionType.MISSION
    count: int = 0
    seq: int = 0
    """Upload: the next item expected."""
    items: list[MissionItem] = field(default_factory=list)
    last_wall_s: float = 0.0
    """Upload: when the last request was sent; download: when the client last spoke."""
    repeats: int = 0


def mission_current(sim: Simulation):
    """MISSION_CURRENT now: the current item, the count (65535 without a mission, as PX4), the
    mission state and whether AUTO.MISSION flies it."""
    nav = sim.commander.navigator
    count = sim.missions.count(MissionType.MISSION)
    in_mission = sim.commander.mode is FlightMode.MISSION
    if nav is None or count == 0:
        return mavlink.MAVLink_mission_current_message(0, UINT16_MAX, int(MissionState.NO_MISSION),
                                                       int(MissionMode.UNKNOWN))
    mode = MissionMode.IN_MISSION_MODE if in_mission else MissionMode.SUSPENDED
    return mavlink.MAVLink_mission_current_message(nav.current_seq, count,
                                                   int(nav.state(in_mission)), int(mode))


def _ack(partner: tuple[int, int], result: MissionResult, mission_type: int):
    return mavlink.MAVLink_mission_ack_message(partner[0], partner[1], int(result),
                                               int(mission_type) & 0xFF)


def _text(severity: Severity, text: str):
    return tm.statustext(int(severity), text)


def _stored_type(value: int) -> MissionType | None:
    try:
        t = MissionType(int(value))
    except ValueError:
        return None
    return t if t in STORED_TYPES else None


class MissionProtocol:
    """The vehicle side of the mission microservice for one simulation (all endpoints share
    it: one transfer at a time, as PX4's transfer lock across its MAVLink instances)."""

    def __init__(self, sim: Simulation, config: MissionProtocolConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.sim = sim
        self.config = config or MissionProtocolConfig()
        self._clock = clock
        self._t = _Transfer()
        self._last_upload: tuple[tuple[int, int], MissionType, int] | None = None
        """(partner, type, count) of the last upload accepted: a repeat of its last item is
        answered with the ACK again (the client lost it)."""

    @property
    def state(self) -> TransferState:
        return self._t.state

    # --------------------------------------------------------------- dispatch
    def handle(self, msg) -> list:
        """Answer one mission-protocol message addressed to the vehicle; the messages to
        send, in order."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        handler = getattr(self, "_on_" + msg.get_type().lower())
        return handler(msg, src, self._clock())

    def tick(self) -> list:
        """Timeouts: an upload's request repeated or given up, a silent download dropped."""
        t = self._t
        if t.state is TransferState.IDLE:
            return []
        now = self._clock()
        cfg = self.config
        if t.state is TransferState.UPLOAD and now - t.last_wall_s >= cfg.retry_timeout_s:
            if t.repeats >= cfg.retries:
                partner, seq = t.partner, t.seq
                self._idle()
                return [_ack(partner, MissionResult.OPERATION_CANCELLED, t.mission_type),
                        _text(Severity.WARNING, f"Mission upload cancelled: no item {seq} "
                                                f"after {cfg.retries + 1} requests")]
            t.repeats += 1
            return [self._request(now)]
        if t.state is TransferState.DOWNLOAD and now - t.last_wall_s >= cfg.download_timeout_s:
            log.debug("mission download to %d:%d dropped: silent for %.1f s", *t.partner,
                      now - t.last_wall_s)
            self._idle()
        return []

    # ------------------------------------------------------------------ upload
    def _busy_with_other(self, src: tuple[int, int]) -> bool:
        return self._t.state is not TransferState.IDLE and self._t.partner != src

    def _refuse_busy(self, src: tuple[int, int], mission_type: int, what: str) -> list:
        p = self._t.partner
        return [_ack(src, MissionResult.DENIED, mission_type),
                _text(Severity.WARNING, f"Mission {what} refused: busy with {p[0]}:{p[1]}")]

    def _on_mission_count(self, msg, src, now) -> list:
        mtype = _stored_type(msg.mission_type)
        if mtype is None:
            return [_ack(src, MissionResult.INVALID, msg.mission_type),
                    _text(Severity.WARNING, f"Mission upload: unknown type {msg.mission_type}")]
        if self._busy_with_other(src):
            return self._refuse_busy(src, msg.mission_type, "upload")
        limit = int(self.sim.params[KS_MISSION_MAX])
        if msg.count > limit:
            self._idle()
            return [_ack(src, MissionResult.NO_SPACE, mtype),
                    _text(Severity.WARNING, f"Mission upload: {msg.count} items > "
                                            f"{KS_MISSION_MAX} {limit}")]
        if msg.count == 0:
            self._idle()
            self.sim.missions.clear(mtype)
            self._stored()
            return [_ack(src, MissionResult.ACCEPTED, mtype)]
        self._t = _Transfer(TransferState.UPLOAD, src, mtype, int(msg.count))
        return [self._request(now)]

    def _request(self, now: float):
        t = self._t
        t.last_wall_s = now
        return mavlink.MAVLink_mission_request_int_message(t.partner[0], t.partner[1], t.seq,
                                                           int(t.mission_type))

    def _on_mission_item_int(self, msg, src, now) -> list:
        return self._item(msg, src, now, int(msg.x), int(msg.y))

    def _on_mission_item(self, msg, src, now) -> list:
        """The legacy float item: latitude and longitude in degrees for global frames."""
        x, y = float(msg.x), float(msg.y)
        if int(msg.frame) in GLOBAL_FRAMES:
            if not (math.isfinite(x) and math.isfinite(y)):
                x = y = 1e9  # refused below as out of range
            return self._item(msg, src, now, int(round(x * 1e7)), int(round(y * 1e7)))
        ix = int(x) if math.isfinite(x) and abs(x) < 2**31 else 0
        iy = int(y) if math.isfinite(y) and abs(y) < 2**31 else 0
        return self._item(msg, src, now, ix, iy)

    def _item(self, msg, src, now, x: int, y: int) -> list:
        t = self._t
        if t.state is not TransferState.UPLOAD or t.partner != src:
            last = self._last_upload
            if t.state is TransferState.IDLE and last is not None and last[0] == src \
                    and int(msg.mission_type) == last[1] and msg.seq == last[2] - 1:
                return [_ack(src, MissionResult.ACCEPTED, last[1])]  # our ACK was lost
            if self._busy_with_other(src):
                return self._refuse_busy(src, msg.mission_type, "item")
            return [_ack(src, MissionResult.ERROR, msg.mission_type),
                    _text(Severity.WARNING, f"Mission item {msg.seq}: no upload in progress")]
        if int(msg.mission_type) != t.mission_type:
            self._idle()
            return [_ack(src, MissionResult.ERROR, msg.mission_type),
                    _text(Severity.WARNING, "Mission upload: item of another mission type")]
        if msg.seq != t.seq:
            if msg.seq < t.seq:  # a duplicate of an item already stored
                return []
            return [self._request(now)]  # one was lost: ask for the expected one again
        item = MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                           int(msg.autocontinue), float(msg.param1), float(msg.param2),
                           float(msg.param3), float(msg.param4), x, y, float(msg.z),
                           int(t.mission_type))
        sim = self.sim
        verdict = check_item(item, t.mission_type, sim.ne_from_geodetic, sim.home_alt_amsl_m)
        if not verdict.ok:
            self._idle()
            return [_ack(src, verdict.result, t.mission_type),
                    _text(Severity.WARNING, f"Mission upload: {verdict.text}")]
        t.items.append(item)
        t.seq += 1
        t.repeats = 0
        if t.seq < t.count:
            return [self._request(now)]
        whole = check_list(t.items, t.mission_type)
        mtype, count = t.mission_type, t.count
        items = t.items
        self._idle()
        if not whole.ok:
            return [_ack(src, whole.result, mtype),
                    _text(Severity.WARNING, f"Mission upload: {whole.text}")]
        sim.missions.replace(mtype, items)
        self._stored()
        self._last_upload = (src, mtype, count)
        log.debug("%s list of %d items uploaded by %d:%d", mtype.name, count, *src)
        return [_ack(src, MissionResult.ACCEPTED, mtype)]

    # ---------------------------------------------------------------- download
    def _on_mission_request_list(self, msg, src, now) -> list:
        mtype = _stored_type(msg.mission_type)
        if mtype is None:
            return [_ack(src, MissionResult.INVALID, msg.mission_type),
                    _text(Severity.WARNING, f"Mission download: unknown type {msg.mission_type}")]
        if self._busy_with_other(src):
            return self._refuse_busy(src, msg.mission_type, "download")
        count = self.sim.missions.count(mtype)
        if count == 0:  # nothing to send: no transfer to keep open
            self._idle()
        else:
            self._t = _Transfer(TransferState.DOWNLOAD, src, mtype, count, last_wall_s=now)
        return [mavlink.MAVLink_mission_count_message(src[0], src[1], count, int(mtype))]

    def _on_mission_request_int(self, msg, src, now) -> list:
        return self._send_item(msg, src, now, int_form=True)

    def _on_mission_request(self, msg, src, now) -> list:
        return self._send_item(msg, src, now, int_form=False)

    def _send_item(self, msg, src, now, int_form: bool) -> list:
        t = self._t
        mtype = _stored_type(msg.mission_type)
        if self._busy_with_other(src):
            return self._refuse_busy(src, msg.mission_type, "request")
        if mtype is None:
            return [_ack(src, MissionResult.INVALID, msg.mission_type)]
        items = self.sim.missions.items(mtype)
        in_download = t.state is TransferState.DOWNLOAD and t.mission_type is mtype
        if not 0 <= msg.seq < len(items):
            if in_download:
                self._idle()
            return [_ack(src, MissionResult.INVALID_SEQUENCE, mtype),
                    _text(Severity.WARNING, f"Mission download: no item {msg.seq} "
                                            f"(of {len(items)})")]
        if in_download:
            t.last_wall_s = now
        item = items[msg.seq]
        return [self._item_message(item, src, int_form)]

    def _item_message(self, item: MissionItem, dst: tuple[int, int], int_form: bool):
        nav = self.sim.commander.navigator
        current = int(item.mission_type == MissionType.MISSION and nav is not None
                      and nav.current_seq == item.seq)
        if int_form:
            return mavlink.MAVLink_mission_item_int_message(
                dst[0], dst[1], item.seq, item.frame, item.command, current, item.autocontinue,
                item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
                item.mission_type)
        x, y = (item.lat_deg, item.lon_deg) if item.frame in GLOBAL_FRAMES else (item.x, item.y)
        return mavlink.MAVLink_mission_item_message(
            dst[0], dst[1], item.seq, item.frame, item.command, current, item.autocontinue,
            item.param1, item.param2, item.param3, item.param4, x, y, item.z, item.mission_type)

    def _on_mission_ack(self, msg, src, now) -> list:
        t = self._t
        if t.state is TransferState.DOWNLOAD and t.partner == src:
            self._idle()
        return []

    # -------------------------------------------------------------- the others
    def _on_mission_clear_all(self, msg, src, now) -> list:
        value = int(msg.mission_type)
        if value == MissionType.ALL:
            mtype = MissionType.ALL
        else:
            mtype = _stored_type(value)
            if mtype is None:
                return [_ack(src, MissionResult.INVALID, value)]
        if self._t.state is not TransferState.IDLE:
            if self._t.partner != src:
                return self._refuse_busy(src, value, "clear")
            self._idle()
        self.sim.missions.clear(mtype)
        self._stored()
        return [_ack(src, MissionResult.ACCEPTED, value)]

    def _on_mission_set_current(self, msg, src, now) -> list:
        outcome = self.sim.commander.set_mission_current(float(msg.seq))
        out = []
        if outcome.result is not CommandResult.ACCEPTED:
            out.append(_text(Severity.WARNING, outcome.text or "Set current denied"))
            out.append(mission_current(self.sim))  # PX4 answers with the unchanged current
        return out  # accepted: the navigator's MISSION_CURRENT follows with the events

    def _idle(self) -> None:
        self._t = _Transfer()

    def _stored(self) -> None:
        """A list was replaced: the navigator starts the new mission now (its MISSION_CURRENT
        follows the ACK), not at the next control update."""
        nav = self.sim.commander.navigator
        if nav is not None:
            nav.changed()


HANDLED = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
           "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
           "MISSION_SET_CURRENT")
"""The messages :meth:`MissionProtocol.handle` answers."""
