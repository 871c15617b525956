"""One simulated clock (docs/mavlink.md, "Clocks and lockstep"): every timestamp on the wire
— time_boot_ms, time_usec, SYSTEM_TIME, CAMERA_IMAGE_CAPTURED, TIMESYNC — comes from the
bridge's simulated clock, which never goes backwards, sim resets included; and nothing in a
lockstep reply depends on wall time: two bridges with the same seed, sent the same messages
at different paces, answer with the same bytes. Real bridge processes, real UDP."""

from __future__ import annotations

import math
import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.sim_reset import SIM_RESET_COMMAND, StartState, encode_sim_reset
from mission.runner import BridgeRunner
from tests.gcs import BridgeProcess

SIM_EPOCH_US = 1_767_225_600_000_000
NAN = math.nan
BODY = mavlink.MAV_FRAME_BODY_OFFSET_NED


def _stamps_ms(m) -> list[float]:
    """Every timestamp of ``m``, in ms of the boot clock."""
    t = m.get_type()
    if t == "SYSTEM_TIME":
        return [m.time_boot_ms, (m.time_unix_usec - SIM_EPOCH_US) / 1000.0]
    if t == "CAMERA_IMAGE_CAPTURED":
        return [m.time_boot_ms, (m.time_utc - SIM_EPOCH_US) / 1000.0]
    if t in ("ALTITUDE", "GPS_RAW_INT", "HOME_POSITION"):
        return [m.time_usec / 1000.0]
    if t == "TIMESYNC":
        return [m.tc1 / 1e6]
    if hasattr(m, "time_boot_ms"):
        return [m.time_boot_ms]
    return []


