"""Kestrel's extensions: the sim reset and the one simulated clock (lockstep or real time).

They run only on a vehicle that says it is Kestrel's simulator — it publishes the
``KS_STEP_S`` parameter — and are skipped elsewhere (a real PX4 would answer the reset
UNSUPPORTED, docs/mavlink.md).
"""

from __future__ import annotations

import itertools
import math

from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.clock import STEP_END_MESSAGE, ClockMode
from mavlink_contract.params import KS_STEP_S
from mavlink_contract.sim_reset import (
    ACK_SEED_FIELD,
    SIM_RESET_COMMAND,
    StartState,
    encode_sim_reset,
)
from mission.check import px4_modes
from mission.check.registry import CheckContext, Group, check

RESET_SEED = 7
"""The world seed the reset check asks for."""
BAD_START_STATE = max(StartState) + 7
"""A start state no Kestrel vehicle has (DENIED)."""
STEP_REPLY_WALL_S = 5.0
"""How long a step reply may take to arrive, wall s."""
TIMESTAMPED = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
               "SYSTEM_TIME")
"""Autopilot messages stamped with time_boot_ms on the one clock."""
CLOCK_AGREE_S = 0.1
"""Real time: a message's stamp lags the newest stamp seen by at most this, s (a few 40 Hz
control updates; all are stamped when sent)."""
MIN_CLOCK_LOOK_S = 1.5
"""Real time: wall seconds the clock is watched."""


def _need_kestrel(ctx: CheckContext) -> None:
    if not ctx.facts.kestrel():
        ctx.skip(f"not a Kestrel simulator (no {KS_STEP_S} parameter)")


def _step_reply(ctx: CheckContext) -> dict[str, list]:
    """Autopilot and camera messages up to and including the step-end marker."""
    out: dict[str, list] = {}
    for msg in ctx.link.messages(STEP_REPLY_WALL_S):
        if msg.get_srcSystem() != ctx.link.target_system:
            continue
        out.setdefault(msg.get_type(), []).append(msg)
        if msg.get_type() == STEP_END_MESSAGE and ctx.link.from_autopilot(msg):
            return out
    ctx.fail(f"no {STEP_END_MESSAGE} ending the step reply within {STEP_REPLY_WALL_S:g} s")
    raise AssertionError


def _reset(ctx: CheckContext, seed: int, start: StartState):
    ack = ctx.link.command(SIM_RESET_COMMAND, encode_sim_reset(seed, start), resend_s=None)
    ctx.require(ack is not None, "no COMMAND_ACK to the sim reset")
    ctx.require(ack.result == mavlink.MAV_RESULT_ACCEPTED, f"sim reset result {ack.result}")
    ctx.require(getattr(ack, ACK_SEED_FIELD) == seed,
                f"ACK {ACK_SEED_FIELD} {getattr(ack, ACK_SEED_FIELD)}, asked seed {seed}")
    return _step_reply(ctx)


@check(Group.KESTREL, "sim reset (MAV_CMD_USER_1): ACCEPTED with the seed, a step reply ending in "
       "SYSTEM_TIME, on the ground disarmed in Hold, same seed → same start; bad start DENIED",
       timeout_s=25)
def kestrel_sim_reset(ctx: CheckContext) -> None:
    """Kestrel's sim reset (docs/mavlink.md, "Kestrel sim reset"): ACCEPTED with result_param2
    = the seed, followed by the episode's first state ending with SYSTEM_TIME; start state
    GROUND is disarmed in Hold, on the ground; the same seed gives the same start pose; the
    clock does not go back; an unknown start state is DENIED."""
    _need_kestrel(ctx)
    link = ctx.link
    bad = link.command(SIM_RESET_COMMAND, [math.nan, BAD_START_STATE], resend_s=None)
    ctx.require(bad is not None and bad.result == mavlink.MAV_RESULT_DENIED,
                f"start state {BAD_START_STATE}: {None if bad is None else bad.result}, expected DENIED")
    before = link.vehicle_time_s  # (None in lockstep before any step: nothing streams)
    poses = []
    for _ in range(2):
        reply = _reset(ctx, RESET_SEED, StartState.GROUND)
        ctx.require("LOCAL_POSITION_NED" in reply, f"step reply without LOCAL_POSITION_NED: {sorted(reply)}")
        pos, end = reply["LOCAL_POSITION_NED"][-1], reply[STEP_END_MESSAGE][-1]
        end_s = end.time_boot_ms / 1000.0
        ctx.require(before is None or end_s >= before - 1e-3,
                    f"clock went back across the reset: {before} → {end_s:.3f} s")
        before = max(end_s, link.vehicle_time_s or end_s)
        att = reply.get("ATTITUDE", [None])[-1]
        poses.append((round(pos.x, 3), round(pos.y, 3), None if att is None else round(att.yaw, 3)))
    ok = link.wait_state(lambda s: not s.armed and px4_modes.is_mode(s.custom_mode, px4_modes.Px4Mode.HOLD)
                         and s.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                         vehicle_s=2.0, wall_s=5.0)
    state = link.state
    ctx.saw(f"seed {RESET_SEED} twice: start {poses[0]} and {poses[1]}; "
            f"{'armed' if state.armed else 'disarmed'} {px4_modes.name(state.custom_mode)}")
    ctx.require(ok, "not on the ground, disarmed, in Hold after a GROUND reset")
    ctx.require(poses[0] == poses[1], "the same seed gave two start poses")


