"""Kestrel's sim reset: ``MAV_CMD_USER_1`` as COMMAND_LONG (docs/mavlink.md, "Kestrel sim reset").

Params (NaN = not given, as MAVSDK sends unused params):

==== ==================================================================================
p1   world seed, an integer 0…``MAX_SEED``; NaN or < 0: the next world of the sequence
p2   start state (:class:`StartState`); NaN: ``DEFAULT_START_STATE``
p3   episode index to record; NaN: the vehicle counts
p4   layout seed, an integer 0…``MAX_SEED``: the obstacle layout (a built-in world's
     procedural layout is generated from it); NaN or < 0: keep the current layout
p5-7 unused (NaN)
==== ==================================================================================

The world seed picks an episode within a layout (start pose, lighting, the person); the
layout seed picks the layout itself (where the obstacles stand). A vehicle starts in the
layout of its own configured seed; a reset with a layout seed rebuilds that layout (and stays
in it for later resets that give none). Same layout seed and world seed → the same episode,
whatever was flown before.

A real autopilot answers UNSUPPORTED. A Kestrel vehicle answers DENIED (with a STATUSTEXT)
for params :func:`decode_sim_reset` refuses, else ACCEPTED with ``result_param2`` = the seed
used (the world seed: the ACK does not echo the layout seed), then the new episode's first
step reply (ending with the clock's step-end marker). Seeds above 2**24 (world or layout)
arrive rounded to a float32 integer.
"""
from __future__ import annotations

import enum
import math
import operator
from collections.abc import Sequence
from typing import NamedTuple

from .dialect import enum_value

__all__ = ["ACK_SEED_FIELD", "DEFAULT_START_STATE", "MAX_SEED", "SIM_RESET_COMMAND",
           "SimResetParamError", "SimResetRequest", "StartState", "decode_sim_reset",
           "encode_sim_reset"]

SIM_RESET_COMMAND = enum_value("MAV_CMD", "MAV_CMD_USER_1")
"""Command id of the sim reset (31010): a user command, so a real autopilot refuses it."""

MAX_SEED = 0x7FFFFFFF
"""Largest world seed p1 may carry (int32 range). COMMAND_LONG params are float32: a seed
above 2**24 arrives rounded to a float32 integer, and the ACK's ``result_param2`` (an int32)
says which seed the world was built from."""

ACK_SEED_FIELD = "result_param2"
"""The COMMAND_ACK field that carries the world seed the vehicle used."""


class StartState(enum.IntEnum):
    """Where a reset puts the vehicle (p2)."""

    GROUND = 0
    """On the ground, disarmed, in Hold."""
    HOVER_HOLD = 1
    """Hovering armed in Hold at the world's start altitude, props spun up."""
    HOVER_OFFBOARD = 2
    """Hovering armed in OFFBOARD with a zero-velocity setpoint."""


DEFAULT_START_STATE = StartState.HOVER_HOLD
"""The start state of a reset whose p2 is NaN."""


class SimResetRequest(NamedTuple):
    """A decoded sim reset."""

    seed: int | None
    """World seed; None: the next world of the vehicle's seed sequence."""
    start: StartState
    """Start state of the vehicle."""
    episode: int | None
    """Episode index to record; None: the vehicle counts."""
    layout: int | None = None
    """Layout seed (where the obstacles stand); None: keep the current layout."""


class SimResetParamError(ValueError):
    """Sim-reset params a vehicle must refuse (DENIED); the message is the STATUSTEXT."""


def encode_sim_reset(seed: int | None = None, start: StartState = DEFAULT_START_STATE,
                     episode: int | None = None, layout: int | None = None
                     ) -> tuple[float, ...]:
    """The seven COMMAND_LONG params (p1…p7) of a reset. Raises ValueError for a seed or a
    layout seed outside 0…MAX_SEED (or not an integer), a start state that is not a
    :class:`StartState` or a negative episode."""
    seed = _index_or_none(seed, "seed", MAX_SEED)
    layout = _index_or_none(layout, "layout", MAX_SEED)
    try:
        start = StartState(start)
    except ValueError:
        raise ValueError(f"sim reset: unknown start state {start!r}") from None
    episode = _index_or_none(episode, "episode", MAX_SEED)
    nan = math.nan
    return (nan if seed is None else float(seed), float(int(start)),
            nan if episode is None else float(episode),
            nan if layout is None else float(layout), nan, nan, nan)


def _index_or_none(v, what: str, most: int) -> int | None:
    if v is None:
        return None
    try:
        i = operator.index(v)  # ints and numpy integers; floats and strings are refused
    except TypeError:
        raise ValueError(f"sim reset: {what} must be an integer, got {v!r}") from None
    if not 0 <= i <= most:
        raise ValueError(f"sim reset: {what} must be in 0..{most}, got {i}")
    return i


def decode_sim_reset(params: Sequence[float]) -> SimResetRequest:
    """The reset that params p1…p7 ask for. Raises :class:`SimResetParamError` (its text
    fits a STATUSTEXT) for a seed or layout seed that is not an integer in 0…MAX_SEED, a
    start state that is not one of :class:`StartState` (±inf included) or an infinite
    episode index."""
    seed_p, start_p, episode_p = params[0], params[1], params[2]
    layout_p = params[3] if len(params) > 3 else math.nan
    seed = _seed_param(seed_p, "seed")
    layout = _seed_param(layout_p, "layout")
    if start_p != start_p:
        start_code = int(DEFAULT_START_STATE)
    elif not math.isfinite(start_p):
        raise SimResetParamError("Sim reset: unknown start state")
    else:
        start_code = int(start_p)
    try:
        start = StartState(start_code)
    except ValueError:
        raise SimResetParamError(f"Sim reset: unknown start state {start_code}") from None
    if episode_p == episode_p and not math.isfinite(episode_p):
        raise SimResetParamError("Sim reset: episode must be finite")
    return SimResetRequest(seed, start, int(episode_p) if episode_p == episode_p else None,
                           layout)


def _seed_param(v: float, what: str) -> int | None:
    """A seed param: None for NaN or < 0, else the integer (SimResetParamError if it is not
    one in 0…MAX_SEED)."""
    if v != v or v < 0:
        return None
    if v > MAX_SEED or v != int(v):  # (inf is caught before int())
        raise SimResetParamError(f"Sim reset: {what} must be an integer")
    return int(v)
