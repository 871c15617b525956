"""An endpoint's partner is latched (docs/mavlink.md, "Endpoints and ports"): the first sender
of valid MAVLink keeps the stream, nobody else takes it or is heard, and a partner that went
silent (for ``partner_timeout_s``) or closed its port (loopback) can be replaced. All through
real bridge processes and real UDP sockets."""

from __future__ import annotations

import json
import math
import os
import random
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.px4_modes import PX4MainMode, pack_custom_mode
from mavlink_contract.signing import sign_outgoing
from mavlink_contract.sim_reset import SIM_RESET_COMMAND, StartState
from mission.runner import free_udp_port, wait_for_heartbeat
from sim_bridge.mavlink_io.endpoint import EndpointUrl, EndpointUrlError
from tests.gcs import BridgeProcess

NAN = math.nan
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def _stats(output: str) -> dict:
    line = [ln for ln in output.splitlines() if ln.startswith("kestrel bridge: stopped; ")][-1]
    return json.loads(line.split("stopped; ", 1)[1])


class Raw:
    """A plain UDP socket speaking MAVLink (sysid 255, compid 190) to ``dest``; it sends only
    when told to (a silent partner stays silent)."""

    def __init__(self, dest: tuple[str, int], key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.dest = dest
        self.mav = mavlink.MAVLink(None, 255, 190)
        if key is not None:
            sign_outgoing(self.mav, key)
        self.parser = mavlink.MAVLink(None, 255, 190)
        self.parser.robust_parsing = True
        self.last_sent = -math.inf

    @property
    def addr(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)
        self.last_sent = time.monotonic()

    def hello(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [NAN] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))

    def recv(self, timeout_s: float) -> list:
        """Every message received within ``timeout_s``, as (monotonic time, msg)."""
        out = []
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                break
            now = time.monotonic()
            out.extend((now, m) for m in self.parser.parse_buffer(data) or []
                       if m.get_type() != "BAD_DATA")
        return out

    def wait(self, want, timeout_s: float, resend=None, every_s: float = 0.25):
        """The first message satisfying ``want`` within ``timeout_s`` (None if none), calling
        ``resend`` every ``every_s`` meanwhile."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if resend is not None:
                resend()
            for _, m in self.recv(min(every_s, max(0.0, deadline - time.monotonic()))):
                if want(m):
                    return m
        return None

    def heartbeat(self, timeout_s: float, say_hello: bool = True):
        """The autopilot's next HEARTBEAT (saying hello every 0.25 s meanwhile, unless not)."""
        return self.wait(_autopilot_heartbeat, timeout_s, self.hello if say_hello else None)

    def silent_for(self, timeout_s: float) -> bool:
        """Nothing at all arrives within ``timeout_s``."""
        self.sock.settimeout(timeout_s)
        try:
            self.sock.recvfrom(65535)
        except socket.timeout:
            return True
        return False

    def close(self) -> None:
        self.sock.close()


def _autopilot_heartbeat(m) -> bool:
    return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1


def _ack(command: int):
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == command


# ------------------------------------------------------------------------- URL option
def test_partner_timeout_url_option():
    u = EndpointUrl.parse("udpin:127.0.0.1:0?partner_timeout_s=2.5")
    assert u.partner_timeout_s == 2.5 and u.max_datagram_bytes is None
    both = EndpointUrl.parse("udpin://0.0.0.0:14540?max_datagram=8192&partner_timeout_s=0")
    assert (both.max_datagram_bytes, both.partner_timeout_s) == (8192, 0.0)
    assert str(both) == "udpin:0.0.0.0:14540?max_datagram=8192&partner_timeout_s=0"
    assert EndpointUrl.parse(str(both)) == both
    assert EndpointUrl.parse("udpin:127.0.0.1:5").partner_timeout_s is None
    for bad in ("udpin:h:1?partner_timeout_s=-1", "udpin:h:1?partner_timeout_s=nan",
                "udpin:h:1?partner_timeout_s=inf", "udpin:h:1?partner_timeout_s=",
                "udpin:h:1?partner_timeout_s=soon", "udpin:h:1?partner=1"):
        with pytest.raises(EndpointUrlError):
            EndpointUrl.parse(bad)


