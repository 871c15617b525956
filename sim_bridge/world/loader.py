"""World files (TOML or JSON) → :class:`WorldSpec`, with precise errors.

``load_world(name_or_path, seed)`` accepts a built-in name ('empty', 'simple', 'complex') or a
path to a ``.toml`` / ``.json`` file. Any problem in a file raises :class:`WorldFileError`
(a ``ValueError``) whose message names the file, the place (e.g. ``obstacles[2] (box
'crate')``), the field and what is wrong.

Format (TOML shown; JSON has the same structure). Units are in the key names; NED metres
(north, east, down), ground at z = 0; angles in degrees; colours ``[r, g, b]`` in [0, 1] or
``"#rrggbb"``. Every key except those marked *required* is optional.

.. code-block:: toml

    name = "yard"                      # default: the file's stem
    bounds_half_extent_m = 25.0        # square flying area |north|, |east| <= 25 m
    fence = true                       # enclose the bounds with walls (ids after obstacles)
    fence_height_m = 4.0

    [start]
    position_ned_m = [0.0, 0.0, -1.5]  # z negative = above ground
    yaw_deg = 0.0
    randomize = false                  # true: a free start pose is drawn per episode seed
    clear_ahead_m = 6.0

    [lighting]
    sun_azimuth_deg = 135.0
    sun_elevation_deg = 45.0           # 0…90
    brightness = 1.0                   # > 0
    ambient = 0.35                     # 0…1
    vary = true                        # vary sun/brightness per episode seed

    [ground]
    color_a_rgb = [0.36, 0.42, 0.25]
    color_b_rgb = [0.30, 0.36, 0.21]
    checker_m = 2.0

    [person]
    behaviour = "ahead"                # "ahead" | "path" | "none"
    speed_mps = 1.2
    height_m = 1.75                    # omit: drawn per episode from 1.6…1.9
    ahead_min_m = 5.0                  # ahead: distance window in front of the vehicle
    ahead_max_m = 14.0
    cross_half_width_m = 4.0           # ahead: walks across the path within ±this
    waypoints_ne_m = [[10, -4], [10, 4]]   # path: required, ≥ 2 points
    loop = false                       # path: true = closed loop, false = back and forth
    collision_radius_m = 0.3

    [[obstacles]]                      # ids 1, 2, … in this order
    kind = "box"                       # required: "box" | "wall" | "cylinder" | "sphere"
    name = "container"
    position_ne_m = [12.0, 3.0]        # required (box, cylinder): footprint centre
    size_m = [6.0, 2.4, 2.6]           # required (box): length (along yaw), width, height
    yaw_deg = 30.0
    base_m = 0.0                       # elevation of the bottom above ground
    color_rgb = "#3366aa"

    [[obstacles]]
    kind = "wall"
    from_ne_m = [0.0, 8.0]             # required (wall)
    to_ne_m = [15.0, 8.0]              # required (wall)
    height_m = 3.0                     # required (wall, cylinder)
    thickness_m = 0.3

    [[obstacles]]
    kind = "cylinder"
    position_ne_m = [6.0, -5.0]
    radius_m = 0.25                    # required (cylinder, sphere)
    height_m = 4.0

    [[obstacles]]
    kind = "sphere"
    center_ned_m = [6.0, -5.0, -4.5]   # required (sphere)
    radius_m = 1.2
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from pathlib import Path
from typing import Any

from .builtin import BUILTIN_WORLDS, builtin_world
from .spec import (
    BoxSpec,
    CylinderSpec,
    GroundSpec,
    LightingSpec,
    ObstacleSpec,
    PersonBehaviour,
    PersonSpec,
    SphereSpec,
    StartPose,
    WorldSpec,
    fence_walls,
)


class WorldFileError(ValueError):
    """A world file could not be read or is invalid; the message says where and why."""


_REQUIRED = object()

_TOP_KEYS = {"name", "bounds_half_extent_m", "fence", "fence_height_m", "start", "lighting",
             "ground", "person", "obstacles"}
_START_KEYS = {"position_ned_m", "yaw_deg", "randomize", "clear_ahead_m"}
_LIGHT_KEYS = {"sun_azimuth_deg", "sun_elevation_deg", "brightness", "ambient", "vary"}
_GROUND_KEYS = {"color_a_rgb", "color_b_rgb", "checker_m"}
_PERSON_KEYS = {"behaviour", "speed_mps", "height_m", "ahead_min_m", "ahead_max_m",
                "cross_half_width_m", "waypoints_ne_m", "loop", "collision_radius_m"}
_OBSTACLE_KEYS = {
    "box": {"kind", "name", "position_ne_m", "size_m", "yaw_deg", "base_m", "color_rgb"},
    "wall": {"kind", "name", "from_ne_m", "to_ne_m", "height_m", "thickness_m", "base_m",
             "color_rgb"},
    "cylinder": {"kind", "name", "position_ne_m", "radius_m", "height_m", "base_m", "color_rgb"},
    "sphere": {"kind", "name", "center_ned_m", "radius_m", "color_rgb"},
}


class _Ctx:
    """Where we are in the file, for messages."""

    def __init__(self, source: str, where: str):
        self.source = source
        self.where = where

    def fail(self, key: str | None, problem: str) -> WorldFileError:
        field = f"{self.where}.{key}" if (key and self.where) else (key or self.where)
        return WorldFileError(f"{self.source}: field '{field}': {problem}")

    def sub(self, where: str) -> "_Ctx":
        return _Ctx(self.source, f"{self.where}.{where}" if self.where else where)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _table(ctx: _Ctx, parent: dict, key: str) -> dict:
    v = parent.get(key, {})
    if not isinstance(v, dict):
        raise ctx.fail(key, f"expected a table, got {type(v).__name__} {v!r}")
    return v


def _check_keys(ctx: _Ctx, tbl: dict, allowed: set[str]) -> None:
    for k in tbl:
        if k not in allowed:
            raise ctx.fail(k, f"unknown key (allowed here: {', '.join(sorted(allowed))})")


def _num(ctx: _Ctx, tbl: dict, key: str, default: Any = _REQUIRED, lo: float | None = None,
         hi: float | None = None, positive: bool = False) -> float:
    if key not in tbl:
        if default is _REQUIRED:
            raise ctx.fail(key, "missing required field")
        return default
    v = tbl[key]
    if not _is_num(v):
        raise ctx.fail(key, f"expected a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if positive and v <= 0:
        raise ctx.fail(key, f"must be > 0, got {v:g}")
    if lo is not None and v < lo:
        raise ctx.fail(key, f"must be >= {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ctx.fail(key, f"must be <= {hi:g}, got {v:g}")
    return v


def _vec(ctx: _Ctx, tbl: dict, key: str, n: int, default: Any = _REQUIRED,
         positive: bool = False) -> tuple[float, ...]:
    if key not in tbl:
        if default is _REQUIRED:
            raise ctx.fail(key, "missing required field")
        return default
    v = tbl[key]
    if not isinstance(v, list) or len(v) != n or not all(_is_num(x) for x in v):
        raise ctx.fail(key, f"expected a list of {n} numbers, got {v!r}")
    if positive and any(x <= 0 for x in v):
        raise ctx.fail(key, f"all {n} values must be > 0 (sizes cannot be negative or zero), "
                            f"got {v!r}")
    return tuple(float(x) for x in v)


def _bool(ctx: _Ctx, tbl: dict, key: str, default: bool) -> bool:
    if key not in tbl:
        return default
    v = tbl[key]
    if not isinstance(v, bool):
        raise ctx.fail(key, f"expected true or false, got {type(v).__name__} {v!r}")
    return v


def _str(ctx: _Ctx, tbl: dict, key: str, default: Any = _REQUIRED) -> str:
    if key not in tbl:
        if default is _REQUIRED:
            raise ctx.fail(key, "missing required field")
        return default
    v = tbl[key]
    if not isinstance(v, str):
        raise ctx.fail(key, f"expected a string, got {type(v).__name__} {v!r}")
    return v


def _colour(ctx: _Ctx, tbl: dict, key: str, default) -> tuple[float, float, float]:
    if key not in tbl:
        return default
    v = tbl[key]
    if isinstance(v, str):
        s = v.lstrip("#")
        if len(s) == 6:
            try:
                return tuple(int(s[i:i + 2], 16) / 255.0 for i in (0, 2, 4))
            except ValueError:
                pass
        raise ctx.fail(key, f"expected '#rrggbb' or [r, g, b] in 0…1, got {v!r}")
    if (not isinstance(v, list) or len(v) != 3 or not all(_is_num(x) for x in v)
            or not all(0.0 <= x <= 1.0 for x in v)):
        raise ctx.fail(key, f"expected '#rrggbb' or [r, g, b] with each in 0…1, got {v!r}")
    return tuple(float(x) for x in v)


def _obstacle(ctx: _Ctx, tbl: Any, oid: int) -> ObstacleSpec:
    if not isinstance(tbl, dict):
        raise ctx.fail(None, f"expected a table, got {type(tbl).__name__} {tbl!r}")
    kind = _str(ctx, tbl, "kind")
    if kind not in _OBSTACLE_KEYS:
        raise ctx.fail("kind", f"unknown obstacle kind {kind!r} (choose one of "
                               f"{', '.join(_OBSTACLE_KEYS)})")
    name = _str(ctx, tbl, "name", f"{kind} {oid}")
    ctx = _Ctx(ctx.source, f"{ctx.where} ({kind} {name!r})")
    _check_keys(ctx, tbl, _OBSTACLE_KEYS[kind])
    if kind == "box":
        n, e = _vec(ctx, tbl, "position_ne_m", 2)
        size = _vec(ctx, tbl, "size_m", 3, positive=True)
        base = _num(ctx, tbl, "base_m", 0.0, lo=0.0)
        yaw = math.radians(_num(ctx, tbl, "yaw_deg", 0.0))
        col = _colour(ctx, tbl, "color_rgb", (0.6, 0.6, 0.6))
        return BoxSpec(oid, name, (n, e, -(base + size[2] / 2)), size, yaw, col)
    if kind == "wall":
        a = _vec(ctx, tbl, "from_ne_m", 2)
        b = _vec(ctx, tbl, "to_ne_m", 2)
        h = _num(ctx, tbl, "height_m", positive=True)
        th = _num(ctx, tbl, "thickness_m", 0.3, positive=True)
        base = _num(ctx, tbl, "base_m", 0.0, lo=0.0)
        col = _colour(ctx, tbl, "color_rgb", (0.62, 0.58, 0.52))
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        if length <= 0:
            raise ctx.fail("to_ne_m", f"must differ from from_ne_m (zero-length wall), "
                                      f"got {list(b)!r}")
        yaw = math.atan2(b[1] - a[1], b[0] - a[0])
        c = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, -(base + h / 2))
        return BoxSpec(oid, name, c, (length, th, h), yaw, col)
    if kind == "cylinder":
        n, e = _vec(ctx, tbl, "position_ne_m", 2)
        r = _num(ctx, tbl, "radius_m", positive=True)
        h = _num(ctx, tbl, "height_m", positive=True)
        base = _num(ctx, tbl, "base_m", 0.0, lo=0.0)
        col = _colour(ctx, tbl, "color_rgb", (0.45, 0.33, 0.2))
        return CylinderSpec(oid, name, (n, e), r, h, base, col)
    c3 = _vec(ctx, tbl, "center_ned_m", 3)
    r = _num(ctx, tbl, "radius_m", positive=True)
    col = _colour(ctx, tbl, "color_rgb", (0.2, 0.5, 0.2))
    return SphereSpec(oid, name, c3, r, col)


def _person(ctx: _Ctx, tbl: dict, present: bool) -> PersonSpec:
    if not present:
        return PersonSpec(behaviour=PersonBehaviour.NONE)
    _check_keys(ctx, tbl, _PERSON_KEYS)
    d = PersonSpec()
    beh = _str(ctx, tbl, "behaviour", d.behaviour.value)
    try:
        behaviour = PersonBehaviour(beh)
    except ValueError:
        raise ctx.fail("behaviour", f"expected one of "
                                    f"{', '.join(b.value for b in PersonBehaviour)}, got {beh!r}"
                       ) from None
    height = _num(ctx, tbl, "height_m", None, lo=0.5, hi=2.5)
    amin = _num(ctx, tbl, "ahead_min_m", d.ahead_min_m, positive=True)
    amax = _num(ctx, tbl, "ahead_max_m", d.ahead_max_m, positive=True)
    if amax <= amin:
        raise ctx.fail("ahead_max_m", f"must be > ahead_min_m ({amin:g}), got {amax:g}")
    wps: tuple = ()
    if "waypoints_ne_m" in tbl:
        v = tbl["waypoints_ne_m"]
        if (not isinstance(v, list) or not all(
                isinstance(p, list) and len(p) == 2 and all(_is_num(x) for x in p) for p in v)):
            raise ctx.fail("waypoints_ne_m", f"expected a list of [north, east] pairs, got {v!r}")
        wps = tuple((float(p[0]), float(p[1])) for p in v)
    if behaviour == PersonBehaviour.PATH and len(wps) < 2:
        raise ctx.fail("waypoints_ne_m", "behaviour 'path' needs at least 2 waypoints"
                       + ("" if "waypoints_ne_m" in tbl else " (missing required field)"))
    return PersonSpec(
        behaviour=behaviour,
        speed_mps=_num(ctx, tbl, "speed_mps", d.speed_mps, lo=0.0, hi=5.0),
        height_m=height,
        ahead_min_m=amin,
        ahead_max_m=amax,
        cross_half_width_m=_num(ctx, tbl, "cross_half_width_m", d.cross_half_width_m, lo=0.0),
        waypoints_ne_m=wps,
        loop=_bool(ctx, tbl, "loop", d.loop),
        collision_radius_m=_num(ctx, tbl, "collision_radius_m", d.collision_radius_m,
                                positive=True),
    )


VEHICLE_RADIUS_M = 0.25
"""The vehicle's collision sphere for the layout checks: ``KS_COLL_RADIUS``'s default."""
VEHICLE_CG_ABOVE_POSITION_M = 0.150745
"""Where that sphere sits above the vehicle's position (the CG above the landing gear,
``sim_bridge.fdm.CG_HEIGHT_ON_GEAR_M``; not imported, to keep JSBSim out of the world)."""
_BOUNDS_TOL_M = 1e-6


def _footprint_half_extent(o: ObstacleSpec) -> tuple[float, float, float, float]:
    """Centre (north, east) and half extents (north, east) of an obstacle's footprint."""
    if isinstance(o, BoxSpec):
        c, s = abs(math.cos(o.yaw_rad)), abs(math.sin(o.yaw_rad))
        hx, hy = o.size_m[0] / 2, o.size_m[1] / 2
        return o.center_ned_m[0], o.center_ned_m[1], c * hx + s * hy, s * hx + c * hy
    if isinstance(o, CylinderSpec):
        return o.center_ne_m[0], o.center_ne_m[1], o.radius_m, o.radius_m
    return o.center_ned_m[0], o.center_ned_m[1], o.radius_m, o.radius_m


