"""Runtime world: episode variation (start pose, person, lighting), the moving person and
sphere-vs-world collision.

Frames/units: NED metres (ground z = 0, up is negative z), radians, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .distance import deepest_static_contact, first_person_spot
from .person import WALK_BOUND_MARGIN_M, Person, random_appearance
from .spec import (
    PERSON_ID,
    BoxSpec,
    CylinderSpec,
    LightingSpec,
    ObstacleKind,
    PersonBehaviour,
    SphereSpec,
    StartPose,
    WorldSpec,
)
from .tick import KIND_PERSON, ahead_tick, person_contact

_REPLACE_BEARING_RAD = math.radians(70.0)
"""AHEAD: the person is re-placed once its bearing from the vehicle's heading exceeds this."""
_REPLACE_FAR_MARGIN_M = 5.0
"""AHEAD: … or once it is farther than ``ahead_max_m`` plus this."""
_PLACEMENT_ATTEMPTS = 80
"""AHEAD: candidate spots tried per placement (3 uniforms each) before giving up."""
_STATIC_KINDS = (ObstacleKind.BOX, ObstacleKind.CYLINDER, ObstacleKind.SPHERE)
"""ObstacleKind of distance.deepest_static_contact's kind 0, 1, 2."""


@dataclass(frozen=True)
class Collision:
    """A contact between the vehicle sphere and an obstacle."""

    id: int
    """Obstacle id (1…N obstacles, 1000 the person; see docs/mavlink.md)."""
    kind: ObstacleKind
    """What was hit."""
    name: str
    """Obstacle name (for the STATUSTEXT 'Collision: <name>')."""
    point_ned_m: tuple[float, float, float]
    """Closest point of the obstacle to the sphere centre, NED metres."""
    penetration_m: float
    """radius − distance from the sphere centre to the obstacle, metres (> 0)."""

    @property
    def point(self) -> tuple[float, float, float]:
        """Alias of :attr:`point_ned_m`."""
        return self.point_ned_m


