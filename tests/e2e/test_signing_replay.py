"""MAVLink 2 signing against forgery and replay: a wrongly signed packet changes no stream's
timestamp, a new stream older than a minute (a replay, also from an earlier run) is refused,
replay state survives a rebuilt parser, and the bridge's own timestamps follow the clock.

In-process against the codec (fast), then once through a real bridge process and UDP."""

from __future__ import annotations

import json
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.mavlink_io.codec import Codec
from tests.gcs import BridgeProcess
from mavlink_contract.signing import sign_outgoing

KEY = bytes(range(32))
WRONG_KEY = bytes(32)
MAX_TS = 2**48 - 1
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _now_ts() -> int:
    return int((time.time() - 1420070400) * 100_000)


def _packet(key: bytes, timestamp: int, link_id: int = 0, command: int = ARM,
            sysid: int = 255, compid: int = 190) -> bytes:
    """A COMMAND_LONG (arm, unless ``command``) signed with ``key`` at ``timestamp``."""
    mav = sign_outgoing(mavlink.MAVLink(None, sysid, compid), key, link_id, timestamp)
    return bytes(mavlink.MAVLink_command_long_message(1, 1, command, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))


def _accepted(parser, data: bytes) -> bool:
    msgs = parser.parse_buffer(data) or []
    assert len(msgs) == 1
    if msgs[0].get_type() == "BAD_DATA":
        assert "ignature" in str(msgs[0].reason)  # what the bridge counts as signing_rejected
        return False
    assert msgs[0].get_type() == "COMMAND_LONG" and msgs[0].get_signed()
    return True


# ------------------------------------------------------------------ in-process: the codec
def test_forged_future_packet_does_not_lock_out_the_real_client():
    codec = Codec(1, KEY)
    parser = codec.parser()
    assert not _accepted(parser, _packet(WRONG_KEY, MAX_TS))  # forged, link 0
    assert not _accepted(parser, _packet(WRONG_KEY, _now_ts() + 10**9))
    assert codec.replay_guard.streams == {} and codec.replay_guard.newest == 0
    assert _accepted(parser, _packet(KEY, _now_ts()))
    assert _accepted(parser, _packet(KEY, _now_ts() + 1))
    assert codec.replay_guard.bad_signature == 2


def test_stale_new_stream_is_refused_recent_one_accepted():
    parser = Codec(1, KEY).parser()
    now = _now_ts()
    assert not _accepted(parser, _packet(KEY, now - 3600 * 100_000))  # an hour old, first packet
    assert not _accepted(parser, _packet(KEY, now - 61 * 100_000, link_id=1))
    assert _accepted(parser, _packet(KEY, now - 30 * 100_000, link_id=2))  # within the minute
    assert _accepted(parser, _packet(KEY, now))  # the stream refused above starts afresh


def test_replay_refused_within_a_run_even_by_a_rebuilt_parser():
    codec = Codec(1, KEY)
    first = codec.parser()
    pkt = _packet(KEY, _now_ts())
    assert _accepted(first, pkt)
    assert not _accepted(first, pkt)  # same timestamp: a replay
    rebuilt = codec.parser()  # what the bridge makes after a parser error
    assert not _accepted(rebuilt, pkt)
    assert not _accepted(codec.parser(), _packet(KEY, _now_ts() - 50_000))  # older than the last
    assert _accepted(rebuilt, _packet(KEY, _now_ts() + 5))
    assert codec.replay_guard.replayed == 3


def test_packet_captured_in_an_earlier_run_is_refused(monkeypatch):
    run1 = Codec(1, KEY).parser()
    captured = _packet(KEY, _now_ts())
    assert _accepted(run1, captured)
    t = time.time() + 120.0  # the next bridge run, two minutes later: a fresh replay state
    monkeypatch.setattr(time, "time", lambda: t)  # the clock the signing timestamps read
    assert not _accepted(Codec(1, KEY).parser(), captured)