@pytest.mark.timeout(120)
def test_every_timestamp_is_the_one_clock_across_resets(lockstep_bridge):
    _, gcs = lockstep_bridge
    replies = []
    last_step_ms = None
    for seed, start, n in ((1, 2, 4), (2, 2, 3), (3, 0, 2), (4, 1, 0)):
        _, reply = gcs.reset(seed=seed, start=start)
        t = reply["SYSTEM_TIME"][-1].time_boot_ms
        if last_step_ms is not None:
            assert t == last_step_ms  # a reset takes no simulated time and does not rewind it
        replies.append(reply)
        for k in range(n):
            reply = gcs.step(0.5, 0.1 * k, 0.0, 0.2, frame=BODY)
            assert reply["SYSTEM_TIME"][-1].time_boot_ms == t + 200 * (k + 1)
            replies.append(reply)
        last_step_ms = replies[-1]["SYSTEM_TIME"][-1].time_boot_ms
        # messages on request and TIMESYNC carry the same clock
        extra = {}
        for mid, name in ((mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, "GPS_RAW_INT"),
                          (mavlink.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION")):
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mid,
                                      NAN, NAN, NAN, NAN, NAN, NAN)
            extra[name] = gcs.recv(name, timeout_s=5.0)
        gcs.mav.timesync_send(0, 12345)
        extra["TIMESYNC"] = gcs.recv("TIMESYNC", timeout_s=5.0,
                                     condition="TIMESYNC.ts1==12345")
        for name, m in extra.items():
            assert m is not None, name
            assert _stamps_ms(m) == [pytest.approx(last_step_ms, abs=1e-3)], name
    assert last_step_ms == 1800  # 9 steps since boot, whatever the resets
    # within a reply every message has the reply's time; across replies, never backwards
    prev = -1.0
    for reply in replies:
        t = reply["SYSTEM_TIME"][-1].time_boot_ms
        stamped = [(name, s) for name, msgs in reply.items() for m in msgs
                   for s in _stamps_ms(m)]
        names = {name for name, _ in stamped}
        assert {"ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                "ALTITUDE", "CAMERA_IMAGE_CAPTURED", "SYSTEM_TIME"} <= names
        for name, s in stamped:
            assert s == pytest.approx(t, abs=1e-3), (name, s, t)
        assert t >= prev
        prev = t


@pytest.mark.timeout(120)
def test_realtime_stamps_never_go_back_and_timesync_is_simulated(realtime_bridge):
    """Real time (×4): over a sim reset every stream's time goes on (no restart at 0), and
    TIMESYNC answers with the simulated clock, not the host's monotonic clock."""
    _, gcs = realtime_bridge

    def collect(seconds: float) -> list:
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            m = gcs.recv(timeout_s=0.1)
            if m is not None and m.get_srcSystem() == 1:
                out.append(m)
        return out

    before = collect(1.5)  # ≈ 6 simulated seconds
    gcs.mav.command_long_send(1, 1, SIM_RESET_COMMAND, 0,
                              *encode_sim_reset(5, StartState.HOVER_HOLD))
    after = collect(1.0)
    gcs.mav.timesync_send(0, 777)
    ts = gcs.recv("TIMESYNC", timeout_s=5.0, condition="TIMESYNC.ts1==777")
    latest = gcs.recv("ATTITUDE", timeout_s=5.0)
    assert any(m.get_type() == "COMMAND_ACK" and m.command == SIM_RESET_COMMAND for m in after)
    stamps = [(m.get_type(), s) for m in before + after for s in _stamps_ms(m)]
    kinds = {k for k, _ in stamps}
    assert {"ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ALTITUDE",
            "SYSTEM_TIME", "CAMERA_IMAGE_CAPTURED"} <= kinds
    for (k0, a), (k1, b) in zip(stamps, stamps[1:]):
        assert b >= a - 1e-3, (k0, a, k1, b)  # in arrival order, across every message
    last_before = max(s for m in before for s in _stamps_ms(m))
    first_after_reset = [s for m in after if m.get_type() == "ATTITUDE" for s in _stamps_ms(m)]
    assert first_after_reset and first_after_reset[0] >= last_before
    assert last_before > 3000  # ×4 for 1.5 s and more: simulated, not wall
    assert ts is not None
    sim_ms = ts.tc1 / 1e6
    assert abs(sim_ms - latest.time_boot_ms) < 1000  # the simulated clock, not the host's


@pytest.mark.timeout(120)
def test_the_agents_episode_time_starts_at_each_reset(tmp_path):
    """agent.link and the env through mission.runner: SYSTEM_TIME and the telemetry share one
    clock, and info["sim_time_s"] is the episode's time (0 at each reset)."""
    from agent.env import EnvConfig, make_avoid_env
    from agent.link import StartState, VelocitySetpoint

    with BridgeRunner("empty", log_path=tmp_path / "bridge.log") as br:
        env = make_avoid_env(br.url, config=EnvConfig(max_steps=50), detector=False)
        try:
            boot = []
            for episode in range(2):
                _, info = env.reset(seed=episode)
                assert info["sim_time_s"] == 0.0
                boot.append(info["sim_clock"]["sim_time_boot_s"])
                for k in range(3 + episode):
                    _, _, term, trunc, info = env.step(0)
                    assert not (term or trunc)
                    assert info["sim_time_s"] == pytest.approx(0.2 * (k + 1))
                boot.append(info["sim_clock"]["sim_time_boot_s"])
            assert boot == sorted(boot) and boot[2] == boot[1]  # the reset rewound nothing
            link = env.unwrapped.link
            r0 = link.sim_reset(seed=9, start_state=StartState.HOVER_OFFBOARD)
            for r in (r0, link.step(VelocitySetpoint.body(0.5, 0.0, 0.0))):
                ms = round(r.sim_time_s * 1000)
                tel = r.telemetry
                assert tel.local.time_boot_ms == tel.attitude.time_boot_ms == ms
                assert tel.global_position.time_boot_ms == ms
                assert {f.time_boot_ms for f in r.frames} == {ms}
            assert r0.sim_time_s == pytest.approx(boot[-1])
        finally:
            env.close()


# ------------------------------------------------------------- pace-independent lockstep
def _packets(datagram: bytes) -> list[bytes]:
    out, i = [], 0
    while i < len(datagram):
        assert datagram[i] == 0xFD
        n = 12 + datagram[i + 1] + (13 if datagram[i + 2] & 1 else 0)
        out.append(datagram[i:i + n])
        i += n
    return out


def _wall_heartbeat(datagram: bytes) -> bool:
    """The 1 Hz wall-clock heartbeats (autopilot + camera), sent between steps."""
    pk = _packets(datagram)
    return (len(pk) == 2 and all(p[7:10] == b"\0\0\0" for p in pk)
            and [p[6] for p in pk] == [1, 100])


def _masked(datagram: bytes) -> bytes:
    """The datagram without its packets' sequence numbers and CRCs: the sequence counts every
    packet sent, heartbeats between steps (and before the first) included."""
    out = bytearray()
    for p in _packets(datagram):
        q = bytearray(p)
        q[4] = 0
        q[-2:] = b"\0\0"
        out += q
    return bytes(out)


class Client:
    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.dest = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.heartbeats_between = 0

    def hello(self) -> None:
        deadline = time.monotonic() + 60
        self.sock.settimeout(0.5)
        while True:
            self.sock.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(self.mav),
                             self.dest)
            try:
                self.sock.recvfrom(65535)
                break
            except socket.timeout:
                assert time.monotonic() < deadline, "bridge did not answer"
        time.sleep(0.3)
        self.sock.setblocking(False)
        while True:  # what came before the first exchange
            try:
                self.sock.recvfrom(65535)
            except BlockingIOError:
                break

    def exchange(self, msgs) -> list[bytes]:
        """Send ``msgs`` and return the datagrams up to the end-of-step SYSTEM_TIME, masked,
        without the wall-clock heartbeats."""
        for m in msgs:
            self.sock.sendto(m.pack(self.mav), self.dest)
        self.sock.settimeout(10.0)
        got = []
        while True:
            data, _ = self.sock.recvfrom(65535)
            if _wall_heartbeat(data):
                self.heartbeats_between += 1
                continue
            got.append(_masked(data))
            if any(p[7:10] == b"\x02\0\0" for p in _packets(data)):  # SYSTEM_TIME (2)
                return got

    def close(self) -> None:
        self.sock.close()


def _plan() -> list[list]:
    """Resets, steps, setpoints the bridge rejects (some within a simulated second of each
    other, so that the STATUSTEXT throttle matters), an unknown parameter, a TIMESYNC."""
    sp = mavlink.MAVLink_set_position_target_local_ned_message
    cl = mavlink.MAVLink_command_long_message

    def step(k: int, vx=None, frame=BODY, yaw_rate=None):
        vx = 0.8 + 0.4 * math.sin(k / 4) if vx is None else vx
        yr = 0.5 * math.cos(k / 3) if yaw_rate is None else yaw_rate
        return sp(0, 1, 1, frame, 0x05C7, 0, 0, 0, vx, 0.2 * math.sin(k / 5), -0.05, 0, 0, 0,
                  0, yr)

    plan = [[cl(1, 1, SIM_RESET_COMMAND, 0, *encode_sim_reset(5, StartState.HOVER_OFFBOARD))]]
    for k in range(50):
        msgs = []
        if k == 25:
            plan.append([cl(1, 1, SIM_RESET_COMMAND, 0,
                            *encode_sim_reset(6, StartState.HOVER_OFFBOARD))])
        if k == 20:
            msgs.append(mavlink.MAVLink_param_request_read_message(1, 1, b"KS_NO_SUCH", -1))
        if k == 35:
            msgs.append(mavlink.MAVLink_timesync_message(0, 4242))
        rejected = {5: dict(vx=NAN), 6: dict(vx=1e6), 30: dict(frame=99), 31: dict(yaw_rate=NAN),
                    44: dict(vx=math.inf), 47: dict(vx=-1e7)}
        msgs.append(step(k, **rejected.get(k, {})))
        plan.append(msgs)
    return plan


@pytest.mark.timeout(240)
def test_lockstep_replies_are_the_same_bytes_whatever_the_clients_pace():
    args = ("--world", "simple", "--clock", "lockstep", "--seed", "11")
    bridges = [BridgeProcess(*args), BridgeProcess(*args)]  # started together
    clients = [Client(b.port) for b in bridges]
    runs = []
    try:
        rng = random.Random(3)
        for n, client in enumerate(clients):
            client.hello()
            run = []
            for msgs in _plan():
                if n == 1:
                    time.sleep(rng.uniform(0.0, 0.05))  # a client that thinks between steps
                run.append(client.exchange(msgs))
            runs.append(run)
    finally:
        for c in clients:
            c.close()
        outs = [b.stop() for b in bridges]
    flat, paced = runs
    assert len(flat) == len(paced) == 52
    texts = b"".join(b"".join(r) for r in flat)
    # once per simulated second: steps 5 (t 1.0 s), 30 (6.0), 44 (8.8) say so; 6, 31 and 47
    # (0.2, 0.2 and 0.6 s later) do not; the unknown parameter at 4.0 s does
    assert texts.count(b"Setpoint rejected") == 3
    assert texts.count(b"Unknown parameter KS_NO_SUCH") == 1
    for k, (a, b) in enumerate(zip(flat, paced)):
        assert a == b, f"exchange {k} differs"
    for out in outs:
        assert "Traceback" not in out
