"""Decoding and validation of SET_POSITION_TARGET_LOCAL_NED into offboard setpoints.

Frames honoured (MAV_FRAME): LOCAL_NED 1, LOCAL_OFFSET_NED 7, BODY_NED 8 (MAVSDK's body
velocity), BODY_OFFSET_NED 9 (pymavlink users' body velocity). Body-frame velocities are kept in
the body frame and rotated by the vehicle's *current* yaw at every control update, as PX4 does;
position offsets are resolved once, on receipt.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

MASK_X, MASK_Y, MASK_Z = 0x1, 0x2, 0x4
MASK_VX, MASK_VY, MASK_VZ = 0x8, 0x10, 0x20
MASK_ACCEL = 0x1C0
MASK_FORCE = 0x200
MASK_YAW, MASK_YAW_RATE = 0x400, 0x800

FRAME_LOCAL_NED = 1
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9
SUPPORTED_FRAMES = (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)

NAN = float("nan")


class SetpointRejection(enum.Enum):
    """Why a setpoint was refused (counted, never applied)."""

    UNKNOWN_FRAME = "unknown coordinate frame"
    NON_FINITE = "non-finite value in a used field"
    ABSURD = "value far outside the vehicle's envelope"
    EMPTY = "type mask ignores every field"


class SetpointRejected(ValueError):
    """Raised by :func:`decode_setpoint`; ``reason`` says why."""

    def __init__(self, reason: SetpointRejection, detail: str = "") -> None:
        super().__init__(f"{reason.value}{': ' + detail if detail else ''}")
        self.reason = reason


@dataclass(frozen=True)
class OffboardSetpoint:
    """One accepted offboard setpoint. NaN means "not set" for every field.

    ``position_ned_m`` is absolute NED (offsets already resolved). ``velocity`` is NED when
    ``velocity_in_body`` is False, else body (x forward, y right, z down) and rotated by the
    current yaw when used. Units: m, m/s, rad, rad/s.
    """

    position_ned_m: tuple[float, float, float]
    velocity: tuple[float, float, float]
    velocity_in_body: bool
    yaw_rad: float
    yaw_rate_rad_s: float

    def velocity_ned_m_s(self, yaw_rad: float) -> tuple[float, float, float]:
        """Velocity target in NED for a vehicle at heading ``yaw_rad``."""
        vx, vy, vz = self.velocity
        if not self.velocity_in_body:
            return vx, vy, vz
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        return c * vx - s * vy, s * vx + c * vy, vz


@dataclass(frozen=True)
class SetpointLimits:
    """Limits applied to accepted setpoints (from PX4 parameters)."""

    xy_vel_max_m_s: float
    """Horizontal speed limit (MPC_XY_VEL_MAX)."""
    z_vel_max_up_m_s: float
    """Climb speed limit (MPC_Z_VEL_MAX_UP)."""
    z_vel_max_dn_m_s: float
    """Descent speed limit (MPC_Z_VEL_MAX_DN)."""
    yaw_rate_max_rad_s: float
    """Yaw-rate limit (MPC_YAWRAUTO_MAX)."""
    max_offset_m: float = 10_000.0
    """Positions farther than this from home are absurd and rejected."""


def _field(values: tuple[float, ...], masked: tuple[bool, ...]) -> tuple[float, ...]:
    return tuple(NAN if m else float(v) for v, m in zip(values, masked))


def decode_setpoint(
    msg,
    limits: SetpointLimits,
    position_ned_m: tuple[float, float, float],
    yaw_rad: float,
) -> OffboardSetpoint:
    """Validate and decode a SET_POSITION_TARGET_LOCAL_NED message.

    ``position_ned_m`` and ``yaw_rad`` are the vehicle's current pose, used to resolve offset
    frames. Raises :class:`SetpointRejected`; never returns a non-finite used field.
    """
    frame = int(msg.coordinate_frame)
    if frame not in SUPPORTED_FRAMES:
        raise SetpointRejected(SetpointRejection.UNKNOWN_FRAME, f"frame {frame}")
    mask = int(msg.type_mask)
    pos = _field((msg.x, msg.y, msg.z), (bool(mask & MASK_X), bool(mask & MASK_Y), bool(mask & MASK_Z)))
    vel = _field((msg.vx, msg.vy, msg.vz), (bool(mask & MASK_VX), bool(mask & MASK_VY), bool(mask & MASK_VZ)))
    yaw = NAN if mask & MASK_YAW else float(msg.yaw)
    yaw_rate = NAN if mask & MASK_YAW_RATE else float(msg.yaw_rate)
    used = []
    for value, ignored in zip(
        (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate),
        (mask & MASK_X, mask & MASK_Y, mask & MASK_Z, mask & MASK_VX, mask & MASK_VY,
         mask & MASK_VZ, mask & MASK_YAW, mask & MASK_YAW_RATE),
    ):
        if not ignored:
            used.append(float(value))
    if not used:
        raise SetpointRejected(SetpointRejection.EMPTY)
    if not all(math.isfinite(v) for v in used):
        raise SetpointRejected(SetpointRejection.NON_FINITE)

    speed_cap = 10.0 * max(limits.xy_vel_max_m_s, limits.z_vel_max_up_m_s)
    if any(abs(v) > speed_cap for v in vel if v == v):
        raise SetpointRejected(SetpointRejection.ABSURD, f"speed above {speed_cap:.0f} m/s")
    if yaw_rate == yaw_rate and abs(yaw_rate) > 10.0 * limits.yaw_rate_max_rad_s:
        raise SetpointRejected(SetpointRejection.ABSURD, "yaw rate")
    if yaw == yaw and abs(yaw) > 4.0 * math.pi:
        raise SetpointRejected(SetpointRejection.ABSURD, "yaw")

    body = frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)
    # Positions: absolute for LOCAL_NED, offsets for the others.
    if frame == FRAME_LOCAL_NED:
        abs_pos = pos
    else:
        ox, oy, oz = (0.0 if v != v else v for v in pos)
        if body:
            c, s = math.cos(yaw_rad), math.sin(yaw_rad)
            ox, oy = c * ox - s * oy, s * ox + c * oy
        offs = (ox, oy, oz)
        abs_pos = tuple(NAN if p != p else position_ned_m[i] + offs[i] for i, p in enumerate(pos))
    if any(abs(p) > limits.max_offset_m for p in abs_pos if p == p):
        raise SetpointRejected(SetpointRejection.ABSURD, "position")
    if body and yaw == yaw and frame == FRAME_BODY_OFFSET_NED:
        yaw = yaw_rad + yaw

    vx, vy, vz = vel
    if vx == vx and vy == vy:
        h = math.hypot(vx, vy)
        if h > limits.xy_vel_max_m_s:
            k = limits.xy_vel_max_m_s / h
            vx, vy = vx * k, vy * k
    else:
        if vx == vx:
            vx = max(-limits.xy_vel_max_m_s, min(limits.xy_vel_max_m_s, vx))
        if vy == vy:
            vy = max(-limits.xy_vel_max_m_s, min(limits.xy_vel_max_m_s, vy))
    if vz == vz:
        vz = max(-limits.z_vel_max_up_m_s, min(limits.z_vel_max_dn_m_s, vz))
    if yaw_rate == yaw_rate:
        yaw_rate = max(-limits.yaw_rate_max_rad_s, min(limits.yaw_rate_max_rad_s, yaw_rate))
    return OffboardSetpoint(
        position_ned_m=abs_pos,  # type: ignore[arg-type]
        velocity=(vx, vy, vz),
        velocity_in_body=body,
        yaw_rad=yaw,
        yaw_rate_rad_s=yaw_rate,
    )
