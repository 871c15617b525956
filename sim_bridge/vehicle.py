"""The simulated multicopter: JSBSim F450 dynamics + the PX4-style cascade + arming and a
PX4-like land detector. This is what the autopilot endpoint flies.

Units SI, frames NED (world) / FRD (body), see :mod:`sim_bridge.fdm`. Time advances only in
:meth:`Vehicle.step`, in whole physics steps of :data:`sim_bridge.fdm.DT_S` (1/120 s).

Arming: disarmed → every motor at 0 (stopped) and the controller's integrators cleared.
Armed and landed → motors at ``LandDetectorConfig.idle_throttle`` until the target asks for a
climb (PX4 spools at idle on the ground). :meth:`Vehicle.kill` cuts the motors for good
(crash); the vehicle falls and stays on the ground until :meth:`Vehicle.reset`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .controller import ControlTarget, Controller, ControllerConfig
from .fdm import DT_S, FlightDynamics, GeodeticHome, VehicleState

__all__ = ["LandDetectorConfig", "Vehicle"]


@dataclass
class LandDetectorConfig:
    """PX4-like land detector thresholds [LNDMC_*]."""

    z_vel_max_m_s: float = 0.5
    """Vertical speed below which the vehicle may be landed, m/s [LNDMC_Z_VEL_MAX]."""
    xy_vel_max_m_s: float = 1.0
    """Horizontal speed below which the vehicle may be landed, m/s [LNDMC_XY_VEL_MAX]."""
    low_thrust_ratio: float = 0.8
    """'Low thrust' = commanded collective below this fraction of the hover throttle."""
    trigger_time_s: float = 1.0
    """How long all conditions must hold before ``landed`` turns true, s [LNDMC_TRIG_TIME]."""
    idle_throttle: float = 0.05
    """Per-motor throttle while armed and landed (props spin, no lift), 0..1."""
    takeoff_vz_sp_m_s: float = -0.2
    """A vertical velocity setpoint below this (climbing, NED) spools up from landed, m/s."""


class Vehicle:
    """JSBSim F450 + controller, stepped in lockstep.

    ``Vehicle(config, home, land_config)``; then :meth:`reset`, :meth:`step`, :attr:`state`.
    """

    dt_s: float = DT_S
    """Physics step, s."""

    def __init__(self, config: ControllerConfig | None = None,
                 home: GeodeticHome | None = None,
                 land_config: LandDetectorConfig | None = None) -> None:
        self.fdm = FlightDynamics(home)
        self.controller = Controller(config, DT_S)
        self.land_config = land_config or LandDetectorConfig()
        self._armed = False
        self._landed = True
        self._landed_timer_s = 0.0
        self._state: VehicleState | None = None
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self, position_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0,
              airborne: bool = False, armed: bool | None = None) -> VehicleState:
        """Start over at ``position_ned_m`` (m NED) heading ``yaw_rad`` (rad), at rest.

        ``airborne=True``: hovering at that z with rotors at speed, armed (unless ``armed`` is
        given), holding that position and yaw. ``airborne=False``: on the ground below
        (north, east), disarmed (unless ``armed``), landed. Returns the new state.
        """
        self.fdm.reset(position_ned_m, yaw_rad, airborne)
        self.controller.reset(yaw_rad)
        n, e, d = (float(v) for v in position_ned_m)
        if airborne:
            self.controller.set_target(ControlTarget.hold((n, e, d), yaw_rad))
        else:
            self.controller.set_target(ControlTarget.hold((n, e, 0.0), yaw_rad))
        self._armed = airborne if armed is None else bool(armed)
        self._landed = not airborne
        self._landed_timer_s = self.land_config.trigger_time_s if self._landed else 0.0
        if not self._armed:
            self.fdm.set_motors(0.0, 0.0, 0.0, 0.0)
        self._state = self.fdm.state
        return self._state

    @property
    def reset_prepared(self) -> bool:
        """What the next :meth:`reset` needs is already loaded (see :meth:`prepare_reset`)."""
        return self.fdm.has_spare

    def prepare_reset(self) -> bool:
        """Load ahead of time what the next :meth:`reset` needs — a fresh JSBSim instance,
        ≈ 2.7 ms — for a caller with idle time; the reset is bit-for-bit the same. True if it
        loaded something, False if it was already prepared."""
        if self.fdm.has_spare:
            return False
        self.fdm.prepare_spare()
        return True

    def kill(self) -> None:
        """Crash: motors off for good and disarmed; it falls and stays on the ground."""
        self.fdm.kill()
        self._armed = False
        self.controller.reset_integrators()
        self._state = None

    @property
    def killed(self) -> bool:
        """True after :meth:`kill` until :meth:`reset`."""
        return self.fdm.killed

    # ------------------------------------------------------------------ arming / config
    @property
    def armed(self) -> bool:
        """Motors enabled. Setting True is refused (stays False) after :meth:`kill`. The
        vehicle owns this state: the autopilot's commander reads it and arms and disarms
        through it (:class:`sim_bridge.autopilot.commander.Motors`)."""
        return self._armed

    @armed.setter
    def armed(self, value: bool) -> None:
        value = bool(value) and not self.fdm.killed
        if value and not self._armed:
            self.controller.reset_integrators()
            s = self.fdm.read_kinematics()
            if self._landed:
                # Hold where it stands; a takeoff target makes it climb.
                self.controller.reset(s[8])
                self.controller.set_target(ControlTarget.hold((s[0], s[1], 0.0)))
        self._armed = value
        if not value:
            self.fdm.set_motors(0.0, 0.0, 0.0, 0.0)

    def arm(self) -> None:
        """Same as ``armed = True``."""
        self.armed = True

    def disarm(self) -> None:
        """Same as ``armed = False`` (motors stop at once, even in the air)."""
        self.armed = False

    @property
    def config(self) -> ControllerConfig:
        """The controller configuration in use."""
        return self.controller.config

    def set_config(self, config: ControllerConfig) -> None:
        """Change gains/limits at runtime (takes effect on the next step)."""
        self.controller.set_config(config)

    # ------------------------------------------------------------------ stepping
    def step(self, target: ControlTarget | None = None, duration_s: float = DT_S
             ) -> VehicleState:
        """Track ``target`` (None → keep the current one) for ``ceil(duration_s / dt)``
        physics steps (at least one) and return the new :attr:`state`."""
        self.advance(target, duration_s)
        return self.state

    def advance(self, target: ControlTarget | None = None, duration_s: float = DT_S) -> None:
        """As :meth:`step` without building a :class:`VehicleState` (the hot path of the
        bridge: read :meth:`kinematics` between steps, :attr:`state` when it is needed)."""
        ctrl = self.controller
        if target is not None:
            ctrl.set_target(target)
        n_steps = max(1, math.ceil(duration_s / DT_S - 1e-9))
        fdm = self.fdm
        read = fdm.read_kinematics
        update = ctrl.update
        set_motors = fdm.set_motors
        step_from = fdm.step_from
        wow = fdm._g_wow
        lc = self.land_config
        low_thrust = lc.low_thrust_ratio * ctrl.config.hover_thrust
        idle = lc.idle_throttle
        trig = lc.trigger_time_s
        zv2 = lc.z_vel_max_m_s
        xyv2 = lc.xy_vel_max_m_s * lc.xy_vel_max_m_s
        takeoff_vz = lc.takeoff_vz_sp_m_s
        timer = self._landed_timer_s
        landed = self._landed
        armed = self._armed
        for _ in range(n_steps):
            kin = read()
            if armed:
                m = update(kin)
                if landed and ctrl.last_velocity_sp[2] > takeoff_vz:
                    ctrl.reset_integrators()
                    set_motors(idle, idle, idle, idle)
                    col = 0.0
                else:
                    set_motors(m[0], m[1], m[2], m[3])
                    col = ctrl.last_collective
            else:
                col = 0.0
            step_from(kin)
            vn, ve, vd = kin[3], kin[4], kin[5]
            # (cheap comparisons first: in flight the gear is not read at all)
            if (col < low_thrust and -zv2 < vd < zv2 and vn * vn + ve * ve < xyv2
                    and wow() > 0.5):
                timer += DT_S
                if timer >= trig:
                    landed = True
            else:
                timer = 0.0
                landed = False
        self._landed_timer_s = timer
        self._landed = landed
        if not armed:
            ctrl.reset_integrators()
        self._state = None

    # ------------------------------------------------------------------ read-outs
    @property
    def state(self) -> VehicleState:
        """State after the last :meth:`reset` / :meth:`step` / :meth:`kill` (read from JSBSim
        once per change, then cached; allocates numpy arrays)."""
        if self._state is None:
            self._state = self.fdm.state
        return self._state

    def kinematics(self) -> tuple:
        """Allocation-free read of the current state: ``(n, e, d, vn, ve, vd, roll, pitch,
        yaw, p, q, r)`` in m NED, m/s NED, rad (yaw wrapped to [-π, π) as in
        :attr:`state`), rad/s FRD; velocities and rates are zero once a crashed vehicle
        has come to rest (as in :attr:`state`)."""
        return self.fdm.kinematics()

    @property
    def on_ground(self) -> bool:
        """Gear weight-on-wheels now."""
        return self.fdm.on_ground

    @property
    def landed(self) -> bool:
        """PX4-like landed state: gear on the ground, |vz| < 0.5 m/s, horizontal speed
        < 1 m/s and low (or no) thrust, all for ``trigger_time_s``. The autopilot uses it to
        auto-disarm (COM_DISARM_LAND) and for EXTENDED_SYS_STATE."""
        return self._landed

    @property
    def time_s(self) -> float:
        """Simulated time since the last reset, s."""
        return self.fdm.time_s
