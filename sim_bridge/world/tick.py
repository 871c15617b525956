"""One control update of a world with an AHEAD (or standing) person, in one numba call: the
person's walk step, whether it must be re-placed ahead of the vehicle, and the vehicle
sphere's deepest contact with the static obstacles and the person.

:meth:`World.update` calls it at every control update (40 Hz: one dispatch with the
obstacle arrays instead of three); :meth:`World.step` is that call without a contact, and
:meth:`World.collide` uses :func:`person_contact` too, so all three agree bit for bit.
NED metres, radians.
"""

from __future__ import annotations

import math

from numba import njit

from .distance import deepest_static_contact, walk_line_step

KIND_PERSON = 3
"""``contact_kind`` of a contact with the person (0–2: static kinds, −1: none)."""


@njit(cache=True, fastmath=False)
def person_contact(x, y, z, radius_m, pn, pe, person_radius_m, person_height_m):
    """Contact of a sphere (centre NED m, radius m) with the person's vertical cylinder
    (feet at (pn, pe, 0), radius, height): (penetration m, closest point x, y, z), or
    penetration −1 when they do not touch."""
    rx = x - pn
    ry = y - pe
    rr = math.hypot(rx, ry)
    scale = min(1.0, person_radius_m / max(rr, 1e-12))
    qz = min(max(z, -person_height_m), 0.0)
    dist = math.hypot(rr - rr * scale, z - qz)
    if dist >= radius_m:
        return -1.0, 0.0, 0.0, 0.0
    return radius_m - dist, pn + rx * scale, pe + ry * scale, qz


@njit(cache=True, fastmath=False)
def ahead_tick(walking, cn, ce, dn, de, offset_m, direction, step_m, half_width_m, bound_m,
               bound_margin_m, walk_radius_m, pn, pe, person_radius_m, person_height_m,
               vn, ve, yaw, replace_far_m, replace_bearing_rad, want_contact, x, y, z,
               radius_m, box_c, box_h, box_cos, box_sin, cyl_c, cyl_r, cyl_ztop, cyl_zbot,
               sph_c, sph_r):
    """``walking``: take one :func:`walk_line_step` from the person state (cn, ce, dn, de,
    offset, direction) at (pn, pe), then test re-placement against the vehicle at (vn, ve)
    heading ``yaw``; ``want_contact``: the deepest contact of the sphere (x, y, z, radius)
    with the static obstacles and the person at its new position (no person:
    ``person_radius_m`` < 0).

    Returns ``(offset, direction, pn, pe, replace, contact_kind, contact_index,
    penetration_m, cx, cy, cz)``; contact_kind −1 none, 0 box, 1 cylinder, 2 sphere,
    :data:`KIND_PERSON`."""
    replace = False
    if walking:
        offset_m, direction, n, e, moved = walk_line_step(
            cn, ce, dn, de, offset_m, direction, step_m, half_width_m, bound_m, bound_margin_m,
            person_height_m, walk_radius_m, box_c, box_h, box_cos, box_sin, cyl_c, cyl_r,
            cyl_ztop, cyl_zbot, sph_c, sph_r)
        if moved:
            pn = n
            pe = e
        rn = pn - vn
        re_ = pe - ve
        dist = math.hypot(rn, re_)
        ch = math.cos(yaw)
        sh = math.sin(yaw)
        along = rn * ch + re_ * sh
        lat = -rn * sh + re_ * ch
        bearing = abs(math.atan2(lat, along))
        replace = dist > replace_far_m or (bearing > replace_bearing_rad and dist > 1.0)
    kind = -1
    idx = -1
    pen = 0.0
    bx = by = bz = 0.0
    if want_contact:
        kind, idx, pen, bx, by, bz = deepest_static_contact(
            x, y, z, radius_m, box_c, box_h, box_cos, box_sin, cyl_c, cyl_r, cyl_ztop,
            cyl_zbot, sph_c, sph_r)
        if person_radius_m >= 0.0:
            ppen, px, py, pz = person_contact(x, y, z, radius_m, pn, pe, person_radius_m,
                                              person_height_m)
            if ppen >= 0.0 and (kind < 0 or ppen > pen):
                kind, idx, pen, bx, by, bz = KIND_PERSON, -1, ppen, px, py, pz
    return offset_m, direction, pn, pe, replace, kind, idx, pen, bx, by, bz
