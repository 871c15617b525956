"""PX4-named parameters the simulated autopilot exposes, and their MAVLink encoding.

PX4 sends INT32 parameters *bytewise* in PARAM_VALUE's float field (the int's four bytes
reinterpreted as an IEEE float); MAVSDK and QGroundControl expect exactly that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavlink_contract.mav_enums import ParamType
from mavlink_contract.param_encoding import int32_from_wire, int32_to_wire
from mavlink_contract.params import (KS_CAM_MAX_M, KS_CAM_RATE, KS_COLL_RADIUS, KS_MISSION_MAX,
                                     KS_OBL_LAND_T, KS_STEP_S)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name, type, default, allowed range, unit and meaning."""

    name: str
    """PX4 name (at most 16 characters)."""
    type: ParamType
    """MAVLink type: INT32 or REAL32."""
    default: float
    """Default value."""
    min_value: float
    """Smallest accepted value."""
    max_value: float
    """Largest accepted value."""
    unit: str
    """Unit of the value (``m``, ``m/s``, ``m/s^2``, ``s``, ``deg``, ``deg/s``, ``Hz`` or
    empty)."""
    description: str
    """What the parameter does in the simulator."""


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("MAV_SYS_ID", ParamType.INT32, 1, 1, 254, "", "MAVLink system id (applies on restart)"),
    ParamSpec("MIS_TAKEOFF_ALT", ParamType.REAL32, 2.5, 0.5, 100.0, "m", "takeoff altitude above home"),
    ParamSpec("COM_OF_LOSS_T", ParamType.REAL32, 1.0, 0.1, 60.0, "s", "offboard setpoint loss timeout"),
    ParamSpec("COM_OBL_RC_ACT", ParamType.INT32, 5, 0, 7, "", "offboard loss action: 4 Land, 5 Hold (others fall back to Hold)"),
    ParamSpec(KS_OBL_LAND_T, ParamType.REAL32, 10.0, 0.0, 600.0, "s", "further setpoint loss in failsafe Hold before landing"),
    ParamSpec("COM_DISARM_LAND", ParamType.REAL32, 2.0, -1.0, 20.0, "s", "auto-disarm delay after landing (<0: never)"),
    ParamSpec("MPC_XY_VEL_MAX", ParamType.REAL32, 5.0, 0.5, 20.0, "m/s", "horizontal speed limit"),
    ParamSpec("MPC_Z_VEL_MAX_UP", ParamType.REAL32, 3.0, 0.5, 8.0, "m/s", "climb speed limit"),
    ParamSpec("MPC_Z_VEL_MAX_DN", ParamType.REAL32, 1.5, 0.5, 4.0, "m/s", "descent speed limit"),
    ParamSpec("MPC_TILTMAX_AIR", ParamType.REAL32, 35.0, 20.0, 89.0, "deg", "maximum tilt in the air"),
    ParamSpec("MPC_YAWRAUTO_MAX", ParamType.REAL32, 45.0, 5.0, 360.0, "deg/s", "yaw-rate limit"),
    ParamSpec("MPC_LAND_SPEED", ParamType.REAL32, 0.7, 0.2, 3.0, "m/s", "landing descent speed"),
    ParamSpec("MPC_TKO_SPEED", ParamType.REAL32, 1.5, 0.5, 5.0, "m/s", "takeoff climb speed"),
    ParamSpec("RTL_RETURN_ALT", ParamType.REAL32, 10.0, 1.0, 100.0, "m", "return altitude above home"),
    ParamSpec(KS_STEP_S, ParamType.REAL32, 0.2, 0.01, 2.0, "s", "simulated time per lockstep step"),
    ParamSpec(KS_CAM_RATE, ParamType.REAL32, 10.0, 0.0, 60.0, "Hz", "camera frame rate in real time (0: off)"),
    ParamSpec(KS_CAM_MAX_M, ParamType.REAL32, 20.0, 1.0, 100.0, "m", "depth camera maximum range (read only)"),
    ParamSpec(KS_COLL_RADIUS, ParamType.REAL32, 0.25, 0.05, 2.0, "m", "collision sphere radius of the vehicle"),
    ParamSpec("GF_MAX_HOR_DIST", ParamType.REAL32, 0.0, 0.0, 10000.0, "m", "geofence radius from home: the circle around the world's square bounds (0: none; read only)"),
    ParamSpec("SYS_HITL", ParamType.INT32, 0, 0, 1, "", "always 0: software in the loop"),
    ParamSpec("MPC_XY_CRUISE", ParamType.REAL32, 5.0, 0.5, 20.0, "m/s", "horizontal speed in missions, goto and the orbit's approach (at most MPC_XY_VEL_MAX)"),
    ParamSpec("MPC_ACC_HOR", ParamType.REAL32, 3.0, 0.5, 15.0, "m/s^2", "acceleration and braking of the auto modes' path"),
    ParamSpec("NAV_ACC_RAD", ParamType.REAL32, 2.0, 0.05, 200.0, "m", "waypoint acceptance radius when the item gives none"),
    ParamSpec("NAV_MC_ALT_RAD", ParamType.REAL32, 0.8, 0.05, 200.0, "m", "waypoint acceptance in altitude"),
    ParamSpec("GF_ACTION", ParamType.INT32, 2, 0, 5, "", "geofence breach: 0 none, 1 warning, 2 Hold, 3 Return, 4 terminate, 5 Land"),
    ParamSpec("GF_MAX_VER_DIST", ParamType.REAL32, 0.0, 0.0, 10000.0, "m", "geofence height above home (0: none)"),
    ParamSpec(KS_MISSION_MAX, ParamType.INT32, 500, 1, 65535, "", "most items a mission, geofence or rally list may hold"),
)

