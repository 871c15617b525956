"""Identity and heartbeat: who the vehicle says it is, how often, in which framing."""

from __future__ import annotations

import itertools

from pymavlink.dialects.v20 import common as mavlink

from mission.check import px4_modes
from mission.check.registry import CheckContext, Group, check

MAX_HEARTBEAT_GAP_S = 2.0
"""Longest gap between two HEARTBEATs accepted, wall s (nominal 1 Hz; GCSs call a link lost
after about 3–5 s)."""
MAX_HEARTBEAT_HZ = 3.0
"""More HEARTBEATs than this per second (when nothing changes) is a flood."""
NON_VEHICLE_TYPES = {
    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB, mavlink.MAV_TYPE_CAMERA, mavlink.MAV_TYPE_CHARGING_STATION,
    mavlink.MAV_TYPE_FLARM, mavlink.MAV_TYPE_SERVO, mavlink.MAV_TYPE_ODID,
    mavlink.MAV_TYPE_BATTERY, mavlink.MAV_TYPE_LOG, mavlink.MAV_TYPE_OSD, mavlink.MAV_TYPE_IMU,
    mavlink.MAV_TYPE_GPS, mavlink.MAV_TYPE_WINCH, mavlink.MAV_TYPE_GENERIC,
}
"""MAV_TYPEs that are components, not vehicles."""


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums[enum].get(int(value))
    return entry.name if entry is not None else f"{enum} {value}"


@check(Group.IDENTITY, "autopilot HEARTBEAT about 1 Hz: no gap > 2 s, not > 3 Hz", timeout_s=10)
def heartbeat_rate(ctx: CheckContext) -> None:
    """The autopilot sends HEARTBEAT at about 1 Hz (MAVLink heartbeat protocol).

    HEARTBEAT has no timestamp, so this one is measured on the wall clock, over a few seconds
    in which the checker changes nothing (a PX4 also sends one at each mode change).
    """
    obs = ctx.facts.observation()
    times = obs.heartbeat_wall_s
    ctx.require(len(times) >= 2, f"{len(times)} HEARTBEAT in {obs.wall_s:g} s")
    gaps = [b - a for a, b in itertools.pairwise(times)]
    rate = (len(times) - 1) / (times[-1] - times[0]) if times[-1] > times[0] else float("inf")
    ctx.saw(f"{len(times)} in {obs.wall_s:g} s, {rate:.2f} Hz, longest gap {max(gaps):.2f} s")
    ctx.require(max(gaps) <= MAX_HEARTBEAT_GAP_S, f"a {max(gaps):.2f} s gap between HEARTBEATs")
    ctx.require(rate <= MAX_HEARTBEAT_HZ, f"{rate:.1f} Hz is a flood")


@check(Group.IDENTITY, "compid 1, a vehicle MAV_TYPE, an autopilot MAV_AUTOPILOT, mavlink_version 3",
       timeout_s=5)
def heartbeat_identity(ctx: CheckContext) -> None:
    """The autopilot is component 1 (MAV_COMP_ID_AUTOPILOT1; MAVSDK requires it), a vehicle
    type, a known autopilot, and says MAVLink version 3 (HEARTBEAT spec)."""
    hb = ctx.facts.heartbeat
    link = ctx.link
    ctx.saw(f"sysid {link.target_system} compid {link.target_component}, "
            f"{_enum_name('MAV_TYPE', hb.type)}, {_enum_name('MAV_AUTOPILOT', hb.autopilot)}, "
            f"mavlink_version {hb.mavlink_version}")
    ctx.require(link.target_component == mavlink.MAV_COMP_ID_AUTOPILOT1,
                f"autopilot is component {link.target_component}, not 1")
    ctx.require(int(hb.type) not in NON_VEHICLE_TYPES, f"type {_enum_name('MAV_TYPE', hb.type)} is not a vehicle")
    ctx.require(int(hb.autopilot) in mavlink.enums["MAV_AUTOPILOT"]
                and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID, "autopilot type invalid")
    ctx.require(hb.mavlink_version == 3, f"mavlink_version {hb.mavlink_version}, not 3")


