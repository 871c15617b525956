"""Hostile input at scale, through real UDP (tests/fuzz.py; the full 10⁶ run is
``bench/fuzz.py --datagrams 1000000`` and the ``slow`` test below).

A ground station latches the bridge's endpoint, keeps its heartbeat and has a probe command
answered every 0.25 s while it and a stranger send a seeded mix of random bytes, valid packets
of every handled message with absurd values, truncated, bit-flipped, wrong-CRC, MAVLink 1 and
(signing on) wrongly signed, replayed and stale packets. The partner's own datagrams are parsed
and reach the handlers; the stranger's are dropped unread. The bridge must live, keep its
heartbeat, answer, keep its partner and its memory."""
from __future__ import annotations

import importlib
import math
import pkgutil
import socket
import time

import pytest

from mavlink_contract.sim_reset import SIM_RESET_COMMAND
from tests.fuzz import HANDLED_MESSAGES, KINDS, FuzzReport, HostileDatagrams, fuzz_bridge

RSS_TOLERANCE_KIB = 8 * 1024
"""RSS after the run may exceed RSS after the warm-up by at most this (measured: +1.1 MiB
for 25k datagrams, +2.1 MiB for 100k; JSBSim keeps ≈ 0.3 KiB per sim reset)."""


def _handled_by_the_bridge() -> set[str]:
    """Every message name in a ``_handlers`` dispatch table of sim_bridge (wherever the
    restructuring puts it)."""
    import sim_bridge
    names: set[str] = set()
    mods = [m.name for m in pkgutil.walk_packages(sim_bridge.__path__, "sim_bridge.")
            if not m.ispkg and not m.name.endswith(("__main__", ".cli"))]
    for name in mods:
        try:
            mod = importlib.import_module(name)
        except Exception:  # noqa: BLE001 - a module mid-restructure
            continue
        for obj in vars(mod).values():
            table = getattr(obj, "_handlers", None) if isinstance(obj, type) else None
            if isinstance(table, dict):
                names |= {k for k in table if isinstance(k, str) and k.isupper()}
    return names


def test_the_mix_covers_every_message_the_bridge_handles():
    handled = _handled_by_the_bridge()
    assert handled, "no dispatch table found in sim_bridge"
    assert handled <= set(HANDLED_MESSAGES), handled - set(HANDLED_MESSAGES)


def test_the_mix_is_seeded_and_has_every_kind():
    a, b = HostileDatagrams(3), HostileDatagrams(3)
    first = [a.next() for _ in range(3000)]
    assert first == [b.next() for _ in range(3000)]  # (signed ones carry the clock's time)
    assert {k for k, _ in first} == set(KINDS[:9])
    signed = HostileDatagrams(3, bytes(32))
    assert {signed.next()[0] for _ in range(3000)} == set(KINDS)


def test_absurd_command_parameters_are_refused_not_failed(lockstep_bridge):
    """What the fuzz found answered FAILED (int(±inf) raised inside the command): each must be
    a plain answer — DENIED, or the command done with the parameter ignored."""
    _, gcs = lockstep_bridge
    inf = math.inf
    for command, params in ((400, (0.0, inf)), (400, (1.0, -inf)), (511, (inf, 0.0)),
                            (511, (-inf, -1.0)), (512, (inf,)),
                            (SIM_RESET_COMMAND, (inf, 2.0)), (SIM_RESET_COMMAND, (1.0, -inf)),
                            (SIM_RESET_COMMAND, (1.0, 2.0, inf))):
        ack = gcs.command(command, *params)
        assert ack.result != 4, (command, params, ack)  # MAV_RESULT_FAILED


