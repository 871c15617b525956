"""A plain pymavlink client of the mission microservice for tests (upload, download, clear),
written from the MAVLink spec — independent of the bridge's own code, so that the bridge's
side is checked by a second implementation."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from tests.gcs import Gcs

NAN = float("nan")
HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_AMSL_M = 488.0


def latlon_of(north_m: float, east_m: float) -> tuple[int, int]:
    """Latitude and longitude × 10⁷ of a point ``north_m``, ``east_m`` from PX4 SITL's home
    (a plain spherical approximation: the tests compare with the bridge's own conversion
    within centimetres over tens of metres)."""
    lat = HOME_LAT_DEG + north_m / 111_194.9266
    lon = HOME_LON_DEG + east_m / (111_194.9266 * math.cos(math.radians(HOME_LAT_DEG)))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


@dataclass(frozen=True)
class Item:
    """The fields of a MISSION_ITEM_INT (seq given by the position in the list)."""

    command: int
    x: int = 0
    y: int = 0
    z: float = 0.0
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    params: tuple[float, float, float, float] = (0.0, NAN, 0.0, NAN)
    current: int = 0
    autocontinue: int = 1

    def message(self, seq: int, mission_type: int):
        return mavlink.MAVLink_mission_item_int_message(
            1, 1, seq, self.frame, self.command, self.current, self.autocontinue,
            *self.params, self.x, self.y, self.z, mission_type)


def waypoint(north_m: float, east_m: float, alt_m: float, hold_s: float = 0.0,
             radius_m: float = NAN, yaw_deg: float = NAN) -> Item:
    x, y = latlon_of(north_m, east_m)
    return Item(mavlink.MAV_CMD_NAV_WAYPOINT, x, y, alt_m, params=(hold_s, radius_m, 0.0, yaw_deg))


def speed(m_s: float) -> Item:
    return Item(mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 0, NAN, mavlink.MAV_FRAME_MISSION,
                (1.0, m_s, -1.0, 0.0))


def mavlink2_gcs(port: int, sysid: int = 255) -> Gcs:
    """A :class:`~tests.gcs.Gcs` that speaks MAVLink 2 (pymavlink's default is MAVLink 1,
    which has no ``mission_type``: fence and rally transfers need MAVLink 2), as system
    ``sysid``."""
    before = os.environ.get("MAVLINK20")
    os.environ["MAVLINK20"] = "1"
    try:
        g = Gcs(port)
    finally:
        if before is None:
            del os.environ["MAVLINK20"]
        else:
            os.environ["MAVLINK20"] = before
    g.mav.srcSystem = sysid
    return g


class MissionClient:
    """Uploads and downloads through a connected :class:`~tests.gcs.Gcs`."""

    def __init__(self, gcs: Gcs) -> None:
        self.gcs = gcs
        self.requests: list = []
        """Every MISSION_REQUEST_INT received during the last upload."""

    def _recv(self, types, timeout_s: float):
        """The next message of ``types`` addressed to this client's system (the bridge sends
        everything to every endpoint: other clients' answers are skipped)."""
        me = self.gcs.mav.srcSystem
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self.gcs.recv(types, max(0.05, left))
            if msg is not None and getattr(msg, "target_system", me) == me:
                return msg

    def upload(self, items: list[Item], mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
               timeout_s: float = 10.0):
        """MISSION_COUNT, then each requested item; returns the vehicle's MISSION_ACK."""
        self.requests = []
        self.gcs.drain()
        self.gcs.mav.mission_count_send(1, 1, len(items), mission_type)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self._recv(["MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_REQUEST"], 1.0)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                return msg
            self.requests.append(msg)
            assert msg.mission_type == mission_type
            self.gcs.conn.mav.send(items[msg.seq].message(msg.seq, mission_type))
        raise TimeoutError("no MISSION_ACK for the upload")

    def download(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
                 timeout_s: float = 10.0) -> list:
        """MISSION_REQUEST_LIST, then MISSION_REQUEST_INT for each; the MISSION_ITEM_INTs."""
        self.gcs.drain()
        self.gcs.mav.mission_request_list_send(1, 1, mission_type)
        count = self._recv("MISSION_COUNT", timeout_s)
        assert count is not None, "no MISSION_COUNT"
        assert count.mission_type == mission_type
        items = []
        for seq in range(count.count):
            self.gcs.mav.mission_request_int_send(1, 1, seq, mission_type)
            item = self._recv("MISSION_ITEM_INT", timeout_s)
            assert item is not None and item.seq == seq, item
            items.append(item)
        self.gcs.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        return items

    def clear(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION):
        self.gcs.drain()
        self.gcs.mav.mission_clear_all_send(1, 1, mission_type)
        return self._recv("MISSION_ACK", 5.0)
