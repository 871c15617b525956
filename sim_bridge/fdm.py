"""JSBSim ``F450`` quadrotor wrapped in SI units and NED/FRD frames.

Everything that enters or leaves this module is SI and NED:

* **NED frame** — x north, y east, z down, metres; origin = home on the ground (PX4 SITL home
  by default: lat 47.397742°, lon 8.545594°, 488 m AMSL). The ground is the plane z = 0.
* **Vehicle reference point** — the point :data:`CG_HEIGHT_ON_GEAR_M` straight (world-
  vertically) below the centre of gravity. It sits at z ≈ 0 when the vehicle rests on its gear,
  exactly as PX4 reports local z ≈ 0 on the ground. The CG itself is at
  ``position_ned_m - [0, 0, CG_HEIGHT_ON_GEAR_M]``.
* **Body frame** — FRD (x forward, y right, z down); rates in rad/s.

JSBSim's feet, pounds and ft/s stay inside this module.

Motors (JSBSim engine index): 0 front-right (FR), 1 aft-left (AL), 2 front-left (FL),
3 aft-right (AR). FR and AL spin one way, FL and AR the other. The model's own mixer sums a
collective (``fcs/throttle-cmd-norm``), its optional built-in rate loops (``fcs/ScasEngage``)
and one external input per motor (``fcs/cmd{FR,AL,FL,AR}_ext_nd``). This wrapper keeps the
built-in rate loops off and the collective at 0 and drives each motor directly through the
external inputs, so the controller in :mod:`sim_bridge.controller` owns the whole cascade.

Ground contact: the F450's three spring-damper contact points are stiff (ω ≈ 80 rad/s) and
JSBSim's integrator is unstable with them at 1/120 s — a 0.3 m drop launched the model to
120 m, and at rest it chattered at ±0.4 m/s with WOW flickering. Near the ground this wrapper
therefore sub-steps the physics (2 × 1/240 s, or 4 × 1/480 s when descending fast); measured
stable at rest and for touchdowns up to 8 m/s (1/240) and 15 m/s (1/480). After :meth:`kill`
the vehicle falls freely; when it reaches the ground it is laid to rest on its gear and frozen
there ("falls to the ground and stays there") until the next :meth:`reset`.

Resets: every :meth:`FlightDynamics.reset` loads a fresh JSBSim instance (~4 ms): JSBSim's
initial-condition setters convert from the previous state, so a re-used instance gives resets
that differ in the last bits depending on the past; a fresh one makes every reset, and so every
lockstep episode, bit-for-bit repeatable.

Airborne starts: at rest in the air with the props stopped the model sags ~0.27 m while the
props spin up. :meth:`reset` with ``airborne=True`` spins the props up to hover speed first,
then re-applies the initial condition (JSBSim keeps the rotor speed across ``run_ic``), so the
vehicle starts hovering with its rotors already at speed.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field
from enum import IntEnum

import jsbsim
import numpy as np

__all__ = [
    "CG_HEIGHT_ON_GEAR_M",
    "DT_S",
    "HOVER_THROTTLE",
    "FlightDynamics",
    "GeodeticHome",
    "Motor",
    "VehicleState",
]

FT_M = 0.3048
"""Metres per foot."""
DT_S = 1.0 / 120.0
"""Physics step seen from outside, seconds."""
CG_HEIGHT_ON_GEAR_M = 0.150745
"""Height of the CG above the ground when resting on the gear (measured, incl. compression), m."""
HOVER_THROTTLE = 0.4158
"""Per-motor throttle (0..1) that holds the F450 in hover at ~488 m AMSL (measured)."""

_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3
_SUBSTEP_CLEARANCE_M = 0.6
"""Below this gear clearance (plus a velocity margin) the physics is sub-stepped."""


class Motor(IntEnum):
    """JSBSim engine index of each F450 motor."""

    FR = 0
    AL = 1
    FL = 2
    AR = 3


@dataclass(frozen=True)
class GeodeticHome:
    """Home (NED origin) on the WGS84 ellipsoid."""

    lat_deg: float = 47.397742
    """Home geodetic latitude, degrees (PX4 SITL default)."""
    lon_deg: float = 8.545594
    """Home longitude, degrees (PX4 SITL default)."""
    alt_amsl_m: float = 488.0
    """Ground (and home) altitude above mean sea level, metres (PX4 SITL default)."""


@dataclass
class VehicleState:
    """Snapshot of the vehicle. SI units; NED world frame; FRD body frame."""

    time_s: float
    """Simulated time since the last reset, s."""
    position_ned_m: np.ndarray
    """(3,) reference point (see module docstring) in NED from home, m."""
    velocity_ned_m_s: np.ndarray
    """(3,) velocity in NED, m/s."""
    euler_rad: np.ndarray
    """(3,) roll, pitch, yaw (ZYX Tait–Bryan), rad; yaw in (-π, π]."""
    quaternion_wxyz: np.ndarray
    """(4,) attitude quaternion w, x, y, z rotating FRD body vectors into NED (MAVLink's
    ATTITUDE_QUATERNION / CAMERA_IMAGE_CAPTURED convention, "NED → FRD" attitude)."""
    body_rates_frd_rad_s: np.ndarray
    """(3,) body angular rates p, q, r about FRD axes, rad/s."""
    accel_frd_m_s2: np.ndarray
    """(3,) specific force (what an accelerometer reads) in FRD, m/s²; ≈ (0, 0, -9.8) in hover."""
    lat_deg: float
    """Geodetic latitude, degrees."""
    lon_deg: float
    """Longitude, degrees."""
    alt_amsl_m: float
    """Altitude of the reference point above mean sea level, m (= home alt - z)."""
    on_ground: bool
    """True when any landing-gear contact carries weight (JSBSim WOW)."""
    motor_throttle: np.ndarray
    """(4,) applied per-motor throttle 0..1, in :class:`Motor` order (FR, AL, FL, AR)."""
    killed: bool = False
    """True after :meth:`FlightDynamics.kill` until the next reset."""
    extra: dict = field(default_factory=dict)
    """Free-form diagnostics (not part of the contract)."""


_JSBSIM_LOG = logging.getLogger("sim_bridge.fdm.jsbsim")
_JSBSIM_LEVELS = {
    jsbsim.LogLevel.BULK: logging.DEBUG,
    jsbsim.LogLevel.DEBUG: logging.DEBUG,
    jsbsim.LogLevel.INFO: logging.DEBUG,
    jsbsim.LogLevel.STDOUT: logging.DEBUG,
    jsbsim.LogLevel.WARN: logging.WARNING,
    jsbsim.LogLevel.ERROR: logging.ERROR,
    jsbsim.LogLevel.FATAL: logging.CRITICAL,
}
F450_LOAD_NOISE = (
    "YOU HAVE AN INCOMPATIBLE CFG FILE FOR THIS AIRCRAFT",
    "Failed to tie property fcs/",
)
"""What JSBSim says, as ERROR, on every load of the F450 shipped in the ``jsbsim`` wheel (a
version-3.0 file and the sensor properties its systems declare twice): known and harmless for
this model, so logged at DEBUG like JSBSim's banner."""


