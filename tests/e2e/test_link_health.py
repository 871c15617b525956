"""Link health with real packets over real UDP: sequence loss, duplicates, reorders,
wraparound, heartbeat loss."""
from __future__ import annotations

import math
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from agent.link import LinkConfig, LinkLost
from agent.link.health import SendJitter, SequenceTracker
from agent.link.mavlink_link import MavlinkLink
from tests.mavlink_sender import Encoder, FakeAutopilot, UdpPeer


@pytest.fixture
def link():
    lk = MavlinkLink(LinkConfig(url="udpin:127.0.0.1:0", heartbeat_timeout_s=0.5))
    lk.open()
    yield lk
    lk.close()


def send_seqs(link, seqs, sysid=1, compid=1):
    """Send one packet per sequence number and wait until the link has parsed all of them
    (counted from what it had parsed before: the counters are cumulative)."""
    seqs = list(seqs)
    ok_before = link.health().parser.packets_ok
    peer = UdpPeer(link.local_address)
    enc = Encoder(sysid, compid)
    for s in seqs:
        enc.mav.seq = s
        peer.send(enc.pack(mavlink2.MAVLink_system_time_message(0, 0)))
    peer.close()
    deadline = time.monotonic() + 30.0  # only a hang runs out
    while time.monotonic() < deadline:
        if link.health().parser.packets_ok >= ok_before + len(seqs):
            break
        time.sleep(0.01)
    else:
        raise AssertionError(f"only {link.health().parser.packets_ok - ok_before} of "
                             f"{len(seqs)} packets parsed")
    return link.health().sequence[(sysid, compid)]


def test_clean_stream_has_no_loss(link):
    st = send_seqs(link, range(200))
    assert (st.received, st.lost, st.duplicates, st.reordered) == (200, 0, 0, 0)


def test_drops_counted_exactly(link):
    seqs = [s for s in range(100) if s not in (10, 11, 12, 50, 77)]
    st = send_seqs(link, seqs)
    assert st.lost == 5 and st.received == 95 and st.duplicates == 0
    assert st.loss_fraction == pytest.approx(5 / 100)


def test_duplicate_is_not_loss(link):
    st = send_seqs(link, [0, 1, 2, 2, 3, 4, 4, 4, 5])
    assert st.lost == 0 and st.duplicates == 3 and st.received == 6


def test_one_step_reorder_is_not_loss(link):
    st = send_seqs(link, [0, 1, 2, 4, 3, 5, 6])
    assert st.lost == 0 and st.reordered == 1 and st.received == 7 and st.duplicates == 0


def test_wraparound(link):
    seqs = [(250 + i) & 0xFF for i in range(20)]  # 250..255, 0..13
    st = send_seqs(link, seqs)
    assert (st.received, st.lost) == (20, 0)
    st = send_seqs(link, [(14 + i) & 0xFF for i in range(240) if i != 245 - 14], sysid=1)
    assert st.lost == 1 and st.duplicates == 0  # a drop across 255 → 0 counted once


def test_streams_are_separate(link):
    send_seqs(link, [0, 1, 2], sysid=1, compid=1)
    st = send_seqs(link, [100, 101, 103], sysid=1, compid=100)
    assert st.lost == 1
    assert link.health().sequence[(1, 1)].lost == 0


def test_tracker_unit_cases():
    t = SequenceTracker()
    for s in [5, 7, 6, 6, 8, 8, 150]:  # jump of 142: 141 lost
        t.observe(1, 1, s)
    st = t.stats()[(1, 1)]
    assert st.reordered == 1 and st.duplicates == 2
    assert st.lost == 141


def test_jitter_stats():
    j = SendJitter()
    for k in range(11):
        j.record(k * 0.1)
    s = j.stats()
    assert s.count == 11 and s.median_interval_s == pytest.approx(0.1)
    assert s.max_interval_s == pytest.approx(0.1) and s.mean_rate_hz == pytest.approx(10.0)


def test_jitter_stats_uneven_intervals_and_small_windows():
    """Intervals 0.1, 0.2, 0.3, 0.4 s: an even count's median is the mean of the middle two,
    p95 the interval at round(0.95 (n - 1)), the rate n / span; a full window keeps the last
    ``window`` sends; plain floats come out."""
    j = SendJitter()
    assert SendJitter().stats().count == 0
    j.record(5.0)
    assert j.stats().count == 1 and math.isnan(j.stats().median_interval_s)
    for t in (5.1, 5.3, 5.6, 6.0):
        j.record(t)
    s = j.stats()
    assert (s.count, s.median_interval_s, s.p95_interval_s, s.max_interval_s) == \
        (5, pytest.approx(0.25), pytest.approx(0.4), pytest.approx(0.4))
    assert s.mean_rate_hz == pytest.approx(4.0)
    assert all(type(v) is float for v in (s.median_interval_s, s.p95_interval_s,
                                         s.max_interval_s, s.mean_rate_hz))
    w = SendJitter(window=3)
    for t in (0.0, 10.0, 10.5, 11.5):  # the 10-s gap falls out of the window
        w.record(t)
    assert (w.stats().count, w.stats().max_interval_s) == (3, pytest.approx(1.0))
    same = SendJitter()
    same.record(1.0)
    same.record(1.0)
    assert same.stats().mean_rate_hz == float("inf")