@check(Group.IDENTITY, "base_mode CUSTOM_MODE_ENABLED; a known PX4 mode; a defined system_status",
       timeout_s=10)
def heartbeat_mode(ctx: CheckContext) -> None:
    """base_mode, custom_mode and system_status are sane: the custom-mode flag is set, a PX4
    custom_mode decodes to a PX4 mode (``main << 16 | sub << 24``), system_status is a MAV_STATE,
    and every heartbeat of the look agrees (nothing changed it)."""
    obs = ctx.facts.observation()
    hbs = obs.heartbeats or [ctx.facts.heartbeat]
    hb = hbs[-1]
    ctx.saw(f"base_mode 0x{hb.base_mode:02x}, custom_mode 0x{hb.custom_mode:08x}"
            + (f" ({px4_modes.name(hb.custom_mode)})" if ctx.facts.is_px4 else "")
            + f", {_enum_name('MAV_STATE', hb.system_status)}")
    ctx.require(bool(hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED not set")
    ctx.require(int(hb.system_status) in mavlink.enums["MAV_STATE"]
                and hb.system_status != mavlink.MAV_STATE_ENUM_END, "system_status not a MAV_STATE")
    if ctx.facts.is_px4:
        main, sub = px4_modes.split(int(hb.custom_mode))
        ctx.require(main in px4_modes.MAIN_MODES, f"PX4 main mode {main} unknown")
        if main == px4_modes.Px4Mode.HOLD.main:
            ctx.require(sub in px4_modes.AUTO_SUB_MODES, f"PX4 AUTO sub mode {sub} unknown")
    modes = {(h.base_mode, h.custom_mode) for h in hbs}
    ctx.require(len(modes) == 1, f"mode changed while nobody asked: {sorted(modes)}")


@check(Group.IDENTITY, "every autopilot packet MAVLink 2 (0xFD)", timeout_s=10)
def mavlink2_framing(ctx: CheckContext) -> None:
    """The autopilot speaks MAVLink 2 framing (magic 0xFD) — needed for signing, message ids
    above 255 and trimmed payloads."""
    obs = ctx.facts.observation()
    v2 = obs.magic.get(mavlink.PROTOCOL_MARKER_V2, 0)
    v1 = obs.magic.get(mavlink.PROTOCOL_MARKER_V1, 0)
    ctx.saw(f"{v2} MAVLink 2 and {v1} MAVLink 1 packets in {obs.wall_s:g} s")
    ctx.require(v2 > 0 and v1 == 0, "MAVLink 1 packets from the autopilot")


@check(Group.IDENTITY, "MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION) ACCEPTED, then AUTOPILOT_VERSION "
       "with the MAVLINK2 capability", timeout_s=10)
def autopilot_version(ctx: CheckContext) -> None:
    """AUTOPILOT_VERSION comes on request by MAV_CMD_REQUEST_MESSAGE (what MAVSDK asks for on
    connect) and declares MAV_PROTOCOL_CAPABILITY_MAVLINK2."""
    version = ctx.facts.autopilot_version()
    ctx.require(version is not None, "no AUTOPILOT_VERSION after REQUEST_MESSAGE")
    caps = [e.name.removeprefix("MAV_PROTOCOL_CAPABILITY_")
            for bit, e in mavlink.enums["MAV_PROTOCOL_CAPABILITY"].items()
            if bit and version.capabilities & bit and "ENUM_END" not in e.name]
    sw = version.flight_sw_version
    ctx.saw(f"flight_sw {sw >> 24}.{(sw >> 16) & 0xFF}.{(sw >> 8) & 0xFF}; {', '.join(caps)}")
    ctx.require(bool(version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2),
                "MAVLINK2 capability not declared")