# ------------------------------------------------------------------------- a flood
def _hostile_datagrams(rng: random.Random) -> list[bytes]:
    """Garbage, truncated and corrupted packets, and *valid* packets with absurd (or
    dangerous) values — impersonating the autopilot, disarming, resetting, stepping the
    lockstep simulation, turning streams off, flooding parameters."""
    me = mavlink.MAVLink(None, 255, 190)
    ap = mavlink.MAVLink(None, 1, 1)  # pretends to be the autopilot
    cl = mavlink.MAVLink_command_long_message
    sp = mavlink.MAVLink_set_position_target_local_ned_message
    valid = [
        mavlink.MAVLink_heartbeat_message(2, 12, 129, pack_custom_mode(PX4MainMode.OFFBOARD), 4,
                                          3).pack(ap),
        mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(me),
        cl(1, 1, 400, 0, 0.0, 21196, 0, 0, 0, 0, 0).pack(me),  # force disarm, in the air
        cl(1, 1, SIM_RESET_COMMAND, 0, 9.0, StartState.GROUND, 0, 0, 0, 0, 0).pack(me),  # on the ground
        cl(1, 1, 176, 0, NAN, math.inf, -1e30, 0, 0, 0, 0).pack(me),
        cl(0, 0, 22, 0, 1e38, -1e38, NAN, math.inf, 0, 0, 1e38).pack(me),
        cl(1, 1, 511, 0, 30, -1, 0, 0, 0, 0, 0).pack(me),  # ATTITUDE off
        cl(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(me),  # land
        cl(1, 1, 2 ** 16 - 1, 0, NAN, NAN, NAN, NAN, NAN, NAN, NAN).pack(me),
        sp(0, 1, 1, 8, 0x05C7, 0, 0, 0, 1e9, -1e9, 1e9, 0, 0, 0, 0, 1e9).pack(me),
        sp(0, 1, 1, 1, 0x05C7, 0, 0, 0, 1.0, 0.0, 0.0, 0, 0, 0, 0, 0.0).pack(me),  # a sane step
        sp(0, 1, 1, 99, 0, NAN, NAN, NAN, NAN, NAN, NAN, 0, 0, 0, NAN, NAN).pack(me),
        mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 1e30, 9).pack(me),
        mavlink.MAVLink_param_request_list_message(1, 1).pack(me),
        mavlink.MAVLink_timesync_message(0, -1).pack(me),
        mavlink.MAVLink_mission_request_list_message(1, 1).pack(me),
    ]
    out = []
    for k in range(997):
        kind = k % 4
        good = valid[rng.randrange(len(valid))]
        if kind == 0:
            out.append(os.urandom(rng.randrange(1, 400)))
        elif kind == 1:
            out.append(good[:rng.randrange(1, len(good))])
        elif kind == 2:
            b = bytearray(good)
            b[rng.randrange(1, len(b))] ^= 0xFF
            out.append(bytes(b))
        else:
            out.append(good)
    return out


