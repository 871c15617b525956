"""The mission microservice, AUTO.MISSION, the geofence, goto and orbit through a real UDP link
to a real bridge process, with a plain pymavlink client (tests/mission_client.py).

One lockstep bridge (empty world, no camera) serves the module: the protocol needs no
simulated time, and the flights step the vehicle's own clock (each setpoint one KS_STEP_S), so
that what is asserted happened at the simulated times and positions the vehicle reports. A
second endpoint, with a client of another system id, checks the one-transfer-at-a-time rule.
"""

from __future__ import annotations

import math
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot import mission_store as ms
from tests.gcs import BridgeProcess, Gcs, free_udp_port
from tests.mission_client import (
    HOME_ALT_AMSL_M,
    Item,
    MissionClient,
    latlon_of,
    mavlink2_gcs,
    speed,
    waypoint,
)

NAN = float("nan")
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
AUTO, LOITER, MISSION_SUB, RTL_SUB, LAND_SUB = 4, 3, 4, 5, 6
POSCTL, ORBIT_SUB = 3, 1


def custom_mode(main: int, sub: int) -> int:
    return main << 16 | sub << 24


@pytest.fixture(scope="module")
def link():
    """(bridge, client A on the first endpoint, client B — system 254 — on a second one)."""
    port_b = free_udp_port()
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera",
                           "--mavlink", f"udpin:127.0.0.1:{port_b}")
    a, b = mavlink2_gcs(bridge.port), mavlink2_gcs(port_b, sysid=254)
    try:
        try:
            a.hello()
            b.hello()
        except TimeoutError:
            raise TimeoutError(f"no heartbeat; bridge output:\n{bridge.stop()}") from None
        yield bridge, a, b
    finally:
        a.close()
        b.close()
        out = bridge.stop()
        assert "Traceback" not in out, out


@pytest.fixture
def gcs(link):
    """Client A on a vehicle reset to the ground with nothing stored, default parameters."""
    _, a, _ = link
    MissionClient(a).clear(mavlink.MAV_MISSION_TYPE_ALL)
    a.reset(3, 0)
    a.drain()
    yield a
    for name, value in (("KS_MISSION_MAX", 500), ("GF_ACTION", 2), ("KS_STEP_S", 0.2)):
        set_param(a, name, value)


def set_param(g: Gcs, name: str, value: float) -> None:
    if name in ("KS_MISSION_MAX", "GF_ACTION"):
        wire, ptype = struct.unpack("<f", struct.pack("<i", int(value)))[0], mavlink.MAV_PARAM_TYPE_INT32
    else:
        wire, ptype = float(value), mavlink.MAV_PARAM_TYPE_REAL32
    g.mav.param_set_send(1, 1, name.encode(), wire, ptype)
    assert g.recv("PARAM_VALUE", 5, condition=f"PARAM_VALUE.param_id=='{name}'") is not None


def texts(step: dict) -> list[str]:
    return [t.text for t in step.get("STATUSTEXT", [])]


def modes(step: dict) -> list[int]:
    """The custom modes of the autopilot's HEARTBEATs in a reply (a mode change's, or the 1 Hz
    wall-clock ones that arrived between steps)."""
    return [h.custom_mode for h in step.get("HEARTBEAT", []) if h.get_srcComponent() == 1]


MISSION_ITEMS = [Item(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 4.0), waypoint(8, 0, 4), speed(4.0),
                 waypoint(8, 8, 4, radius_m=1.0), waypoint(0, 8, 6, hold_s=1.0),
                 Item(mavlink.MAV_CMD_NAV_LAND)]
"""Take off here to 4 m, north 8 m, 4 m/s from there, east 8 m (radius 1 m), back south to
6 m with a 1 s hold, land there."""


# ---------------------------------------------------------------------------- the protocol
def test_the_simulation_core_enums_are_the_dialect_s_numbers():
    for enum_cls, prefix in ((ms.MissionResult, "MAV_MISSION_"), (ms.MissionState, "MISSION_STATE_"),
                             (ms.MissionType, "MAV_MISSION_TYPE_"), (ms.MissionFrame, "MAV_FRAME_"),
                             (ms.MissionCommand, "MAV_CMD_")):
        for member in enum_cls:
            assert getattr(mavlink, prefix + member.name) == member.value, (enum_cls, member)


