"""Exceptions of ``agent.env``: what the env refuses, and why, in words a user can act on."""
from __future__ import annotations

from agent.link import LinkError


class VehicleResetUnsupported(LinkError):
    """reset() on an autopilot that cannot reset a simulation (a real vehicle)."""


class EnvConfigMismatch(ValueError):
    """The ``EnvConfig`` disagrees with the vehicle it flies (read from its parameters at
    construction): e.g. ``step_s`` ≠ ``KS_STEP_S``, or ``max_depth_m`` beyond the depth
    camera's range ``KS_CAM_MAX_M``. The message names the field, both values and the fix."""


class DetectorUnavailable(RuntimeError):
    """The person detector that was asked for (``detector="auto"``) cannot be loaded: its
    weights file is missing or the detector failed to build. The message names the weights
    path and the cause; ``detector=False`` (``kestrel fly --no-detector``) flies without one."""
