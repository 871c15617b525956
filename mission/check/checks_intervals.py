"""Message intervals: MAV_CMD_SET_MESSAGE_INTERVAL honoured, measured on the vehicle's clock."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from mission.check.registry import CheckContext, Group, check

PROBE_MSG = "ATTITUDE"
"""The stream whose interval is changed (streamed by PX4 and Kestrel, carries time_boot_ms)."""
PROBE_ID = mavlink.MAVLINK_MSG_ID_ATTITUDE
PROBE_INTERVAL_US = 200_000
"""The interval asked for: 5 Hz, slower than any default ATTITUDE stream."""
RATE_TOLERANCE = 0.2
"""Measured rate within ±20 % of the one asked for."""
MEASURE_VEHICLE_S = 1.5
"""Vehicle seconds a rate is measured over."""


def _rate(ctx: CheckContext, vehicle_s: float) -> tuple[float, int]:
    """(Hz, count) of PROBE_MSG over ``vehicle_s`` of its own time_boot_ms."""
    stamps: list[int] = []
    t0 = None
    for msg in ctx.link.messages(vehicle_s * 4 + 3):
        if msg.get_type() == PROBE_MSG and ctx.link.from_autopilot(msg):
            stamps.append(int(msg.time_boot_ms))
        now = ctx.link.vehicle_time_s
        if now is None:
            continue
        t0 = now if t0 is None else t0
        if now - t0 >= vehicle_s:
            break
    if len(stamps) < 2 or stamps[-1] == stamps[0]:
        return 0.0, len(stamps)
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0), len(stamps)


def _set_interval(ctx: CheckContext, interval_us: float) -> None:
    ack = ctx.link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [PROBE_ID, interval_us])
    ctx.require(ack is not None, f"no COMMAND_ACK for SET_MESSAGE_INTERVAL {interval_us:g} µs")
    ctx.require(ack.result == mavlink.MAV_RESULT_ACCEPTED,
                f"SET_MESSAGE_INTERVAL {interval_us:g} µs: result {ack.result}")


def _restore(ctx: CheckContext) -> None:
    with ctx.link.extra_time(5.0):
        ctx.link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [PROBE_ID, 0])


@check(Group.INTERVALS, "ATTITUDE at 5 Hz ±20 % (on its time_boot_ms) after SET_MESSAGE_INTERVAL "
       "200000 µs; back to the default after 0", timeout_s=25, streaming=True)
def message_interval_rate(ctx: CheckContext) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL sets a stream's rate, and interval 0 restores the default
    (MAVLink message-interval protocol). Rates are measured on the messages' own timestamps,
    not on arrival times."""
    default_hz, n = _rate(ctx, 1.0)
    ctx.require(n >= 2, f"{PROBE_MSG} not streamed ({n} in 1 s)")
    want = 1e6 / PROBE_INTERVAL_US
    try:
        _set_interval(ctx, PROBE_INTERVAL_US)
        got, n = _rate(ctx, MEASURE_VEHICLE_S)
        ctx.saw(f"default {default_hz:.1f} Hz → {got:.2f} Hz ({n} msgs)")
        ctx.require(abs(got - want) <= RATE_TOLERANCE * want, f"{got:.2f} Hz, asked {want:g} Hz")
        _set_interval(ctx, 0)
        back, n = _rate(ctx, 1.0)
        ctx.saw(f"→ {back:.1f} Hz after interval 0")
        ctx.require(abs(back - default_hz) <= RATE_TOLERANCE * default_hz,
                    f"interval 0 gave {back:.1f} Hz, default was {default_hz:.1f} Hz")
    finally:
        _restore(ctx)


@check(Group.INTERVALS, "no ATTITUDE for 1 s of vehicle time after SET_MESSAGE_INTERVAL −1; it "
       "returns after 0", timeout_s=20, streaming=True)
def message_interval_off(ctx: CheckContext) -> None:
    """Interval −1 stops a stream and 0 brings it back (MAVLink message-interval protocol);
    "1 s" is read on the vehicle's clock from its other timestamped messages."""
    try:
        _set_interval(ctx, -1)
        _, n = _rate(ctx, 1.0)
        ctx.require(n == 0, f"{n} {PROBE_MSG} in 1 s after interval −1")
        _set_interval(ctx, 0)
        _, back = _rate(ctx, 1.0)
        ctx.require(back >= 2, f"{back} {PROBE_MSG} in 1 s after interval 0")
        ctx.saw(f"0 in 1 s when off, {back} in 1 s after 0")
    finally:
        _restore(ctx)