@pytest.mark.timeout(180)
def test_a_flood_from_another_socket_takes_nothing(lockstep_bridge):
    """A ground station on the endpoint, then 20,000 datagrams of garbage, truncated packets and
    valid packets with absurd values from another socket: the ground station keeps its
    heartbeats and its commands are answered; the stranger gets nothing and changes nothing
    (no step, no reset, no disarm, no stream turned off)."""
    bridge, gcs = lockstep_bridge
    _, first = gcs.reset(seed=1, start=2)  # hovering, armed, OFFBOARD
    t0 = first["SYSTEM_TIME"][-1].time_boot_ms
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    pool = _hostile_datagrams(random.Random(5))
    dest = ("127.0.0.1", bridge.port)

    def flood():
        for k in range(20_000):
            stranger.sendto(pool[k % len(pool)], dest)
            if k % 250 == 249:
                time.sleep(0.004)

    seen = []  # (monotonic, msg) of everything the ground station got
    flooder = threading.Thread(target=flood, daemon=True)
    t_start = time.monotonic()
    flooder.start()
    acked_during_flood = None
    next_cmd = 0.0
    while flooder.is_alive() or time.monotonic() - t_start < 3.0:
        if acked_during_flood is None and time.monotonic() >= next_cmd:
            gcs.mav.command_long_send(1, 1, 31337, 0, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
            next_cmd = time.monotonic() + 1.0  # resent as MAVSDK does
        m = gcs.recv(timeout_s=0.1)
        if m is None:
            continue
        seen.append((time.monotonic(), m))
        if (acked_during_flood is None and m.get_type() == "COMMAND_ACK"
                and m.command == 31337):
            acked_during_flood = (flooder.is_alive(), m.result)
    flooder.join()
    t_end = time.monotonic()
    assert acked_during_flood is not None and acked_during_flood[1] == UNSUPPORTED
    beats = [t for t, m in seen if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    gaps = [b - a for a, b in zip([t_start, *beats], [*beats, t_end])]
    assert beats and max(gaps) < 2.5, gaps  # 1 Hz throughout
    # the stranger got nothing back
    stranger.setblocking(False)
    with pytest.raises(BlockingIOError):
        stranger.recvfrom(65535)
    port = stranger.getsockname()[1]
    stranger.close()
    # the partner was told, at most once per 10 s
    notices = [m.text for _, m in seen if m.get_type() == "STATUSTEXT"
               and m.text.startswith("Ignored datagrams from")]
    assert set(notices) == {f"Ignored datagrams from 127.0.0.1:{port}"}
    assert len(notices) <= 1 + int((t_end - t_start) / 10.0)
    # the vehicle is as the ground station left it: one step is 0.2 s (nobody else stepped),
    # every stream is on, armed in OFFBOARD
    gcs.drain()
    reply = gcs.step(0.5, 0.0, 0.0)
    assert reply["SYSTEM_TIME"][-1].time_boot_ms - t0 == 200
    assert "ATTITUDE" in reply and "COLLISION" not in reply
    hb = gcs.recv("HEARTBEAT", timeout_s=3.0, condition="HEARTBEAT.get_srcComponent()==1")
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == pack_custom_mode(PX4MainMode.OFFBOARD)
    assert gcs.command(31337).result == UNSUPPORTED
    stats = _stats(bridge.stop())
    assert stats["partners"] == 1 and stats["steps"] == 1 and stats["resets"] == 1
    assert stats["setpoints"] == 1 and stats["bad_data"] == 0  # nothing of it was even parsed
    assert stats["stranger_datagrams"] >= 10_000  # (the kernel may drop some of a flood)


# ------------------------------------------------------------- who may take the partner's place
@pytest.mark.timeout(180)
def test_silence_closed_ports_the_runners_probe_and_udpout(tmp_path):
    """One bridge, five endpoints:
    E1 (default timeout 10 s): a silent partner keeps its place;
    E2 (?partner_timeout_s=2): after 2 s of silence another client takes it;
    E3 (?partner_timeout_s=600): a partner that closed its socket is replaced at once
    (loopback: port unreachable) — within 60 s, so not by the 600-s silence, however busy;
    E0: mission.runner's probe (a throwaway socket) and then the agent's link;
    E4 (udpout): the URL names the partner; a stranger talking to its socket is not heard."""
    from agent.link import ClockMode, LinkConfig
    from agent.link.mavlink_link import MavlinkLink

    p1, p2, p3 = free_udp_port(), free_udp_port(), free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera",
                           "--mavlink", f"udpin:127.0.0.1:{p1}",
                           "--mavlink", f"udpin:127.0.0.1:{p2}?partner_timeout_s=2",
                           "--mavlink", f"udpin:127.0.0.1:{p3}?partner_timeout_s=600",
                           "--mavlink", f"udpout:127.0.0.1:{rx.getsockname()[1]}")
    clients: list[Raw] = []

    def client(port: int, key=None) -> Raw:
        c = Raw(("127.0.0.1", port), key)
        clients.append(c)
        return c

    link = None
    try:
        # E4 (udpout) speaks first: the bridge is up when its heartbeat arrives
        rx.settimeout(60.0)
        _, bridge_out = rx.recvfrom(65535)
        r = Raw(bridge_out)
        r.sock.close()
        r.sock = rx
        clients.append(r)

        # E1: A1 latches, then says nothing; B1 is ignored for as long as it tries
        a1, b1 = client(p1), client(p1)
        assert a1.heartbeat(10.0) is not None
        beats_a1 = 0
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline:
            b1.hello()
            beats_a1 += sum(_autopilot_heartbeat(m) for _, m in a1.recv(0.0))
            assert b1.silent_for(0.25)
        beats_a1 += sum(_autopilot_heartbeat(m) for _, m in a1.recv(0.3))
        assert beats_a1 >= 2  # A1 kept the stream

        # E2: 2 s of silence from A2, then B2 may take it
        a2, b2 = client(p2), client(p2)
        assert a2.heartbeat(10.0) is not None
        b2.hello()
        assert b2.silent_for(0.5)  # A2 spoke < 2 s ago
        time.sleep(max(0.0, a2.last_sent + 2.1 - time.monotonic()))
        assert b2.heartbeat(3.0) is not None
        a2.recv(0.2)
        assert a2.silent_for(1.5)  # the stream left A2 for B2
        assert b2.heartbeat(3.0, say_hello=False) is not None

        # E3: A3 closes its socket; B3 is in at once
        a3, b3 = client(p3), client(p3)
        assert a3.heartbeat(10.0) is not None
        a3.close()
        assert b3.heartbeat(60.0) is not None  # the closed port, not A3's silence (600 s)

        # E0: the runner's probe, then the agent's link, as BridgeRunner.start + make_avoid_env
        assert wait_for_heartbeat(bridge.port, 10.0)
        link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{bridge.port}",
                                        clock=ClockMode.LOCKSTEP))
        link.connect(timeout_s=8.0)  # in before the probe's silence could free E0 (10 s)
        assert link.get_param("KS_STEP_S") == pytest.approx(0.2)  # and is answered

        # E4: a stranger talking to the udpout endpoint's socket is neither heard nor answered
        s4 = client(bridge_out[1])
        s4.hello()
        s4.command(31337)
        assert s4.silent_for(1.0)
        r.command(31337)
        ack = r.wait(_ack(31337), 5.0)
        assert ack is not None and ack.result == UNSUPPORTED
    finally:
        if link is not None:
            link.close()
        for c in clients:
            c.close()
        out = bridge.stop()
    stats = _stats(out)
    # A1; A2, B2; A3, B3; the probe, the link (a udpout partner is the URL's, not latched)
    assert stats["partners"] == 7, out
    assert stats["partners_closed"] >= 2  # A3, the probe
    assert stats["stranger_datagrams"] >= 10  # B1's hellos, B2's first, S4's two
    assert stats["commands"] == 1  # R's; none of S4's


