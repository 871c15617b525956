"""Lockstep clock: one setpoint = one step; step replies; determinism; sim reset; collisions."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from tests.gcs import BridgeProcess, Gcs, position, velocity, yaw, wrap

OFFBOARD = 6
AUTO, LOITER = 4, 3


def test_step_reply_contents_and_sim_time(lockstep_bridge):
    _, gcs = lockstep_bridge
    ack, first = gcs.reset(seed=5, start=2)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert ack.result_param2 == 5
    t0 = first["SYSTEM_TIME"][-1].time_boot_ms
    for k in range(1, 4):
        reply = gcs.step(0.0, 0.0, 0.0)
        for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                     "ALTITUDE", "EXTENDED_SYS_STATE", "CAMERA_IMAGE_CAPTURED",
                     "DATA_TRANSMISSION_HANDSHAKE", "ENCAPSULATED_DATA", "SYSTEM_TIME"):
            assert name in reply, name
        # one step = KS_STEP_S = 0.2 s of simulated time
        assert reply["SYSTEM_TIME"][-1].time_boot_ms - t0 == 200 * k
        assert len(reply["CAMERA_IMAGE_CAPTURED"]) == 2  # depth and RGB


def test_streams_turned_off_leave_the_step_reply(lockstep_bridge):
    """SET_MESSAGE_INTERVAL −1 turns a telemetry message out of the step reply (the frames and
    the end-of-step marker stay); interval 0 brings it back."""
    _, gcs = lockstep_bridge
    gcs.reset(seed=2, start=2)
    off = (mavlink.MAVLINK_MSG_ID_ALTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
    try:
        for mid in off:
            assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1).result == \
                mavlink.MAV_RESULT_ACCEPTED
        for _ in range(2):
            reply = gcs.step(0.0, 0.0, 0.0)
            assert "ALTITUDE" not in reply and "ATTITUDE_QUATERNION" not in reply
            for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                         "EXTENDED_SYS_STATE", "ENCAPSULATED_DATA", "SYSTEM_TIME"):
                assert name in reply, name
            assert len(reply["CAMERA_IMAGE_CAPTURED"]) == 2
    finally:
        for mid in off:
            assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 0).result == \
                mavlink.MAV_RESULT_ACCEPTED
    reply = gcs.step(0.0, 0.0, 0.0)
    assert "ALTITUDE" in reply and "ATTITUDE_QUATERNION" in reply


def test_time_stands_still_without_setpoints(lockstep_bridge):
    _, gcs = lockstep_bridge
    _, first = gcs.reset(seed=1, start=1)
    t0 = first["SYSTEM_TIME"][-1].time_boot_ms
    hb = gcs.recv("HEARTBEAT", timeout_s=3.0, condition="HEARTBEAT.get_srcComponent()==1")
    assert hb is not None  # wall-clock heartbeats keep the link alive
    reply = gcs.step()
    assert reply["SYSTEM_TIME"][-1].time_boot_ms - t0 == 200


def _fly(port: int, seed: int, n: int) -> list[tuple]:
    gcs = Gcs(port)
    try:
        gcs.hello()
        gcs.reset(seed=seed, start=2)
        trace = []
        for k in range(n):
            r = gcs.step(1.0, 0.3 * math.sin(k / 3), -0.2, 0.3, frame=mavlink.MAV_FRAME_BODY_OFFSET_NED)
            lp = r["LOCAL_POSITION_NED"][-1]
            att = r["ATTITUDE"][-1]
            crc = [m.file_url for m in r["CAMERA_IMAGE_CAPTURED"]]
            trace.append((lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz, att.roll, att.pitch, att.yaw,
                          [u.split("&crc=")[1] for u in crc]))
        return trace
    finally:
        gcs.close()


def test_lockstep_is_deterministic_for_a_seed():
    a = BridgeProcess("--world", "simple", "--clock", "lockstep", "--seed", "11")
    b = BridgeProcess("--world", "simple", "--clock", "lockstep", "--seed", "11")
    try:
        run_a = _fly(a.port, 42, 15)
        run_b = _fly(b.port, 42, 15)
        # and on the same bridge, a second episode with the same seed repeats exactly
        run_a2 = _fly(a.port, 42, 15)
        run_c = _fly(b.port, 43, 15)
    finally:
        a.stop()
        b.stop()
    assert run_a == run_b
    assert run_a == run_a2
    assert [t[9] for t in run_a] != [t[9] for t in run_c]  # another seed → another world/frames


def test_offboard_velocity_tracking_in_lockstep(lockstep_bridge):
    _, gcs = lockstep_bridge
    gcs.reset(seed=1, start=2)
    for _ in range(15):  # 3 s at 1 m/s north
        r = gcs.step(1.0, 0.0, 0.0)
    vx, vy, vz = velocity(r)
    assert abs(vx - 1.0) < 0.08 and abs(vy) < 0.08 and abs(vz) < 0.08
    for _ in range(20):  # yaw at pi/6 for 4 s
        r = gcs.step(0.0, 0.0, 0.0, math.pi / 6)
    y0 = yaw(r)
    r = gcs.step(0.0, 0.0, 0.0, math.pi / 6)
    assert abs(wrap(yaw(r) - y0) - math.pi / 6 * 0.2) < 0.02


def test_reset_repositions_and_clears_crash(lockstep_bridge):
    _, gcs = lockstep_bridge
    _, first = gcs.reset(seed=9, start=2)
    start = position(first)
    assert start[2] < -1.0  # hovering at the world's start altitude
    # fly forward and down into the ground → ground collision
    crashed = None
    for _ in range(40):
        r = gcs.step(0.0, 0.0, 1.5)
        if "COLLISION" in r:
            crashed = r
            break
    assert crashed is not None, "no collision reported when flying into the ground"
    assert crashed["COLLISION"][-1].id == 0
    hb = gcs.recv("HEARTBEAT", timeout_s=3, condition="HEARTBEAT.get_srcComponent()==1")
    assert hb.system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # crashed: arming is refused until reset, and COLLISION repeats in every step reply
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_DENIED
    assert "COLLISION" in gcs.step()
    ack, again = gcs.reset(seed=9, start=2)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert max(abs(a - b) for a, b in zip(position(again), start)) < 1e-3
    assert "COLLISION" not in gcs.step()


def test_collision_with_an_obstacle_in_a_world_file(tmp_path):
    world = tmp_path / "wall.toml"
    world.write_text(
        """
name = "wall"
[start]
position_ned_m = [0.0, 0.0, -1.5]
yaw_deg = 0.0
[person]
behaviour = "none"
[[obstacles]]
kind = "box"
name = "wall ahead"
position_ne_m = [6.0, 0.0]
size_m = [0.5, 8.0, 4.0]
"""
    )
    bridge = BridgeProcess("--world", str(world), "--clock", "lockstep")
    gcs = Gcs(bridge.port)
    try:
        gcs.hello()
        gcs.reset(seed=0, start=2)
        hit = None
        for k in range(60):
            r = gcs.step(1.5, 0.0, 0.0, frame=mavlink.MAV_FRAME_BODY_OFFSET_NED)
            if "COLLISION" in r:
                hit = (k, r)
                break
        assert hit is not None
        k, r = hit
        assert r["COLLISION"][-1].id == 1  # first obstacle of the file
        x = position(r)[0]
        assert 5.0 < x < 6.0  # stopped at the wall's near face (5.75 m) minus the vehicle radius
        texts = [m.text for m in r.get("STATUSTEXT", [])]
        assert any("Collision" in t for t in texts)
    finally:
        gcs.close()
        bridge.stop()