@pytest.mark.parametrize("mission_type,items", [
    (MISSION, MISSION_ITEMS),
    (FENCE, [Item(mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, *latlon_of(n, e), 0.0,
                  mavlink.MAV_FRAME_GLOBAL_INT, (4.0, 0.0, 0.0, 0.0))
             for n, e in ((-20, -20), (-20, 20), (20, 20), (20, -20))]
     + [Item(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, *latlon_of(5, 5), 0.0,
             mavlink.MAV_FRAME_GLOBAL_INT, (2.5, 0.0, 0.0, 0.0))]),
    (RALLY, [Item(mavlink.MAV_CMD_NAV_RALLY_POINT, *latlon_of(-3, 4), 10.0)]),
], ids=["mission", "fence", "rally"])
def test_upload_then_download_returns_what_was_uploaded(gcs, mission_type, items):
    client = MissionClient(gcs)
    ack = client.upload(items, mission_type)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == mission_type
    assert [(r.get_type(), r.seq) for r in client.requests] == \
        [("MISSION_REQUEST_INT", k) for k in range(len(items))]
    down = client.download(mission_type)
    assert len(down) == len(items)
    for seq, (sent, got) in enumerate(zip(items, down)):
        want = sent.message(seq, mission_type)
        for f in ("seq", "frame", "command", "autocontinue", "x", "y", "mission_type"):
            assert getattr(got, f) == getattr(want, f), (seq, f)
        for f in ("param1", "param2", "param3", "param4", "z"):
            a, b = getattr(got, f), getattr(want, f)
            assert (a != a and b != b) or a == pytest.approx(b), (seq, f)
    assert [d.current for d in down] == ([1] + [0] * (len(items) - 1) if mission_type == MISSION
                                         else [0] * len(items))
    for other in {MISSION, FENCE, RALLY} - {mission_type}:
        assert client.download(other) == []


far_lat, far_lon = latlon_of(20_000, 0)


