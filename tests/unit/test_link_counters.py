"""One set of names for the link's counters: ``LinkHealth.counters()`` is what the env's
``info["link"]``, ``kestrel fly``'s summary and ``kestrel endurance``'s CSV report, and each
counter moves when its event happens."""
from __future__ import annotations

import dataclasses
import re

from agent.env.link_counters import LINK_GAUGES, add_counters, env_link_counters, link_info
from agent.link import FrameDropReason
from agent.link.health import (LINK_COUNTERS, HeartbeatMonitor, LinkHealth, ParserStats,
                               SequenceTracker)


def _health(tracker=None, **kw) -> LinkHealth:
    if tracker is not None:
        kw.update(sequence=tracker.stats(), sequence_total=tracker.totals())
    return LinkHealth(**kw)


def test_the_names_are_documented_snake_case_and_in_order():
    c = LinkHealth().counters()
    assert list(c) == list(LINK_COUNTERS)
    assert all(v == 0 and type(v) is int for v in c.values())
    assert all(re.fullmatch(r"[a-z0-9_]+", k) and LINK_COUNTERS[k] for k in c)
    assert {f"frame_drops_{r.value}" for r in FrameDropReason} <= set(c)


def test_a_counter_moves_when_its_event_happens():
    base = LinkHealth().counters()
    t = SequenceTracker()
    for seq in (0, 1, 4, 4, 4, 2):  # 2 and 3 skipped, 4 twice repeated, 2 arrives late
        t.observe(1, 1, seq)
    hb = HeartbeatMonitor(timeout_s=1.0)
    hb.beat(0.0)
    hb.check(5.0)
    h = _health(t, heartbeats_received=hb.received, heartbeat_losses=hb.losses,
                parser=ParserStats(packets_ok=7, bad_crc=2, unparsed_bytes=13, out_of_order=1,
                                   stale_after_reset=3),
                frames_ok={"depth": 4, "rgb": 5},
                frame_drops={FrameDropReason.MISSING_CHUNK: 2, FrameDropReason.STALE_FRAME: 1},
                setpoints_sent=6, commands_sent=2, command_timeouts=1)
    c = h.counters()
    moved = {k: v for k, v in c.items() if v != base[k]}
    assert moved == {
        "heartbeats_received": 1, "heartbeat_losses": 1, "packets_received": 4,
        "packets_lost": 1, "packets_duplicated": 2, "packets_reordered": 1,
        "packets_parsed": 7, "packets_bad_crc": 2, "unparsed_bytes": 13,
        "telemetry_out_of_order": 1, "packets_stale_after_reset": 3, "frames_ok": 9,
        "frame_drops": 3, "frame_drops_missing_chunk": 2, "frame_drops_stale_frame": 1,
        "setpoints_sent": 6, "commands_sent": 2, "command_timeouts": 1}
    # every parser counter has its name (a new ParserStats field must get one)
    for f in dataclasses.fields(ParserStats):
        one = LinkHealth(parser=ParserStats(**{f.name: 1})).counters()
        assert sum(one.values()) == 1, f.name


class _Link:
    def __init__(self, h): self.h = h
    def health(self): return self.h


class _Closed:
    def health(self): raise OSError("closed")


class _Env:
    def __init__(self, link): self.link = link
    @property
    def unwrapped(self): return self


def test_the_env_the_fly_summary_and_the_endurance_csv_use_the_same_names():
    from mission.endurance_record import FIELDS
    h = LinkHealth(frames_ok={"depth": 2}, setpoints_sent=3)
    info = link_info(_Link(h))
    assert list(info) == [*LINK_GAUGES, *LINK_COUNTERS]
    assert env_link_counters(_Env(_Link(h))) == h.counters()
    assert set(LINK_COUNTERS) | set(LINK_GAUGES) <= set(FIELDS)
    assert link_info(_Closed()) == {} and env_link_counters(_Env(None)) == {}
    total = add_counters({}, h.counters())
    assert add_counters(total, h.counters())["setpoints_sent"] == 6

