"""Datagram sizes on the wire (docs/mavlink.md, "Endpoints and ports"): in real time every
endpoint packs whole MAVLink packets into datagrams of at most its ``max_datagram_bytes``
(default 1,472, the Ethernet MTU; MAVSDK reads 2,048 bytes of a datagram), camera frames
spanning datagrams; ``?max_datagram=N`` / ``--max-datagram N`` set a larger limit."""

from __future__ import annotations

import argparse
import itertools
import socket
import time
import urllib.parse
import zlib

import pytest
from pymavlink.dialects.v20 import common as mavlink

from agent.link import ClockMode, LinkConfig, Stream
from agent.link.mavlink_link import MavlinkLink
from mission.runner import free_udp_port
from sim_bridge import cli
from sim_bridge.mavlink_io.endpoint import (
    DEFAULT_MAX_DATAGRAM,
    EndpointUrl,
    EndpointUrlError,
    packet_datagrams,
)
from tests.gcs import BridgeProcess


# --------------------------------------------------------------------------- packing
def _packets() -> list[bytes]:
    """A mix of MAVLink 2 (unsigned and signed, short and 255-byte payloads) and MAVLink 1."""
    out = []
    m2 = mavlink.MAVLink(None, 1, 100)
    for i in range(40):
        out.append(bytes(mavlink.MAVLink_encapsulated_data_message(i, bytes([i + 1]) * 253)
                         .pack(m2)))
        out.append(bytes(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(m2)))
    signed = mavlink.MAVLink(None, 1, 1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    for i in range(20):
        out.append(bytes(mavlink.MAVLink_encapsulated_data_message(i, b"\xff" * 253).pack(signed)))
    v1 = mavlink.MAVLink(None, 1, 1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    for i in range(20):
        out.append(bytes(mavlink.MAVLink_system_time_message(i, i).pack(v1, force_mavlink1=True)))
    return out


@pytest.mark.parametrize("limit", [280, 1472, 4096])
def test_packets_are_packed_whole_in_order_within_the_limit(limit):
    pkts = _packets()
    assert max(len(p) for p in pkts) == 280  # a signed 255-byte payload: the longest packet
    data = b"".join(pkts)
    datagrams = packet_datagrams(data, limit)
    assert b"".join(datagrams) == data and all(0 < len(d) <= limit for d in datagrams)
    # every datagram starts and ends on a packet boundary
    bounds, pos = {0}, 0
    for p in pkts:
        pos += len(p)
        bounds.add(pos)
    pos = 0
    for d in datagrams:
        assert pos in bounds
        pos += len(d)
    # greedy: the next packet would not have fitted the previous datagram
    starts = sorted(bounds)
    size = {a: b - a for a, b in itertools.pairwise(starts)}
    pos = 0
    for d in datagrams[:-1]:
        pos += len(d)
        assert len(d) + size[pos] > limit
    assert packet_datagrams(b"", limit) == []


def test_packing_refuses_bytes_that_are_not_whole_packets():
    data = b"".join(_packets())
    with pytest.raises(ValueError):
        packet_datagrams(data[:-1], 1472)  # the last packet cut short
    with pytest.raises(ValueError):
        packet_datagrams(b"\x00" * 2000, 1472)


# ------------------------------------------------------------------------ options
def test_endpoint_url_option_and_its_validation():
    u = EndpointUrl.parse("udpin://0.0.0.0:14540?max_datagram=8192")
    assert (u.host, u.port, u.max_datagram_bytes) == ("0.0.0.0", 14540, 8192)
    assert str(u) == "udpin:0.0.0.0:14540?max_datagram=8192"
    assert EndpointUrl.parse(str(u)) == u
    assert EndpointUrl.parse("udpout:127.0.0.1:14550").max_datagram_bytes is None
    assert EndpointUrl.parse("udpout:127.0.0.1:14550?max_datagram=280").max_datagram_bytes == 280
    assert EndpointUrl.parse("udpout:h:1?max_datagram=65507").max_datagram_bytes == 65507
    for bad in ("udpout:127.0.0.1:14550?max_datagram=279", "udpout:h:1?max_datagram=65508",
                "udpout:h:1?max_datagram=abc", "udpout:h:1?max_datagram=", "udpout:h:1?mtu=1500",
                "udpout:h:1?max_datagram=-5"):
        with pytest.raises(EndpointUrlError):
            EndpointUrl.parse(bad)


def test_cli_max_datagram_option():
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    assert cli.config_from_args(p.parse_args([])).max_datagram_bytes == DEFAULT_MAX_DATAGRAM == 1472
    assert cli.config_from_args(p.parse_args(["--max-datagram", "9000"])).max_datagram_bytes == 9000
    for bad in ("279", "65508", "1.5k", "-1"):
        with pytest.raises(SystemExit):
            p.parse_args(["--max-datagram", bad])
    with pytest.raises(SystemExit):
        p.parse_args(["--mavlink", "udpin:127.0.0.1:0?max_datagram=100"])


# ------------------------------------------------------------- a real-time bridge
class RawClient:
    """A plain UDP socket that says hello to a bridge endpoint and records every datagram."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.dest = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.datagrams: list[bytes] = []

    def hello(self) -> None:
        self.sock.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(self.mav),
                         self.dest)

    def drain(self) -> None:
        self.sock.setblocking(False)
        while True:
            try:
                self.datagrams.append(self.sock.recv(65535))
            except BlockingIOError:
                return

    def close(self) -> None:
        self.sock.close()


def _parse(datagram: bytes) -> list:
    """The datagram's messages; asserts it holds whole, valid packets only."""
    parser = mavlink.MAVLink(None)
    msgs = parser.parse_buffer(datagram) or []
    assert len(parser.buf) - parser.buf_index == 0, "a packet spans datagrams"
    assert msgs and all(m.get_type() != "BAD_DATA" for m in msgs)
    return msgs


def _verified_frames(datagrams: list[bytes]) -> dict[str, int]:
    """Frames reassembled across datagrams and verified by size and CRC-32, per stream."""
    ok = {"depth": 0, "rgb": 0}
    cur = None
    for m in (m for d in datagrams for m in _parse(d)):
        t = m.get_type()
        if t == "CAMERA_IMAGE_CAPTURED":
            cur = {"q": dict(urllib.parse.parse_qsl(m.file_url.split("?", 1)[1])), "chunks": []}
        elif t == "DATA_TRANSMISSION_HANDSHAKE" and cur is not None:
            cur["hs"] = m
        elif t == "ENCAPSULATED_DATA" and cur is not None:
            assert m.seqnr == len(cur["chunks"])
            cur["chunks"].append(bytes(m.data))
            hs = cur["hs"]
            if len(cur["chunks"]) == hs.packets:
                blob = b"".join(cur["chunks"])[:hs.size]
                assert int(cur["q"]["size"]) == hs.size == len(blob)
                assert int(cur["q"]["crc"], 16) == zlib.crc32(blob)
                ok[cur["q"]["stream"]] += 1
                cur = None
        else:
            assert cur is None, f"{t} inside a frame"
    return ok


def _frame_datagram_spans(datagrams: list[bytes]) -> list[int]:
    """For each frame, the number of datagrams its packets occupy."""
    spans, first, need = [], None, None
    for k, d in enumerate(datagrams):
        for m in _parse(d):
            if m.get_type() == "CAMERA_IMAGE_CAPTURED":
                first, need = k, None
            elif m.get_type() == "DATA_TRANSMISSION_HANDSHAKE" and first is not None:
                need = m.packets
            elif (m.get_type() == "ENCAPSULATED_DATA" and first is not None and need
                  and m.seqnr == need - 1):
                spans.append(k - first + 1)
                first = None
    return spans


@pytest.mark.timeout(180)
def test_a_realtime_bridge_with_the_camera_on_sends_mtu_datagrams():
    """One real-time bridge process (defaults: ×1, camera on) with three endpoints: the
    default one (a raw socket sees only datagrams ≤ 1,472 bytes, frames spanning several),
    one with ``?max_datagram=8192`` (the frames go in larger datagrams), and the agent's link,
    which reassembles frames across datagrams with no drop."""
    big_port, link_port = free_udp_port(), free_udp_port()
    bridge = BridgeProcess("--world", "simple", "--seed", "2",
                           "--mavlink", f"udpin:127.0.0.1:{big_port}?max_datagram=8192",
                           "--mavlink", f"udpout:127.0.0.1:{link_port}")
    small, big = RawClient(bridge.port), RawClient(big_port)
    link = MavlinkLink(LinkConfig(url=f"udpin:127.0.0.1:{link_port}", clock=ClockMode.REALTIME))
    try:
        deadline = time.monotonic() + 60
        while not (small.datagrams and big.datagrams):  # until the bridge has learnt both
            assert time.monotonic() < deadline, f"bridge did not answer:\n{bridge.stop()}"
            small.hello()
            big.hello()
            time.sleep(0.2)
            small.drain()
            big.drain()
        link.connect(timeout_s=30.0)
        small.datagrams.clear()
        big.datagrams.clear()
        # until the link has 15 frames of each stream (1.5 s of simulated time at KS_CAM_RATE
        # 10 Hz): counted frames, not a wall-clock interval, so a loaded machine is no matter
        end = time.monotonic() + 60.0
        while min(link.health().frames_ok.get(s, 0) for s in (Stream.DEPTH, Stream.RGB)) < 15:
            assert time.monotonic() < end, f"frames did not come: {link.health()}"
            time.sleep(0.05)
            small.drain()
            big.drain()
        small.drain()
        big.drain()
        health = link.health()
    finally:
        link.close()
        small.close()
        big.close()
        out = bridge.stop()
    sizes = [len(d) for d in small.datagrams]
    assert sizes and max(sizes) <= 1472, (max(sizes), out)
    frames = _verified_frames(small.datagrams[_first_frame(small.datagrams):])
    assert frames["depth"] >= 10 and frames["rgb"] >= 10, frames
    spans = _frame_datagram_spans(small.datagrams)
    assert max(spans) >= 3  # an RGB frame (≈ 3.5 KB) spans datagrams
    big_sizes = [len(d) for d in big.datagrams]
    assert 1472 < max(big_sizes) <= 8192
    big_frames = _verified_frames(big.datagrams[_first_frame(big.datagrams):])
    assert big_frames["depth"] >= 10 and big_frames["rgb"] >= 10, big_frames
    assert set(_frame_datagram_spans(big.datagrams)) == {1}  # each frame fits one datagram
    assert sum(frames.values()) == pytest.approx(sum(big_frames.values()), abs=4)
    # the agent's link got the same stream in ≤ 1,472-byte datagrams: nothing dropped
    assert health.frames_ok.get(Stream.DEPTH, 0) >= 10 and health.frames_ok.get(Stream.RGB, 0) >= 10
    assert not health.frame_drops, health.frame_drops


def _first_frame(datagrams: list[bytes]) -> int:
    """Index of the first datagram that starts with a frame's capture or holds no frame part
    (recording may begin in the middle of a frame)."""
    for k, d in enumerate(datagrams):
        first = _parse(d)[0].get_type()
        if first not in ("ENCAPSULATED_DATA", "DATA_TRANSMISSION_HANDSHAKE"):
            return k
    return len(datagrams)