@pytest.mark.parametrize("bad,result", [
    (Item(mavlink.MAV_CMD_DO_SET_SERVO, 0, 0, 0.0, mavlink.MAV_FRAME_MISSION), "UNSUPPORTED"),
    (Item(mavlink.MAV_CMD_NAV_WAYPOINT, 10, 10, 5.0, mavlink.MAV_FRAME_LOCAL_NED), "UNSUPPORTED_FRAME"),
    (Item(mavlink.MAV_CMD_NAV_WAYPOINT, *latlon_of(1, 1), 5.0, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
     "UNSUPPORTED_FRAME"),
    (Item(mavlink.MAV_CMD_NAV_WAYPOINT, 950_000_000, 85_455_940, 5.0), "INVALID_PARAM5_X"),
    (Item(mavlink.MAV_CMD_NAV_WAYPOINT, 473_977_420, 1_900_000_000, 5.0), "INVALID_PARAM6_Y"),
    (Item(mavlink.MAV_CMD_NAV_WAYPOINT, far_lat, far_lon, 5.0), "INVALID_PARAM5_X"),
    (Item(mavlink.MAV_CMD_NAV_WAYPOINT, *latlon_of(5, 0), NAN), "INVALID_PARAM7"),
    (Item(mavlink.MAV_CMD_NAV_WAYPOINT, *latlon_of(5, 0), -3.0), "INVALID_PARAM7"),
    (Item(mavlink.MAV_CMD_NAV_WAYPOINT, *latlon_of(5, 0), 5.0, params=(-1.0, NAN, 0, NAN)),
     "INVALID_PARAM1"),
    (Item(mavlink.MAV_CMD_NAV_LOITER_TIME, *latlon_of(5, 0), 5.0, params=(NAN, 0, 0, NAN)),
     "INVALID_PARAM1"),
    (Item(mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 0, NAN, mavlink.MAV_FRAME_MISSION, (1.0, -7.0, -1, 0)),
     "INVALID_PARAM2"),
    (Item(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0.1), "INVALID_PARAM7"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_a_bad_item_is_refused_with_its_result_and_the_stored_mission_stays(gcs, bad, result):
    client = MissionClient(gcs)
    assert client.upload(MISSION_ITEMS).type == mavlink.MAV_MISSION_ACCEPTED
    ack = client.upload([waypoint(3, 0, 5), bad])
    assert ack.type == getattr(mavlink, "MAV_MISSION_" + result)
    assert [r.seq for r in client.requests] == [0, 1]  # refused on arrival, nothing asked after
    text = gcs.recv("STATUSTEXT", 2.0)
    assert text is not None and text.text.startswith("Mission upload: item 1"), text
    assert [d.command for d in client.download()] == [i.command for i in MISSION_ITEMS]


def test_more_items_than_ks_mission_max_is_no_space(gcs):
    set_param(gcs, "KS_MISSION_MAX", 3)
    client = MissionClient(gcs)
    ack = client.upload([waypoint(k, 0, 5) for k in range(4)])
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE and client.requests == []
    assert client.upload([waypoint(k, 0, 5) for k in range(3)]).type == mavlink.MAV_MISSION_ACCEPTED


def test_fence_polygons_must_have_their_vertices(gcs):
    client = MissionClient(gcs)

    def vertex(n, e, count):
        return Item(mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, *latlon_of(n, e), 0.0,
                    mavlink.MAV_FRAME_GLOBAL_INT, (count, 0.0, 0.0, 0.0))
    two = [vertex(0, 0, 2), vertex(0, 5, 2)]
    assert client.upload(two, FENCE).type == mavlink.MAV_MISSION_INVALID_PARAM1
    short = [vertex(0, 0, 4), vertex(0, 5, 4), vertex(5, 5, 4)]
    assert client.upload(short, FENCE).type == mavlink.MAV_MISSION_INVALID
    circle = Item(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, *latlon_of(0, 0), 0.0,
                  mavlink.MAV_FRAME_GLOBAL_INT, (0.0, 0.0, 0.0, 0.0))
    assert client.upload([circle], FENCE).type == mavlink.MAV_MISSION_INVALID_PARAM1
    assert client.download(FENCE) == []  # none of them was stored


def test_an_unanswered_request_is_repeated_then_the_upload_is_cancelled(gcs):
    client = MissionClient(gcs)
    items = [waypoint(3, 0, 5), waypoint(6, 0, 5)]
    # a lost item: the vehicle asks again, and the answer to the repeat completes the upload
    gcs.drain()
    gcs.mav.mission_count_send(1, 1, 2, MISSION)
    seen = []
    ack = None
    deadline = time.monotonic() + 10
    while ack is None and time.monotonic() < deadline:
        msg = client._recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 2.0)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            ack = msg
            break
        seen.append(msg.seq)
        if seen.count(msg.seq) == 2 or msg.seq == 0:  # seq 1's first request is "lost"
            gcs.conn.mav.send(items[msg.seq].message(msg.seq, MISSION))
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED and seen == [0, 1, 1]
    # no answer at all: 1 + 5 requests of item 1, about 0.5 s apart, then OPERATION_CANCELLED
    gcs.mav.mission_count_send(1, 1, 2, MISSION)
    times, ack = [], None
    deadline = time.monotonic() + 15
    while ack is None and time.monotonic() < deadline:
        msg = client._recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 2.0)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            ack = msg
        elif msg.seq == 0:
            gcs.conn.mav.send(items[0].message(0, MISSION))
        else:
            times.append(time.monotonic())
    assert ack is not None and ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert len(times) == 6
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert min(gaps) > 0.3, gaps
    text = gcs.recv("STATUSTEXT", 2.0)
    assert text is not None and "cancelled" in text.text
    assert len(client.download()) == 2  # the first upload's mission is still stored


def test_a_second_system_is_refused_while_a_transfer_runs(link, gcs):
    _, a, b = link
    ca, cb = MissionClient(a), MissionClient(b)
    a.mav.mission_count_send(1, 1, 2, MISSION)
    first = ca._recv("MISSION_REQUEST_INT", 5.0)
    assert first is not None and first.seq == 0 and first.target_system == 255
    b.drain()
    b.mav.mission_count_send(1, 1, 1, MISSION)
    refused = cb._recv("MISSION_ACK", 5.0)
    assert refused.type == mavlink.MAV_MISSION_DENIED and refused.target_system == 254
    assert "busy with 255:190" in b.recv("STATUSTEXT", 2.0).text
    for send in (lambda: b.mav.mission_clear_all_send(1, 1, MISSION),
                 lambda: b.mav.mission_request_list_send(1, 1, MISSION)):
        send()
        assert cb._recv("MISSION_ACK", 5.0).type == mavlink.MAV_MISSION_DENIED
    items = [waypoint(3, 0, 5), waypoint(6, 0, 5)]
    a.conn.mav.send(items[0].message(0, MISSION))
    nxt = ca._recv("MISSION_REQUEST_INT", 5.0)
    assert nxt.seq == 1
    a.conn.mav.send(items[1].message(1, MISSION))
    assert ca._recv("MISSION_ACK", 5.0).type == mavlink.MAV_MISSION_ACCEPTED
    assert len(cb.download()) == 2  # B may talk now


def test_set_current_and_clear(gcs):
    client = MissionClient(gcs)
    assert client.upload(MISSION_ITEMS).type == mavlink.MAV_MISSION_ACCEPTED
    gcs.mav.mission_set_current_send(1, 1, 2)
    cur = gcs.recv("MISSION_CURRENT", 5.0, condition="MISSION_CURRENT.seq==2")
    assert cur is not None and cur.total == len(MISSION_ITEMS)
    assert cur.mission_state == mavlink.MISSION_STATE_NOT_STARTED
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 7).result == mavlink.MAV_RESULT_DENIED
    assert "no item 7" in gcs.recv("STATUSTEXT", 5.0).text
    gcs.mav.mission_set_current_send(1, 1, 9)
    assert "no item 9" in gcs.recv("STATUSTEXT", 5.0).text
    assert gcs.recv("MISSION_CURRENT", 5.0).seq == 2  # unchanged
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("MISSION_CURRENT", 5.0).seq == 0
    ack = client.clear(MISSION)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == MISSION
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT).result == 0
    cur = gcs.recv("MISSION_CURRENT", 5.0)
    assert (cur.total, cur.mission_state) == (65535, mavlink.MISSION_STATE_NO_MISSION)
    assert client.download() == []