@check(Group.KESTREL, "one clock: lockstep steps of KS_STEP_S ending in SYSTEM_TIME; real time: "
       "stamps agree, never go back, TIMESYNC on the same clock", timeout_s=20)
def kestrel_clock(ctx: CheckContext) -> None:
    """Kestrel's one simulated clock (docs/mavlink.md, "Clocks and lockstep"): in lockstep each
    SET_POSITION_TARGET_LOCAL_NED advances KS_STEP_S and is answered by one reply whose stamps
    all equal its closing SYSTEM_TIME; in real time every stamped message, camera captures and
    TIMESYNC's tc1 read the same clock, which only goes forward."""
    _need_kestrel(ctx)
    mode = ctx.facts.clock_mode()
    step_s = ctx.facts.param_value(KS_STEP_S)
    ctx.require(step_s is not None, f"no {KS_STEP_S} value")
    if mode is ClockMode.LOCKSTEP:
        _lockstep_steps(ctx, step_s)
    else:
        _realtime_clock(ctx)


def _lockstep_steps(ctx: CheckContext, step_s: float) -> None:
    ends = []
    for _ in range(3):
        ctx.link.send_setpoint(mavlink.MAV_FRAME_LOCAL_NED, 0x05C7, yaw_rate=0.0)
        reply = _step_reply(ctx)
        end_ms = reply[STEP_END_MESSAGE][-1].time_boot_ms
        for mtype in TIMESTAMPED:
            for m in reply.get(mtype, []):
                ctx.require(m.time_boot_ms == end_ms, f"{mtype} at {m.time_boot_ms} ms in a step ending at {end_ms} ms")
        ends.append(end_ms)
    steps = [(b - a) / 1000.0 for a, b in itertools.pairwise(ends)]
    ctx.saw(f"lockstep: steps of {', '.join(f'{s:.3f}' for s in steps)} s, {KS_STEP_S} {step_s:g}")
    ctx.require(all(abs(s - step_s) <= 1.5e-3 for s in steps), f"steps {steps}, {KS_STEP_S} {step_s:g}")


def _realtime_clock(ctx: CheckContext) -> None:
    link = ctx.link
    newest: dict[str, int] = {}
    lag_s = 0.0
    ts1 = 424242
    link.mav.timesync_send(0, ts1)
    tc1_s = tc1_at = None
    t_start = link.vehicle_time_s
    for msg in link.messages(MIN_CLOCK_LOOK_S):
        if msg.get_srcSystem() != link.target_system:
            continue
        mtype = msg.get_type()
        if mtype == "TIMESYNC" and msg.ts1 == ts1 and msg.tc1 != 0:
            tc1_s, tc1_at = msg.tc1 / 1e9, link.vehicle_time_s
        if mtype not in TIMESTAMPED and mtype != "CAMERA_IMAGE_CAPTURED":
            continue
        t = int(msg.time_boot_ms)
        ctx.require(t >= newest.get(mtype, t), f"{mtype} went back: {newest.get(mtype)} → {t} ms")
        newest[mtype] = t
        # each message is stamped when it is sent: it lags the newest stamp by little
        lag_s = max(lag_s, (link.vehicle_time_s or 0.0) - t / 1000.0)
    t_end = link.vehicle_time_s
    ctx.require(t_start is not None and t_end is not None and t_end > t_start,
                "the vehicle clock did not advance in real time")
    ctx.require(tc1_s is not None, "no TIMESYNC answer")
    ctx.saw(f"real time: {len(newest)} stamped message types, none more than "
            f"{lag_s * 1000:.0f} ms behind; clock +{t_end - t_start:.2f} s in "
            f"{MIN_CLOCK_LOOK_S:g} s wall; TIMESYNC tc1 {(tc1_s - tc1_at) * 1000:+.0f} ms off")
    ctx.require(lag_s <= CLOCK_AGREE_S, f"a message stamped {lag_s:.2f} s behind the others")
    ctx.require(abs(tc1_s - tc1_at) <= CLOCK_AGREE_S, "TIMESYNC tc1 is not the telemetry's clock")
