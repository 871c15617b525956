"""MAV_CMD_* (COMMAND_LONG / COMMAND_INT) onto the simulation (docs/mavlink.md, "Commands").

:func:`execute` decodes a command's seven parameters (NaN: not given, as MAVSDK sends them),
applies it to the :class:`~sim_bridge.simulation.Simulation` or the telemetry streams, and says
what the adapter answers: the COMMAND_ACK (with an optional STATUSTEXT) and what follows it —
requested messages, or a sim reset's step reply. It sends nothing itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot.commander import FORCE_MAGIC, CommandOutcome, CommandResult, StartState
from sim_bridge.mavlink_io.streams import REQUESTABLE_ONCE, IntervalError, MessageStreams
from sim_bridge.mavlink_io.telemetry import HOME_ALT_AMSL_M
from sim_bridge.simulation import Simulation

MAV_CMD_KESTREL_SIM_RESET = mavlink.MAV_CMD_USER_1
"""Kestrel's sim reset: p1 seed (NaN: the next of the sequence), p2 start state (NaN: hover
in Hold), p3 episode index (NaN: counted)."""
MAX_SEED = 0x7FFFFFFF


@dataclass(frozen=True)
class CommandReply:
    """What the adapter sends for a command: the ACK, then :attr:`then` in order, then (after
    a sim reset) the step reply."""

    outcome: CommandOutcome
    """ACK result, result_param2 and an optional STATUSTEXT."""
    then: tuple[int, ...] = ()
    """Message ids to send right after the ACK (MAV_CMD_REQUEST_MESSAGE and the like)."""
    was_reset: bool = False
    """The command reset the simulation: the new episode's first state, a step reply, follows
    the ACK."""


def _reply(result: CommandResult, text: str | None = None) -> CommandReply:
    return CommandReply(CommandOutcome(result, text))


def execute(sim: Simulation, streams: MessageStreams, command: int, p: list[float]) -> CommandReply:
    """Apply MAV_CMD ``command`` with params ``p`` (seven floats, NaN = not given). Raises
    only on a bug (the adapter then answers FAILED and logs it)."""
    cmd = sim.commander
    finite = [v == v for v in p]
    if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        if not finite[0] or p[0] not in (0.0, 1.0):
            return _reply(CommandResult.DENIED, "Arm/disarm: param1 must be 0 or 1")
        force = math.isfinite(p[1]) and int(p[1]) == FORCE_MAGIC  # (±inf: int() raised)
        return CommandReply(cmd.arm(p[0] == 1.0, force, sim.view()))
    if command == mavlink.MAV_CMD_NAV_TAKEOFF:
        alt = p[6] - HOME_ALT_AMSL_M if finite[6] else math.nan  # p7: AMSL, m
        return CommandReply(cmd.takeoff(alt, sim.view()))
    if command == mavlink.MAV_CMD_NAV_LAND:
        return CommandReply(cmd.land(sim.view()))
    if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return CommandReply(cmd.return_to_launch(sim.view()))
    if command == mavlink.MAV_CMD_DO_SET_MODE:
        return CommandReply(cmd.set_mode(p[0], p[1], p[2], sim.view()))
    if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
        return _request_message(streams, p[0])
    if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return CommandReply(CommandOutcome(CommandResult.ACCEPTED),
                            then=(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,))
    if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        return _set_interval(streams, p[0], p[1])
    if command == MAV_CMD_KESTREL_SIM_RESET:
        return _sim_reset(sim, p)
    return _reply(CommandResult.UNSUPPORTED)


def _request_message(streams: MessageStreams, msg_id: float) -> CommandReply:
    if not math.isfinite(msg_id) or msg_id < 0:
        return _reply(CommandResult.DENIED, "Request message: invalid id")
    mid = int(msg_id)
    if mid in REQUESTABLE_ONCE or streams.streamed(mid):
        return CommandReply(CommandOutcome(CommandResult.ACCEPTED), then=(mid,))
    return _reply(CommandResult.UNSUPPORTED)


def _set_interval(streams: MessageStreams, msg_id: float, interval_us: float) -> CommandReply:
    if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
        return _reply(CommandResult.DENIED, "Message interval: invalid params")
    mid = int(msg_id)
    if not streams.streamed(mid):
        return _reply(CommandResult.UNSUPPORTED)
    try:
        streams.set_interval(mid, interval_us)
    except IntervalError as exc:
        return _reply(CommandResult.DENIED, str(exc))
    return _reply(CommandResult.ACCEPTED)


def _sim_reset(sim: Simulation, p: list[float]) -> CommandReply:
    seed_p, start_p, episode_p = p[0], p[1], p[2]
    seed = None
    if seed_p == seed_p and seed_p >= 0:
        if seed_p > MAX_SEED or seed_p != int(seed_p):  # (inf is caught before int())
            return _reply(CommandResult.DENIED, "Sim reset: seed must be an integer")
        seed = int(seed_p)
    if start_p != start_p:
        start_code = int(StartState.HOVER_HOLD)
    elif not math.isfinite(start_p):
        return _reply(CommandResult.DENIED, "Sim reset: unknown start state")
    else:
        start_code = int(start_p)
    try:
        start = StartState(start_code)
    except ValueError:
        return _reply(CommandResult.DENIED, f"Sim reset: unknown start state {start_code}")
    if episode_p == episode_p and not math.isfinite(episode_p):
        return _reply(CommandResult.DENIED, "Sim reset: episode must be finite")
    used = sim.reset(seed, start, int(episode_p) if episode_p == episode_p else None)
    return CommandReply(CommandOutcome(CommandResult.ACCEPTED, None, used), was_reset=True)
