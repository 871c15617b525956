"""PX4-style multicopter cascade for the JSBSim F450, in plain floats.

Cascade (rates in Hz of simulated time, physics at 120 Hz)::

    position P ──► velocity PID (+ feed-forward, anti-windup) ──► acceleration setpoint (NED)
      (120/outer_loop_divider Hz)            │
                                             ├─► tilt limit ─► roll/pitch setpoint (atan2 with g)
                                             └─► collective = hover_thrust·(g − a_z)/g / (cosφ·cosθ)
    attitude P (Euler errors → Euler rates → body rates, 120 Hz)
      ──► rate PID (derivative on measurement, clamped integrator, 120 Hz)
      ──► mixer (X quad, FR/AL/FL/AR, yaw authority yielded first) ──► per-motor throttle 0..1

The rate loop is our own (``fcs/ScasEngage`` = 0 in :mod:`sim_bridge.fdm`), not JSBSim's
built-in SCAS: it tracks better than the SCAS-based probe did (2 m/s velocity step: 90 % rise
0.63 s, 2.9 % overshoot, < 0.01 m/s steady error vs. ~1 s / 4 % / 0.02 m/s). The loops are
compiled with numba over a float64 state vector (same arithmetic as the plain-Python version
they replaced, bit for bit, several times faster: bench/physics.py, BENCHMARKS.md). JSBSim
runs the physics at 120 Hz, so the attitude
and rate loops run at 120 Hz too (PX4 runs them faster on real hardware; here nothing happens
between physics steps). Position and velocity run at ``120 / outer_loop_divider`` Hz
(default 2 → 60 Hz; PX4 runs them at 50 Hz).

Frames and units: NED world (m, m/s, m/s²), FRD body (rad/s), angles in rad; yaw measured from
north, clockwise positive. The controller is deterministic: same inputs → same outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

__all__ = ["AxisMode", "ControlTarget", "Controller", "ControllerConfig", "GRAVITY_M_S2"]

GRAVITY_M_S2 = 9.80665
"""Standard gravity, m/s²."""
_NAN = float("nan")
_TWO_PI = 2.0 * math.pi


class AxisMode:
    """How one NED axis is controlled for the current target (plain int constants)."""

    POSITION = 0
    """Position P with optional velocity feed-forward."""
    VELOCITY = 1
    """Velocity setpoint."""
    HOLD_VELOCITY_ZERO = 2
    """Neither given: hold zero velocity."""


@dataclass
class ControllerConfig:
    """Gains and limits of the cascade. Field names carry units; PX4 parameter in brackets."""

    xy_pos_p_1_s: float = 0.95
    """Horizontal position gain, (m/s)/m [MPC_XY_P]."""
    z_pos_p_1_s: float = 1.0
    """Vertical position gain, (m/s)/m [MPC_Z_P]."""
    xy_vel_p_1_s: float = 3.0
    """Horizontal velocity P gain, (m/s²)/(m/s) [MPC_XY_VEL_P_ACC]."""
    xy_vel_i_1_s2: float = 2.0
    """Horizontal velocity I gain, (m/s²)/m [MPC_XY_VEL_I_ACC]."""
    xy_vel_d: float = 0.1
    """Horizontal velocity D gain on measured velocity, (m/s²)/(m/s²) [MPC_XY_VEL_D_ACC]."""
    z_vel_p_1_s: float = 4.0
    """Vertical velocity P gain, (m/s²)/(m/s) [MPC_Z_VEL_P_ACC]."""
    z_vel_i_1_s2: float = 2.0
    """Vertical velocity I gain, (m/s²)/m [MPC_Z_VEL_I_ACC]."""
    z_vel_d: float = 0.0
    """Vertical velocity D gain on measured velocity, (m/s²)/(m/s²) [MPC_Z_VEL_D_ACC]."""
    vel_i_limit_m_s2: float = 3.0
    """Clamp of each velocity integrator's acceleration contribution, m/s²."""
    vel_i_band_m_s: float = 0.3
    """Velocity integrators only integrate while the axis' velocity error is inside ±band, m/s
    (anti-windup during large steps: no overshoot from the integral of the rise)."""
    xy_vel_max_m_s: float = 5.0
    """Horizontal speed limit, m/s [MPC_XY_VEL_MAX]."""
    z_vel_max_up_m_s: float = 3.0
    """Climb-rate limit, m/s [MPC_Z_VEL_MAX_UP]."""
    z_vel_max_dn_m_s: float = 1.5
    """Descent-rate limit, m/s [MPC_Z_VEL_MAX_DN]."""
    tilt_max_rad: float = math.radians(35.0)
    """Maximum tilt (angle between body z and vertical), rad [MPC_TILTMAX_AIR]."""
    hover_thrust: float = 0.4158
    """Per-motor throttle 0..1 that hovers [MPC_THR_HOVER]; the z integrator trims the rest."""
    thrust_min: float = 0.08
    """Lowest collective throttle in flight, 0..1 [MPC_THR_MIN]."""
    thrust_max: float = 0.95
    """Highest collective throttle, 0..1 [MPC_THR_MAX]."""
    roll_pitch_p_1_s: float = 5.0
    """Roll/pitch attitude gain, (rad/s)/rad [MC_ROLL_P, MC_PITCH_P]."""
    yaw_p_1_s: float = 2.8
    """Yaw attitude gain, (rad/s)/rad [MC_YAW_P]."""
    roll_pitch_rate_max_rad_s: float = math.radians(220.0)
    """Roll/pitch body-rate setpoint limit, rad/s [MC_ROLLRATE_MAX, MC_PITCHRATE_MAX]."""
    yaw_rate_max_rad_s: float = math.radians(45.0)
    """Yaw-rate limit (auto/offboard), rad/s [MPC_YAWRAUTO_MAX]."""
    roll_pitch_rate_p: float = 0.06
    """Roll/pitch rate P gain, throttle/(rad/s) [MC_ROLLRATE_P, in this model's units]."""
    roll_pitch_rate_i: float = 0.08
    """Roll/pitch rate I gain, throttle/rad [MC_ROLLRATE_I]."""
    roll_pitch_rate_d: float = 0.0012
    """Roll/pitch rate D gain on measured rate, throttle/(rad/s²) [MC_ROLLRATE_D]."""
    yaw_rate_p: float = 0.2
    """Yaw rate P gain, throttle/(rad/s) [MC_YAWRATE_P]."""
    yaw_rate_i: float = 0.05
    """Yaw rate I gain, throttle/rad [MC_YAWRATE_I]."""
    rate_i_limit: float = 0.1
    """Clamp of each rate integrator's output, throttle."""
    yaw_torque_max: float = 0.15
    """Largest yaw differential throttle the mixer may use, throttle."""
    outer_loop_divider: int = 2
    """Position/velocity loops run every N physics steps (N=2 → 60 Hz at 120 Hz physics)."""

    def replace(self, **changes) -> "ControllerConfig":
        """A copy with some fields changed (unknown names raise ``TypeError``)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        for k in changes:
            if k not in d:
                raise TypeError(f"unknown ControllerConfig field {k!r}")
        d.update(changes)
        return ControllerConfig(**d)


@dataclass
class ControlTarget:
    """What the vehicle should do. NaN means "not given" (like a set bit in a MAVLink mask).

    Per NED axis: a finite position → position control on that axis, with the velocity on that
    axis (if finite) as feed-forward; otherwise a finite velocity → velocity control; otherwise
    hold zero velocity. Yaw: a finite ``yaw_rad`` is tracked (rate-limited), with
    ``yaw_rate_rad_s`` as feed-forward if also given; a yaw rate alone is followed; neither →
    hold the current yaw setpoint.
    """

    position_ned_m: tuple = (_NAN, _NAN, _NAN)
    """(3,) position setpoint, m NED (reference point, z = 0 on the ground); NaN = none."""
    velocity_ned_m_s: tuple = (_NAN, _NAN, _NAN)
    """(3,) velocity setpoint or feed-forward, m/s NED; NaN = none."""
    yaw_rad: float = _NAN
    """Heading setpoint, rad from north (clockwise); NaN = none."""
    yaw_rate_rad_s: float = _NAN
    """Yaw-rate setpoint, rad/s (positive clockwise seen from above); NaN = none."""
    climb_rate_max_m_s: float = _NAN
    """Optional tighter climb-rate limit for this target (e.g. MPC_TKO_SPEED), m/s; NaN = config."""
    descent_rate_max_m_s: float = _NAN
    """Optional descent-rate limit for this target, m/s; NaN = config."""

    # -------------------------------------------------------------- convenience constructors
    @classmethod
    def hold(cls, position_ned_m, yaw_rad: float = _NAN) -> "ControlTarget":
        """Hold a position (m NED) and optionally a heading (rad)."""
        return cls(position_ned_m=tuple(float(v) for v in position_ned_m), yaw_rad=yaw_rad)

    @classmethod
    def velocity(cls, velocity_ned_m_s, yaw_rate_rad_s: float = _NAN,
                 yaw_rad: float = _NAN) -> "ControlTarget":
        """Fly a NED velocity (m/s) with a yaw rate (rad/s) or heading (rad)."""
        return cls(velocity_ned_m_s=tuple(float(v) for v in velocity_ned_m_s),
                   yaw_rad=yaw_rad, yaw_rate_rad_s=yaw_rate_rad_s)

    @classmethod
    def body_velocity(cls, forward_m_s: float, right_m_s: float, down_m_s: float,
                      yaw_now_rad: float, yaw_rate_rad_s: float = _NAN) -> "ControlTarget":
        """Velocity in the yaw-rotated body frame (x forward, y right, z down; PX4's
        BODY_NED/BODY_OFFSET_NED: rotated by the current yaw only), m/s."""
        c, s = math.cos(yaw_now_rad), math.sin(yaw_now_rad)
        return cls(velocity_ned_m_s=(c * forward_m_s - s * right_m_s,
                                     s * forward_m_s + c * right_m_s, float(down_m_s)),
                   yaw_rate_rad_s=yaw_rate_rad_s)

    @classmethod
    def takeoff(cls, north_m: float, east_m: float, altitude_m: float,
                climb_rate_m_s: float = 1.5, yaw_rad: float = _NAN) -> "ControlTarget":
        """Climb to ``altitude_m`` above home over (north, east) at most ``climb_rate_m_s``
        [MPC_TKO_SPEED]."""
        return cls(position_ned_m=(float(north_m), float(east_m), -float(altitude_m)),
                   yaw_rad=yaw_rad, climb_rate_max_m_s=climb_rate_m_s)

    @classmethod
    def land(cls, north_m: float, east_m: float, land_speed_m_s: float = 0.7,
             yaw_rad: float = _NAN) -> "ControlTarget":
        """Hold (north, east) and descend at ``land_speed_m_s`` [MPC_LAND_SPEED]."""
        return cls(position_ned_m=(float(north_m), float(east_m), _NAN),
                   velocity_ned_m_s=(_NAN, _NAN, float(land_speed_m_s)), yaw_rad=yaw_rad)


# ---- state vector of the cascade (float64), indices
_I_VX, _I_VY, _I_VZ = 0, 1, 2  # velocity integrators, m/s²
_PREV_VX, _PREV_VY, _PREV_VZ = 3, 4, 5  # last measured velocity (NaN: none yet), m/s
_I_P, _I_Q, _I_R = 6, 7, 8  # rate integrators, throttle
_PREV_P, _PREV_Q, _PREV_R = 9, 10, 11  # last measured body rates (NaN: none yet), rad/s
_YAW_SP, _PHI_SP, _THETA_SP = 12, 13, 14  # attitude setpoints, rad
_YAW_RATE_FF, _ACC_Z_SP, _COUNT = 15, 16, 17
_LAST_VEL, _LAST_ACC, _LAST_RATE, _LAST_COL = 18, 21, 24, 27  # (3,), (3,), (3,), scalar
_MODE, _POS_SP, _VEL_SP = 28, 31, 34  # per-axis AxisMode, position and velocity setpoints
_VZ_MIN, _VZ_MAX, _YAW_FIXED, _YAW_TARGET = 37, 38, 39, 40
_N_STATE = 41

# ---- configuration vector (float64): gains and limits, then derived constants
_CFG_FIELDS = ("xy_pos_p_1_s", "z_pos_p_1_s", "xy_vel_p_1_s", "xy_vel_i_1_s2", "xy_vel_d",
               "z_vel_p_1_s", "z_vel_i_1_s2", "z_vel_d", "vel_i_limit_m_s2", "vel_i_band_m_s",
               "xy_vel_max_m_s", "tilt_max_rad", "thrust_min", "thrust_max",
               "roll_pitch_p_1_s", "yaw_p_1_s", "roll_pitch_rate_max_rad_s",
               "yaw_rate_max_rad_s", "roll_pitch_rate_p", "roll_pitch_rate_i",
               "roll_pitch_rate_d", "yaw_rate_p", "yaw_rate_i", "rate_i_limit", "yaw_torque_max")
(_XY_POS_P, _Z_POS_P, _XY_VEL_P, _XY_VEL_I, _XY_VEL_D, _Z_VEL_P, _Z_VEL_I, _Z_VEL_D,
 _VEL_I_LIM, _VEL_I_BAND, _XY_VEL_MAX, _TILT_MAX, _THR_MIN, _THR_MAX, _RP_P, _YAW_P,
 _RP_RATE_MAX, _YAW_RATE_MAX, _RP_RATE_P, _RP_RATE_I, _RP_RATE_D, _YAW_RATE_P, _YAW_RATE_I,
 _RATE_I_LIM, _YAW_TORQUE_MAX) = range(len(_CFG_FIELDS))
_DIV, _DT, _DT_OUTER, _TAN_TILT, _COS_MIN, _THR_PER_ACC = range(len(_CFG_FIELDS),
                                                              len(_CFG_FIELDS) + 6)
_N_CFG = len(_CFG_FIELDS) + 6

_PI = math.pi


@njit(cache=True)
def _wrap_pi_nb(a):
    """Wrap an angle to [-π, π)."""
    return (a + _PI) % _TWO_PI - _PI


@njit(cache=True)
def _outer_nb(st, cf, n, e, d, vn, ve, vd, psi):
    """Position P → velocity PID → acceleration → tilt, yaw setpoints (every divider steps)."""
    dt = cf[_DT_OUTER]
    mx = st[_MODE]
    my = st[_MODE + 1]
    mz = st[_MODE + 2]
    px = st[_POS_SP]
    py = st[_POS_SP + 1]
    pz = st[_POS_SP + 2]
    fx = st[_VEL_SP]
    fy = st[_VEL_SP + 1]
    fz = st[_VEL_SP + 2]
    # ---- position P (+ feed-forward) or velocity setpoint
    vx = fx + cf[_XY_POS_P] * (px - n) if mx == 0 else fx
    vy = fy + cf[_XY_POS_P] * (py - e) if my == 0 else fy
    vz = fz + cf[_Z_POS_P] * (pz - d) if mz == 0 else fz
    vmax = cf[_XY_VEL_MAX]
    h2 = vx * vx + vy * vy
    if h2 > vmax * vmax:
        sc = vmax / math.sqrt(h2)
        vx *= sc
        vy *= sc
    if vz < st[_VZ_MIN]:
        vz = st[_VZ_MIN]
    elif vz > st[_VZ_MAX]:
        vz = st[_VZ_MAX]
    st[_LAST_VEL] = vx
    st[_LAST_VEL + 1] = vy
    st[_LAST_VEL + 2] = vz

    # ---- velocity PID, D on measurement
    ex = vx - vn
    ey = vy - ve
    ez = vz - vd
    if st[_PREV_VX] != st[_PREV_VX]:
        dvx = dvy = dvz = 0.0
    else:
        dvx = (vn - st[_PREV_VX]) / dt
        dvy = (ve - st[_PREV_VY]) / dt
        dvz = (vd - st[_PREV_VZ]) / dt
    st[_PREV_VX] = vn
    st[_PREV_VY] = ve
    st[_PREV_VZ] = vd
    ax = cf[_XY_VEL_P] * ex + st[_I_VX] - cf[_XY_VEL_D] * dvx
    ay = cf[_XY_VEL_P] * ey + st[_I_VY] - cf[_XY_VEL_D] * dvy
    az = cf[_Z_VEL_P] * ez + st[_I_VZ] - cf[_Z_VEL_D] * dvz

    # ---- vertical first: specific thrust needed along -z, within the thrust range
    g = GRAVITY_M_S2
    tpa = cf[_THR_PER_ACC]
    az_min = g - cf[_THR_MAX] / tpa  # most upward accel (negative, NED)
    az_max = g - cf[_THR_MIN] / tpa
    ilim = cf[_VEL_I_LIM]
    sat_z = False
    if az < az_min:
        az = az_min
        sat_z = ez < 0.0
    elif az > az_max:
        az = az_max
        sat_z = ez > 0.0
    band = cf[_VEL_I_BAND]
    if not sat_z and -band < ez < band:
        iz = st[_I_VZ] + cf[_Z_VEL_I] * ez * dt
        st[_I_VZ] = ilim if iz > ilim else (-ilim if iz < -ilim else iz)
    # ---- tilt limit on the horizontal acceleration
    lift = g - az
    amax = lift * cf[_TAN_TILT]
    a2 = ax * ax + ay * ay
    if a2 > amax * amax:
        sc = amax / math.sqrt(a2)
        ax *= sc
        ay *= sc
    else:
        if -band < ex < band:
            ix = st[_I_VX] + cf[_XY_VEL_I] * ex * dt
            st[_I_VX] = ilim if ix > ilim else (-ilim if ix < -ilim else ix)
        if -band < ey < band:
            iy = st[_I_VY] + cf[_XY_VEL_I] * ey * dt
            st[_I_VY] = ilim if iy > ilim else (-ilim if iy < -ilim else iy)
    st[_LAST_ACC] = ax
    st[_LAST_ACC + 1] = ay
    st[_LAST_ACC + 2] = az
    st[_ACC_Z_SP] = az

    # ---- yaw setpoint
    if st[_YAW_FIXED] != 0.0:
        err = _wrap_pi_nb(st[_YAW_TARGET] - st[_YAW_SP])
        step = cf[_YAW_RATE_MAX] * dt
        if err > step:
            err = step
        elif err < -step:
            err = -step
        st[_YAW_SP] = _wrap_pi_nb(st[_YAW_SP] + err)
    elif st[_YAW_RATE_FF] != 0.0:
        ysp = st[_YAW_SP] + st[_YAW_RATE_FF] * dt
        # Keep the setpoint within reach of the vehicle (no wind-up when saturated).
        lead = _wrap_pi_nb(ysp - psi)
        if lead > 0.5:
            ysp = psi + 0.5
        elif lead < -0.5:
            ysp = psi - 0.5
        st[_YAW_SP] = _wrap_pi_nb(ysp)

    # ---- tilt setpoint from the acceleration, in the heading frame
    cy = math.cos(psi)
    sy = math.sin(psi)
    a_fwd = cy * ax + sy * ay
    a_right = -sy * ax + cy * ay
    st[_THETA_SP] = math.atan2(-a_fwd, lift)
    st[_PHI_SP] = math.atan2(a_right, math.sqrt(a_fwd * a_fwd + lift * lift))


@njit(cache=True)
def _cascade_step(st, cf, kin):
    """One physics step of the cascade: ``kin`` = (n, e, d, vn, ve, vd, roll, pitch, yaw, p,
    q, r); updates ``st`` in place and returns the (FR, AL, FL, AR) throttles 0..1."""
    n, e, d, vn, ve, vd, phi, theta, psi, p, q, r = kin
    if st[_COUNT] % cf[_DIV] == 0.0:
        _outer_nb(st, cf, n, e, d, vn, ve, vd, psi)
    st[_COUNT] += 1.0
    dt = cf[_DT]

    # ---- attitude P: Euler errors → Euler-rate setpoints → body-rate setpoints
    sphi = math.sin(phi)
    cphi = math.cos(phi)
    sth = math.sin(theta)
    cth = math.cos(theta)
    kp_att = cf[_RP_P]
    phidot = kp_att * (st[_PHI_SP] - phi)
    thetadot = kp_att * (st[_THETA_SP] - theta)
    ymax = cf[_YAW_RATE_MAX]
    psidot = st[_YAW_RATE_FF] + cf[_YAW_P] * _wrap_pi_nb(st[_YAW_SP] - psi)
    if psidot > ymax:
        psidot = ymax
    elif psidot < -ymax:
        psidot = -ymax
    p_sp = phidot - sth * psidot
    q_sp = cphi * thetadot + sphi * cth * psidot
    r_sp = -sphi * thetadot + cphi * cth * psidot
    rmax = cf[_RP_RATE_MAX]
    if p_sp > rmax:
        p_sp = rmax
    elif p_sp < -rmax:
        p_sp = -rmax
    if q_sp > rmax:
        q_sp = rmax
    elif q_sp < -rmax:
        q_sp = -rmax

    # ---- rate PID (D on measurement; integrator clamped)
    ilim = cf[_RATE_I_LIM]
    kp = cf[_RP_RATE_P]
    ki = cf[_RP_RATE_I]
    kd = cf[_RP_RATE_D]
    ep = p_sp - p
    eq = q_sp - q
    er = r_sp - r
    ip = st[_I_P] + ki * ep * dt
    iq = st[_I_Q] + ki * eq * dt
    ir = st[_I_R] + cf[_YAW_RATE_I] * er * dt
    ip = ilim if ip > ilim else (-ilim if ip < -ilim else ip)
    iq = ilim if iq > ilim else (-ilim if iq < -ilim else iq)
    ir = ilim if ir > ilim else (-ilim if ir < -ilim else ir)
    st[_I_P] = ip
    st[_I_Q] = iq
    st[_I_R] = ir
    pp = st[_PREV_P]
    if pp != pp:
        dp = dq = 0.0
    else:
        dp = (p - pp) / dt
        dq = (q - st[_PREV_Q]) / dt
    st[_PREV_P] = p
    st[_PREV_Q] = q
    st[_PREV_R] = r
    u_roll = kp * ep + ip - kd * dp
    u_pitch = kp * eq + iq - kd * dq
    u_yaw = cf[_YAW_RATE_P] * er + ir
    ymx = cf[_YAW_TORQUE_MAX]
    if u_yaw > ymx:
        u_yaw = ymx
    elif u_yaw < -ymx:
        u_yaw = -ymx

    # ---- collective: vertical specific force / (cosφ cosθ)
    tilt_cos = cphi * cth
    if tilt_cos < cf[_COS_MIN]:
        tilt_cos = cf[_COS_MIN]
    col = cf[_THR_PER_ACC] * (GRAVITY_M_S2 - st[_ACC_Z_SP]) / tilt_cos
    if col > cf[_THR_MAX]:
        col = cf[_THR_MAX]
    elif col < cf[_THR_MIN]:
        col = cf[_THR_MIN]
    st[_LAST_COL] = col
    st[_LAST_RATE] = p_sp
    st[_LAST_RATE + 1] = q_sp
    st[_LAST_RATE + 2] = r_sp

    # ---- mixer (X quad): roll + → left motors up; pitch + → front up; yaw + → FR/AL up
    rp_fr = -u_roll + u_pitch
    rp_al = u_roll - u_pitch
    rp_fl = u_roll + u_pitch
    rp_ar = -u_roll - u_pitch
    # Yield yaw first: keep every motor inside [0, 1] as long as roll/pitch allow.
    hi = col + max(rp_fr, rp_al, rp_fl, rp_ar)
    lo = col + min(rp_fr, rp_al, rp_fl, rp_ar)
    room = min(1.0 - hi, lo)
    if room < abs(u_yaw):
        u_yaw = math.copysign(room, u_yaw) if room > 0.0 else 0.0
    fr = col + rp_fr + u_yaw
    al = col + rp_al + u_yaw
    fl = col + rp_fl - u_yaw
    ar = col + rp_ar - u_yaw
    # Then shift the collective so roll/pitch keep their authority.
    hi = max(fr, al, fl, ar)
    lo = min(fr, al, fl, ar)
    if hi > 1.0:
        sh = hi - 1.0
        fr -= sh
        al -= sh
        fl -= sh
        ar -= sh
    elif lo < 0.0:
        sh = -lo
        fr += sh
        al += sh
        fl += sh
        ar += sh
    return fr, al, fl, ar


class Controller:
    """The cascade. Call :meth:`set_target` when the target changes and :meth:`update` once
    per physics step with the kinematics tuple of :meth:`sim_bridge.fdm.FlightDynamics.
    read_kinematics`; it returns the four motor throttles (FR, AL, FL, AR), 0..1.

    The loops are compiled with numba (``_cascade_step``) over a float64 state vector; this
    class keeps the configuration, the target decoding and the read-outs.
    """

    def __init__(self, config: ControllerConfig | None = None, dt_s: float = 1.0 / 120.0):
        self.dt_s = float(dt_s)
        self.config = config or ControllerConfig()
        self._st = np.zeros(_N_STATE)
        self._cf = np.zeros(_N_CFG)
        self._apply_config(self.config)
        self._target = ControlTarget()
        self.reset(yaw_rad=0.0)

    # ------------------------------------------------------------------ config / reset
    def set_config(self, config: ControllerConfig) -> None:
        """Swap gains/limits at runtime; integrators and setpoints are kept."""
        self.config = config
        self._apply_config(config)
        self.set_target(self._target)

    def _apply_config(self, c: ControllerConfig) -> None:
        cf = self._cf
        for k, name in enumerate(_CFG_FIELDS):
            cf[k] = float(getattr(c, name))
        div = max(1, int(c.outer_loop_divider))
        cf[_DIV] = div
        cf[_DT] = self.dt_s
        cf[_DT_OUTER] = self.dt_s * div
        cf[_TAN_TILT] = math.tan(min(max(c.tilt_max_rad, 0.0), math.radians(89.0)))
        cf[_COS_MIN] = math.cos(min(c.tilt_max_rad + math.radians(15.0), math.radians(80.0)))
        cf[_THR_PER_ACC] = c.hover_thrust / GRAVITY_M_S2

    def reset(self, yaw_rad: float = 0.0) -> None:
        """Zero integrators and filters; hold velocity zero and heading ``yaw_rad``."""
        st = self._st
        st[:] = 0.0
        st[[_PREV_VX, _PREV_VY, _PREV_VZ, _PREV_P, _PREV_Q, _PREV_R]] = _NAN
        st[_YAW_SP] = float(yaw_rad)
        st[_LAST_COL] = self.config.hover_thrust
        self.set_target(ControlTarget())

    def reset_integrators(self) -> None:
        """Zero all integrators (e.g. while landed or disarmed)."""
        st = self._st
        st[_I_VX] = st[_I_VY] = st[_I_VZ] = 0.0
        st[_I_P] = st[_I_Q] = st[_I_R] = 0.0

    @property
    def target(self) -> ControlTarget:
        """The target being tracked."""
        return self._target

    @property
    def last_velocity_sp(self) -> tuple[float, float, float]:
        """Velocity setpoint of the last outer-loop update, m/s NED."""
        st = self._st
        return float(st[_LAST_VEL]), float(st[_LAST_VEL + 1]), float(st[_LAST_VEL + 2])

    @property
    def last_collective(self) -> float:
        """Collective throttle of the last step, 0..1."""
        return float(self._st[_LAST_COL])

    def set_target(self, target: ControlTarget) -> None:
        """Track ``target`` from the next :meth:`update` on (decoded once, not per step).
        (NaN tests as ``x != x``: this runs at every control update.)"""
        self._target = target
        c = self.config
        st = self._st
        p = target.position_ned_m
        v = target.velocity_ned_m_s
        for k in range(3):
            pk = float(p[k])
            vk = float(v[k])
            if pk == pk:
                st[_MODE + k] = AxisMode.POSITION
                st[_POS_SP + k] = pk
                st[_VEL_SP + k] = vk if vk == vk else 0.0
            elif vk == vk:
                st[_MODE + k] = AxisMode.VELOCITY
                st[_POS_SP + k] = 0.0
                st[_VEL_SP + k] = vk
            else:
                st[_MODE + k] = AxisMode.HOLD_VELOCITY_ZERO
                st[_POS_SP + k] = 0.0
                st[_VEL_SP + k] = 0.0
        up = c.z_vel_max_up_m_s
        climb = target.climb_rate_max_m_s
        if climb == climb:
            up = min(up, float(climb))
        dn = c.z_vel_max_dn_m_s
        descent = target.descent_rate_max_m_s
        if descent == descent:
            dn = min(dn, float(descent))
        st[_VZ_MIN] = -max(up, 0.0)
        st[_VZ_MAX] = max(dn, 0.0)
        ymax = c.yaw_rate_max_rad_s
        yr = float(target.yaw_rate_rad_s)
        yr = max(-ymax, min(ymax, yr)) if yr == yr else 0.0
        st[_YAW_RATE_FF] = yr
        yaw = float(target.yaw_rad)
        fixed = yaw == yaw
        st[_YAW_FIXED] = 1.0 if fixed else 0.0
        if fixed:
            st[_YAW_TARGET] = yaw

    # ------------------------------------------------------------------ the loops
    def update(self, kin: tuple) -> tuple:
        """One physics step. ``kin`` = (n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r) in
        m, m/s, rad, rad/s (NED / FRD). Returns (FR, AL, FL, AR) throttles 0..1."""
        return _cascade_step(self._st, self._cf, kin)