class ManualClock:
    """A clock (seconds) that moves only when the test says: the link's ``heartbeat_clock``."""

    def __init__(self, t_s: float = 1000.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s


def _eventually(predicate, what: str, wall_s: float = 30.0) -> None:
    """Wait for ``predicate()`` (a thread of the link to run); only a hang runs out."""
    deadline = time.monotonic() + wall_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {wall_s:g} s")
        time.sleep(0.01)


def test_heartbeat_loss_detected_and_raised():
    """Liveness is judged on the link's heartbeat clock, here one the test advances, and the
    autopilot's heartbeats are the test's to send: fresh, at the timeout, past it while a
    command waits for its ACK (LinkLost from that wait, not the command's timeout), back."""
    clock = ManualClock()
    link = MavlinkLink(LinkConfig(url="udpin:127.0.0.1:0", heartbeat_timeout_s=0.5,
                                  command_timeout_s=60.0, command_retries=0),
                       heartbeat_clock=clock)
    link.open()
    ap = FakeAutopilot(link.local_address, heartbeat_hz=1e-4)  # its own loop never sends
    try:
        ap.send(ap.heartbeat_msg())
        link.connect(timeout_s=30.0)
        h = link.health()
        assert h.connected and not h.link_lost and h.heartbeats_received == 1
        assert h.heartbeat_age_s == 0.0  # no time passed on the link's clock since it came
        clock.advance(0.5)
        h = link.health()
        assert not h.link_lost and h.heartbeat_age_s == 0.5  # lost only *after* the timeout
        ap.results[400] = None  # the autopilot goes silent

        def silence_passes_while_arm_waits():
            _eventually(lambda: ap.command_times(400), "the ARM command reached the autopilot")
            clock.advance(0.25)

        helper = threading.Thread(target=silence_passes_while_arm_waits, daemon=True)
        helper.start()
        with pytest.raises(LinkLost, match="heartbeat lost"):
            link.arm()
        helper.join(timeout=30)
        h = link.health()
        assert h.link_lost and h.heartbeat_losses == 1 and h.heartbeat_age_s == 0.75
        # raised from the first attempt's wait: no command timeout (60 s), no resend
        assert h.command_timeouts == 0 and len(ap.command_times(400)) == 1
        ap.send(ap.heartbeat_msg())  # it comes back
        _eventually(lambda: link.health().heartbeats_received == 2, "the second heartbeat")
        h = link.health()
        assert not h.link_lost and h.heartbeat_losses == 1 and h.heartbeat_age_s == 0.0
    finally:
        ap.close()
        link.close()


def test_signing_rejects_unsigned_and_accepts_signed(tmp_path):
    key = bytes(range(32))
    kf = tmp_path / "key.hex"
    kf.write_text(key.hex())
    link = MavlinkLink(LinkConfig(url="udpin:127.0.0.1:0", signing_key_path=str(kf)))
    link.open()
    peer = UdpPeer(link.local_address)
    try:
        hb = mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)
        peer.send(Encoder(1, 1).pack(hb))  # unsigned
        with pytest.raises(LinkLost):
            link.connect(timeout_s=0.3)
        assert link.health().parser.unsigned_rejected == 1
        bad = Encoder(1, 1)
        bad.mav.signing.secret_key = bytes(32)
        bad.mav.signing.sign_outgoing = True
        bad.mav.signing.timestamp = 1
        peer.send(bad.pack(hb))  # wrong key
        good = Encoder(1, 1)
        good.mav.signing.secret_key = key
        good.mav.signing.sign_outgoing = True
        good.mav.signing.timestamp = 10
        pkt = good.pack(hb)
        peer.send(pkt)
        link.connect(timeout_s=30.0)
        peer.send(pkt)  # a replay
        _eventually(lambda: link.health().parser.replayed >= 1, "the replay parsed")
        p = link.health().parser
        assert p.bad_signature == 1 and p.replayed == 1
    finally:
        peer.close()
        link.close()
