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

from mavlink_contract.sim_reset import SIM_RESET_COMMAND, SimResetParamError, decode_sim_reset
from sim_bridge.autopilot.commander import FORCE_MAGIC, CommandOutcome, CommandResult
from sim_bridge.mavlink_io.nav_commands import NAV_COMMANDS, execute_nav
from sim_bridge.mavlink_io.streams import REQUESTABLE_ONCE, IntervalError, MessageStreams
from sim_bridge.mavlink_io.telemetry import HOME_ALT_AMSL_M
from sim_bridge.simulation import Simulation
from sim_bridge.world import WorldFileError

MAV_CMD_KESTREL_SIM_RESET = SIM_RESET_COMMAND
"""Kestrel's sim reset (params: mavlink_contract.sim_reset)."""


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
    if command in NAV_COMMANDS:
        return CommandReply(execute_nav(sim, command, p))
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
    try:
        req = decode_sim_reset(p)
    except SimResetParamError as exc:
        return _reply(CommandResult.DENIED, str(exc))
    try:
        used = sim.reset(req.seed, req.start, req.episode, layout=req.layout)
    except WorldFileError:  # a layout of a world file deleted or broken since the start
        return _reply(CommandResult.FAILED, "Sim reset: world file unreadable")
    return CommandReply(CommandOutcome(CommandResult.ACCEPTED, None, used), was_reset=True)