class World:
    """A :class:`WorldSpec` brought to life for episodes.

    Attributes valid after :meth:`reset`: ``start`` (this episode's :class:`StartPose`),
    ``lighting`` (this episode's :class:`LightingSpec`), ``person`` (:class:`Person` or None),
    ``time_s`` (seconds since reset), ``episode_seed``.
    """

    def __init__(self, spec: WorldSpec, seed: int = 0):
        self.spec = spec
        boxes = [o for o in spec.obstacles if isinstance(o, BoxSpec)]
        cyls = [o for o in spec.obstacles if isinstance(o, CylinderSpec)]
        sphs = [o for o in spec.obstacles if isinstance(o, SphereSpec)]
        self._boxes = boxes
        self._cyls = cyls
        self._sphs = sphs
        self._box_c = np.array([b.center_ned_m for b in boxes], float).reshape(-1, 3)
        self._box_h = np.array([b.size_m for b in boxes], float).reshape(-1, 3) / 2.0
        yaw = np.array([b.yaw_rad for b in boxes], float)
        self._box_cos = np.cos(yaw)
        self._box_sin = np.sin(yaw)
        self._cyl_c = np.array([c.center_ne_m for c in cyls], float).reshape(-1, 2)
        self._cyl_r = np.array([c.radius_m for c in cyls], float)
        self._cyl_ztop = np.array([-(c.bottom_m + c.height_m) for c in cyls], float)
        self._cyl_zbot = np.array([-c.bottom_m for c in cyls], float)
        self._sph_c = np.array([s.center_ned_m for s in sphs], float).reshape(-1, 3)
        self._sph_r = np.array([s.radius_m for s in sphs], float)
        self._static_arrays = (self._box_c, self._box_h, self._box_cos, self._box_sin,
                               self._cyl_c, self._cyl_r, self._cyl_ztop, self._cyl_zbot,
                               self._sph_c, self._sph_r)
        self.start: StartPose = spec.start
        self.lighting: LightingSpec = spec.lighting
        self.person: Person | None = None
        self.time_s = 0.0
        self.episode_seed = seed
        self.reset(seed)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int) -> StartPose:
        """Start an episode: draw start pose (if ``spec.start.randomize``), lighting (if
        ``spec.lighting.vary``), the person's appearance and placement, all from ``seed``
        (same seed → same episode). Returns this episode's start pose."""
        self.episode_seed = int(seed)
        self.time_s = 0.0
        ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(self.spec.seed) & 0xFFFFFFFF])
        r_start, r_light, r_person = (np.random.default_rng(s) for s in ss.spawn(3))
        self._rng_person = r_person
        self.start = self._draw_start(r_start)
        self.lighting = self._draw_lighting(r_light)
        ps = self.spec.person
        if ps.behaviour == PersonBehaviour.NONE:
            self.person = None
        else:
            self.person = Person(ps, random_appearance(r_person, ps.height_m))
            if ps.behaviour == PersonBehaviour.PATH:
                self.person.start_path()
            else:
                self._place_person_ahead(np.asarray(self.start.position_ned_m, float),
                                         self.start.yaw_rad, first=True)
        return self.start

    def step(self, dt_s: float, vehicle_position_ned_m, vehicle_yaw_rad: float) -> None:
        """Advance the person by ``dt_s`` seconds given the vehicle's position (NED m) and yaw
        (rad); AHEAD re-places the person ahead when the vehicle got past it or far away."""
        self.update(dt_s, vehicle_position_ned_m, vehicle_yaw_rad)

    def update(self, dt_s: float, vehicle_position_ned_m, vehicle_yaw_rad: float,
               contact_position_ned_m=None, radius_m: float = 0.0) -> Collision | None:
        """:meth:`step`, then — given ``contact_position_ned_m`` (NED m) — :meth:`collide`
        for a sphere of ``radius_m`` there (None without). Same results as the two calls,
        in one numba call (:func:`sim_bridge.world.tick.ahead_tick`) unless the person
        follows a PATH or has to be re-placed: the bridge's hot path, once per control
        update."""
        p = self.person
        if p is not None and self.spec.person.behaviour == PersonBehaviour.PATH:
            self.time_s += dt_s
            p.walk_path(dt_s)
            return (None if contact_position_ned_m is None
                    else self.collide(contact_position_ned_m, radius_m))
        self.time_s += dt_s
        want = contact_position_ned_m is not None
        x, y, z = (float(v) for v in contact_position_ned_m) if want else (0.0, 0.0, 0.0)
        vn, ve = float(vehicle_position_ned_m[0]), float(vehicle_position_ned_m[1])
        yaw = float(vehicle_yaw_rad)
        if p is None:
            walk = (0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
            pn = pe = 0.0
            p_r, p_h = -1.0, 0.0
        else:
            walk = p.walk_inputs(dt_s)
            pn, pe = float(p.position_ne_m[0]), float(p.position_ne_m[1])
            p_r, p_h = p.collision_radius_m, p.look.height_m
        b = self.spec.bounds_half_extent_m
        ps = self.spec.person
        off, direction, n, e, replace, kind, i, pen, cx, cy, cz = ahead_tick(
            p is not None, *walk[:8], math.inf if b is None else b,
            walk[8] + WALK_BOUND_MARGIN_M, walk[8], pn, pe, p_r, p_h, vn, ve, yaw,
            ps.ahead_max_m + _REPLACE_FAR_MARGIN_M, _REPLACE_BEARING_RAD, want, x, y, z,
            radius_m, *self._static_arrays)
        if p is not None:
            p.apply_walk(off, direction, n if (n, e) != (pn, pe) else None, e, walk[6])
            if replace:
                self._place_person_ahead(np.array((vn, ve, float(vehicle_position_ned_m[2]))),
                                         yaw, first=False)
                return self.collide((x, y, z), radius_m) if want else None
        return self._contact(kind, i, pen, (cx, cy, cz))

    def warm_up(self) -> None:
        """Run each numba kernel of :meth:`update` and :meth:`collide` once (compiled, or
        loaded from numba's cache, now instead of at the first step); changes nothing."""
        self.collide((0.0, 0.0, -1.0), 0.3)
        ahead_tick(True, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.01, 1.0, math.inf, 0.6, 0.5, 0.0, 0.0,
                   0.3, 1.8, 0.0, 0.0, 0.0, 10.0, 1.0, True, 0.0, 0.0, -1.0, 0.3,
                   *self._static_arrays)

    # ------------------------------------------------------------------ queries
    def ground_clearance_m(self, position_ned_m) -> float:
        """Height of ``position_ned_m`` above the ground plane, metres (= −z)."""
        return -float(position_ned_m[2])

    def collide(self, position_ned_m, radius_m: float) -> Collision | None:
        """The deepest contact of a sphere (centre NED m, radius m) with any obstacle or the
        person, or None. The ground is not reported (see :meth:`ground_clearance_m`)."""
        x, y, z = position_ned_m
        best = self._collide_static((float(x), float(y), float(z)), radius_m)
        pc = self._collide_person(float(x), float(y), float(z), radius_m)
        if pc is not None and (best is None or pc.penetration_m > best.penetration_m):
            best = pc
        return best

    def collide_static(self, position_ned_m, radius_m: float) -> Collision | None:
        """As :meth:`collide` but ignoring the person."""
        return self._collide_static(np.asarray(position_ned_m, float), radius_m)

    def is_free(self, position_ned_m, radius_m: float, include_person: bool = True) -> bool:
        """True if the sphere touches nothing (and lies inside the bounds, if any)."""
        p = np.asarray(position_ned_m, float)
        if not self._inside_bounds(p[:2], radius_m):
            return False
        if include_person:
            return self.collide(p, radius_m) is None
        return self._collide_static(p, radius_m) is None

    def clear_distance_m(self, position_ned_m, yaw_rad: float, max_m: float,
                         radius_m: float = 0.5, step_m: float = 0.25) -> float:
        """Free distance straight ahead along ``yaw_rad`` (horizontal) for a sphere of
        ``radius_m``, up to ``max_m``; static obstacles and bounds only."""
        p = np.asarray(position_ned_m, float)
        d = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
        s = 0.0
        while s < max_m:
            if not self.is_free(p + (s + step_m) * d, radius_m, include_person=False):
                return s
            s += step_m
        return max_m

    # ------------------------------------------------------------------ internals
    def _inside_bounds(self, ne, margin_m: float) -> bool:
        b = self.spec.bounds_half_extent_m
        return b is None or (abs(ne[0]) <= b - margin_m and abs(ne[1]) <= b - margin_m)

    def _collide_static(self, p, radius_m: float) -> Collision | None:
        kind, i, pen, x, y, z = deepest_static_contact(float(p[0]), float(p[1]), float(p[2]),
                                                       radius_m, *self._static_arrays)
        return self._contact(kind, i, pen, (x, y, z))

    def _contact(self, kind: int, i: int, penetration_m: float, point) -> Collision | None:
        """The Collision of a kernel's (kind, index, penetration, point): kind −1 none, 0–2
        static (box, cylinder, sphere), :data:`KIND_PERSON` the person."""
        if kind < 0:
            return None
        if kind == KIND_PERSON:
            return Collision(PERSON_ID, ObstacleKind.PERSON, "person", point, penetration_m)
        o = (self._boxes, self._cyls, self._sphs)[kind][i]
        return Collision(o.id, _STATIC_KINDS[kind], o.name, point, penetration_m)

    def _collide_person(self, x: float, y: float, z: float, radius_m: float) -> Collision | None:
        per = self.person
        if per is None:
            return None
        pen, cx, cy, cz = person_contact(x, y, z, radius_m, float(per.position_ne_m[0]),
                                         float(per.position_ne_m[1]), per.collision_radius_m,
                                         per.look.height_m)
        if pen < 0.0:
            return None
        return Collision(PERSON_ID, ObstacleKind.PERSON, "person", (cx, cy, cz), pen)

    def _place_person_ahead(self, v: np.ndarray, yaw: float, first: bool) -> None:
        per = self.person
        ps = self.spec.person
        rng = self._rng_person
        # Up to 80 attempts, 3 uniforms each: drawn in one go and searched by numba, then the
        # generator is put exactly where drawing attempt by attempt would have left it.
        bits = rng.bit_generator
        state = bits.state
        u = rng.random(_PLACEMENT_ATTEMPTS * 3)
        b = self.spec.bounds_half_extent_m
        k, cn, ce, ln, le, off = first_person_spot(
            u, yaw, float(v[0]), float(v[1]), ps.ahead_min_m, ps.ahead_max_m,
            ps.cross_half_width_m, math.inf if b is None else b, ps.collision_radius_m + 0.6,
            per.height_m, ps.collision_radius_m + 0.1, math.radians(45.0), *self._static_arrays)
        if k >= 0:
            bits.state = state
            bits.advance(3 * (k + 1))
            per.place_on_line(np.array([cn, ce]), np.array([ln, le]), off,
                              1.0 if rng.uniform() < 0.5 else -1.0)
            if not first:
                per.replacements += 1
            return
        if first:  # nothing fits: stand right where the window starts, the spec is odd
            fwd = np.array([math.cos(yaw), math.sin(yaw)])
            per.place_on_line(v[:2] + ps.ahead_min_m * fwd, np.array([-fwd[1], fwd[0]]), 0.0,
                              1.0)

    def _draw_start(self, rng: np.random.Generator) -> StartPose:
        st = self.spec.start
        if not st.randomize:
            return st
        b = self.spec.bounds_half_extent_m
        lim = (b - 3.0) if b is not None else 20.0
        alt = st.position_ned_m[2]
        for _ in range(1000):
            x, y = rng.uniform(-lim, lim, size=2)
            yaw = float(rng.uniform(-math.pi, math.pi))
            p = np.array([x, y, alt])
            if not self.is_free(p, 1.0, include_person=False):
                continue
            if self.clear_distance_m(p, yaw, st.clear_ahead_m, 0.6) < st.clear_ahead_m:
                continue
            return replace(st, position_ned_m=(float(x), float(y), float(alt)), yaw_rad=yaw)
        return st

    def _draw_lighting(self, rng: np.random.Generator) -> LightingSpec:
        li = self.spec.lighting
        if not li.vary:
            return li
        return replace(
            li,
            sun_azimuth_deg=float(rng.uniform(0.0, 360.0)),
            sun_elevation_deg=float(np.clip(li.sun_elevation_deg + rng.uniform(-15, 15), 20, 75)),
            brightness=float(li.brightness * rng.uniform(0.7, 1.2)),
            ambient=float(np.clip(li.ambient + rng.uniform(-0.1, 0.1), 0.15, 0.6)),
        )
