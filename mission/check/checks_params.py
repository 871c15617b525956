"""The parameter protocol: list, read by name and index, set and restore, refusals.

What a PX4 does (``mavlink_parameters.cpp``): PARAM_REQUEST_LIST first sends a ``_HASH_CHECK``
value (index −1) and then every parameter; a PARAM_SET of a known name with the right type is
applied and echoed by PARAM_VALUE; an unknown name gets no PARAM_VALUE (newer PX4: PARAM_ERROR);
a wrong type is ignored. PX4 does not check ranges on PARAM_SET (QGroundControl does, from its
metadata); Kestrel's bridge refuses out-of-range values with the unchanged PARAM_VALUE and a
STATUSTEXT (docs/mavlink.md, "Parameters").
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.param_encoding import int32_to_wire
from mission.check.link import param_name
from mission.check.registry import CheckContext, Group, check

HARMLESS_PARAMS = ("MIS_TAKEOFF_ALT",)
"""REAL32 parameters that may be changed for a moment on the ground (PX4 names): the takeoff
altitude does nothing until the next takeoff, and the checks restore it."""
SYSID_PARAMS = ("MAV_SYS_ID", "SYSID_THISMAV")
"""The parameter that holds the system id (PX4, ArduPilot)."""
UNKNOWN_PARAM = "KC_NO_SUCH_PRM"
"""A name no autopilot has."""
REFUSAL_WAIT_S = 1.0
"""How long a refused PARAM_SET is watched for a PARAM_VALUE, wall s."""


def _harmless(ctx: CheckContext) -> tuple[str, float]:
    """A harmless REAL32 parameter this vehicle has, and its value now (skip if none)."""
    for name in HARMLESS_PARAMS:
        msg = ctx.link.param_read(name, timeout_s=1.5)
        if msg is not None and msg.param_type == mavlink.MAV_PARAM_TYPE_REAL32:
            return name, float(msg.param_value)
    ctx.skip(f"none of the harmless parameters {', '.join(HARMLESS_PARAMS)} on this vehicle")
    raise AssertionError  # (skip raised)


def _restore(ctx: CheckContext, name: str, value: float) -> None:
    with ctx.link.extra_time(5.0):
        echo = ctx.link.param_set(name, value, mavlink.MAV_PARAM_TYPE_REAL32)
        if echo is None or not math.isclose(echo.param_value, value, rel_tol=1e-6):
            ctx.fail(f"could not restore {name} to {value:g}")


@check(Group.PARAMS, "PARAM_REQUEST_LIST: one param_count, every index 0…count−1 (missing ones "
       "retried by index), unique names", timeout_s=30)
def param_list_complete(ctx: CheckContext) -> None:
    """PARAM_REQUEST_LIST yields the whole list (MAVLink parameter protocol): a constant
    param_count and every index once; indices missed are asked for again by
    PARAM_REQUEST_READ(index), as QGroundControl does."""
    table = ctx.facts.params()
    ctx.require(table.count >= 0, "no PARAM_VALUE after PARAM_REQUEST_LIST")
    names = [n for n, _, _ in table.by_index.values()]
    ctx.saw(f"{len(table.by_index)}/{table.count} parameters, {len(table.retried)} retried by index")
    ctx.require(len(table.counts_seen) == 1, f"param_count changed: {sorted(table.counts_seen)}")
    ctx.require(not table.missing, f"indices never received: {table.missing[:10]}")
    ctx.require(len(set(names)) == len(names), "a name appears at two indices")
    ctx.require(all(0 <= i < table.count for i in table.by_index), "an index outside 0…count−1")


@check(Group.PARAMS, "PARAM_REQUEST_READ by name: the list's value and index; the sysid "
       "parameter decodes to the HEARTBEAT's sysid", timeout_s=15)
def param_read_by_name(ctx: CheckContext) -> None:
    """PARAM_REQUEST_READ by name answers with PARAM_VALUE of that name, index and value as
    in the list; the system-id parameter decodes (PX4: INT32 bytewise in the float) to the
    sysid the HEARTBEAT comes from."""
    table = ctx.facts.params()
    ctx.require(bool(table.by_index), "the parameter list is empty")
    name = next((n for n in SYSID_PARAMS if table.index_of(n) is not None), table.by_index[0][0])
    msg = ctx.link.param_read(name)
    ctx.require(msg is not None, f"no PARAM_VALUE for {name}")
    index = table.index_of(name)
    value = ctx.facts.decode(msg.param_value, int(msg.param_type))
    ctx.saw(f"{name} = {value:g} at index {msg.param_index}")
    ctx.require(msg.param_index == index, f"index {msg.param_index}, the list said {index}")
    listed = table.by_index[index][1]
    ctx.require(msg.param_value == listed or (math.isnan(listed) and math.isnan(msg.param_value)),
                f"value {msg.param_value!r}, the list said {listed!r}")
    if name in SYSID_PARAMS:
        ctx.require(int(value) == ctx.link.target_system,
                    f"{name} decodes to {value:g}, HEARTBEAT sysid {ctx.link.target_system}")


@check(Group.PARAMS, "PARAM_REQUEST_READ by index: the list's name at that index", timeout_s=15)
def param_read_by_index(ctx: CheckContext) -> None:
    """PARAM_REQUEST_READ with an index (param_id empty) answers with the parameter at that
    index of the list (MAVLink parameter protocol)."""
    table = ctx.facts.params()
    ctx.require(table.count > 0, "the parameter list is empty")
    checked = []
    for index in sorted({0, table.count // 2, table.count - 1}):
        msg = ctx.link.param_read(index=index)
        ctx.require(msg is not None, f"no PARAM_VALUE for index {index}")
        ctx.require(param_name(msg) == table.by_index[index][0],
                    f"index {index} is {param_name(msg)!r}, the list said {table.by_index[index][0]!r}")
        checked.append(f"{index}={param_name(msg)}")
    ctx.saw(", ".join(checked))


@check(Group.PARAMS, "PARAM_SET of a harmless parameter echoed by PARAM_VALUE, read back, then "
       "restored", timeout_s=15)
def param_set_round_trip(ctx: CheckContext) -> None:
    """PARAM_SET is acknowledged by a PARAM_VALUE with the new value, a later read gives it,
    and setting the old value restores it (MAVLink parameter protocol: PARAM_SET is answered
    by PARAM_VALUE)."""
    name, old = _harmless(ctx)
    new = old + 0.5
    try:
        echo = ctx.link.param_set(name, new, mavlink.MAV_PARAM_TYPE_REAL32)
        ctx.require(echo is not None, f"no PARAM_VALUE after PARAM_SET {name}")
        ctx.require(math.isclose(echo.param_value, new, rel_tol=1e-6),
                    f"echo {echo.param_value:g}, sent {new:g}")
        back = ctx.link.param_read(name)
        ctx.require(back is not None and math.isclose(back.param_value, new, rel_tol=1e-6),
                    f"read back {None if back is None else back.param_value}")
    finally:
        _restore(ctx, name, old)
    ctx.saw(f"{name} {old:g} → {new:g} → {old:g}")


@check(Group.PARAMS, "PARAM_SET of an unknown name: no PARAM_VALUE of it, nothing added",
       timeout_s=15)
def param_set_unknown_refused(ctx: CheckContext) -> None:
    """A PARAM_SET naming a parameter the vehicle does not have creates nothing: no
    PARAM_VALUE of that name answers it (PX4: PARAM_ERROR DOES_NOT_EXIST or a STATUSTEXT;
    Kestrel: a STATUSTEXT), a read by name finds nothing, param_count stays."""
    table = ctx.facts.params()
    texts_before = len(ctx.link.seen.statustexts)
    ctx.link.mav.param_set_send(ctx.link.target_system, ctx.link.target_component,
                                UNKNOWN_PARAM.encode("ascii"), 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    errors = []
    echo = None
    for msg in ctx.link.messages(REFUSAL_WAIT_S):
        if msg.get_type() == "PARAM_VALUE" and param_name(msg) == UNKNOWN_PARAM:
            echo = msg
        elif msg.get_type() == "PARAM_ERROR":
            errors.append(msg)
    said = ctx.link.seen.statustexts[texts_before:]
    ctx.require(echo is None, f"PARAM_VALUE {UNKNOWN_PARAM} = {echo and echo.param_value}")
    read = ctx.link.param_read(UNKNOWN_PARAM, timeout_s=1.0)
    ctx.require(read is None, f"{UNKNOWN_PARAM} can be read after the set")
    probe = ctx.link.param_read(index=0)
    ctx.require(probe is not None and probe.param_count == table.count,
                f"param_count now {probe and probe.param_count}, was {table.count}")
    ctx.saw("no PARAM_VALUE; " + (f"PARAM_ERROR {errors[-1].error}" if errors else
                                  f"STATUSTEXT {said[-1]!r}" if said else "nothing said"))


@check(Group.PARAMS, "PARAM_SET with the wrong type (INT32 for a REAL32): value unchanged",
       timeout_s=15)
def param_set_wrong_type_refused(ctx: CheckContext) -> None:
    """A PARAM_SET whose param_type is not the parameter's does not change it (PX4 ignores it;
    Kestrel answers with the unchanged PARAM_VALUE and a STATUSTEXT)."""
    name, old = _harmless(ctx)
    wire = int32_to_wire(int(old) + 7)
    ctx.link.mav.param_set_send(ctx.link.target_system, ctx.link.target_component,
                                name.encode("ascii"), wire, mavlink.MAV_PARAM_TYPE_INT32)
    echo = ctx.link.wait_for("PARAM_VALUE", REFUSAL_WAIT_S, lambda m: param_name(m) == name)
    back = ctx.link.param_read(name)
    ctx.require(back is not None, f"no PARAM_VALUE for {name}")
    if back.param_value != old:
        _restore(ctx, name, old)
        ctx.fail(f"{name} changed to {back.param_value!r} by an INT32 PARAM_SET (restored)")
    ctx.saw(f"{name} stays {old:g}" + ("; echoed unchanged" if echo is not None else "; no echo"))


@check(Group.PARAMS, "PARAM_SET out of the documented range or not finite: value unchanged "
       "(Kestrel)", timeout_s=15)
def param_set_out_of_range_refused(ctx: CheckContext) -> None:
    """Kestrel refuses a PARAM_SET outside a parameter's documented range, or not finite: the
    unchanged PARAM_VALUE and a STATUSTEXT (docs/mavlink.md, "Parameters"). Parameter ranges
    are not published over MAVLink and PX4 does not check them on PARAM_SET, so this runs only
    on Kestrel's simulator."""
    if not ctx.facts.kestrel():
        ctx.skip("not a Kestrel simulator: PX4 does not range-check PARAM_SET (the GCS does)")
    name, old = _harmless(ctx)
    for bad in (-1.0, math.inf, math.nan):
        ctx.link.param_set(name, bad, mavlink.MAV_PARAM_TYPE_REAL32, timeout_s=REFUSAL_WAIT_S)
        back = ctx.link.param_read(name)
        ctx.require(back is not None, f"no PARAM_VALUE for {name}")
        if back.param_value != old:
            _restore(ctx, name, old)
            ctx.fail(f"{name} = {bad} accepted: now {back.param_value!r} (restored)")
    ctx.saw(f"{name} stays {old:g} after -1, inf, nan")