def _sphere_hits(o: ObstacleSpec, p: tuple[float, float, float], r: float) -> bool:
    """True if the sphere (centre ``p`` NED m, radius ``r``) overlaps obstacle ``o``."""
    if isinstance(o, BoxSpec):
        dn, de, dz = (p[0] - o.center_ned_m[0], p[1] - o.center_ned_m[1],
                      p[2] - o.center_ned_m[2])
        c, s = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
        local = (c * dn + s * de, -s * dn + c * de, dz)
        d2 = sum(max(abs(v) - h / 2, 0.0) ** 2 for v, h in zip(local, o.size_m))
        return d2 < r * r
    if isinstance(o, CylinderSpec):
        radial = max(math.hypot(p[0] - o.center_ne_m[0], p[1] - o.center_ne_m[1]) - o.radius_m,
                     0.0)
        top, bottom = -(o.bottom_m + o.height_m), -o.bottom_m
        vertical = max(top - p[2], p[2] - bottom, 0.0)
        return radial * radial + vertical * vertical < r * r
    return math.dist(p, o.center_ned_m) < r + o.radius_m


_GEOMETRY_KEY = {"box": "position_ne_m", "wall": "from_ne_m", "cylinder": "position_ne_m",
                 "sphere": "center_ned_m"}


def _check_layout(source: str, start: StartPose, bounds: float | None,
                  obstacles: list[ObstacleSpec], places: list[tuple[str, str]],
                  fence: tuple[ObstacleSpec, ...]) -> None:
    """Refuse what would make every episode start in a collision or put an obstacle where the
    vehicle may not fly: the start (unless drawn per episode) outside the bounds or inside an
    obstacle, and an obstacle not wholly inside the bounds. ``places[i]`` is obstacle i's
    (where, kind) for the message."""
    for o, (where, kind) in zip(obstacles, places):
        if bounds is None:
            break
        n, e, hn, he = _footprint_half_extent(o)
        if abs(n) + hn > bounds + _BOUNDS_TOL_M or abs(e) + he > bounds + _BOUNDS_TOL_M:
            raise _Ctx(source, where).fail(
                _GEOMETRY_KEY[kind],
                f"the {kind} reaches outside the bounds (north {n - hn:g}…{n + hn:g}, east "
                f"{e - he:g}…{e + he:g} m; bounds_half_extent_m = {bounds:g}: |north|, "
                f"|east| <= {bounds:g})")
    if start.randomize:
        return  # a free start is drawn per episode seed
    sc = _Ctx(source, "start")
    pn, pe, pd = start.position_ned_m
    r = VEHICLE_RADIUS_M
    if bounds is not None and (abs(pn) > bounds - r or abs(pe) > bounds - r):
        raise sc.fail("position_ned_m", f"the start ({pn:g}, {pe:g}) lies outside the bounds: "
                                        f"|north|, |east| must be <= {bounds - r:g} "
                                        f"(bounds_half_extent_m {bounds:g} less the vehicle's "
                                        f"{r:g} m radius)")
    centre = (pn, pe, pd - VEHICLE_CG_ABOVE_POSITION_M)
    for o, (where, kind) in zip(obstacles, places):
        if _sphere_hits(o, centre, r):
            raise sc.fail("position_ned_m", f"the vehicle would start inside {where} (the "
                                            f"{r:g} m vehicle sphere at {list(start.position_ned_m)!r} "
                                            f"touches it)")
    for o in fence:
        if _sphere_hits(o, centre, r):
            raise sc.fail("position_ned_m", f"the vehicle would start inside the fence "
                                            f"({o.name!r})")


