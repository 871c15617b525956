"""Command acknowledgement: every command is answered, unsupported ones included."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from mission.check.link import GCS_COMPID, GCS_SYSID
from mission.check.registry import CheckContext, Group, check

EXTRA_ACK_WAIT_S = 0.7
"""After the first ACK, how long to watch for a second one to the same command, wall s."""


def unused_command_id() -> int:
    """A MAV_CMD id the common dialect does not define: the first after MAV_CMD_USER_5."""
    defined = mavlink.enums["MAV_CMD"]
    cmd = mavlink.MAV_CMD_USER_5 + 1
    while cmd in defined:
        cmd += 1
    return cmd


def _result(value: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(int(value))
    return entry.name.removeprefix("MAV_RESULT_") if entry else str(value)


def _acks_for(ctx: CheckContext, command: int, *, use_int: bool, timeout_s: float) -> list:
    """Send ``command`` once (no resend) and gather its COMMAND_ACKs."""
    ctx.link.send_command(command, [], use_int=use_int)
    first = ctx.link.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command)
    if first is None:
        return []
    acks = [first]
    for msg in ctx.link.messages(EXTRA_ACK_WAIT_S):
        if msg.get_type() == "COMMAND_ACK" and msg.command == command and ctx.link.from_autopilot(msg):
            acks.append(msg)
    return acks


@check(Group.COMMANDS, "COMMAND_LONG with an undefined MAV_CMD: exactly one COMMAND_ACK "
       "UNSUPPORTED, addressed to us", timeout_s=10)
def command_unsupported_acked(ctx: CheckContext) -> None:
    """A command the autopilot does not know is answered, not ignored: one COMMAND_ACK with
    MAV_RESULT_UNSUPPORTED (MAVLink command protocol), whose target_system/target_component are
    the sender's (MAVLink 2 ACK fields)."""
    cmd = unused_command_id()
    acks = _acks_for(ctx, cmd, use_int=False, timeout_s=3.0)
    ctx.require(bool(acks), f"no COMMAND_ACK for command {cmd} within 3 s ({ctx.link.seen.summary()})")
    ack = acks[0]
    ctx.saw(f"command {cmd}: {len(acks)} ACK, {_result(ack.result)}, to {ack.target_system}/{ack.target_component}")
    ctx.require(ack.result == mavlink.MAV_RESULT_UNSUPPORTED, f"result {_result(ack.result)}")
    ctx.require(len(acks) == 1, f"{len(acks)} ACKs for one command")
    ctx.require((ack.target_system, ack.target_component) in ((GCS_SYSID, GCS_COMPID), (0, 0)),
                f"ACK addressed to {ack.target_system}/{ack.target_component}")


@check(Group.COMMANDS, "COMMAND_INT answered as COMMAND_LONG: REQUEST_MESSAGE ACCEPTED (+ message), "
       "undefined MAV_CMD UNSUPPORTED", timeout_s=15)
def command_int_and_long(ctx: CheckContext) -> None:
    """COMMAND_INT is handled like COMMAND_LONG (MAVLink command protocol: either may carry a
    command): MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION) is ACCEPTED and the message follows by
    both; an undefined command is UNSUPPORTED by both."""
    link = ctx.link
    seen = []
    for use_int in (False, True):
        kind = "COMMAND_INT" if use_int else "COMMAND_LONG"
        ack = link.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                           [mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION], use_int=use_int)
        ctx.require(ack is not None, f"{kind} REQUEST_MESSAGE: no COMMAND_ACK")
        ctx.require(ack.result == mavlink.MAV_RESULT_ACCEPTED,
                    f"{kind} REQUEST_MESSAGE: {_result(ack.result)}")
        ctx.require(link.wait_for("AUTOPILOT_VERSION", 2.0) is not None,
                    f"{kind} REQUEST_MESSAGE: no AUTOPILOT_VERSION")
        acks = _acks_for(ctx, unused_command_id(), use_int=use_int, timeout_s=3.0)
        ctx.require(bool(acks), f"{kind} undefined command: no COMMAND_ACK")
        ctx.require(acks[0].result == mavlink.MAV_RESULT_UNSUPPORTED,
                    f"{kind} undefined command: {_result(acks[0].result)}")
        seen.append(f"{kind}: ACCEPTED + AUTOPILOT_VERSION, UNSUPPORTED")
    ctx.saw("; ".join(seen))