class _JSBSimToLogging(jsbsim.FGLogger):
    """JSBSim's log records (its banner, warnings, errors) to :mod:`logging`, logger
    ``sim_bridge.fdm.jsbsim``, instead of the process' stdout: nothing of the process is
    swapped or silenced. JSBSim keeps its logger per thread (``jsbsim.set_logger``), so
    :func:`_install_jsbsim_logger` runs in every thread that loads a model."""

    def __init__(self) -> None:
        super().__init__()
        self._level = logging.DEBUG
        self._parts: list[str] = []

    def set_level(self, level) -> None:
        self._level = _JSBSIM_LEVELS.get(level, logging.WARNING)
        self._parts = []

    def file_location(self, filename: str, line: int) -> None:
        self._parts.append(f"{filename}:{line}: ")

    def message(self, message: str) -> None:
        self._parts.append(message)

    def format(self, format) -> None:  # colours and emphasis: not for a log file
        pass

    def flush(self) -> None:
        text = "".join(self._parts).strip()
        self._parts = []
        if not text:
            return
        level = self._level
        if level > logging.DEBUG and any(n in text for n in F450_LOAD_NOISE):
            level = logging.DEBUG
        if _JSBSIM_LOG.isEnabledFor(level):
            _JSBSIM_LOG.log(level, "%s", text)


