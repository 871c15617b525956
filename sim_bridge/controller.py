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
0.63 s, 2.9 % overshoot, < 0.01 m/s steady error vs. ~1 s / 4 % / 0.02 m/s), and the whole
cascade plus physics costs ~13 µs per 1/120 s step (JSBSim alone ~6 µs), well inside the
35 µs budget. JSBSim runs the physics at 120 Hz, so the attitude
and rate loops run at 120 Hz too (PX4 runs them faster on real hardware; here nothing happens
between physics steps). Position and velocity run at ``120 / outer_loop_divider`` Hz
(default 2 → 60 Hz; PX4 runs them at 50 Hz).

Frames and units: NED world (m, m/s, m/s²), FRD body (rad/s), angles in rad; yaw measured from
north, clockwise positive. The controller is deterministic: same inputs → same outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["AxisMode", "ControlTarget", "Controller", "ControllerConfig", "GRAVITY_M_S2"]

GRAVITY_M_S2 = 9.80665
"""Standard gravity, m/s²."""
_NAN = float("nan")
_TWO_PI = 2.0 * math.pi


def _isnan(x: float) -> bool:
    return x != x


def _wrap_pi(a: float) -> float:
    """Wrap an angle to [-π, π)."""
    return (a + math.pi) % _TWO_PI - math.pi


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


