"""The walking person: motion (stays ahead of the vehicle or follows a path), gait, and the
body drawn as primitives for the camera.

Frames/units: NED metres, radians. The person stands on the ground (z = 0) and extends to
``z = -height_m``. Heading ``heading_rad`` is the walking direction from north towards east.

Body limbs are returned by :meth:`Person.limbs` as a float64 array, shape (L, LIMB_COLS):

=====  ===================================================================
col    meaning
=====  ===================================================================
0      shape: LIMB_SPHERE, LIMB_CAPSULE or LIMB_BOX
1-3    sphere centre / capsule end A / box centre (NED m)
4-6    capsule end B / box full size (along heading, across, vertical) (m)
7      sphere or capsule radius (m) / box yaw (rad)
8-10   colour RGB in [0, 1]
=====  ===================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .spec import PersonBehaviour, PersonSpec

WALK_CLEARANCE_M = 0.1
"""The walking person keeps its collision cylinder this far from static obstacles, m."""
WALK_BOUND_MARGIN_M = 0.5
"""... and its clearance radius this far inside the world's square bounds, m."""

LIMB_COLS = 11
LIMB_SPHERE = 0
LIMB_CAPSULE = 1
LIMB_BOX = 2

_SKIN = ((0.96, 0.80, 0.69), (0.87, 0.67, 0.52), (0.76, 0.57, 0.42), (0.55, 0.38, 0.26),
         (0.40, 0.27, 0.18), (0.93, 0.75, 0.62))
_HAIR = ((0.08, 0.06, 0.05), (0.25, 0.16, 0.09), (0.45, 0.30, 0.15), (0.75, 0.62, 0.38),
         (0.35, 0.33, 0.32))
_TROUSERS = ((0.12, 0.16, 0.30), (0.08, 0.08, 0.09), (0.45, 0.40, 0.30), (0.25, 0.27, 0.30),
             (0.20, 0.30, 0.45))
_SHOES = ((0.05, 0.05, 0.05), (0.85, 0.85, 0.85), (0.35, 0.22, 0.12))


@dataclass(frozen=True)
class Appearance:
    """Per-episode look of the person."""

    height_m: float
    """Body height, metres."""
    skin_rgb: tuple[float, float, float]
    """Skin colour (head, hands)."""
    hair_rgb: tuple[float, float, float]
    """Hair colour."""
    shirt_rgb: tuple[float, float, float]
    """Shirt / jacket colour (torso, upper arms)."""
    trousers_rgb: tuple[float, float, float]
    """Trousers colour (pelvis, legs)."""
    shoes_rgb: tuple[float, float, float]
    """Shoe colour."""


def random_appearance(rng: np.random.Generator, height_m: float | None) -> Appearance:
    """Draw a plausible appearance; ``height_m`` None → uniform in [1.6, 1.9] m."""
    h = float(rng.uniform(1.6, 1.9)) if height_m is None else float(height_m)
    hue = rng.uniform(0.0, 1.0)
    sat = rng.uniform(0.35, 0.85)
    val = rng.uniform(0.35, 0.9)
    shirt = _hsv(hue, sat, val)
    return Appearance(
        height_m=h,
        skin_rgb=_SKIN[int(rng.integers(len(_SKIN)))],
        hair_rgb=_HAIR[int(rng.integers(len(_HAIR)))],
        shirt_rgb=shirt,
        trousers_rgb=_TROUSERS[int(rng.integers(len(_TROUSERS)))],
        shoes_rgb=_SHOES[int(rng.integers(len(_SHOES)))],
    )


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    i = int(h * 6.0) % 6
    fr = h * 6.0 - math.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - fr * s), v * (1 - (1 - fr) * s)
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


