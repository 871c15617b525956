"""Nearest-primitive distance queries, compiled with numba (the hot path of collision checks
and of the person's walk, several calls per control update).

All inputs are NED metres. ``nearest_box`` / ``nearest_cylinder`` / ``nearest_sphere`` return
the index of the nearest primitive (−1 when there is none), its distance from the query point
(0 inside) and the closest point on it; the queries built on them answer one question each in
a single call (clearance of a set of points, the deepest contact, whether and where the person
may stand) so that Python pays one dispatch instead of several.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def nearest_box(px, py, pz, centers, halfs, cos_yaw, sin_yaw):
    """Boxes with centres (N,3), half sizes (N,3) and yaw (cos, sin) (N,)."""
    best = -1
    best_d = np.inf
    bx = by = bz = 0.0
    for i in range(centers.shape[0]):
        rx = px - centers[i, 0]
        ry = py - centers[i, 1]
        rz = pz - centers[i, 2]
        c = cos_yaw[i]
        s = sin_yaw[i]
        lx = c * rx + s * ry
        ly = -s * rx + c * ry
        qx = min(max(lx, -halfs[i, 0]), halfs[i, 0])
        qy = min(max(ly, -halfs[i, 1]), halfs[i, 1])
        qz = min(max(rz, -halfs[i, 2]), halfs[i, 2])
        d = math.sqrt((lx - qx) ** 2 + (ly - qy) ** 2 + (rz - qz) ** 2)
        if d < best_d:
            best_d = d
            best = i
            bx = centers[i, 0] + c * qx - s * qy
            by = centers[i, 1] + s * qx + c * qy
            bz = centers[i, 2] + qz
    return best, best_d, bx, by, bz


@njit(cache=True, fastmath=False)
def nearest_cylinder(px, py, pz, centers_ne, radii, z_top, z_bottom):
    """Vertical cylinders: axis at (N,2) north/east, radius (N,), z from z_top to z_bottom."""
    best = -1
    best_d = np.inf
    bx = by = bz = 0.0
    for i in range(centers_ne.shape[0]):
        rx = px - centers_ne[i, 0]
        ry = py - centers_ne[i, 1]
        rr = math.hypot(rx, ry)
        scale = min(1.0, radii[i] / max(rr, 1e-12))
        qz = min(max(pz, z_top[i]), z_bottom[i])
        d = math.hypot(rr - rr * scale, pz - qz)
        if d < best_d:
            best_d = d
            best = i
            bx = centers_ne[i, 0] + rx * scale
            by = centers_ne[i, 1] + ry * scale
            bz = qz
    return best, best_d, bx, by, bz


@njit(cache=True, fastmath=False)
def nearest_sphere(px, py, pz, centers, radii):
    """Spheres with centres (N,3) and radii (N,)."""
    best = -1
    best_d = np.inf
    bx = by = bz = 0.0
    for i in range(centers.shape[0]):
        rx = px - centers[i, 0]
        ry = py - centers[i, 1]
        rz = pz - centers[i, 2]
        n = math.sqrt(rx * rx + ry * ry + rz * rz)
        d = max(n - radii[i], 0.0)
        if d < best_d:
            best_d = d
            best = i
            k = min(radii[i], n) / max(n, 1e-12)
            bx = centers[i, 0] + rx * k
            by = centers[i, 1] + ry * k
            bz = centers[i, 2] + rz * k
    return best, best_d, bx, by, bz


@njit(cache=True, fastmath=False)
def static_clearance_m(points, box_c, box_h, box_cos, box_sin, cyl_c, cyl_r, cyl_ztop,
                       cyl_zbot, sph_c, sph_r):
    """Smallest distance (m, 0 inside) from any of ``points`` (K, 3) NED to any box, cylinder
    or sphere (arrays as in the three ``nearest_*`` queries); inf when there is nothing.
    One call answers "is this whole set of points clear by r?" (the person's walk and
    line-of-sight checks)."""
    best = np.inf
    for k in range(points.shape[0]):
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        if box_c.shape[0]:
            best = min(best, nearest_box(px, py, pz, box_c, box_h, box_cos, box_sin)[1])
        if cyl_c.shape[0]:
            best = min(best, nearest_cylinder(px, py, pz, cyl_c, cyl_r, cyl_ztop, cyl_zbot)[1])
        if sph_c.shape[0]:
            best = min(best, nearest_sphere(px, py, pz, sph_c, sph_r)[1])
    return best


@njit(cache=True, fastmath=False)
def person_spot_clear(pn, pe, height_m, radius_m, los_from_n, los_from_e, check_los, box_c,
                      box_h, box_cos, box_sin, cyl_c, cyl_r, cyl_ztop, cyl_zbot, sph_c, sph_r):
    """May the person stand at (pn, pe)? Its body (points at 0.25 m, 0.9 m and 0.25 m below
    the head, NED z = −height) must be clear of every static obstacle by ``radius_m``, and,
    when ``check_los``, the segment at 1 m height from (los_from_n, los_from_e) to it must be
    clear by 0.15 m (sampled every ≤ 0.5 m, end points excluded)."""
    arrays = (box_c, box_h, box_cos, box_sin, cyl_c, cyl_r, cyl_ztop, cyl_zbot, sph_c, sph_r)
    pts = np.empty((3, 3))
    for k, z in enumerate((-0.25, -0.9, -height_m + 0.25)):
        pts[k, 0] = pn
        pts[k, 1] = pe
        pts[k, 2] = z
    if static_clearance_m(pts, *arrays) < radius_m:
        return False
    if not check_los:
        return True
    dn = pn - los_from_n
    de = pe - los_from_e
    n = max(2, int(math.sqrt(dn * dn + de * de) / 0.5))
    seg = np.empty((n - 1, 3))
    for k in range(1, n):
        t = k / n
        seg[k - 1, 0] = los_from_n + dn * t
        seg[k - 1, 1] = los_from_e + de * t
        seg[k - 1, 2] = -1.0
    return not static_clearance_m(seg, *arrays) < 0.15


@njit(cache=True, fastmath=False)
def walk_line_step(cn, ce, dn, de, offset_m, direction, step_m, half_width_m, bound_m,
                   bound_margin_m, height_m, radius_m, box_c, box_h, box_cos, box_sin, cyl_c,
                   cyl_r, cyl_ztop, cyl_zbot, sph_c, sph_r):
    """One step of the AHEAD walk along the crossing line through (cn, ce) with unit
    direction (dn, de): try ``offset_m + direction·step_m``; if that leaves ±``half_width_m``
    or is blocked (outside the square ±(``bound_m`` − ``bound_margin_m``), or not clear of
    the static obstacles by ``radius_m``, see :func:`person_spot_clear`), turn round and try
    the other way; boxed in both ways, stand still. Returns ``(offset_m, direction, n, e,
    moved)`` — the new offset and walking sign, the position (NED m) and whether it changed.
    All in one call: the walk runs at every control update."""
    lim = bound_m - bound_margin_m
    for attempt in range(2):
        if attempt == 1:
            direction = -direction
        new = offset_m + direction * step_m
        n = cn + new * dn
        e = ce + new * de
        if abs(new) > half_width_m:
            continue
        if not (abs(n) <= lim and abs(e) <= lim):
            continue
        if not person_spot_clear(n, e, height_m, radius_m, 0.0, 0.0, False, box_c, box_h,
                                 box_cos, box_sin, cyl_c, cyl_r, cyl_ztop, cyl_zbot, sph_c,
                                 sph_r):
            continue
        return new, direction, n, e, True
    return offset_m, direction, 0.0, 0.0, False


@njit(cache=True, fastmath=False)
def first_person_spot(u, yaw, vn, ve, ahead_min_m, ahead_max_m, half_width_m, bound_m,
                      bound_margin_m, height_m, radius_m, spread_max_rad, box_c, box_h,
                      box_cos, box_sin, cyl_c, cyl_r, cyl_ztop, cyl_zbot, sph_c, sph_r):
    """The person-placement search of ``World._place_person_ahead`` in one call: attempt k
    uses the uniforms ``u[3k:3k+3]`` (heading spread, distance, offset along the crossing
    line) exactly as three ``Generator.uniform`` calls would; returns (k, centre n, centre e,
    line direction n, line direction e, offset) of the first spot inside ±``bound_m`` −
    margin and clear (:func:`person_spot_clear`, line of sight for k < 50), or k = −1."""
    arrays = (box_c, box_h, box_cos, box_sin, cyl_c, cyl_r, cyl_ztop, cyl_zbot, sph_c, sph_r)
    lim = bound_m - bound_margin_m
    for k in range(u.shape[0] // 3):
        spread = 0.0 if k < 30 else spread_max_rad * (k - 30) / 50.0
        hd = yaw + (-spread + (spread - -spread) * u[3 * k])
        d = ahead_min_m + (ahead_max_m - ahead_min_m) * u[3 * k + 1]
        fn = math.cos(hd)
        fe = math.sin(hd)
        cn = vn + d * fn
        ce = ve + d * fe
        off = -half_width_m + (half_width_m - -half_width_m) * u[3 * k + 2]
        pn = cn + off * -fe
        pe = ce + off * fn
        if not (abs(pn) <= lim and abs(pe) <= lim):
            continue
        if person_spot_clear(pn, pe, height_m, radius_m, vn, ve, k < 50, *arrays):
            return k, cn, ce, -fe, fn, off
    return -1, 0.0, 0.0, 0.0, 0.0, 0.0


@njit(cache=True, fastmath=False)
def deepest_static_contact(px, py, pz, radius_m, box_c, box_h, box_cos, box_sin, cyl_c, cyl_r,
                           cyl_ztop, cyl_zbot, sph_c, sph_r):
    """The deepest contact of a sphere (centre NED m, radius m) with the static primitives:
    (kind, index, penetration m, x, y, z) with kind 0 box, 1 cylinder, 2 sphere, or kind −1
    when nothing is closer than ``radius_m``. Ties keep the earlier kind (boxes, cylinders,
    spheres), as comparing penetrations one kind after another would."""
    kind = -1
    best_i = -1
    best_pen = 0.0
    bx = by = bz = 0.0
    if box_c.shape[0]:
        i, d, x, y, z = nearest_box(px, py, pz, box_c, box_h, box_cos, box_sin)
        if d < radius_m:
            kind, best_i, best_pen, bx, by, bz = 0, i, radius_m - d, x, y, z
    if cyl_c.shape[0]:
        i, d, x, y, z = nearest_cylinder(px, py, pz, cyl_c, cyl_r, cyl_ztop, cyl_zbot)
        if d < radius_m and (kind < 0 or radius_m - d > best_pen):
            kind, best_i, best_pen, bx, by, bz = 1, i, radius_m - d, x, y, z
    if sph_c.shape[0]:
        i, d, x, y, z = nearest_sphere(px, py, pz, sph_c, sph_r)
        if d < radius_m and (kind < 0 or radius_m - d > best_pen):
            kind, best_i, best_pen, bx, by, bz = 2, i, radius_m - d, x, y, z
    return kind, best_i, best_pen, bx, by, bz