def _check(rep: FuzzReport, signing: bool) -> None:
    d = rep.as_dict()
    tail = rep.stats.get("_output_tail", "")
    assert rep.alive and not rep.hung and rep.exit_code == 0, (d, tail)
    assert rep.stats, tail
    s = rep.stats
    assert s["handler_errors"] == 0, d
    assert s["partners"] == 1 and rep.stranger_received == 0, d  # the partner stays
    assert rep.max_heartbeat_gap_s < 2.5, d  # 1 Hz throughout
    assert rep.probes_sent > 0 and rep.probes_answered == rep.probes_sent, d
    assert rep.final_check == "ok", d
    assert rep.rss_growth_kib < RSS_TOLERANCE_KIB, d
    # the mix reached the parser and the handlers, and the stranger's was not read
    assert s["bad_data"] > 0 and s["commands"] > 0 and s["setpoints"] > 0, d
    assert s["stranger_datagrams"] > 0, d
    if signing:
        assert s["signing_rejected"] > 0, d
    assert set(rep.by_kind) == set(KINDS if signing else KINDS[:9]), d
    # FAILED is the answer to a command whose execution raised: a bug, never the client's fault
    assert not rep.failed_acks and s.get("commands_failed", 0) == 0, d


@pytest.mark.timeout(120)
def test_fuzz_a_realtime_bridge_with_the_camera_on():
    rep = fuzz_bridge(20_000, bridge_args=("--world", "simple", "--clock", "realtime"),
                      seed=1, warmup=6_000)
    _check(rep, signing=False)


@pytest.mark.timeout(120)
def test_fuzz_a_lockstep_bridge_with_signing():
    rep = fuzz_bridge(10_000, bridge_args=("--world", "simple", "--clock", "lockstep"),
                      seed=2, signing=True, warmup=3_000)
    _check(rep, signing=True)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_fuzz_a_million_datagrams():
    rep = fuzz_bridge(1_000_000, bridge_args=("--world", "simple", "--clock", "realtime"),
                      seed=10, warmup=50_000)
    _check(rep, signing=False)


def test_the_signing_stream_table_is_bounded():
    """A key holder signing from ever new (link, sysid, compid) streams — as the fuzz's valid
    packets do — grew the replay table without end (5,945 streams, 0.86 MB per 60k fuzz
    datagrams); past MAX_SIGNING_STREAMS a new stream is refused, the known ones go on."""
    from sim_bridge.mavlink_io.codec import MAX_SIGNING_STREAMS, Codec
    from tests.e2e.test_signing_replay import KEY, _accepted, _packet

    codec = Codec(1, KEY)
    parser = codec.parser()
    now = int((time.time() - 1420070400) * 100_000)
    assert _accepted(parser, _packet(KEY, now, sysid=255, compid=190))  # the real client
    for k in range(MAX_SIGNING_STREAMS - 1):
        assert _accepted(parser, _packet(KEY, now + 1 + k, sysid=k % 250, compid=k // 250))
    assert not _accepted(parser, _packet(KEY, now + 999, sysid=251, compid=9))  # one more
    assert len(codec.replay_guard.streams) == MAX_SIGNING_STREAMS
    assert codec.replay_guard.streams_full == 1
    assert _accepted(parser, _packet(KEY, now + 1000, sysid=255, compid=190))  # still heard


def test_a_receive_batch_is_bounded_in_bytes_too():
    """The bridge parses what one receive() hands out before it looks at its heartbeat again:
    64 KiB of garbage costs pymavlink's parser ≈ 0.1 s, 1,024 datagrams of it minutes."""
    from sim_bridge.mavlink_io.endpoint import RECEIVE_BATCH_BYTES, EndpointUrl, UdpEndpoint

    ep = UdpEndpoint(EndpointUrl.parse("udpin:127.0.0.1:0"))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(6):
            s.sendto(bytes(40_000), ("127.0.0.1", ep.local_port))
        for _ in range(300):
            s.sendto(b"x" * 100, ("127.0.0.1", ep.local_port))
        time.sleep(0.2)
        sizes = []
        while batch := ep.receive():
            sizes.append([len(d) for d, _ in batch])
        assert sum(len(b) for b in sizes) == 306
        assert all(sum(b) < RECEIVE_BATCH_BYTES + 40_000 for b in sizes), sizes
        assert [len(b) for b in sizes[:3]] == [2, 2, 2] and len(sizes[3]) == 300
    finally:
        s.close()
        ep.close()
