"""Bad input never stops the bridge: random bytes, truncated and corrupted packets, unknown
messages, absurd values; and MAVLink 2 signing rejects unsigned, wrongly signed and MAVLink 1
input."""

from __future__ import annotations

import os
import random
import socket
import json

from pymavlink.dialects.v20 import common as mavlink

from tests.gcs import BridgeProcess, Gcs

UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED


def _stats(output: str) -> dict:
    line = [l for l in output.splitlines() if l.startswith("kestrel bridge: stopped; ")][-1]
    return json.loads(line.split("stopped; ", 1)[1])


def test_garbage_is_counted_and_ignored(lockstep_bridge):
    bridge, gcs = lockstep_bridge
    rng = random.Random(7)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = mavlink.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0).pack(mavlink.MAVLink(None, 255, 190))
    for _ in range(300):
        kind = rng.randrange(4)
        if kind == 0:
            data = os.urandom(rng.randrange(1, 400))  # random bytes
        elif kind == 1:
            data = good[: rng.randrange(1, len(good))]  # truncated
        elif kind == 2:
            b = bytearray(good)
            b[rng.randrange(10, len(b))] ^= 0xFF  # CRC failure
            data = bytes(b)
        else:
            data = b"\xfd" + os.urandom(50)  # a start byte followed by junk
        sock.sendto(data, ("127.0.0.1", bridge.port))
    # garbage does not take the link over: the bridge keeps talking to the ground station
    sock.settimeout(1.5)
    try:
        hijacked = sock.recvfrom(65535)
    except socket.timeout:
        hijacked = None
    sock.close()
    assert hijacked is None
    # still alive and answering, every command acked (no partial packet left to swallow it)
    assert gcs.command(31337).result == UNSUPPORTED
    _, reply = gcs.reset(seed=1, start=2)
    assert "SYSTEM_TIME" in reply
    stats = _stats(bridge.stop())
    # another socket than the partner's: dropped unread and counted (tests/e2e/test_partner_latch.py)
    assert stats["stranger_datagrams"] == 300 and stats["bad_data"] == 0


def test_signing_rejects_unsigned_and_wrong_keys(tmp_path):
    key = bytes(range(32))
    key_file = tmp_path / "key.bin"
    key_file.write_text(key.hex())
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--signing-key", str(key_file))
    signed = Gcs(bridge.port, signing_key=key)
    try:
        hb = signed.hello()
        assert hb.get_signed()  # the bridge signs what it sends
        assert signed.command(31337).result == UNSUPPORTED  # a correctly signed command is answered
        wrong = Gcs(bridge.port, signing_key=bytes(32))
        unsigned = Gcs(bridge.port)
        for client in (wrong, unsigned):
            client.mav.command_long_send(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = client.recv("COMMAND_ACK", timeout_s=1.5)
            assert ack is None  # rejected: never answered
            client.close()
        # MAVLink 1 packets cannot be signed: rejected too
        v1 = mavlink.MAVLink(None, 255, 190)
        v1.WIRE_PROTOCOL_VERSION = "1.0"
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        from pymavlink.dialects.v10 import common as mav1
        pkt = mav1.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav1.MAVLink(None, 255, 190))
        sock.sendto(pkt, ("127.0.0.1", bridge.port))
        sock.close()
        assert signed.command(31337).result == UNSUPPORTED
    finally:
        signed.close()
        out = bridge.stop()
    stats = _stats(out)
    # the wrong, unsigned and MAVLink 1 clients came after the signed partner: strangers,
    # dropped unread (before a partner, they are parsed and refused: test_partner_latch.py)
    assert stats["stranger_datagrams"] >= 3
    assert stats["commands"] == 2  # only the two signed commands were executed


def test_bad_world_file_and_flags_give_clear_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[boxes]]\nsize_m = [1.0, -2.0, 3.0]\n")
    for args, needle in (
        (["--world", str(bad)], "bad.toml"),
        (["--world", "nowhere.toml"], "nowhere.toml"),
        (["--mavlink", "tcp:1.2.3.4:5"], "scheme 'tcp' is not accepted"),
        (["--camera", "abc"], "WxH"),
    ):
        p = BridgeProcess(*args)
        p.proc.wait(timeout=60)
        out = p.stop()
        assert p.proc.returncode != 0
        assert needle in out, out
        assert "Traceback" not in out, out


def test_ctrl_c_stops_cleanly():
    import signal

    bridge = BridgeProcess("--world", "simple", "--clock", "realtime")
    gcs = Gcs(bridge.port)
    try:
        gcs.hello()
    finally:
        gcs.close()
    bridge.proc.send_signal(signal.SIGINT)
    rc = bridge.proc.wait(timeout=30)  # a bound on a hang, not a timing claim (bench/ times)
    out = bridge.stop()
    assert rc == 0
    assert "kestrel bridge: stopped" in out and "Traceback" not in out
