"""A degraded link between the agent and the bridge (mission/udp_proxy.py, ``kestrel proxy``).

- The proxy: seeded, the loss / duplicate / reorder rates asked for, FIFO unless reordered.
- Real time through 20 % loss, 5 % duplicates, 5 % reordering and 50 ms jitter: ``kestrel fly
  --connect`` episodes end for flight reasons (never LINK_LOST), through the real CLI; and, with
  frame bytes corrupted under a *valid* MAVLink CRC on top, every frame the link hands out is
  bit-identical to one the bridge sent (size and CRC-32 checked; the rest dropped, counted).
- Lockstep: a lost step reply is a clear LinkLost / LINK_LOST naming the timeout, within it,
  never a hang; a reply that comes after its step timed out is not taken for the next one's.

The full measurement (20+ episodes, clean vs degraded) is in /tmp/helperB_report.md and
BENCHMARKS.md ("Degraded link").
"""
from __future__ import annotations

import csv
import json
import os
import random
import re
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink

from agent.link import ClockMode, FrameDropReason, LinkConfig, LinkLost, StartState, Stream
from agent.link import VelocitySetpoint
from agent.link.mavlink_link import MavlinkLink
from mission import child
from mission.runner import free_udp_port
from mission.udp_proxy import Impairment, UdpProxy, _Direction
from tests.gcs import BridgeProcess

ROOT = Path(__file__).resolve().parents[2]
DEGRADED = Impairment(loss=0.2, dup=0.05, reorder=0.05, jitter_ms=50.0)
FLIGHT_REASONS = {"collision", "time_limit", "out_of_bounds"}
ENCAP = mavlink.MAVLINK_MSG_ID_ENCAPSULATED_DATA
ENCAP_EXTRA = mavlink.MAVLink_encapsulated_data_message.crc_extra


# ------------------------------------------------------------------ the proxy itself
def test_impairments_are_seeded_and_as_asked():
    def run(seed):
        d = _Direction(DEGRADED, seed)
        return [d.schedule(k * 0.002) for k in range(20_000)], d.stats

    a, st = run(7)
    b, _ = run(7)
    assert a == b and a != run(8)[0]  # seeded
    n = st.received
    assert abs(st.dropped / n - 0.2) < 0.015
    delivered = n - st.dropped
    assert abs(st.duplicated / delivered - 0.05) < 0.01
    copies = delivered + st.duplicated
    assert abs(st.reordered / copies - 0.05) < 0.01
    fifo = [due for sched in a for due, held in sched if not held]
    assert fifo == sorted(fifo)  # in order unless held back
    times = [(k * 0.002, due) for k, sched in enumerate(a) for due, held in sched if not held]
    assert max(due - t for t, due in times) < 0.050 + 0.002 * 30  # jitter, and FIFO waits
    overtaken = 0
    for k, sched in enumerate(a):
        for due, held in sched:
            if held:  # a later datagram leaves before it
                overtaken += any(d < due for s in a[k + 1:k + 40] for d, h in s if not h)
    assert overtaken >= 0.9 * st.reordered


def test_proxy_forwards_both_ways_and_follows_the_client():
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(2.0)
    seen = []
    with UdpProxy(("127.0.0.1", 0), vehicle.getsockname(), Impairment(), Impairment(),
                  tap=lambda d, data: seen.append((d, data))) as proxy:
        for _ in range(2):  # a second client (a restarted agent) is followed
            client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            client.settimeout(2.0)
            for k in range(50):
                client.sendto(b"up%d" % k, ("127.0.0.1", proxy.listen_port))
            got = [vehicle.recvfrom(100) for _ in range(50)]
            assert [g[0] for g in got] == [b"up%d" % k for k in range(50)]
            for k in range(50):
                vehicle.sendto(b"down%d" % k, got[0][1])
            assert [client.recv(100) for _ in range(50)] == [b"down%d" % k for k in range(50)]
            client.close()
        # the proxy's thread counts a datagram after sending it: the client may read the last
        # one before it is counted
        deadline = time.monotonic() + 30.0  # only a hang runs out
        while proxy.stats.down.sent < 100 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proxy.stats.clients == 2 and proxy.stats.up.sent == 100
        assert proxy.stats.down.sent == 100 and len(seen) == 200
    vehicle.close()


