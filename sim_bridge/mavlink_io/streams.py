"""Which telemetry goes out when, built from the simulation (docs/mavlink.md, "Telemetry").

:class:`MessageStreams` keeps each message's interval (PX4's defaults, changed by
SET_MESSAGE_INTERVAL) and when it was last sent, on the simulated clock; :func:`build` makes a
message from a :class:`~sim_bridge.simulation.Simulation` now, stamped with its one clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot.mission_store import MissionType
from sim_bridge.mavlink_io import telemetry as tm
from sim_bridge.mavlink_io.mission_protocol import mission_current
from sim_bridge.simulation import Simulation

SIM_EPOCH_US = 1_767_225_600_000_000
"""Simulated UTC starts here (2026-01-01T00:00:00Z), µs since the Unix epoch."""

DEFAULT_INTERVALS_S: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.05,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.05,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.05,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 0.1,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 0.5,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
"""Message id → default interval in real time, simulated seconds. (PX4 streams
MISSION_CURRENT at 1 Hz with or without a mission; in lockstep it joins the step reply only
when a mission is stored, see :data:`MISSION_STEP_REPLY_ID`.)"""
STEP_REPLY_IDS = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_ALTITUDE,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
)
"""The telemetry of a step reply, in order (a stream turned off is left out)."""
MISSION_STEP_REPLY_ID = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
"""Follows the step reply's telemetry while a mission is stored (unless turned off)."""
REQUESTABLE_ONCE = (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
"""Messages MAV_CMD_REQUEST_MESSAGE may ask for besides the streamed ones."""
MIN_INTERVAL_S = 0.005
"""The shortest interval SET_MESSAGE_INTERVAL can set, s."""
COLLISION_RESEND_S = 1.0
"""Real time: a crashed vehicle repeats COLLISION this often, simulated s."""


def build(mid: int, sim: Simulation, sysid: int):
    """Message ``mid`` now, stamped with the simulation's clock (``time_s``: since boot, never
    reset), not the vehicle's episode time (which restarts at every reset). KeyError for an id
    that is not built here."""
    t = sim.time_s
    builder = _STATE_BUILDERS.get(mid)
    if builder is not None:
        return builder(sim.vehicle.state, t)
    cmd = sim.commander
    if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        return tm.extended_sys_state(cmd)
    if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
        return tm.sys_status(cmd, sim.battery, cmd.prearm_ok(sim.view()) is None)
    if mid == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
        return tm.battery_status(sim.battery, cmd.armed)
    if mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
        return tm.home_position(t)
    if mid == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
        return tm.system_time(t, SIM_EPOCH_US)
    if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return tm.autopilot_version(sysid)
    if mid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
        return mission_current(sim)
    raise KeyError(mid)


_STATE_BUILDERS = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: tm.attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: tm.attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: tm.local_position_ned,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: tm.global_position_int,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: tm.altitude,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: tm.gps_raw_int,
}
"""Builders from the vehicle state and the clock."""


class IntervalError(ValueError):
    """A SET_MESSAGE_INTERVAL the bridge refuses (the text is the STATUSTEXT)."""


@dataclass
class MessageStreams:
    """Telemetry intervals and the last time each message went out (simulated s)."""

    intervals_s: dict[int, float] = field(default_factory=lambda: dict(DEFAULT_INTERVALS_S))
    """Message id → interval, s; ``math.inf``: turned off (also out of the step reply)."""
    last_sent_s: dict[int, float] = field(default_factory=dict)
    """Message id → simulated time it was last streamed, s (−1: COLLISION)."""

    def streamed(self, mid: int) -> bool:
        """``mid`` is a stream (SET_MESSAGE_INTERVAL and REQUEST_MESSAGE may name it)."""
        return mid in DEFAULT_INTERVALS_S

    def set_interval(self, mid: int, interval_us: float) -> None:
        """SET_MESSAGE_INTERVAL: −1 off, 0 the default, else ``interval_us`` µs (at least
        :data:`MIN_INTERVAL_S`). ``mid`` must be :meth:`streamed`; IntervalError if
        ``interval_us`` is another negative value."""
        if interval_us == -1:
            self.intervals_s[mid] = math.inf
        elif interval_us == 0:
            self.intervals_s[mid] = DEFAULT_INTERVALS_S[mid]
        elif interval_us < 0:
            raise IntervalError("Message interval: negative")
        else:
            self.intervals_s[mid] = max(interval_us * 1e-6, MIN_INTERVAL_S)

    def step_reply_ids(self, sim: Simulation | None = None) -> list[int]:
        """The step reply's telemetry ids, in order, without those turned off; with ``sim``,
        MISSION_CURRENT last while ``sim`` stores a mission."""
        intervals = self.intervals_s
        ids = [mid for mid in STEP_REPLY_IDS if intervals[mid] != math.inf]
        if sim is not None and sim.missions.count(MissionType.MISSION) \
                and intervals[MISSION_STEP_REPLY_ID] != math.inf:
            ids.append(MISSION_STEP_REPLY_ID)
        return ids

    def due(self, now_s: float) -> list[int]:
        """The streams due at ``now_s`` (marked as sent)."""
        due = []
        last_sent = self.last_sent_s
        for mid, interval in self.intervals_s.items():
            if interval == math.inf:
                continue
            if now_s - last_sent.get(mid, -math.inf) >= interval - 1e-9:
                last_sent[mid] = now_s
                due.append(mid)
        return due

    def collision_due(self, now_s: float) -> bool:
        """A crashed vehicle's COLLISION repeat is due at ``now_s`` (marked as sent)."""
        if now_s - self.last_sent_s.get(-1, -math.inf) >= COLLISION_RESEND_S:
            self.last_sent_s[-1] = now_s
            return True
        return False
