"""MAVLink 2 signing (``--signing-key FILE``): signed traffic accepted, the rest refused.

The MAVLink signing spec: a vehicle with a key signs what it sends and drops unsigned and
wrongly signed packets (Kestrel: docs/mavlink.md, "Signing"). Without ``--signing-key`` these
checks are skipped.
"""

from __future__ import annotations

import contextlib
import hashlib

from pymavlink.dialects.v20 import common as mavlink

from mission.check.registry import CheckContext, Group, check

REFUSED_WAIT_S = 1.5
"""How long a refused command is watched for an ACK, wall s (an answer comes in ms)."""
LOOK_S = 1.5
"""How long the vehicle's own packets are looked at, wall s."""


def _need_key(ctx: CheckContext) -> bytes:
    if ctx.signing_key is None:
        hb = ctx.facts.heartbeat
        signs = bool(hb.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED)
        ctx.skip("no --signing-key given" + (" (the vehicle signs its packets: it will "
                                             "ignore ours without its key)" if signs else ""))
    return ctx.signing_key


@contextlib.contextmanager
def _sending(ctx: CheckContext, *, key: bytes | None, signed: bool):
    """Send with ``key`` (``signed`` False: unsigned) while inside; the real key afterwards."""
    signing = ctx.link.mav.signing
    saved = (signing.secret_key, signing.sign_outgoing)
    signing.secret_key, signing.sign_outgoing = (key if key is not None else saved[0]), signed
    try:
        yield
    finally:
        signing.secret_key, signing.sign_outgoing = saved


def _version_ack(ctx: CheckContext, timeout_s: float):
    return ctx.link.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                            [mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION], timeout_s=timeout_s,
                            resend_s=None)


def _still_answered(ctx: CheckContext) -> None:
    ack = _version_ack(ctx, 3.0)
    ctx.require(ack is not None, "a correctly signed command is no longer answered afterwards")


@check(Group.SIGNING, "signed command ACKed; every autopilot packet signed with the key",
       timeout_s=10)
def signing_signed_accepted(ctx: CheckContext) -> None:
    """With the shared key, signed commands are accepted, and the vehicle signs what it sends
    (the signatures verify with the key)."""
    _need_key(ctx)
    ack = _version_ack(ctx, 3.0)
    ctx.require(ack is not None, "no COMMAND_ACK to a signed command")
    signed = unsigned = 0
    for msg in ctx.link.messages(LOOK_S):
        if ctx.link.from_autopilot(msg):
            if msg.get_signed():
                signed += 1
            else:
                unsigned += 1
    ctx.saw(f"ACK {'signed' if ack.get_signed() else 'UNSIGNED'}; {signed} signed, "
            f"{unsigned} unsigned/badly signed autopilot packets in {LOOK_S:g} s")
    ctx.require(ack.get_signed(), "the ACK is not signed with the key")
    ctx.require(signed > 0 and unsigned == 0, f"{unsigned} autopilot packets not signed with the key")


@check(Group.SIGNING, "unsigned command: no answer; signed ones still answered", timeout_s=10)
def signing_unsigned_refused(ctx: CheckContext) -> None:
    """A vehicle with signing on drops unsigned packets (signing spec; Kestrel counts them as
    ``signing_rejected``): an unsigned REQUEST_MESSAGE gets no ACK."""
    _need_key(ctx)
    with _sending(ctx, key=None, signed=False):
        ack = _version_ack(ctx, REFUSED_WAIT_S)
    ctx.require(ack is None, "an unsigned command was answered: the vehicle does not enforce signing")
    _still_answered(ctx)
    ctx.saw(f"no ACK in {REFUSED_WAIT_S:g} s unsigned; signed answered")


@check(Group.SIGNING, "command signed with a wrong key: no answer; signed ones still answered",
       timeout_s=10)
def signing_bad_signature_refused(ctx: CheckContext) -> None:
    """A wrongly signed packet is dropped and changes nothing (signing spec: the signature is
    verified before the timestamp is recorded), so the real key still works afterwards."""
    key = _need_key(ctx)
    wrong = hashlib.sha256(b"not the key" + key).digest()
    with _sending(ctx, key=wrong, signed=True):
        ack = _version_ack(ctx, REFUSED_WAIT_S)
    ctx.require(ack is None, "a wrongly signed command was answered")
    _still_answered(ctx)
    ctx.saw(f"no ACK in {REFUSED_WAIT_S:g} s with a wrong key; signed answered")