class Controller:
    """The cascade. Call :meth:`set_target` when the target changes and :meth:`update` once
    per physics step with the kinematics tuple of :meth:`sim_bridge.fdm.FlightDynamics.
    read_kinematics`; it returns the four motor throttles (FR, AL, FL, AR), 0..1.
    """

    def __init__(self, config: ControllerConfig | None = None, dt_s: float = 1.0 / 120.0):
        self.dt_s = float(dt_s)
        self.config = config or ControllerConfig()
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
        div = max(1, int(c.outer_loop_divider))
        self._div = div
        self._dt_outer = self.dt_s * div
        self._tan_tilt = math.tan(min(max(c.tilt_max_rad, 0.0), math.radians(89.0)))
        self._cos_min = math.cos(min(c.tilt_max_rad + math.radians(15.0), math.radians(80.0)))
        self._thr_per_acc = c.hover_thrust / GRAVITY_M_S2

    def reset(self, yaw_rad: float = 0.0) -> None:
        """Zero integrators and filters; hold velocity zero and heading ``yaw_rad``."""
        self._i_vx = self._i_vy = self._i_vz = 0.0
        self._prev_vx = self._prev_vy = self._prev_vz = _NAN
        self._i_p = self._i_q = self._i_r = 0.0
        self._prev_p = self._prev_q = self._prev_r = _NAN
        self._yaw_sp = float(yaw_rad)
        self._phi_sp = self._theta_sp = 0.0
        self._yaw_rate_ff = 0.0
        self._acc_z_sp = 0.0
        self._count = 0
        self.last_velocity_sp = (0.0, 0.0, 0.0)
        self.last_accel_sp = (0.0, 0.0, 0.0)
        self.last_rate_sp = (0.0, 0.0, 0.0)
        self.last_collective = self.config.hover_thrust
        self.set_target(ControlTarget())

    def reset_integrators(self) -> None:
        """Zero all integrators (e.g. while landed or disarmed)."""
        self._i_vx = self._i_vy = self._i_vz = 0.0
        self._i_p = self._i_q = self._i_r = 0.0

    @property
    def target(self) -> ControlTarget:
        """The target being tracked."""
        return self._target

    def set_target(self, target: ControlTarget) -> None:
        """Track ``target`` from the next :meth:`update` on (decoded once, not per step)."""
        self._target = target
        c = self.config
        p = target.position_ned_m
        v = target.velocity_ned_m_s
        modes = []
        pos = []
        vel = []
        for k in range(3):
            pk, vk = float(p[k]), float(v[k])
            if not _isnan(pk):
                modes.append(AxisMode.POSITION)
                pos.append(pk)
                vel.append(0.0 if _isnan(vk) else vk)
            elif not _isnan(vk):
                modes.append(AxisMode.VELOCITY)
                pos.append(0.0)
                vel.append(vk)
            else:
                modes.append(AxisMode.HOLD_VELOCITY_ZERO)
                pos.append(0.0)
                vel.append(0.0)
        self._mode = tuple(modes)
        self._pos_sp = tuple(pos)
        self._vel_sp = tuple(vel)
        up = c.z_vel_max_up_m_s
        if not _isnan(target.climb_rate_max_m_s):
            up = min(up, float(target.climb_rate_max_m_s))
        dn = c.z_vel_max_dn_m_s
        if not _isnan(target.descent_rate_max_m_s):
            dn = min(dn, float(target.descent_rate_max_m_s))
        self._vz_min = -max(up, 0.0)
        self._vz_max = max(dn, 0.0)
        ymax = c.yaw_rate_max_rad_s
        yr = float(target.yaw_rate_rad_s)
        yr = 0.0 if _isnan(yr) else max(-ymax, min(ymax, yr))
        self._yaw_rate_ff = yr
        yaw = float(target.yaw_rad)
        self._yaw_fixed = not _isnan(yaw)
        if self._yaw_fixed:
            self._yaw_target = yaw

    # ------------------------------------------------------------------ the loops
    def update(self, kin: tuple) -> tuple:
        """One physics step. ``kin`` = (n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r) in
        m, m/s, rad, rad/s (NED / FRD). Returns (FR, AL, FL, AR) throttles 0..1."""
        n, e, d, vn, ve, vd, phi, theta, psi, p, q, r = kin
        c = self.config
        if self._count % self._div == 0:
            self._outer(n, e, d, vn, ve, vd, psi)
        self._count += 1
        dt = self.dt_s

        # ---- attitude P: Euler errors → Euler-rate setpoints → body-rate setpoints
        sphi = math.sin(phi)
        cphi = math.cos(phi)
        sth = math.sin(theta)
        cth = math.cos(theta)
        kp_att = c.roll_pitch_p_1_s
        phidot = kp_att * (self._phi_sp - phi)
        thetadot = kp_att * (self._theta_sp - theta)
        ymax = c.yaw_rate_max_rad_s
        psidot = self._yaw_rate_ff + c.yaw_p_1_s * _wrap_pi(self._yaw_sp - psi)
        if psidot > ymax:
            psidot = ymax
        elif psidot < -ymax:
            psidot = -ymax
        p_sp = phidot - sth * psidot
        q_sp = cphi * thetadot + sphi * cth * psidot
        r_sp = -sphi * thetadot + cphi * cth * psidot
        rmax = c.roll_pitch_rate_max_rad_s
        if p_sp > rmax:
            p_sp = rmax
        elif p_sp < -rmax:
            p_sp = -rmax
        if q_sp > rmax:
            q_sp = rmax
        elif q_sp < -rmax:
            q_sp = -rmax

        # ---- rate PID (D on measurement; integrator clamped)
        ilim = c.rate_i_limit
        kp, ki, kd = c.roll_pitch_rate_p, c.roll_pitch_rate_i, c.roll_pitch_rate_d
        ep = p_sp - p
        eq = q_sp - q
        er = r_sp - r
        ip = self._i_p + ki * ep * dt
        iq = self._i_q + ki * eq * dt
        ir = self._i_r + c.yaw_rate_i * er * dt
        ip = ilim if ip > ilim else (-ilim if ip < -ilim else ip)
        iq = ilim if iq > ilim else (-ilim if iq < -ilim else iq)
        ir = ilim if ir > ilim else (-ilim if ir < -ilim else ir)
        self._i_p, self._i_q, self._i_r = ip, iq, ir
        pp = self._prev_p
        if pp != pp:
            dp = dq = 0.0
        else:
            dp = (p - pp) / dt
            dq = (q - self._prev_q) / dt
        self._prev_p, self._prev_q, self._prev_r = p, q, r
        u_roll = kp * ep + ip - kd * dp
        u_pitch = kp * eq + iq - kd * dq
        u_yaw = c.yaw_rate_p * er + ir
        ymx = c.yaw_torque_max
        if u_yaw > ymx:
            u_yaw = ymx
        elif u_yaw < -ymx:
            u_yaw = -ymx

        # ---- collective: vertical specific force / (cosφ cosθ)
        tilt_cos = cphi * cth
        if tilt_cos < self._cos_min:
            tilt_cos = self._cos_min
        col = self._thr_per_acc * (GRAVITY_M_S2 - self._acc_z_sp) / tilt_cos
        if col > c.thrust_max:
            col = c.thrust_max
        elif col < c.thrust_min:
            col = c.thrust_min
        self.last_collective = col
        self.last_rate_sp = (p_sp, q_sp, r_sp)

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
            s = hi - 1.0
            fr -= s
            al -= s
            fl -= s
            ar -= s
        elif lo < 0.0:
            s = -lo
            fr += s
            al += s
            fl += s
            ar += s
        return fr, al, fl, ar

    def _outer(self, n, e, d, vn, ve, vd, psi) -> None:
        """Position P → velocity PID → acceleration → tilt, yaw setpoints (every divider steps)."""
        c = self.config
        dt = self._dt_outer
        mx, my, mz = self._mode
        px, py, pz = self._pos_sp
        fx, fy, fz = self._vel_sp
        # ---- position P (+ feed-forward) or velocity setpoint
        vx = fx + c.xy_pos_p_1_s * (px - n) if mx == 0 else fx
        vy = fy + c.xy_pos_p_1_s * (py - e) if my == 0 else fy
        vz = fz + c.z_pos_p_1_s * (pz - d) if mz == 0 else fz
        vmax = c.xy_vel_max_m_s
        h2 = vx * vx + vy * vy
        if h2 > vmax * vmax:
            s = vmax / math.sqrt(h2)
            vx *= s
            vy *= s
        if vz < self._vz_min:
            vz = self._vz_min
        elif vz > self._vz_max:
            vz = self._vz_max
        self.last_velocity_sp = (vx, vy, vz)

        # ---- velocity PID, D on measurement
        ex = vx - vn
        ey = vy - ve
        ez = vz - vd
        if self._prev_vx != self._prev_vx:
            dvx = dvy = dvz = 0.0
        else:
            dvx = (vn - self._prev_vx) / dt
            dvy = (ve - self._prev_vy) / dt
            dvz = (vd - self._prev_vz) / dt
        self._prev_vx, self._prev_vy, self._prev_vz = vn, ve, vd
        ax = c.xy_vel_p_1_s * ex + self._i_vx - c.xy_vel_d * dvx
        ay = c.xy_vel_p_1_s * ey + self._i_vy - c.xy_vel_d * dvy
        az = c.z_vel_p_1_s * ez + self._i_vz - c.z_vel_d * dvz

        # ---- vertical first: specific thrust needed along -z, within the thrust range
        g = GRAVITY_M_S2
        tpa = self._thr_per_acc
        az_min = g - c.thrust_max / tpa  # most upward accel (negative, NED)
        az_max = g - c.thrust_min / tpa
        ilim = c.vel_i_limit_m_s2
        sat_z = False
        if az < az_min:
            az = az_min
            sat_z = ez < 0.0
        elif az > az_max:
            az = az_max
            sat_z = ez > 0.0
        band = c.vel_i_band_m_s
        if not sat_z and -band < ez < band:
            iz = self._i_vz + c.z_vel_i_1_s2 * ez * dt
            self._i_vz = ilim if iz > ilim else (-ilim if iz < -ilim else iz)
        # ---- tilt limit on the horizontal acceleration
        lift = g - az
        amax = lift * self._tan_tilt
        a2 = ax * ax + ay * ay
        sat_xy = a2 > amax * amax
        if sat_xy:
            s = amax / math.sqrt(a2)
            ax *= s
            ay *= s
        else:
            if -band < ex < band:
                ix = self._i_vx + c.xy_vel_i_1_s2 * ex * dt
                self._i_vx = ilim if ix > ilim else (-ilim if ix < -ilim else ix)
            if -band < ey < band:
                iy = self._i_vy + c.xy_vel_i_1_s2 * ey * dt
                self._i_vy = ilim if iy > ilim else (-ilim if iy < -ilim else iy)
        self.last_accel_sp = (ax, ay, az)
        self._acc_z_sp = az

        # ---- yaw setpoint
        if self._yaw_fixed:
            err = _wrap_pi(self._yaw_target - self._yaw_sp)
            step = c.yaw_rate_max_rad_s * dt
            if err > step:
                err = step
            elif err < -step:
                err = -step
            self._yaw_sp = _wrap_pi(self._yaw_sp + err)
        elif self._yaw_rate_ff != 0.0:
            ysp = self._yaw_sp + self._yaw_rate_ff * dt
            # Keep the setpoint within reach of the vehicle (no wind-up when saturated).
            lead = _wrap_pi(ysp - psi)
            if lead > 0.5:
                ysp = psi + 0.5
            elif lead < -0.5:
                ysp = psi - 0.5
            self._yaw_sp = _wrap_pi(ysp)

        # ---- tilt setpoint from the acceleration, in the heading frame
        cy = math.cos(psi)
        sy = math.sin(psi)
        a_fwd = cy * ax + sy * ay
        a_right = -sy * ax + cy * ay
        self._theta_sp = math.atan2(-a_fwd, lift)
        self._phi_sp = math.atan2(a_right, math.sqrt(a_fwd * a_fwd + lift * lift))
