"""What both link backends share: errors, setpoints, results, frame-drop reasons and the
flight-control Protocol."""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from pymavlink.dialects.v20 import common as mavlink2

from mavlink_contract.mav_enums import CommandResult
from mavlink_contract.sim_reset import SIM_RESET_COMMAND, StartState

from .telemetry import CollisionEvent, FlightMode, StatusText, TelemetrySnapshot


class FrameDropReason(enum.Enum):
    """Why a frame was not handed out."""

    BAD_URL = "bad_url"  #: file_url missing a field, malformed, or an unknown stream/encoding
    INDEX_MISMATCH = "index_mismatch"  #: URL index != image_index
    STREAM_MISMATCH = "stream_mismatch"  #: camera_id does not match the URL's stream
    CAPTURE_FAILED = "capture_failed"  #: capture_result != 1
    HANDSHAKE_WITHOUT_CAPTURE = "handshake_without_capture"
    MISSING_HANDSHAKE = "missing_handshake"  #: chunks or a new capture before the handshake
    DUPLICATE_HANDSHAKE = "duplicate_handshake"
    HANDSHAKE_MISMATCH = "handshake_mismatch"  #: size/w/h/packets/payload/type vs URL
    MISSING_CHUNK = "missing_chunk"  #: a seqnr was skipped
    DUPLICATE_CHUNK = "duplicate_chunk"  #: a seqnr repeated or went backwards
    EXTRA_CHUNK = "extra_chunk"  #: more chunks than announced
    INCOMPLETE = "incomplete"  #: the datagram / stream ended before the last chunk
    CRC_MISMATCH = "crc_mismatch"
    DECODE_ERROR = "decode_error"  #: the image codec refused the bytes
    SHAPE_MISMATCH = "shape_mismatch"  #: decoded image is not (h, w[, 3]) of the right type
    DUPLICATE_FRAME = "duplicate_frame"  #: same stream and index as the previous frame
    #: older than the newest frame of its stream (a reordering link), or captured before the
    #: last sim reset (the previous episode's, delivered late)
    STALE_FRAME = "stale_frame"


__all__ = ["CommandAck", "CommandRejected", "CommandResult", "CommandTimeout", "FlightControl",
           "LinkError", "LinkLost", "NotSupportedByBackend", "ParamError", "SetpointFrame",
           "SimResetUnsupported", "StartState", "StepResult", "VELOCITY_YAWRATE_TYPE_MASK",
           "VelocitySetpoint", "ZERO_BODY"]


# --------------------------------------------------------------------------- errors
class LinkError(RuntimeError):
    """Base of every error the link raises."""


class LinkLost(LinkError):
    """No autopilot heartbeat for ``heartbeat_timeout_s``, or an expected reply never came."""


class CommandTimeout(LinkError):
    """No COMMAND_ACK for a command after all attempts."""

    def __init__(self, command: int, attempts: int) -> None:
        super().__init__(f"command {command} not acknowledged after {attempts} attempt(s)")
        self.command = command
        self.attempts = attempts


class CommandRejected(LinkError):
    """The autopilot answered a command with something other than ACCEPTED."""

    def __init__(self, command: int, result: CommandResult, detail: str = "") -> None:
        msg = f"command {command} rejected: {result.name}"
        super().__init__(msg + (f" ({detail})" if detail else ""))
        self.command = command
        self.result = result
        self.detail = detail


class SimResetUnsupported(LinkError):
    """The autopilot is not a Kestrel simulator (the sim reset, MAV_CMD_USER_1, answered
    UNSUPPORTED)."""

    def __init__(self) -> None:
        super().__init__(f"this autopilot cannot reset a simulation (MAV_CMD_USER_1 = "
                         f"{SIM_RESET_COMMAND} is UNSUPPORTED): it is a real vehicle or a "
                         "non-Kestrel simulator. "
                         "Reposition the vehicle by hand (or fly it back) and start the "
                         "episode without sim_reset().")


class NotSupportedByBackend(LinkError):
    """The selected backend cannot do this (e.g. MAVSDK has no camera frames or lockstep)."""


class ParamError(LinkError):
    """A parameter could not be read or was not set to the requested value."""