def test_proxy_cli_refuses_bad_values(capsys):
    from mission import cli
    for flag, value, needle in (("--loss", "2", "--loss 2: must be a probability"),
                                ("--jitter-ms", "-1", "--jitter-ms -1: must be"),
                                ("--listen", "nowhere", "expected HOST:PORT"),
                                ("--to", "udpin:127.0.0.1:9", "expected udpout:HOST:PORT")):
        argv = {"--listen": "udpin:127.0.0.1:0", "--to": "udpout:127.0.0.1:9", flag: value}
        try:
            code = cli.main(["proxy", *[x for kv in argv.items() for x in kv]])
        except SystemExit as exc:  # argparse's own refusal
            code = exc.code
        err = capsys.readouterr().err
        assert code == 2 and needle in err and "Traceback" not in err, err


# ------------------------------------------------------------------ real time, degraded
def _popen(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "mission.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(p: subprocess.Popen) -> str:
    return child.stop(p, 15.0)


@pytest.mark.timeout(180)
def test_kestrel_fly_through_a_degraded_link_ends_for_flight_reasons(tmp_path):
    proxy_port = free_udp_port()
    bridge = BridgeProcess("--world", "simple", "--clock", "realtime", "--render-threads", "1")
    port = bridge.port
    proxy = None
    try:
        bridge.launch.wait_ready()
        proxy = _popen("proxy", "--listen", f"udpin:127.0.0.1:{proxy_port}",
                       "--to", f"udpout:127.0.0.1:{port}", "--loss", "0.2", "--dup", "0.05",
                       "--reorder", "0.05", "--jitter-ms", "50", "--seed", "3")
        out = tmp_path / "fly"
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        fly = subprocess.run(
            [sys.executable, "-m", "mission.cli", "fly", "--quiet", "--no-detector",
             "--policy", "reactive", "--clock", "realtime",
             "--connect", f"udpout:127.0.0.1:{proxy_port}", "--episodes", "2",
             "--max-steps", "20", "--seed", "5", "--out", str(out)],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=150)
        assert fly.returncode == 0, fly.stdout + fly.stderr
    finally:
        proxy_out = _stop(proxy) if proxy is not None else ""
        bridge_out = bridge.stop()
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert len(rows) == 2
    assert {r["status"] for r in rows} <= FLIGHT_REASONS, rows
    s = json.loads((out / "summary.json").read_text())
    link = s["link"]
    assert s["clock"] == "realtime" and link["heartbeat_losses"] == 0, link
    # frames were lost on the way (dropped, counted by reason) and whole ones were used
    assert link["frames_ok"] > 10 and link["frame_drops"] > 5, link
    assert link["packets_lost"] > 0 and link["packets_duplicated"] > 0, link
    stats = json.loads(re.search(r"kestrel proxy: stopped; (\{.*\})", proxy_out).group(1))
    for d in ("up", "down"):
        assert stats[d]["dropped"] > 0 and stats[d]["duplicated"] > 0, stats
        assert stats[d]["reordered"] > 0, stats
    assert "kestrel bridge: stopped" in bridge_out


class _Truth:
    """What the bridge really sent, from the proxy's tap (before any loss): every frame's
    encoded bytes by (stream, index), reassembled by plain pymavlink, independently of
    agent.link."""

    def __init__(self) -> None:
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.frames: dict[tuple[str, int], bytes] = {}
        self._cur = None
        self.lock = threading.Lock()

    def tap(self, direction: str, data: bytes) -> None:
        if direction != "down":
            return
        for m in self.parser.parse_buffer(data) or []:
            t = m.get_type()
            if t == "CAMERA_IMAGE_CAPTURED":
                url = m.file_url if isinstance(m.file_url, str) else m.file_url.decode()
                q = dict(kv.split("=", 1) for kv in url.split("?", 1)[1].split("&"))
                self._cur = (q["stream"], int(q["index"]), int(q["size"]), [])
            elif t == "ENCAPSULATED_DATA" and self._cur is not None:
                stream, index, size, chunks = self._cur
                chunks.append(bytes(m.data))
                if len(chunks) * 253 >= size:
                    with self.lock:
                        self.frames[(stream, index)] = b"".join(chunks)[:size]
                    self._cur = None


def _corrupt_a_chunk(rng: random.Random, p: float):
    """A mangle hook: with probability ``p``, flip a byte of the image data in one
    ENCAPSULATED_DATA packet of a datagram and give the packet a *valid* CRC-16 again, so that
    only the frame's CRC-32 can tell."""
    def mangle(direction: str, data: bytes):
        if direction != "down" or rng.random() >= p:
            return data
        b = bytearray(data)
        i, spots = 0, []
        while i + 12 <= len(b) and b[i] == 0xFD:
            plen = b[i + 1]
            if (b[i + 7] | b[i + 8] << 8 | b[i + 9] << 16) == ENCAP and plen > 3:
                spots.append((i, plen))
            i += 12 + plen + (13 if b[i + 2] & 1 else 0)
        if not spots:
            return data
        i, plen = rng.choice(spots)
        b[i + 10 + rng.randrange(2, plen)] ^= 0x5A
        crc = mcrf4xx(bytes((ENCAP_EXTRA,)), mcrf4xx(bytes(b[i + 1:i + 10 + plen]), 0xFFFF))
        b[i + 10 + plen:i + 12 + plen] = struct.pack("<H", crc)
        return bytes(b)
    return mangle


@pytest.mark.timeout(120)
def test_realtime_link_uses_only_frames_the_bridge_sent_bit_for_bit():
    bridge = BridgeProcess("--world", "simple", "--clock", "realtime", "--render-threads", "1")
    truth = _Truth()
    proxy = UdpProxy(("127.0.0.1", 0), ("127.0.0.1", bridge.port), DEGRADED, DEGRADED, seed=11,
                     tap=truth.tap, mangle=_corrupt_a_chunk(random.Random(4), 0.05)).start()
    link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{proxy.listen_port}",
                                    clock=ClockMode.REALTIME, step_timeout_s=5.0))
    used = []
    try:
        link.connect(timeout_s=60.0)
        r = link.sim_reset(seed=1, start_state=StartState.HOVER_OFFBOARD)
        used += r.frames
        for k in range(45):
            r = link.step(VelocitySetpoint.body(1.0, 0.0, 0.0, 0.3 if k % 10 < 5 else -0.3))
            used += r.frames
            assert r.telemetry.flight_mode.value in ("offboard", "unknown")
        h = link.health()
    finally:
        link.close()
        proxy.close()
        bridge.stop()
    assert len(used) >= 20, h
    with truth.lock:
        sent = dict(truth.frames)
    for f in used:
        blob = sent.get((f.stream.value, f.index))
        assert blob is not None, f"frame {f.stream.value} {f.index} was never sent"
        assert f.encoded_size_bytes == len(blob) and f.crc32 == zlib.crc32(blob)
        if f.stream is Stream.DEPTH:
            assert np.array_equal(f.raw, cv2.imdecode(np.frombuffer(blob, np.uint8),
                                                      cv2.IMREAD_UNCHANGED))
        else:
            from simplejpeg import decode_jpeg
            assert np.array_equal(f.image, decode_jpeg(blob, colorspace="RGB"))
    assert len({(f.stream, f.index) for f in used}) == len(used)  # each once
    drops = h.frame_drops
    assert drops.get(FrameDropReason.CRC_MISMATCH, 0) > 0, drops  # the corrupted ones
    assert sum(drops.values()) > 10 and not h.link_lost and h.heartbeat_losses == 0, h