_THREAD = threading.local()


def _install_jsbsim_logger() -> None:
    """Route this thread's JSBSim output to :mod:`logging` (once per thread)."""
    if getattr(_THREAD, "jsbsim_logger", None) is None:
        _THREAD.jsbsim_logger = _JSBSimToLogging()  # kept alive here, used by JSBSim
        jsbsim.set_logger(_THREAD.jsbsim_logger)


class FlightDynamics:
    """The F450 in JSBSim, stepped at :data:`DT_S` with per-motor throttle commands.

    Hot path: :meth:`step` and :meth:`read_kinematics` use cached property nodes and plain
    floats (no numpy); :attr:`state` builds a :class:`VehicleState` and is meant to be read once
    per control period, not per physics step.
    """

    def __init__(self, home: GeodeticHome | None = None) -> None:
        self.home = home or GeodeticHome()
        lat0 = math.radians(self.home.lat_deg)
        s = math.sin(lat0)
        w = math.sqrt(1.0 - _WGS84_E2 * s * s)
        # Local tangent-plane scale: metres per radian of latitude / longitude at home.
        self._m_per_rad_lat = _WGS84_A_M * (1.0 - _WGS84_E2) / (w * w * w)
        self._m_per_rad_lon = _WGS84_A_M / w * math.cos(lat0)
        self._lat0 = lat0
        self._lon0 = math.radians(self.home.lon_deg)

        self._fdm = None
        self._spare = None
        self._time_s = 0.0
        self._killed = False
        self._frozen = False
        self._cmd = [0.0, 0.0, 0.0, 0.0]
        self._dt_now = DT_S
        self._steps = 0
        self.reset((0.0, 0.0, 0.0), 0.0, airborne=False)

    # ------------------------------------------------------------------ reset / kill
    @staticmethod
    def _load() -> "jsbsim.FGFDMExec":
        """A freshly loaded F450 (≈ 2.7 ms here, holding the GIL), not yet touched. What
        JSBSim says goes to :mod:`logging` (see :class:`_JSBSimToLogging`); debug level 0
        after the banner."""
        _install_jsbsim_logger()
        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        fdm.load_model("F450")
        return fdm

    @property
    def has_spare(self) -> bool:
        """A fresh JSBSim instance is loaded and waiting for the next :meth:`reset`."""
        return self._spare is not None

    def prepare_spare(self) -> None:
        """Load the JSBSim instance the next :meth:`reset` will use, now (≈ 2.7 ms): a caller
        with idle time (the bridge between lockstep steps, while the agent thinks) takes the
        model load out of the reset. The instance is as fresh as one loaded at the reset, so
        the reset is bit-for-bit the same."""
        if self._spare is None:
            self._spare = self._load()

    def _build(self) -> None:
        """Take a fresh JSBSim instance (the spare when there is one, else load it now) and
        cache its property nodes.

        Done on every :meth:`reset`: JSBSim's initial-condition setters convert from the
        previous state, so re-using one instance makes resets differ in the last bits
        depending on what was flown before. A fresh load (~3 ms) makes every reset — and so
        every lockstep episode — bit-for-bit repeatable.
        """
        fdm = self._spare if self._spare is not None else self._load()
        self._spare = None
        self._fdm = fdm
        fdm.set_dt(DT_S)
        fdm["fcs/ScasEngage"] = 0.0
        fdm["fcs/throttle-cmd-norm"] = 0.0

        pm = fdm.get_property_manager()

        def node(name: str):
            n = pm.get_node(name, False)
            if n is None:
                raise KeyError(name)
            return n

        g = lambda name: node(name).get_double_value  # noqa: E731
        self._g_lat = g("position/lat-geod-rad")
        self._g_lon = g("position/long-gc-rad")
        self._g_agl = g("position/h-agl-ft")
        self._g_vn = g("velocities/v-north-fps")
        self._g_ve = g("velocities/v-east-fps")
        self._g_vd = g("velocities/v-down-fps")
        self._g_phi = g("attitude/phi-rad")
        self._g_theta = g("attitude/theta-rad")
        self._g_psi = g("attitude/psi-rad")
        self._g_p = g("velocities/p-rad_sec")
        self._g_q = g("velocities/q-rad_sec")
        self._g_r = g("velocities/r-rad_sec")
        self._g_wow = g("gear/wow")
        self._g_ax = g("accelerations/a-pilot-x-ft_sec2")
        self._g_ay = g("accelerations/a-pilot-y-ft_sec2")
        self._g_az = g("accelerations/a-pilot-z-ft_sec2")
        self._g_thr = tuple(g(f"fcs/throttle-pos-norm[{i}]") for i in range(4))
        self._g_rpm = tuple(g(f"propulsion/engine[{i}]/propeller-rpm") for i in range(4))
        names = ("fcs/cmdFR_ext_nd", "fcs/cmdAL_ext_nd", "fcs/cmdFL_ext_nd", "fcs/cmdAR_ext_nd")
        self._s_cmd = tuple(node(n).set_double_value for n in names)
        self._run = fdm.run


    def reset(self, position_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0,
              airborne: bool = False) -> None:
        """Put the vehicle at ``position_ned_m`` (m, NED; reference point) with heading
        ``yaw_rad`` (rad from north, clockwise), level and at rest.

        ``airborne=False``: resting on its gear on the ground below the given north/east
        (z is ignored), motors stopped (throttle 0). ``airborne=True``: hovering at the given
        z (must be < 0, i.e. above the ground) with the rotors already at hover speed and
        every motor at :data:`HOVER_THROTTLE`.
        """
        n, e, d = (float(v) for v in position_ned_m)
        if airborne and not d < -0.05:
            raise ValueError(f"airborne reset needs z < -0.05 m (above ground), got {d}")
        self._build()
        self._killed = False
        self._frozen = False
        self._set_dt(DT_S)
        thr = HOVER_THROTTLE if airborne else 0.0
        agl_cg_m = (-d if airborne else 0.0) + CG_HEIGHT_ON_GEAR_M
        self._apply_ic(n, e, agl_cg_m, yaw_rad)
        for i in range(4):
            self._fdm[f"propulsion/engine[{i}]/set-running"] = 1
        self.set_motors(thr, thr, thr, thr)
        if airborne:
            # Spin the rotors up (the vehicle sinks meanwhile), then restart from the initial
            # condition: JSBSim keeps rotor speed across run_ic, so the vehicle starts at speed.
            for _ in range(2):
                for _ in range(90):
                    self._run()
                self._apply_ic(n, e, agl_cg_m, yaw_rad)
        else:
            # Let the gear settle (sub-stepped: stable).
            for _ in range(60):
                self._step_physics()
            self._apply_ic(n, e, CG_HEIGHT_ON_GEAR_M, yaw_rad)
            for _ in range(10):
                self._step_physics()
        self._time_s = 0.0
        self._steps = 0

    def _apply_ic(self, n: float, e: float, agl_cg_m: float, yaw_rad: float) -> None:
        """Set the initial condition (CG ``agl_cg_m`` above ground, level, at rest) and apply
        it with ``run_ic`` (which keeps rotor speed)."""
        f = self._fdm
        self._set_dt(DT_S)
        f["ic/lat-geod-rad"] = self._lat0 + n / self._m_per_rad_lat
        f["ic/long-gc-rad"] = self._lon0 + e / self._m_per_rad_lon
        f["ic/terrain-elevation-ft"] = self.home.alt_amsl_m / FT_M
        f["ic/h-agl-ft"] = agl_cg_m / FT_M
        for k in ("ic/u-fps", "ic/v-fps", "ic/w-fps", "ic/p-rad_sec", "ic/q-rad_sec",
                  "ic/r-rad_sec", "ic/phi-rad", "ic/theta-rad"):
            f[k] = 0.0
        f["ic/psi-true-rad"] = float(yaw_rad) % (2.0 * math.pi)
        f.run_ic()

    def kill(self) -> None:
        """Cut all motors for good (crash): the vehicle falls, and once on the ground it is
        laid at rest on its gear and stays there until :meth:`reset`."""
        self._killed = True
        self.set_motors(0.0, 0.0, 0.0, 0.0)

    def geodetic_from_ned(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(latitude, longitude) in degrees of a point ``north_m``, ``east_m`` from home: the
        local tangent plane at home that :attr:`state` reports positions in."""
        return (math.degrees(self._lat0 + north_m / self._m_per_rad_lat),
                math.degrees(self._lon0 + east_m / self._m_per_rad_lon))

    def ned_from_geodetic(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north, east) in m from home of a latitude and longitude (degrees): the inverse of
        :meth:`geodetic_from_ned` (a flat tangent plane: metre-accurate within kilometres)."""
        return ((math.radians(lat_deg) - self._lat0) * self._m_per_rad_lat,
                (math.radians(lon_deg) - self._lon0) * self._m_per_rad_lon)

    @property
    def killed(self) -> bool:
        """True after :meth:`kill` until the next :meth:`reset`."""
        return self._killed

    # ------------------------------------------------------------------ hot path
    def set_motors(self, fr: float, al: float, fl: float, ar: float) -> None:
        """Per-motor throttle commands 0..1 (clipped by the model), :class:`Motor` order."""
        if self._killed:
            fr = al = fl = ar = 0.0
        c = self._cmd
        c[0] = fr
        c[1] = al
        c[2] = fl
        c[3] = ar
        s = self._s_cmd
        s[0](fr)
        s[1](al)
        s[2](fl)
        s[3](ar)

    def step(self) -> None:
        """Advance the physics by :data:`DT_S` with the current motor commands."""
        self._step(self._g_agl() * FT_M - CG_HEIGHT_ON_GEAR_M, self._g_vd() * FT_M)

    def step_from(self, kin: tuple) -> None:
        """As :meth:`step`, for a caller that has just read ``kin`` =
        :meth:`read_kinematics` (and changed nothing but the motors since): its height and
        vertical speed pick the sub-stepping instead of reading JSBSim again (the
        controller's hot path; the same physics bit for bit)."""
        # -d = h_agl - CG height exactly (IEEE subtraction is sign-symmetric)
        self._step(-kin[2], kin[5])

    def _step(self, clearance_m: float, vd_m_s: float) -> None:
        self._time_s += DT_S
        self._steps += 1
        if self._frozen:
            return
        self._run_substepped(clearance_m, vd_m_s)
        if self._killed and self._g_wow() > 0.5:
            self._lay_to_rest()

    def _step_physics(self) -> None:
        """One physics step at the current state (reset and lay-to-rest use it)."""
        self._run_substepped(self._g_agl() * FT_M - CG_HEIGHT_ON_GEAR_M, self._g_vd() * FT_M)

    def _run_substepped(self, clearance_m: float, vd: float) -> None:
        """JSBSim for DT_S: one run when the gear is clear of the ground (with a margin for the
        descent speed), else 2 × DT_S/2 (4 × DT_S/4 when descending faster than 4 m/s)."""
        if clearance_m > _SUBSTEP_CLEARANCE_M + (vd * 0.1 if vd > 0.0 else 0.0):
            if self._dt_now != DT_S:
                self._set_dt(DT_S)
            self._run()
            return
        n_sub = 4 if vd > 4.0 else 2
        dt = DT_S / n_sub
        if self._dt_now != dt:
            self._set_dt(dt)
        run = self._run
        for _ in range(n_sub):
            run()

    def _set_dt(self, dt: float) -> None:
        self._fdm.set_dt(dt)
        self._dt_now = dt

    def _lay_to_rest(self) -> None:
        n, e, _, _, _, _, _, _, psi, _, _, _ = self.read_kinematics()
        self._apply_ic(n, e, CG_HEIGHT_ON_GEAR_M, psi)
        for _ in range(30):
            self._step_physics()
        self._frozen = True

    def read_kinematics(self) -> tuple:
        """Fast read for controllers: a 12-tuple of floats
        ``(n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r)`` — reference-point position NED (m),
        velocity NED (m/s), ZYX Euler angles (rad; yaw in [0, 2π) as JSBSim gives it) and FRD
        body rates (rad/s)."""
        f = FT_M
        return (
            (self._g_lat() - self._lat0) * self._m_per_rad_lat,
            (self._g_lon() - self._lon0) * self._m_per_rad_lon,
            CG_HEIGHT_ON_GEAR_M - self._g_agl() * f,
            self._g_vn() * f,
            self._g_ve() * f,
            self._g_vd() * f,
            self._g_phi(),
            self._g_theta(),
            self._g_psi(),
            self._g_p(),
            self._g_q(),
            self._g_r(),
        )

    def kinematics(self) -> tuple:
        """As :meth:`read_kinematics`, as the outside sees it: yaw wrapped to [-π, π) and
        velocities and rates zero once a crashed vehicle lies at rest (what :attr:`state`
        reports, without allocating)."""
        n, e, d, vn, ve, vd, phi, theta, psi, p, q, r = self.read_kinematics()
        if self._frozen:
            vn = ve = vd = p = q = r = 0.0
        if psi > math.pi:
            psi -= 2.0 * math.pi
        return n, e, d, vn, ve, vd, phi, theta, psi, p, q, r

    # ------------------------------------------------------------------ snapshots
    @property
    def time_s(self) -> float:
        """Simulated time since the last reset, s."""
        return self._time_s

    @property
    def steps(self) -> int:
        """Physics steps (of :data:`DT_S`) since the last reset."""
        return self._steps

    @property
    def on_ground(self) -> bool:
        """Gear weight-on-wheels."""
        return self._g_wow() > 0.5

    @property
    def state(self) -> VehicleState:
        """A fresh :class:`VehicleState` (allocates numpy arrays; once per control period)."""
        n, e, d, vn, ve, vd, phi, theta, psi, p, q, r = self.kinematics()
        hr, hp, hy = 0.5 * phi, 0.5 * theta, 0.5 * psi
        cr, sr = math.cos(hr), math.sin(hr)
        cp, sp = math.cos(hp), math.sin(hp)
        cy, sy = math.cos(hy), math.sin(hy)
        quat = np.array((
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ))
        lat, lon = self.geodetic_from_ned(n, e)
        return VehicleState(
            time_s=self._time_s,
            position_ned_m=np.array((n, e, d)),
            velocity_ned_m_s=np.array((vn, ve, vd)),
            euler_rad=np.array((phi, theta, psi)),
            quaternion_wxyz=quat,
            body_rates_frd_rad_s=np.array((p, q, r)),
            accel_frd_m_s2=np.array((self._g_ax() * FT_M, self._g_ay() * FT_M,
                                     self._g_az() * FT_M)),
            lat_deg=lat,
            lon_deg=lon,
            alt_amsl_m=self.home.alt_amsl_m - d,
            on_ground=self._g_wow() > 0.5,
            motor_throttle=np.array([g() for g in self._g_thr]),
            killed=self._killed,
            extra={"rotor_rpm": tuple(g() for g in self._g_rpm)},
        )