# ------------------------------------------------------------------------------- flights
def steps_until(g: Gcs, done, max_steps: int, **kw) -> list[dict]:
    """Step the lockstep vehicle until ``done(step_reply)``; every reply."""
    replies = []
    for _ in range(max_steps):
        replies.append(g.step(**kw))
        if done(replies[-1]):
            return replies
    raise AssertionError(f"not done after {max_steps} steps")


def test_a_mission_is_flown_item_by_item_in_order(gcs):
    """MISSION_START arms and flies; each item is reached in order at its place (on the
    vehicle's reported LOCAL_POSITION_NED, one control update per step), the DO_CHANGE_SPEED
    speed is flown, the hold lasts its second of simulated time, and the landing ends it."""
    set_param(gcs, "KS_STEP_S", 0.025)
    assert MissionClient(gcs).upload(MISSION_ITEMS).type == mavlink.MAV_MISSION_ACCEPTED
    ack = gcs.command(mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    reached: list[tuple[int, float, tuple, float]] = []
    leg3: list[tuple[float, float]] = []  # (time, speed) flying to item 3, after item 2's 4 m/s
    for reply in steps_until(gcs, lambda r: any(m.seq == 5 for m in r.get("MISSION_ITEM_REACHED", [])),
                             2400):
        p = reply["LOCAL_POSITION_NED"][-1]
        t = reply["SYSTEM_TIME"][-1].time_boot_ms / 1000
        if reached and reached[-1][0] == 2:
            leg3.append((t, math.hypot(p.vx, p.vy)))
        for m in reply.get("MISSION_ITEM_REACHED", []):
            reached.append((m.seq, t, (p.x, p.y, p.z), reply["ATTITUDE"][-1].yaw))
    assert [r[0] for r in reached] == [0, 1, 2, 3, 4, 5]
    at = {r[0]: r for r in reached}
    x, y, z = at[0][2]
    assert math.hypot(x, y) < 0.3 and abs(-z - 4.0) <= 0.8  # straight up
    slack = 0.2  # the approximate placement of the test's waypoints, and one control update
    for seq, (n, e, alt), radius in ((1, (8, 0, 4), 2.0), (3, (8, 8, 4), 1.0), (4, (0, 8, 6), 2.0)):
        x, y, z = at[seq][2]
        assert math.hypot(x - n, y - e) <= radius + slack, (seq, x, y)
        assert abs(-z - alt) <= 0.8 + slack, (seq, z)
    # heading toward the waypoint: from where item 3 was reached to item 4 (after its hold)
    x3, y3, _ = at[3][2]
    bearing = math.atan2(8.0 - y3, 0.0 - x3)
    assert abs((at[4][3] - bearing + math.pi) % (2 * math.pi) - math.pi) < math.radians(3)
    # the turn's first second still carries leg 1's 5 m/s (MPC_XY_CRUISE); then 4 m/s
    cruise = max(v for t, v in leg3 if t >= leg3[0][0] + 1.0)
    assert 3.6 < cruise < 4.6
    x, y, z = at[5][2]
    assert abs(z) < 0.1 and math.hypot(x, y - 8) < 2.2  # landed where item 4 left it
    assert at[4][1] - at[3][1] > 1.0  # item 4's hold of 1 s (simulated) is in there
    final = gcs.step()
    cur = final["MISSION_CURRENT"][-1]
    assert cur.mission_state == mavlink.MISSION_STATE_COMPLETE and cur.seq == 5


def test_a_return_item_ends_the_mission_in_rtl(gcs):
    items = [waypoint(4, 0, 3), Item(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0.0,
                                     mavlink.MAV_FRAME_MISSION)]
    assert MissionClient(gcs).upload(items).type == mavlink.MAV_MISSION_ACCEPTED
    gcs.reset(3, 1)
    assert gcs.set_mode(AUTO, MISSION_SUB).result == mavlink.MAV_RESULT_ACCEPTED
    replies = steps_until(gcs, lambda r: custom_mode(AUTO, RTL_SUB) in modes(r), 100)
    assert [m.seq for r in replies for m in r.get("MISSION_ITEM_REACHED", [])] == [0, 1]
    assert replies[-1]["MISSION_CURRENT"][-1].mission_state == mavlink.MISSION_STATE_COMPLETE


def test_the_hold_time_is_simulated_time(gcs):
    set_param(gcs, "KS_STEP_S", 0.05)
    items = [waypoint(0, 0, 3, hold_s=2.0), waypoint(0, 3, 3)]
    assert MissionClient(gcs).upload(items).type == mavlink.MAV_MISSION_ACCEPTED
    gcs.reset(3, 1)  # hovering at 1.5 m over home
    assert gcs.set_mode(AUTO, MISSION_SUB).result == mavlink.MAV_RESULT_ACCEPTED
    arrived = done = None
    for reply in steps_until(gcs, lambda r: any(m.seq == 0 for m in r.get("MISSION_ITEM_REACHED", [])),
                             400):
        p = reply["LOCAL_POSITION_NED"][-1]
        t = reply["SYSTEM_TIME"][-1].time_boot_ms / 1000
        if arrived is None and abs(-p.z - 3) <= 0.8:
            arrived = t
        done = t
    assert done - arrived == pytest.approx(2.0, abs=0.11)


@pytest.mark.parametrize("action,mode", [(2, custom_mode(AUTO, LOITER)), (5, custom_mode(AUTO, LAND_SUB)),
                                         (3, custom_mode(AUTO, RTL_SUB))],
                         ids=["hold", "land", "return"])
def test_a_fence_breach_triggers_gf_action(gcs, action, mode):
    set_param(gcs, "GF_ACTION", action)
    fence = [Item(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, *latlon_of(0, 0), 0.0,
                  mavlink.MAV_FRAME_GLOBAL_INT, (6.0, 0.0, 0.0, 0.0))]
    assert MissionClient(gcs).upload(fence, FENCE).type == mavlink.MAV_MISSION_ACCEPTED
    gcs.reset(3, 2)  # hovering in OFFBOARD at home
    replies = steps_until(gcs, lambda r: mode in modes(r), 60, vx=2.0)
    said = [t for r in replies for t in texts(r) if t.startswith("Geofence breached")]
    assert said and "outside the inclusion zones" in said[0], said
    p = replies[-1]["LOCAL_POSITION_NED"][-1]
    assert 6.0 <= p.x <= 6.0 + 2.0 * 0.2 + 0.1, p.x  # within one step of the fence


def test_a_fence_warning_only_says_so(gcs):
    set_param(gcs, "GF_ACTION", 1)
    zone = [Item(mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, *latlon_of(n, e), 0.0,
                 mavlink.MAV_FRAME_GLOBAL_INT, (4.0, 0.0, 0.0, 0.0))
            for n, e in ((3, -2), (3, 2), (5, 2), (5, -2))]
    assert MissionClient(gcs).upload(zone, FENCE).type == mavlink.MAV_MISSION_ACCEPTED
    gcs.reset(3, 2)
    replies = steps_until(gcs, lambda r: any(t.startswith("Geofence") for t in texts(r)), 30, vx=2.0)
    assert "inside an exclusion zone" in texts(replies[-1])[-1]
    assert 3.0 <= replies[-1]["LOCAL_POSITION_NED"][-1].x <= 3.6
    more = [gcs.step(vx=2.0) for _ in range(5)]
    assert all(m == custom_mode(6, 0) for r in more for m in modes(r))  # a warning only


def autopilot_heartbeat(g: Gcs, timeout_s: float = 3.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        hb = g.recv("HEARTBEAT", 1.0)
        if hb is not None and hb.get_srcComponent() == 1:
            return hb
    raise TimeoutError("no autopilot HEARTBEAT")


def command_int(g: Gcs, command: int, params, x: int, y: int, z: float,
                frame: int = mavlink.MAV_FRAME_GLOBAL_INT):
    g.mav.command_int_send(1, 1, frame, command, 0, 0, *params, x, y, z)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        ack = g.recv("COMMAND_ACK", 1.0)
        if ack is not None and ack.command == command:
            return ack
    raise TimeoutError("no COMMAND_ACK")


def test_orbit_holds_its_radius(gcs):
    """DO_ORBIT as MAVSDK sends it (COMMAND_INT, default frame, AMSL altitude): the vehicle
    approaches the circle, then circles clockwise at the speed, nose to the centre, within
    0.5 m of the radius for a whole turn."""
    gcs.reset(3, 1)
    x, y = latlon_of(6.0, 0.0)
    ack = command_int(gcs, mavlink.MAV_CMD_DO_ORBIT, (5.0, 2.0, 0.0, NAN), x, y,
                      HOME_ALT_AMSL_M + 3.0, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert autopilot_heartbeat(gcs).custom_mode == custom_mode(POSCTL, ORBIT_SUB)
    steps_until(gcs, lambda r: abs(math.hypot(r["LOCAL_POSITION_NED"][-1].x - 6.0,
                                              r["LOCAL_POSITION_NED"][-1].y) - 5.0) < 0.3, 100)
    for _ in range(15):  # settle on the circle
        gcs.step()
    angles, radii, speeds, aims = [], [], [], []
    for _ in range(80):  # 16 s: one turn at 2 m/s is 15.7 s
        r = gcs.step()
        p, a = r["LOCAL_POSITION_NED"][-1], r["ATTITUDE"][-1]
        dn, de = p.x - 6.0, p.y
        radii.append(math.hypot(dn, de))
        speeds.append(math.hypot(p.vx, p.vy))
        angles.append(math.atan2(de, dn))
        to_center = math.atan2(-de, -dn)
        aims.append(abs((a.yaw - to_center + math.pi) % (2 * math.pi) - math.pi))
        assert abs(-p.z - 3.0) < 0.3
    assert max(abs(r - 5.0) for r in radii) < 0.5, (min(radii), max(radii))
    swept = sum((b - a + math.pi) % (2 * math.pi) - math.pi for a, b in zip(angles, angles[1:]))
    assert swept > math.radians(330)  # clockwise seen from above: the bearing grows
    assert 1.7 < sum(speeds) / len(speeds) < 2.4
    assert max(aims) < math.radians(10)


def test_reposition_flies_to_the_point_and_holds(gcs):
    gcs.reset(3, 2)  # from OFFBOARD, as MAVSDK's goto_location after offboard
    x, y = latlon_of(0.0, 12.0)
    ack = command_int(gcs, mavlink.MAV_CMD_DO_REPOSITION,
                      (-1.0, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.radians(90)),
                      x, y, HOME_ALT_AMSL_M + 4.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    replies = [gcs.step() for _ in range(50)]  # 10 s
    assert custom_mode(AUTO, LOITER) in [m for r in replies for m in modes(r)]
    p, a = replies[-1]["LOCAL_POSITION_NED"][-1], replies[-1]["ATTITUDE"][-1]
    assert math.hypot(p.x, p.y - 12.0) < 0.3 and abs(-p.z - 4.0) < 0.3
    assert math.hypot(p.vx, p.vy) < 0.2 and abs(a.yaw - math.radians(90)) < math.radians(3)
    top = max(math.hypot(r["LOCAL_POSITION_NED"][-1].vx, r["LOCAL_POSITION_NED"][-1].vy)
              for r in replies)
    assert 4.0 < top <= 5.3  # MPC_XY_CRUISE, not a jump at the controller's limit


def test_bad_mission_goto_and_orbit_commands_are_refused(gcs):
    denied = mavlink.MAV_RESULT_DENIED
    assert gcs.command(mavlink.MAV_CMD_MISSION_START).result == denied  # no mission
    assert gcs.set_mode(AUTO, MISSION_SUB).result == denied
    x, y = latlon_of(5.0, 0.0)
    assert command_int(gcs, mavlink.MAV_CMD_DO_ORBIT, (5.0, 1.0, 0.0, NAN), x, y, NAN).result == denied
    assert command_int(gcs, mavlink.MAV_CMD_DO_REPOSITION, (NAN, 1, 0, NAN), x, y,
                       HOME_ALT_AMSL_M + 3).result == denied  # on the ground
    gcs.reset(3, 1)
    for params, z in (((5.0, 1.0, 9.0, NAN), NAN), ((math.inf, 1.0, 0.0, NAN), NAN),
                      ((5.0, 1.0, 0.0, NAN), HOME_ALT_AMSL_M - 10.0)):
        assert command_int(gcs, mavlink.MAV_CMD_DO_ORBIT, params, x, y, z).result == denied
    assert command_int(gcs, mavlink.MAV_CMD_DO_REPOSITION, (NAN, 1, 0, NAN), 999_000_000, y,
                       HOME_ALT_AMSL_M + 3).result == denied
    assert command_int(gcs, mavlink.MAV_CMD_DO_REPOSITION, (NAN, 0, 0, NAN), x, y,
                       HOME_ALT_AMSL_M + 3).result == mavlink.MAV_RESULT_ACCEPTED  # in Hold
    gcs.reset(3, 2)
    assert command_int(gcs, mavlink.MAV_CMD_DO_REPOSITION, (NAN, 0, 0, NAN), x, y,
                       HOME_ALT_AMSL_M + 3).result == denied  # OFFBOARD, CHANGE_MODE unset
    assert gcs.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, -5).result == denied