# --------------------------------------------------------------------------- setpoints
class SetpointFrame(enum.IntEnum):
    """MAV_FRAME of a velocity setpoint."""

    LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED  #: north, east, down
    LOCAL_OFFSET_NED = mavlink2.MAV_FRAME_LOCAL_OFFSET_NED
    BODY_NED = mavlink2.MAV_FRAME_BODY_NED  #: forward, right, down (yaw-rotated; MAVSDK)
    BODY_OFFSET_NED = mavlink2.MAV_FRAME_BODY_OFFSET_NED  #: forward, right, down (pymavlink users)


VELOCITY_YAWRATE_TYPE_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
"""0x05C7: ignore position, acceleration and yaw (force off); use velocity and yaw rate."""


@dataclass(frozen=True)
class VelocitySetpoint:
    """Velocity (m/s) in ``frame`` plus yaw rate (rad/s, positive clockwise seen from above)."""

    vx_m_s: float = 0.0  #: forward (body) or north (NED)
    vy_m_s: float = 0.0  #: right (body) or east (NED)
    vz_m_s: float = 0.0  #: down
    yaw_rate_rad_s: float = 0.0
    frame: SetpointFrame = SetpointFrame.BODY_OFFSET_NED

    @classmethod
    def body(cls, forward_m_s: float, right_m_s: float, down_m_s: float,
             yaw_rate_rad_s: float = 0.0) -> "VelocitySetpoint":
        return cls(forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s,
                   SetpointFrame.BODY_OFFSET_NED)

    @classmethod
    def ned(cls, north_m_s: float, east_m_s: float, down_m_s: float,
            yaw_rate_rad_s: float = 0.0) -> "VelocitySetpoint":
        return cls(north_m_s, east_m_s, down_m_s, yaw_rate_rad_s, SetpointFrame.LOCAL_NED)

    def __post_init__(self) -> None:
        for v in (self.vx_m_s, self.vy_m_s, self.vz_m_s, self.yaw_rate_rad_s):
            if not math.isfinite(v):
                raise ValueError("setpoint values must be finite")


ZERO_BODY = VelocitySetpoint()


@dataclass(frozen=True)
class CommandAck:
    """An accepted COMMAND_ACK."""

    command: int
    result: CommandResult
    progress: int = 0
    result_param2: int = 0
    attempts: int = 1


@dataclass(frozen=True)
class StepResult:
    """What one lockstep step (or a reset) produced."""

    telemetry: TelemetrySnapshot  #: as of the end-of-step SYSTEM_TIME
    frames: tuple  #: CameraFrame objects completed during the step, in arrival order
    collisions: tuple[CollisionEvent, ...]  #: COLLISIONs received during the step
    statustexts: tuple[StatusText, ...]  #: STATUSTEXTs received during the step
    sim_time_s: float  #: SYSTEM_TIME of the marker
    wall_s: float  #: wall time from send to marker (s)
    seed: int | None = None  #: world seed used (resets only: ACK result_param2)

    def frame(self, stream):
        """The newest frame of ``stream`` (a frames.Stream) in this step, or None."""
        for f in reversed(self.frames):
            if f.stream is stream:
                return f
        return None

    @property
    def collided(self) -> bool:
        return bool(self.collisions)


# --------------------------------------------------------------------------- protocol
@runtime_checkable
class FlightControl(Protocol):
    """The flight-control path both backends offer (real-time flying)."""

    def connect(self, timeout_s: float | None = None) -> None: ...
    def close(self) -> None: ...
    def arm(self, force: bool = False) -> None: ...
    def disarm(self, force: bool = False) -> None: ...
    def takeoff(self, relative_altitude_m: float | None = None) -> None: ...
    def land(self) -> None: ...
    def hold(self) -> None: ...
    def set_mode(self, mode: FlightMode) -> None: ...
    def start_offboard(self, setpoint: VelocitySetpoint | None = None) -> None: ...
    def stop_offboard(self) -> None: ...
    def set_velocity_body(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                          yaw_rate_rad_s: float = 0.0) -> None: ...
    def set_velocity_ned(self, north_m_s: float, east_m_s: float, down_m_s: float,
                         yaw_rate_rad_s: float = 0.0) -> None: ...
    def telemetry(self) -> TelemetrySnapshot: ...