class Person:
    """Runtime state of the walking person.

    ``position_ne_m`` (north, east) on the ground, ``heading_rad`` walking direction,
    ``phase_rad`` gait phase (advances 2π per stride of two steps).
    """

    def __init__(self, spec: PersonSpec, appearance: Appearance):
        self.spec = spec
        self.look = appearance
        self.position_ne_m = np.zeros(2)
        self.heading_rad = 0.0
        self.phase_rad = 0.0
        self.replacements = 0
        """How many times the AHEAD behaviour re-placed the person."""
        self._colours: np.ndarray | None = None  # (5, 3): skin, hair, shirt, trousers, shoes
        # AHEAD: crossing line centre, unit crossing direction, signed offset along it
        self._line_center = np.zeros(2)
        self._line_dir = np.array([0.0, 1.0])
        self._offset_m = 0.0
        self._direction = 1.0
        # PATH: polyline points, cumulative arc lengths, arc position
        self._pts: list = []
        self._cum = np.zeros(1)
        self._arc_m = 0.0

    @property
    def height_m(self) -> float:
        """Body height, metres."""
        return self.look.height_m

    @property
    def collision_radius_m(self) -> float:
        """Radius of the vertical collision cylinder, metres."""
        return self.spec.collision_radius_m

    # ---------------------------------------------------------------- motion
    def place_on_line(self, center_ne_m, line_dir_ne, offset_m: float, direction: float) -> None:
        """AHEAD: put the person on a crossing line through ``center_ne_m`` along unit
        ``line_dir_ne`` at signed ``offset_m``, walking towards sign ``direction``."""
        self._line_center = np.asarray(center_ne_m, dtype=float).copy()
        self._line_dir = np.asarray(line_dir_ne, dtype=float) / np.linalg.norm(line_dir_ne)
        self._offset_m = float(offset_m)
        self._direction = 1.0 if direction >= 0 else -1.0
        self.position_ne_m = self._line_center + self._offset_m * self._line_dir
        d = self._direction * self._line_dir
        self.heading_rad = math.atan2(d[1], d[0])

    def walk_inputs(self, dt_s: float) -> tuple:
        """The AHEAD walk's state for one step of ``dt_s``: (line centre n, e, unit direction
        n, e, offset m, walking sign, step m, half width m, clearance radius m) — what
        :func:`sim_bridge.world.tick.ahead_tick` needs (the walk itself runs there, turning
        at ±half width or where the next spot is not clear of the static obstacles by the
        clearance radius, nor :data:`WALK_BOUND_MARGIN_M` more inside the world's bounds)."""
        c, d = self._line_center, self._line_dir
        return (float(c[0]), float(c[1]), float(d[0]), float(d[1]), self._offset_m,
                self._direction, self.spec.speed_mps * dt_s, self.spec.cross_half_width_m,
                self.spec.collision_radius_m + WALK_CLEARANCE_M)

    def apply_walk(self, offset_m: float, direction: float, north_m: float | None,
                   east_m: float, step_m: float) -> None:
        """Take the result of a walk step: new offset and sign, the new position (None: it
        stood still) and the gait advanced by ``step_m``."""
        self._offset_m = offset_m
        self._direction = direction
        if north_m is not None:
            self.position_ne_m = np.array((north_m, east_m))
        d = self._line_dir
        self.heading_rad = math.atan2(direction * float(d[1]), direction * float(d[0]))
        self._advance_gait(step_m)

    def start_path(self) -> None:
        """PATH: start at the first waypoint."""
        wp = [np.array(w, dtype=float) for w in self.spec.waypoints_ne_m]
        if not self.spec.loop:
            wp = wp + wp[-2:0:-1]  # back and forth = loop over the there-and-back polyline
        self._pts = wp
        seg = [float(np.linalg.norm(wp[(i + 1) % len(wp)] - wp[i])) for i in range(len(wp))]
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])
        self._arc_m = 0.0
        self._set_arc(0.0)

    def walk_path(self, dt_s: float) -> None:
        """PATH: advance along the waypoints (loop or back-and-forth) for ``dt_s``."""
        step = self.spec.speed_mps * dt_s
        self._advance_gait(step)
        self._set_arc(self._arc_m + step)

    def _set_arc(self, s: float) -> None:
        total = float(self._cum[-1])
        if total <= 0.0:
            self.position_ne_m = self._pts[0].copy()
            return
        s %= total
        self._arc_m = s
        i = int(np.searchsorted(self._cum, s, side="right") - 1)
        i = min(max(i, 0), len(self._pts) - 1)
        a, b = self._pts[i], self._pts[(i + 1) % len(self._pts)]
        seg = b - a
        ln = float(np.linalg.norm(seg))
        frac = (s - self._cum[i]) / ln if ln > 0 else 0.0
        self.position_ne_m = a + seg * frac
        if ln > 0:
            self.heading_rad = math.atan2(seg[1], seg[0])

    def _advance_gait(self, distance_m: float) -> None:
        stride = 0.78 * self.height_m  # two steps
        self.phase_rad = (self.phase_rad + 2.0 * math.pi * distance_m / stride) % (2 * math.pi)

    # ---------------------------------------------------------------- geometry
    def limbs(self) -> np.ndarray:
        """Body primitives at the current pose and gait phase, shape (L, LIMB_COLS) float64
        (built by the numba kernel :func:`_body_limbs`, once per rendered frame)."""
        moving = self.spec.speed_mps > 0 and self.spec.behaviour != PersonBehaviour.NONE
        if self._colours is None:
            lk = self.look
            self._colours = np.array((lk.skin_rgb, lk.hair_rgb, lk.shirt_rgb, lk.trousers_rgb,
                                      lk.shoes_rgb), np.float64)
        out = np.empty((N_LIMBS, LIMB_COLS))
        _body_limbs(self.height_m, self.heading_rad, self.phase_rad if moving else 0.0, moving,
                    float(self.position_ne_m[0]), float(self.position_ne_m[1]), self._colours,
                    out)
        return out


