"""The agent's MAVLink link layer: flies Kestrel's bridge, PX4 or ArduPilot unchanged.

Never imports ``sim_bridge``: everything goes over MAVLink (docs/mavlink.md).
"""
from .base import (CommandAck, CommandRejected, CommandResult, CommandTimeout, FlightControl,
                   FrameDropReason, LinkError, LinkLost, NotSupportedByBackend, ParamError,
                   SetpointFrame, SimResetUnsupported, StartState, StepResult, VelocitySetpoint)
from .config import Backend, ClockMode, LinkConfig
from .frames import CameraFrame, CapturePose, Stream
from .health import JitterStats, LinkHealth, SequenceStats
from .telemetry import FlightMode, LandedState, SystemStatus, TelemetrySnapshot


def open_link(config: LinkConfig):
    """A link object for ``config.backend`` (not yet connected)."""
    if config.backend is Backend.MAVSDK:
        from .mavsdk_backend import MavsdkLink
        return MavsdkLink(config)
    from .mavlink_link import MavlinkLink
    return MavlinkLink(config)


__all__ = [
    "Backend", "CameraFrame", "CapturePose", "ClockMode", "CommandAck", "CommandRejected",
    "CommandResult", "CommandTimeout", "FlightControl", "FlightMode", "FrameDropReason",
    "JitterStats", "LandedState", "LinkConfig", "LinkError", "LinkHealth", "LinkLost",
    "NotSupportedByBackend", "ParamError", "SequenceStats", "SetpointFrame",
    "SimResetUnsupported", "StartState", "StepResult", "Stream", "SystemStatus",
    "TelemetrySnapshot", "VelocitySetpoint", "open_link",
]