# ------------------------------------------------------------------ lockstep: a lost reply
class _ReplyDropper:
    """A mangle hook that drops (and keeps) the next datagram carrying a SYSTEM_TIME from the
    vehicle, when armed."""

    def __init__(self) -> None:
        self.armed = False
        self.kept: list[bytes] = []

    def __call__(self, direction: str, data: bytes):
        if direction == "down" and self.armed and _has_msg(data, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME):
            self.armed = False
            self.kept.append(data)
            return None
        return data


def _has_msg(data: bytes, msgid: int) -> bool:
    i = 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        if (data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16) == msgid:
            return True
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    return False


@pytest.fixture(scope="module")
def lockstep_behind_a_proxy():
    """A lockstep bridge behind an in-process proxy that drops a reply when told to; yields
    (proxy, dropper). One client after the other (the proxy follows the newest)."""
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera")
    dropper = _ReplyDropper()
    proxy = UdpProxy(("127.0.0.1", 0), ("127.0.0.1", bridge.port), Impairment(), Impairment(),
                     mangle=dropper).start()
    try:
        yield proxy, dropper
    finally:
        proxy.close()
        bridge.stop()


@pytest.mark.timeout(120)
def test_lockstep_lost_reply_is_a_clear_timeout_and_a_late_one_is_not_taken(
        lockstep_behind_a_proxy):
    proxy, dropper = lockstep_behind_a_proxy
    link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{proxy.listen_port}",
                                    clock=ClockMode.LOCKSTEP, step_timeout_s=0.6))
    try:
        link.connect(timeout_s=60.0)
        r = link.sim_reset(seed=1, start_state=StartState.HOVER_OFFBOARD)
        t = r.sim_time_s
        for _ in range(3):
            t_next = link.step().sim_time_s
            assert t_next == pytest.approx(t + 0.2)
            t = t_next
        dropper.armed = True  # the next reply is lost
        t0 = time.monotonic()
        with pytest.raises(LinkLost, match=r"no reply .* within 0\.6 s \(step_timeout_s\)"):
            link.step()
        # not before the timeout (a hang after it is pytest-timeout's to catch)
        assert time.monotonic() - t0 >= 0.6
        # the reply turns up after all, late: the next step must not take it for its own
        proxy.client_sock.sendto(dropper.kept[-1], proxy.client)
        time.sleep(0.1)
        r = link.step()
        assert r.sim_time_s == pytest.approx(t + 0.4)  # the bridge stepped twice
        assert link.step().sim_time_s == pytest.approx(t + 0.6)
        # a step with its own timeout
        dropper.armed = True
        t0 = time.monotonic()
        with pytest.raises(LinkLost, match=r"within 0\.3 s"):
            link.step(timeout_s=0.3)
        assert time.monotonic() - t0 >= 0.3  # not before its own timeout (named above)
    finally:
        link.close()


@pytest.mark.timeout(120)
def test_lockstep_env_ends_a_lost_reply_as_link_lost_naming_the_timeout(
        lockstep_behind_a_proxy):
    from agent.env import EnvConfig, EpisodeStatus, make_avoid_env
    proxy, dropper = lockstep_behind_a_proxy
    dropper.armed = False
    env = None
    try:
        env = make_avoid_env(f"udpout:127.0.0.1:{proxy.listen_port}", detector=False,
                             config=EnvConfig(step_timeout_s=0.8, max_steps=50),
                             connect_timeout_s=60.0)
        env.reset(seed=2)
        env.step(0)
        dropper.armed = True
        t0 = time.monotonic()
        _, reward, term, trunc, info = env.step(0)
        # not before the timeout (a hang after it is pytest-timeout's to catch)
        assert time.monotonic() - t0 >= 0.8
        assert info["status"] is EpisodeStatus.LINK_LOST and trunc and not term and reward == 0
        assert "within 0.8 s" in info["error"]["message"]
        # the next episode flies on the same link
        env.reset(seed=3)
        _, _, _, _, info = env.step(0)
        assert info["status"] is EpisodeStatus.RUNNING
    finally:
        if env is not None:
            env.close()