READ_ONLY = frozenset({KS_CAM_MAX_M, "GF_MAX_HOR_DIST", "SYS_HITL"})


def encode_value(spec: ParamSpec, value: float) -> float:
    """The float that goes in PARAM_VALUE.param_value for ``value`` (bytewise for INT32)."""
    if spec.type is ParamType.INT32:
        return int32_to_wire(int(value))
    return float(value)


def decode_value(spec: ParamSpec, wire: float) -> float:
    """The value that a PARAM_SET's float field carries for this parameter."""
    if spec.type is ParamType.INT32:
        return float(int32_from_wire(wire))
    return float(wire)


class ParamError(ValueError):
    """A PARAM_SET that cannot be applied; the message names the problem."""


class ParamStore:
    """The current parameter values, by name, in table order (index = position in the table)."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self._specs = {s.name: s for s in PARAM_SPECS}
        self._order = [s.name for s in PARAM_SPECS]
        self._values = {s.name: float(s.default) for s in PARAM_SPECS}
        for name, value in (overrides or {}).items():
            self.set(name, value, force=True)

    def __len__(self) -> int:
        return len(self._order)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def index_of(self, name: str) -> int:
        return self._order.index(name)

    def names(self) -> list[str]:
        return list(self._order)

    def set(self, name: str, value: float, *, force: bool = False) -> float:
        """Set ``name`` to ``value`` (already decoded); returns the stored value.

        Raises ParamError for unknown names, read-only parameters (unless ``force``), non-finite
        values or values outside the range.
        """
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if name in READ_ONLY and not force:
            raise ParamError(f"parameter {name} is read only")
        if not math.isfinite(value):
            raise ParamError(f"parameter {name}: value {value} is not finite")
        if spec.type is ParamType.INT32 and value != int(value):
            raise ParamError(f"parameter {name} is INT32; {value} is not an integer")
        if not (spec.min_value <= value <= spec.max_value):
            raise ParamError(
                f"parameter {name}: {value} outside [{spec.min_value}, {spec.max_value}] {spec.unit}"
            )
        self._values[name] = float(value)
        return self._values[name]