def test_outgoing_timestamps_follow_the_clock(monkeypatch):
    """A client connecting later (its timestamp from its clock) must not find the bridge's
    stream more than a minute old: pymavlink would refuse every packet."""
    codec = Codec(1, KEY)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    codec.pack(hb)
    t = time.time() + 600.0
    monkeypatch.setattr(time, "time", lambda: t)  # the clock the signing timestamps read
    data = codec.pack(hb)
    sent_ts = int.from_bytes(data[-12:-6], "little")
    assert sent_ts >= int((t - 1420070400) * 100_000)
    client = mavlink.MAVLink(None, 255, 190)  # what mavutil's setup_signing sets up
    client.robust_parsing = True
    client.signing.secret_key = KEY
    client.signing.timestamp = int((t - 1420070400) * 100_000)
    msgs = client.parse_buffer(data)
    assert msgs[0].get_type() == "HEARTBEAT" and msgs[0].get_signed()
    assert int.from_bytes(codec.pack(hb)[-12:-6], "little") > sent_ts  # strictly increasing


# ------------------------------------------------------------------ a real bridge over UDP
def _recv_until(sock, parser, want, timeout_s: float):
    """Messages from the bridge until one satisfies ``want`` (returned) or timeout (None)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            data, sender = sock.recvfrom(65535)
        except TimeoutError:
            break
        for m in parser.parse_buffer(data) or []:
            if want(m, sender):
                return m, sender
    return None


def _ack_for(cmd):
    return lambda m, _s: m.get_type() == "COMMAND_ACK" and m.command == cmd


def test_bridge_refuses_forgery_and_replays_over_udp(tmp_path):
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex())
    me = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    me.bind(("127.0.0.1", 0))
    # an udpout endpoint to us: the bridge talks to us before we have said anything, so a
    # refused first packet is seen to go unanswered
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--signing-key",
                           str(key_file), "--mavlink", f"udpout:127.0.0.1:{me.getsockname()[1]}")
    parser = mavlink.MAVLink(None, 255, 190)
    parser.robust_parsing = True
    try:
        got = _recv_until(me, parser, lambda m, _s: m.get_type() == "HEARTBEAT", 60.0)
        assert got is not None, bridge.stop()
        hb, addr = got
        assert hb.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED  # the bridge signs
        now = _now_ts()
        # 1. a correctly signed arm an hour old, the fresh bridge's very first packet: refused
        me.sendto(_packet(KEY, now - 3600 * 100_000), addr)
        assert _recv_until(me, parser, _ack_for(ARM), 1.5) is None
        # 2. a forged packet (wrong key) with the largest timestamp on link 0: refused ...
        me.sendto(_packet(WRONG_KEY, MAX_TS, command=31337), addr)
        assert _recv_until(me, parser, _ack_for(31337), 1.0) is None
        # ... and the real client's correctly signed packets on link 0 are still answered
        good = _packet(KEY, _now_ts(), command=31337)
        me.sendto(good, addr)
        ack = _recv_until(me, parser, _ack_for(31337), 5.0)
        assert ack is not None and ack[0].result == mavlink.MAV_RESULT_UNSUPPORTED
        me.sendto(_packet(KEY, _now_ts(), command=ARM), addr)
        ack = _recv_until(me, parser, _ack_for(ARM), 5.0)
        assert ack is not None and ack[0].result == mavlink.MAV_RESULT_ACCEPTED
        # 3. replaying the captured packet: refused
        me.sendto(good, addr)
        assert _recv_until(me, parser, _ack_for(31337), 1.0) is None
    finally:
        me.close()
        out = bridge.stop()
    line = [ln for ln in out.splitlines() if ln.startswith("kestrel bridge: stopped; ")][-1]
    stats = json.loads(line.split("stopped; ", 1)[1])
    assert stats["signing_rejected"] == 3
    assert stats["commands"] == 2


def test_unsigned_packets_touch_no_stream():
    """Unsigned packets never reach the guard (pymavlink refuses them first)."""
    codec = Codec(1, KEY)
    parser = codec.parser()
    plain = bytes(mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
                  .pack(mavlink.MAVLink(None, 255, 190)))
    assert not _accepted(parser, plain)
    assert codec.replay_guard.streams == {}
    assert _accepted(parser, _packet(KEY, _now_ts()))