def parse_world(data: Any, source: str, seed: int = 0, default_name: str = "world") -> WorldSpec:
    """Validate a decoded world document (dict) → :class:`WorldSpec`; ``source`` names it in
    error messages."""
    root = _Ctx(source, "")
    if not isinstance(data, dict):
        raise WorldFileError(f"{source}: the document must be a table/object at top level, "
                             f"got {type(data).__name__}")
    _check_keys(root, data, _TOP_KEYS)
    name = _str(root, data, "name", default_name)
    bounds = _num(root, data, "bounds_half_extent_m", None, positive=True)
    fence = _bool(root, data, "fence", False)
    fence_h = _num(root, data, "fence_height_m", 4.0, positive=True)
    if fence and bounds is None:
        raise root.fail("fence", "fence = true needs bounds_half_extent_m")

    st_t = _table(root, data, "start")
    sc = root.sub("start")
    _check_keys(sc, st_t, _START_KEYS)
    pos = _vec(sc, st_t, "position_ned_m", 3, (0.0, 0.0, -1.5))
    if pos[2] >= 0:
        raise sc.fail("position_ned_m", f"z must be negative (above the ground; NED z is down), "
                                        f"got {pos[2]:g}")
    start = StartPose(pos, math.radians(_num(sc, st_t, "yaw_deg", 0.0)),
                      _bool(sc, st_t, "randomize", False),
                      _num(sc, st_t, "clear_ahead_m", 6.0, lo=0.0))

    li_t = _table(root, data, "lighting")
    lc = root.sub("lighting")
    _check_keys(lc, li_t, _LIGHT_KEYS)
    ld = LightingSpec()
    lighting = LightingSpec(
        _num(lc, li_t, "sun_azimuth_deg", ld.sun_azimuth_deg),
        _num(lc, li_t, "sun_elevation_deg", ld.sun_elevation_deg, lo=0.0, hi=90.0),
        _num(lc, li_t, "brightness", ld.brightness, positive=True),
        _num(lc, li_t, "ambient", ld.ambient, lo=0.0, hi=1.0),
        _bool(lc, li_t, "vary", ld.vary),
    )

    gr_t = _table(root, data, "ground")
    gc = root.sub("ground")
    _check_keys(gc, gr_t, _GROUND_KEYS)
    gd = GroundSpec()
    ground = GroundSpec(_colour(gc, gr_t, "color_a_rgb", gd.color_a_rgb),
                        _colour(gc, gr_t, "color_b_rgb", gd.color_b_rgb),
                        _num(gc, gr_t, "checker_m", gd.checker_m, positive=True))

    person = _person(root.sub("person"), _table(root, data, "person"), "person" in data)

    obs_v = data.get("obstacles", [])
    if not isinstance(obs_v, list):
        raise root.fail("obstacles", f"expected an array of tables ([[obstacles]]), got "
                                     f"{type(obs_v).__name__}")
    obstacles: list[ObstacleSpec] = []
    places: list[tuple[str, str]] = []
    for i, t in enumerate(obs_v):
        o = _obstacle(_Ctx(source, f"obstacles[{i}]"), t, i + 1)
        obstacles.append(o)
        places.append((f"obstacles[{i}] ({t['kind']} {o.name!r})", t["kind"]))
    walls = fence_walls(bounds, len(obstacles) + 1, height_m=fence_h) if fence else ()
    _check_layout(source, start, bounds, obstacles, places, walls)
    obstacles.extend(walls)
    return WorldSpec(name=name, seed=int(seed), obstacles=tuple(obstacles), start=start,
                     bounds_half_extent_m=bounds, person=person, lighting=lighting, ground=ground)


def load_world(name_or_path: str | os.PathLike, seed: int = 0) -> WorldSpec:
    """A built-in world ('empty' | 'simple' | 'complex', procedurally generated from ``seed``)
    or a world file (``.toml`` / ``.json``; ``seed`` drives its per-episode variation)."""
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_WORLDS:
        return builtin_world(name_or_path, seed)
    path = Path(name_or_path)
    if not path.is_file():
        raise WorldFileError(f"{path}: no such world file (built-in worlds: "
                             f"{', '.join(BUILTIN_WORLDS)})")
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        elif suffix == ".json":
            with path.open("r", encoding="utf-8") as fh:
                data = json.load(fh)
        else:
            raise WorldFileError(f"{path}: unsupported world file type {suffix!r} "
                                 f"(use .toml or .json)")
    except tomllib.TOMLDecodeError as exc:
        raise WorldFileError(f"{path}: invalid TOML: {exc}") from None
    except json.JSONDecodeError as exc:
        raise WorldFileError(f"{path}: invalid JSON: {exc.msg} at line {exc.lineno} column "
                             f"{exc.colno}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise WorldFileError(f"{path}: cannot read: {exc}") from None
    return parse_world(data, str(path), seed, default_name=path.stem)