N_LIMBS = 19
"""Rows of :meth:`Person.limbs`: legs 3 × 2, pelvis, torso, shoulders 2, neck, head, hair,
arms 3 × 2."""
_C_SKIN, _C_HAIR, _C_SHIRT, _C_TROUSERS, _C_SHOES = range(5)


@njit(cache=True)
def _row(out, k, shape, a0, a1, a2, b0, b1, b2, r, colours, c):
    out[k, 0] = shape
    out[k, 1] = a0
    out[k, 2] = a1
    out[k, 3] = a2
    out[k, 4] = b0
    out[k, 5] = b1
    out[k, 6] = b2
    out[k, 7] = r
    out[k, 8] = colours[c, 0]
    out[k, 9] = colours[c, 1]
    out[k, 10] = colours[c, 2]


@njit(cache=True)
def _body_limbs(h, heading, ph, moving, n0, e0, colours, out):
    """Fill ``out`` (N_LIMBS, LIMB_COLS) with the body at gait phase ``ph`` (rad), heading
    ``heading`` (rad), feet at (n0, e0) NED m, height ``h`` m. Points are built in the person's
    frame (forward, right, up) and moved to NED at the end; ``colours`` (5, 3) RGB."""
    bob = 0.012 * h * abs(math.cos(ph)) if moving else 0.0
    hip_h = 0.53 * h + bob
    shoulder_h = 0.815 * h + bob
    r_thigh = 0.038 * h
    r_shin = 0.030 * h
    thigh = 0.245 * h
    shin = 0.245 * h - r_shin - 0.02 * h
    leg_amp = 0.42 if moving else 0.0
    k = 0
    for side, sgn in ((0.055 * h, 1.0), (-0.055 * h, -1.0)):
        th = sgn * leg_amp * math.sin(ph)
        # knee bends while the leg swings forward
        knee_bend = 0.55 * max(0.0, math.sin(ph * sgn + math.pi * 0.5 * sgn)) if moving else 0.0
        # swing(o, L, angle) = (o_f + L sin(angle), o_r, o_up − L cos(angle))
        kf, kr, ku = 0.0 + thigh * math.sin(th), side, hip_h - thigh * math.cos(th)
        a2 = th - knee_bend
        af, ar, au = kf + shin * math.sin(a2), kr, ku - shin * math.cos(a2)
        _row(out, k, LIMB_CAPSULE, 0.0, side, hip_h, kf, kr, ku, r_thigh, colours, _C_TROUSERS)
        _row(out, k + 1, LIMB_CAPSULE, kf, kr, ku, af, ar, au, r_shin, colours, _C_TROUSERS)
        _row(out, k + 2, LIMB_CAPSULE, af, ar, au - 0.01 * h, af + 0.07 * h, ar,
             au - 0.005 * h, 0.028 * h, colours, _C_SHOES)
        k += 3
    # pelvis and torso (boxes yawed with the heading)
    _row(out, k, LIMB_BOX, 0.0, 0.0, hip_h + 0.02 * h, 0.12 * h, 0.20 * h, 0.08 * h, heading,
         colours, _C_TROUSERS)
    torso_lo = hip_h + 0.05 * h
    torso_hi = shoulder_h + 0.02 * h
    _row(out, k + 1, LIMB_BOX, 0.0, 0.0, 0.5 * (torso_lo + torso_hi), 0.12 * h, 0.215 * h,
         torso_hi - torso_lo, heading, colours, _C_SHIRT)
    k += 2
    # shoulders rounded
    for sgn in (1.0, -1.0):
        _row(out, k, LIMB_CAPSULE, 0.0, sgn * 0.075 * h, shoulder_h - 0.005 * h, 0.0,
             sgn * 0.115 * h, shoulder_h - 0.02 * h, 0.04 * h, colours, _C_SHIRT)
        k += 1
    # neck + head + hair
    _row(out, k, LIMB_CAPSULE, 0.0, 0.0, shoulder_h, 0.0, 0.0, 0.89 * h, 0.028 * h, colours,
         _C_SKIN)
    head_r = 0.062 * h
    hf, hr_, hu = 0.005 * h, 0.0, h - head_r + bob
    _row(out, k + 1, LIMB_SPHERE, hf, hr_, hu, 0.0, 0.0, 0.0, head_r, colours, _C_SKIN)
    _row(out, k + 2, LIMB_SPHERE, hf - 0.012 * h, hr_, hu + 0.014 * h, 0.0, 0.0, 0.0,
         head_r * 0.93, colours, _C_HAIR)
    k += 3
    # arms swing opposite to the legs
    arm_amp = 0.35 if moving else 0.05
    for sgn in (1.0, -1.0):
        a = -sgn * arm_amp * math.sin(ph)
        sf, sr, su = 0.0, sgn * 0.13 * h, shoulder_h - 0.03 * h
        ef, er, eu = sf + 0.17 * h * math.sin(a), sr, su - 0.17 * h * math.cos(a)
        er = er + sgn * 0.01 * h
        a_w = a + 0.25 + 0.3 * max(0.0, a)
        wf, wr, wu = ef + 0.15 * h * math.sin(a_w), er, eu - 0.15 * h * math.cos(a_w)
        _row(out, k, LIMB_CAPSULE, sf, sr, su, ef, er, eu, 0.032 * h, colours, _C_SHIRT)
        _row(out, k + 1, LIMB_CAPSULE, ef, er, eu, wf, wr, wu, 0.026 * h, colours, _C_SKIN)
        _row(out, k + 2, LIMB_SPHERE, wf + 0.02 * h * math.sin(a), wr,
             wu - 0.02 * h * math.cos(a), 0.0, 0.0, 0.0, 0.03 * h, colours, _C_SKIN)
        k += 3
    # person frame (forward, right, up) → NED: point = feet + f·fwd + r·right − up·ẑ
    ch = math.cos(heading)
    sh = math.sin(heading)
    for i in range(k):
        for c0 in (1, 4):
            if c0 == 4 and out[i, 0] != LIMB_CAPSULE:
                continue
            f = out[i, c0]
            r = out[i, c0 + 1]
            u = out[i, c0 + 2]
            out[i, c0] = n0 + f * ch - r * sh
            out[i, c0 + 1] = e0 + f * sh + r * ch
            out[i, c0 + 2] = -u