@pytest.mark.timeout(120)
def test_with_signing_only_a_signed_packet_makes_a_partner(tmp_path):
    key = bytes(range(32))
    key_file = tmp_path / "key.hex"
    key_file.write_text(key.hex())
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera",
                           "--signing-key", str(key_file),
                           "--mavlink", f"udpout:127.0.0.1:{rx.getsockname()[1]}")
    dest = ("127.0.0.1", bridge.port)
    unsigned, wrong, signed = Raw(dest), Raw(dest, bytes(32)), Raw(dest, key)
    try:
        rx.settimeout(60.0)
        rx.recvfrom(65535)  # the bridge is up (its udpout endpoint speaks first)
        # nobody is the partner yet: unsigned and wrongly signed packets make none
        for c in (unsigned, wrong):
            c.hello()
            c.command(31337)
            assert c.silent_for(1.5)
        hb = signed.heartbeat(5.0)
        assert hb is not None and hb.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
        signed.command(31337)
        ack = signed.wait(_ack(31337), 5.0)
        assert ack is not None and ack.result == UNSUPPORTED
        unsigned.hello()  # now a stranger
        assert unsigned.silent_for(1.0)
    finally:
        for c in (unsigned, wrong, signed):
            c.close()
        rx.close()
        out = bridge.stop()
    stats = _stats(out)
    assert stats["partners"] == 1 and stats["commands"] == 1
    assert stats["signing_rejected"] >= 4  # the heartbeats and commands of the first two
    assert stats["stranger_datagrams"] >= 1
