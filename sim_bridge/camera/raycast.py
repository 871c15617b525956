"""Numba ray-casting kernels for the pinhole camera, plus a vectorised-numpy depth reference.

Packed primitive layout (``prims``: float64 array, shape (N, PRIM_COLS), world NED metres):

=====  =========================================================================
col    meaning
=====  =========================================================================
0      type: T_BOX, T_CYLINDER, T_SPHERE, T_CAPSULE
1      obstacle id (1…N, 1000 = person)
2-4    colour RGB in [0, 1]
5-7    box centre / cylinder (north, east, unused) / sphere centre / capsule end A
8-10   box half extents (own x, y, z) / cylinder (z_top, z_bottom, unused) with
       z_top < z_bottom (NED: top is more negative) / unused / capsule end B
11     box cos(yaw) / cylinder, sphere, capsule radius
12     box sin(yaw)
=====  =========================================================================

``aabbs``: float64 (N, 6) = (min x, min y, min z, max x, max y, max z) per primitive.

Rays: for pixel (u, v) (column, row; pixel centres at +0.5) the world-frame ray direction is
``fwd + xc·right + yc·down`` with ``xc = (u+0.5-cx)/f``, ``yc = (v+0.5-cy)/f``. Its forward
component is 1, so the ray parameter ``t`` *is* the z-depth (distance along the optical axis).

Index buffers: prim index ≥ 0, IDX_GROUND (-2) for the ground plane z = 0, IDX_SKY (-1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

PRIM_COLS = 13
T_BOX = 0
T_CYLINDER = 1
T_SPHERE = 2
T_CAPSULE = 3
IDX_SKY = -1
IDX_GROUND = -2
PERSON_ID = 1000
_INF = 1.0e30

# error_model="numpy": no ZeroDivisionError check (a compare and branch) on every float
# division — each kernel guards its divisors itself (faster RGB shading: BENCHMARKS.md).
_JIT = dict(cache=True, fastmath=True, nogil=True, error_model="numpy")
_JIT_INLINE = dict(cache=True, fastmath=True, nogil=True, inline="always", error_model="numpy")


# --------------------------------------------------------------------------------------------
# Intersections (ray o + t·d, d not normalised; return entry t > tmin or _INF)
# --------------------------------------------------------------------------------------------
@njit(**_JIT_INLINE)
def _hit_box(prims, i, ox, oy, oz, dx, dy, dz, tmin):
    c = prims[i, 11]
    s = prims[i, 12]
    rx = ox - prims[i, 5]
    ry = oy - prims[i, 6]
    lox = c * rx + s * ry
    loy = -s * rx + c * ry
    loz = oz - prims[i, 7]
    ldx = c * dx + s * dy
    ldy = -s * dx + c * dy
    ldz = dz
    t0 = -_INF
    t1 = _INF
    # slab x
    if abs(ldx) < 1e-12:
        if abs(lox) > prims[i, 8]:
            return _INF
    else:
        inv = 1.0 / ldx
        a = (-prims[i, 8] - lox) * inv
        b = (prims[i, 8] - lox) * inv
        if a > b:
            a, b = b, a
        t0 = max(t0, a)
        t1 = min(t1, b)
    if abs(ldy) < 1e-12:
        if abs(loy) > prims[i, 9]:
            return _INF
    else:
        inv = 1.0 / ldy
        a = (-prims[i, 9] - loy) * inv
        b = (prims[i, 9] - loy) * inv
        if a > b:
            a, b = b, a
        t0 = max(t0, a)
        t1 = min(t1, b)
    if abs(ldz) < 1e-12:
        if abs(loz) > prims[i, 10]:
            return _INF
    else:
        inv = 1.0 / ldz
        a = (-prims[i, 10] - loz) * inv
        b = (prims[i, 10] - loz) * inv
        if a > b:
            a, b = b, a
        t0 = max(t0, a)
        t1 = min(t1, b)
    if t0 > t1 or t0 < tmin:
        return _INF
    return t0


@njit(**_JIT_INLINE)
def _hit_cylinder(prims, i, ox, oy, oz, dx, dy, dz, tmin):
    rx = ox - prims[i, 5]
    ry = oy - prims[i, 6]
    r = prims[i, 11]
    ztop = prims[i, 8]
    zbot = prims[i, 9]
    a = dx * dx + dy * dy
    t0 = -_INF
    t1 = _INF
    if a < 1e-14:
        if rx * rx + ry * ry > r * r:
            return _INF
    else:
        b = rx * dx + ry * dy
        c = rx * rx + ry * ry - r * r
        h = b * b - a * c
        if h < 0.0:
            return _INF
        sh = math.sqrt(h)
        t0 = (-b - sh) / a
        t1 = (-b + sh) / a
    if abs(dz) < 1e-12:
        if oz < ztop or oz > zbot:
            return _INF
    else:
        za = (ztop - oz) / dz
        zb = (zbot - oz) / dz
        if za > zb:
            za, zb = zb, za
        t0 = max(t0, za)
        t1 = min(t1, zb)
    if t0 > t1 or t0 < tmin:
        return _INF
    return t0


@njit(**_JIT_INLINE)
def _hit_sphere_at(cx, cy, cz, r, ox, oy, oz, dx, dy, dz, tmin):
    rx = ox - cx
    ry = oy - cy
    rz = oz - cz
    a = dx * dx + dy * dy + dz * dz
    b = rx * dx + ry * dy + rz * dz
    c = rx * rx + ry * ry + rz * rz - r * r
    h = b * b - a * c
    if h < 0.0:
        return _INF
    t = (-b - math.sqrt(h)) / a
    if t < tmin:
        return _INF
    return t


@njit(**_JIT_INLINE)
def _hit_capsule(prims, i, ox, oy, oz, dx, dy, dz, tmin):
    ax = prims[i, 5]
    ay = prims[i, 6]
    az = prims[i, 7]
    bax = prims[i, 8] - ax
    bay = prims[i, 9] - ay
    baz = prims[i, 10] - az
    r = prims[i, 11]
    oax = ox - ax
    oay = oy - ay
    oaz = oz - az
    baba = bax * bax + bay * bay + baz * baz
    bard = bax * dx + bay * dy + baz * dz
    baoa = bax * oax + bay * oay + baz * oaz
    rdoa = dx * oax + dy * oay + dz * oaz
    oaoa = oax * oax + oay * oay + oaz * oaz
    dd = dx * dx + dy * dy + dz * dz
    best = _INF
    # body: infinite cylinder about the axis, restricted to the segment
    qa = baba * dd - bard * bard
    if qa > 1e-12:
        qb = baba * rdoa - baoa * bard
        qc = baba * oaoa - baoa * baoa - r * r * baba
        h = qb * qb - qa * qc
        if h >= 0.0:
            t = (-qb - math.sqrt(h)) / qa
            y = baoa + t * bard
            if t >= tmin and y > 0.0 and y < baba:
                best = t
    t = _hit_sphere_at(ax, ay, az, r, ox, oy, oz, dx, dy, dz, tmin)
    if t < best:
        best = t
    t = _hit_sphere_at(prims[i, 8], prims[i, 9], prims[i, 10], r, ox, oy, oz, dx, dy, dz, tmin)
    if t < best:
        best = t
    return best


@njit(**_JIT_INLINE)
def _hit(prims, i, ox, oy, oz, dx, dy, dz, tmin):
    k = int(prims[i, 0])
    if k == T_BOX:
        return _hit_box(prims, i, ox, oy, oz, dx, dy, dz, tmin)
    if k == T_CYLINDER:
        return _hit_cylinder(prims, i, ox, oy, oz, dx, dy, dz, tmin)
    if k == T_SPHERE:
        return _hit_sphere_at(prims[i, 5], prims[i, 6], prims[i, 7], prims[i, 11], ox, oy, oz, dx, dy, dz, tmin)
    return _hit_capsule(prims, i, ox, oy, oz, dx, dy, dz, tmin)


# --------------------------------------------------------------------------------------------
# Screen-rectangle culling
# --------------------------------------------------------------------------------------------
HULL_MAX = 20
"""Most vertices of a primitive's screen hull: 8 corners in front of the near plane plus
12 edge crossings of it."""
SPAN_MIN_PX = 12
"""Rows of a primitive's rectangle at least this wide are narrowed to its hull's span."""


@njit(**_JIT_INLINE)
def _box_corner(prims, aabbs, i, k):
    """Corner k (bit 0: +x, bit 1: +y, bit 2: +z) of primitive i's bounding volume, NED m:
    the box itself for a box (its own yawed axes), the AABB otherwise. Corners differing
    in one bit share an edge."""
    if prims[i, 0] == T_BOX:
        hx = prims[i, 8] if (k & 1) else -prims[i, 8]
        hy = prims[i, 9] if (k & 2) else -prims[i, 9]
        hz = prims[i, 10] if (k & 4) else -prims[i, 10]
        c = prims[i, 11]
        s = prims[i, 12]
        return (prims[i, 5] + c * hx - s * hy, prims[i, 6] + s * hx + c * hy,
                prims[i, 7] + hz)
    return (aabbs[i, 3] if (k & 1) else aabbs[i, 0], aabbs[i, 4] if (k & 2) else aabbs[i, 1],
            aabbs[i, 5] if (k & 4) else aabbs[i, 2])


@njit(**_JIT_INLINE)
def _convex_hull(px, py, m, hull, i):
    """Convex hull (Andrew's monotone chain) of the m points (px, py) into hull[i] (as
    (x, y) rows, counter-clockwise in pixel coordinates); returns the vertex count (< 3:
    degenerate)."""
    order = np.empty(m, np.int64)
    for k in range(m):  # insertion sort by (x, y): m <= HULL_MAX
        j = k
        while j > 0 and (px[order[j - 1]] > px[k]
                         or (px[order[j - 1]] == px[k] and py[order[j - 1]] > py[k])):
            order[j] = order[j - 1]
            j -= 1
        order[j] = k
    hx = np.empty(2 * m)
    hy = np.empty(2 * m)
    h = 0
    for rep in range(2):  # lower chain left→right, then upper chain right→left
        start = h
        for kk in range(m):
            k = order[kk] if rep == 0 else order[m - 1 - kk]
            while h >= start + 2 and ((hx[h - 1] - hx[h - 2]) * (py[k] - hy[h - 2])
                                      - (hy[h - 1] - hy[h - 2]) * (px[k] - hx[h - 2])) <= 0.0:
                h -= 1
            hx[h] = px[k]
            hy[h] = py[k]
            h += 1
        h -= 1  # the last point of each chain starts the other
    h = min(h, HULL_MAX)
    for k in range(h):
        hull[i, k, 0] = hx[k]
        hull[i, k, 1] = hy[k]
    return h


@njit(**_JIT_INLINE)
def _cull(rects, i):
    """Primitive i's rectangle made empty in both axes, every field written (the buffers are
    re-used scratch: a half-written rectangle would keep a stale row range)."""
    rects[i, 0] = 1
    rects[i, 1] = 1
    rects[i, 2] = 0
    rects[i, 3] = 0


@njit(**_JIT)
def project_rects(prims, aabbs, cam, right, down, fwd, f, cx, cy, width, height, near, far,
                  rects, hulls, hull_n):
    """Fill ``rects`` (N, 4) int32 with inclusive pixel rectangles (x0, y0, x1, y1) that contain
    every pixel whose ray can hit primitive i between ``near`` and ``far``; a culled primitive
    gets the empty rectangle (1, 1, 0, 0) (x0 > x1 and y0 > y1: no row, no column).
    ``hulls`` (N, HULL_MAX, 2) float64 and ``hull_n`` (N,) int32 receive the convex hull of the
    same projected points in pixel coordinates (x right, y down; pixel centres at +0.5), so
    that a row's span of a wide primitive can be narrowed (see :func:`_row_span`).

    The bounding volume (a box's own yawed corners, an AABB for the other shapes) is clipped
    against the near plane (12 edges), so volumes around or beside the camera stay exact.
    """
    n = aabbs.shape[0]
    zc = np.empty(8)
    xc = np.empty(8)
    yc = np.empty(8)
    px = np.empty(HULL_MAX)
    py = np.empty(HULL_MAX)
    for i in range(n):
        zmin = _INF
        zmax = -_INF
        hull_n[i] = 0
        for k in range(8):
            cxk, cyk, czk = _box_corner(prims, aabbs, i, k)
            rx = cxk - cam[0]
            ry = cyk - cam[1]
            rz = czk - cam[2]
            xc[k] = rx * right[0] + ry * right[1] + rz * right[2]
            yc[k] = rx * down[0] + ry * down[1] + rz * down[2]
            zc[k] = rx * fwd[0] + ry * fwd[1] + rz * fwd[2]
            zmin = min(zmin, zc[k])
            zmax = max(zmax, zc[k])
        if zmax < near or zmin > far:
            _cull(rects, i)
            continue
        m = 0
        for k in range(8):
            if zc[k] >= near:
                px[m] = cx + f * (xc[k] / zc[k])
                py[m] = cy + f * (yc[k] / zc[k])
                m += 1
            for bit in (1, 2, 4):
                if (k & bit) == 0:
                    j = k | bit
                    za = zc[k]
                    zb = zc[j]
                    if (za < near) != (zb < near):
                        s = (near - za) / (zb - za)
                        px[m] = cx + f * ((xc[k] + s * (xc[j] - xc[k])) / near)
                        py[m] = cy + f * ((yc[k] + s * (yc[j] - yc[k])) / near)
                        m += 1
        xmin = _INF
        xmax = -_INF
        ymin = _INF
        ymax = -_INF
        for k in range(m):
            xmin = min(xmin, px[k])
            xmax = max(xmax, px[k])
            ymin = min(ymin, py[k])
            ymax = max(ymax, py[k])
        x0 = int(math.floor(xmin - 0.5)) - 1
        x1 = int(math.floor(xmax - 0.5)) + 1
        y0 = int(math.floor(ymin - 0.5)) - 1
        y1 = int(math.floor(ymax - 0.5)) + 1
        if x1 < 0 or y1 < 0 or x0 > width - 1 or y0 > height - 1:
            _cull(rects, i)
            continue
        rects[i, 0] = max(x0, 0)
        rects[i, 1] = max(y0, 0)
        rects[i, 2] = min(x1, width - 1)
        rects[i, 3] = min(y1, height - 1)
        if rects[i, 2] - rects[i, 0] >= SPAN_MIN_PX:
            hull_n[i] = _convex_hull(px, py, m, hulls, i)


@njit(**_JIT_INLINE)
def _row_span(hulls, hull_n, i, v, u0, u1):
    """Columns [u0', u1'] of row v whose pixels can see primitive i: the rectangle's
    [u0, u1] narrowed to the x-extent of i's screen hull over the row's band [v, v+1]
    (plus one pixel each side); u0' > u1' when the band misses the hull."""
    m = hull_n[i]
    if m < 3:
        return u0, u1
    ya = float(v)
    yb = ya + 1.0
    xmin = _INF
    xmax = -_INF
    for k in range(m):
        x1 = hulls[i, k, 0]
        y1 = hulls[i, k, 1]
        if ya <= y1 <= yb:
            xmin = min(xmin, x1)
            xmax = max(xmax, x1)
        j = k + 1 if k + 1 < m else 0
        x2 = hulls[i, j, 0]
        y2 = hulls[i, j, 1]
        if y1 != y2:
            for y in (ya, yb):
                if (y1 <= y <= y2) or (y2 <= y <= y1):
                    x = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
                    xmin = min(xmin, x)
                    xmax = max(xmax, x)
    if xmin > xmax:
        return 1, 0
    return max(u0, int(math.floor(xmin - 0.5)) - 1), min(u1, int(math.floor(xmax - 0.5)) + 1)


# --------------------------------------------------------------------------------------------
# Tracing
# --------------------------------------------------------------------------------------------
@njit(**_JIT)
def _trace_row(v, prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy, near, far,
               t_buf, idx_buf, person_buf, want_person):
    width = t_buf.shape[1]
    ox = cam[0]
    oy = cam[1]
    oz = cam[2]
    yc = (v + 0.5 - cy) / f
    bx = fwd[0] + yc * down[0]
    by = fwd[1] + yc * down[1]
    bz = fwd[2] + yc * down[2]
    # ground plane z = 0 (camera above it: oz < 0)
    for u in range(width):
        xc = (u + 0.5 - cx) / f
        dz = bz + xc * right[2]
        t = _INF
        if dz > 1e-12 and oz < 0.0:
            t = -oz / dz
        if t < far and t >= near:
            t_buf[v, u] = t
            idx_buf[v, u] = IDX_GROUND
        else:
            t_buf[v, u] = far
            idx_buf[v, u] = IDX_SKY
        if want_person:
            person_buf[v, u] = 0
    n = prims.shape[0]
    for i in range(n):
        if v < rects[i, 1] or v > rects[i, 3] or rects[i, 0] > rects[i, 2]:
            continue
        is_person = want_person and prims[i, 1] == PERSON_ID
        u0, u1 = _row_span(hulls, hull_n, i, v, rects[i, 0], rects[i, 2])
        for u in range(u0, u1 + 1):
            xc = (u + 0.5 - cx) / f
            dx = bx + xc * right[0]
            dy = by + xc * right[1]
            dz = bz + xc * right[2]
            t = _hit(prims, i, ox, oy, oz, dx, dy, dz, near)
            if t < far:
                if is_person:
                    person_buf[v, u] = 1
                if t < t_buf[v, u]:
                    t_buf[v, u] = t
                    idx_buf[v, u] = i


@njit(**_JIT)
def trace_serial(prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy, near, far,
                 t_buf, idx_buf, person_buf, want_person):
    """Ray cast every pixel (single thread). Fills t_buf (H, W) float32 z-depth (``far`` for
    sky), idx_buf (H, W) int32 primitive index / IDX_GROUND / IDX_SKY and, when
    ``want_person``, person_buf (H, W) uint8 = 1 where any person primitive is hit regardless
    of occlusion."""
    for v in range(t_buf.shape[0]):
        _trace_row(v, prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy, near,
                   far, t_buf, idx_buf, person_buf, want_person)


ROW_BLOCK = 4
"""Rows per block in the parallel kernels' interleaving."""


@njit(parallel=True, **_JIT)
def trace_parallel(prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy, near,
                   far, t_buf, idx_buf, person_buf, want_person, nt):
    """As :func:`trace_serial`, rows over numba threads in ``nt`` interleaved groups of
    blocks of ROW_BLOCK rows (group j: blocks j, j + nt, …): sky rows are cheap and ground
    rows are not, so contiguous halves leave one thread waiting for the other in level
    flight; blocks rather than single rows keep two threads off the same cache lines."""
    h = t_buf.shape[0]
    for j in prange(nt):
        for b0 in range(j * ROW_BLOCK, h, nt * ROW_BLOCK):
            for v in range(b0, min(b0 + ROW_BLOCK, h)):
                _trace_row(v, prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy,
                           near, far, t_buf, idx_buf, person_buf, want_person)


@njit(**_JIT)
def finish_depth(t_buf, max_depth, out):
    """out (H, W) float32 = min(t_buf, max_depth)."""
    h, w = t_buf.shape
    for v in range(h):
        for u in range(w):
            t = t_buf[v, u]
            out[v, u] = t if t < max_depth else max_depth


# --------------------------------------------------------------------------------------------
# Shading
# --------------------------------------------------------------------------------------------
@njit(**_JIT_INLINE)
def _fexp_den(x):
    """P(x), the 4th-order Taylor polynomial of exp(x): exp(-x) ≈ 1 / P(x)."""
    return 1.0 + x * (1.0 + x * (0.5 + x * (0.16666667 + x * 0.041666667)))


@njit(**_JIT_INLINE)
def _fexp_neg(x):
    """≈ exp(-x) for x >= 0 (4th-order Taylor reciprocal; monotone, < 2 % error to x = 2),
    much cheaper than libm exp in scalar loops."""
    return 1.0 / _fexp_den(x)


@njit(**_JIT_INLINE)
def _normal(prims, i, hx, hy, hz):
    """Outward unit normal of primitive ``prims[i]`` at surface point (hx, hy, hz). Indexes
    ``prims[i, k]`` directly: a row view per pixel costs numba a reference-count round trip."""
    k = int(prims[i, 0])
    if k == T_BOX:
        c = prims[i, 11]
        s = prims[i, 12]
        rx = hx - prims[i, 5]
        ry = hy - prims[i, 6]
        lx = c * rx + s * ry
        ly = -s * rx + c * ry
        lz = hz - prims[i, 7]
        # the face is the largest of |l| / half extent; compared multiplied through by the
        # product of the three extents (no divisions)
        ex = prims[i, 8]
        ey = prims[i, 9]
        ez = prims[i, 10]
        ax = abs(lx) * (ey * ez)
        ay = abs(ly) * (ex * ez)
        az = abs(lz) * (ex * ey)
        if ax >= ay and ax >= az:
            sg = 1.0 if lx > 0 else -1.0
            return sg * c, sg * s, 0.0
        if ay >= az:
            sg = 1.0 if ly > 0 else -1.0
            return -sg * s, sg * c, 0.0
        return 0.0, 0.0, (1.0 if lz > 0 else -1.0)
    if k == T_CYLINDER:
        rx = hx - prims[i, 5]
        ry = hy - prims[i, 6]
        rr = math.sqrt(rx * rx + ry * ry)
        if hz - prims[i, 8] < 1e-4 and rr < prims[i, 11] * 0.999:
            return 0.0, 0.0, -1.0
        if prims[i, 9] - hz < 1e-4 and rr < prims[i, 11] * 0.999:
            return 0.0, 0.0, 1.0
        if rr < 1e-9:
            return 1.0, 0.0, 0.0
        return rx / rr, ry / rr, 0.0
    if k == T_SPHERE:
        nx = hx - prims[i, 5]
        ny = hy - prims[i, 6]
        nz = hz - prims[i, 7]
    else:
        bax = prims[i, 8] - prims[i, 5]
        bay = prims[i, 9] - prims[i, 6]
        baz = prims[i, 10] - prims[i, 7]
        baba = bax * bax + bay * bay + baz * baz
        s = 0.0
        if baba > 1e-12:
            s = ((hx - prims[i, 5]) * bax + (hy - prims[i, 6]) * bay + (hz - prims[i, 7]) * baz) / baba
            s = min(max(s, 0.0), 1.0)
        nx = hx - (prims[i, 5] + s * bax)
        ny = hy - (prims[i, 6] + s * bay)
        nz = hz - (prims[i, 7] + s * baz)
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn < 1e-12:
        return 0.0, 0.0, -1.0
    return nx / nn, ny / nn, nz / nn


@njit(**_JIT)
def _shade_row(v, prims, cam, right, down, fwd, f, cx, cy, t_buf, idx_buf, light, tex, out,
               ids, ray_norm, ray_inv_norm):
    """ray_norm, ray_inv_norm: per-pixel |d| and 1/|d| of the unnormalised ray (see
    :func:`ray_norms`). light: float64 array
    [sun_x, sun_y, sun_z (unit, NED, pointing to the sun), brightness, ambient,
     zenith r,g,b, horizon r,g,b, ground A r,g,b, ground B r,g,b, checker_m, fog_m]."""
    width = t_buf.shape[1]
    sx = light[0]
    sy = light[1]
    sz = light[2]
    bright = light[3]
    amb = light[4]
    inv_fog = 1.0 / light[18]
    hr = light[8] * bright
    hg = light[9] * bright
    hb = light[10] * bright
    sky_b = min(bright, 1.1)
    # ground: flat, lit by the sun only through its elevation
    lam_g = -sz if sz < 0.0 else 0.0
    sh_g = (amb + (1.0 - amb) * lam_g) * bright
    g_mr = 0.5 * (light[11] + light[14])
    g_mg = 0.5 * (light[12] + light[15])
    g_mb = 0.5 * (light[13] + light[16])
    tmask = tex.shape[0] - 1
    tex_scale = tex.shape[0] / (light[17] * TEX_CHECKERS)
    yc = (v + 0.5 - cy) / f
    bx = fwd[0] + yc * down[0]
    by = fwd[1] + yc * down[1]
    bz = fwd[2] + yc * down[2]
    inv_f = 1.0 / f
    # every array element the loop reads, as a local: numba gives LLVM no aliasing facts,
    # so an element read inside the loop is re-loaded after each store to ``out``/``ids``
    zr = light[5]
    zg = light[6]
    zb = light[7]
    hzr = light[8]
    hzg = light[9]
    hzb = light[10]
    rx = right[0]
    ry = right[1]
    rz = right[2]
    ox = cam[0]
    oy = cam[1]
    oz = cam[2]
    for u in range(width):
        xc = (u + 0.5 - cx) * inv_f
        dx = bx + xc * rx
        dy = by + xc * ry
        dz = bz + xc * rz
        dn = ray_norm[v, u]
        idx = idx_buf[v, u]
        if idx == IDX_SKY:
            inv = ray_inv_norm[v, u]
            el = -dz * inv
            if el < 0.0:
                el = 0.0
            w = el * (2.0 - el)  # ease-out: bright band near the horizon
            cs = (dx * sx + dy * sy + dz * sz) * inv
            glow = 0.0
            if cs > 0.8:
                c2 = cs * cs
                c4 = c2 * c2
                c8 = c4 * c4
                c16 = c8 * c8
                glow = 0.25 * c16 * c16
                if cs > 0.9995:
                    glow = 1.0
            r = (hzr + (zr - hzr) * w + glow) * sky_b
            g = (hzg + (zg - hzg) * w + glow * 0.95) * sky_b
            b = (hzb + (zb - hzb) * w + glow * 0.85) * sky_b
            ids[v, u] = -1
        else:
            t = t_buf[v, u]
            hx = ox + t * dx
            hy = oy + t * dy
            dist = t * dn
            if idx == IDX_GROUND:
                ids[v, u] = 0
                # texture fade and fog from one division: 1/P(a) = P(b) / (P(a)·P(b)) and the
                # other way round (P: _fexp_den)
                pa = _fexp_den(dist * 0.0285714)
                pb = _fexp_den(dist * inv_fog)
                rab = 1.0 / (pa * pb)
                fade = pb * rab
                fo = 1.0 - pa * rab
                tx = int(hx * tex_scale + 1048576.0) & tmask
                ty = int(hy * tex_scale + 1048576.0) & tmask
                r = (g_mr + (tex[tx, ty, 0] - g_mr) * fade) * sh_g
                g = (g_mg + (tex[tx, ty, 1] - g_mg) * fade) * sh_g
                b = (g_mb + (tex[tx, ty, 2] - g_mb) * fade) * sh_g
            else:
                hz = oz + t * dz
                ids[v, u] = int(prims[idx, 1])
                nx, ny, nz = _normal(prims, idx, hx, hy, hz)
                lam = nx * sx + ny * sy + nz * sz
                if lam < 0.0:
                    lam = 0.0
                # hemispheric ambient: up-facing surfaces see more sky
                sh = (amb * (0.75 - 0.25 * nz) + (1.0 - amb) * lam) * bright
                r = prims[idx, 2] * sh
                g = prims[idx, 3] * sh
                b = prims[idx, 4] * sh
                fo = 1.0 - _fexp_neg(dist * inv_fog)
            # aerial perspective towards the horizon colour
            r = r + (hr - r) * fo
            g = g + (hg - g) * fo
            b = b + (hb - b) * fo
        out[v, u, 0] = np.uint8(min(max(r * 255.0, 0.0), 255.0))
        out[v, u, 1] = np.uint8(min(max(g * 255.0, 0.0), 255.0))
        out[v, u, 2] = np.uint8(min(max(b * 255.0, 0.0), 255.0))


@njit(**_JIT_INLINE)
def _trace_shade_row(v, prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy, near,
                     far, t_buf, idx_buf, person_buf, light, tex, out, ids, ray_norm,
                     ray_inv_norm):
    _trace_row(v, prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy, near, far,
               t_buf, idx_buf, person_buf, True)
    _shade_row(v, prims, cam, right, down, fwd, f, cx, cy, t_buf, idx_buf, light, tex, out, ids,
               ray_norm, ray_inv_norm)


@njit(**_JIT)
def trace_shade_serial(prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy, near, far,
                       t_buf, idx_buf, person_buf, light, tex, out, ids, ray_norm, ray_inv_norm):
    """The RGB capture: trace each row (with person coverage, as :func:`trace_serial`) and
    shade it while its hits are in cache into out (H, W, 3) uint8 RGB and ids (H, W) int32
    obstacle ids (-1 sky, 0 ground, 1… obstacles, 1000 person). ``ray_norm`` and
    ``ray_inv_norm``: :func:`ray_norms` of the same intrinsics."""
    for v in range(t_buf.shape[0]):
        _trace_shade_row(v, prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy,
                         near, far, t_buf, idx_buf, person_buf, light, tex, out, ids, ray_norm,
                         ray_inv_norm)


@njit(parallel=True, **_JIT)
def trace_shade_parallel(prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx, cy, near, far,
                         t_buf, idx_buf, person_buf, light, tex, out, ids, ray_norm,
                         ray_inv_norm, nt):
    """As :func:`trace_shade_serial`, rows over numba threads in ``nt`` interleaved groups as
    in :func:`trace_parallel`: one parallel region per RGB frame instead of two."""
    h = t_buf.shape[0]
    for j in prange(nt):
        for b0 in range(j * ROW_BLOCK, h, nt * ROW_BLOCK):
            for v in range(b0, min(b0 + ROW_BLOCK, h)):
                _trace_shade_row(v, prims, rects, hulls, hull_n, cam, right, down, fwd, f, cx,
                                 cy, near, far, t_buf, idx_buf, person_buf, light, tex, out, ids,
                                 ray_norm, ray_inv_norm)


@njit(**_JIT)
def person_stats(ids, person_buf, min_px):
    """Return (x0, y0, x1, y1, visible_px, total_px) of the person (id 1000) in ``ids``;
    box is pixel-exclusive at x1, y1; x0 = -1 when fewer than ``min_px`` pixels are visible.
    total_px counts person pixels ignoring occlusion (from ``person_buf``)."""
    h, w = ids.shape
    x0 = w
    y0 = h
    x1 = -1
    y1 = -1
    vis = 0
    tot = 0
    for v in range(h):
        for u in range(w):
            if person_buf[v, u]:
                tot += 1
            if ids[v, u] == PERSON_ID:
                vis += 1
                if u < x0:
                    x0 = u
                if u > x1:
                    x1 = u
                if v < y0:
                    y0 = v
                if v > y1:
                    y1 = v
    if vis < min_px or vis == 0:
        return -1, -1, -1, -1, vis, tot
    return x0, y0, x1 + 1, y1 + 1, vis, tot


def ray_norms(width: int, height: int, f: float, cx: float, cy: float):
    """Per-pixel length |d| and 1/|d| of the unnormalised ray ``fwd + xc·right + yc·down``,
    float64 (H, W) each: |d|² = 1 + xc² + yc² for orthonormal camera axes, whatever the pose,
    so the shader looks them up instead of a square root (and, for sky, a division) per
    pixel."""
    xc = (np.arange(width) + 0.5 - cx) / f
    yc = (np.arange(height) + 0.5 - cy) / f
    norm = np.sqrt(1.0 + yc[:, None] ** 2 + xc[None, :] ** 2)
    return norm, 1.0 / norm


TEX_CHECKERS = 32
"""The ground texture tile spans this many checker squares per side."""


def ground_texture(color_a_rgb, color_b_rgb, size_px: int = 256) -> np.ndarray:
    """Ground tile, float32 (size_px, size_px, 3) RGB, indexed [north texel, east texel]:
    a checkerboard of ``TEX_CHECKERS``² squares with fine (¼ square) and coarse (2 squares)
    brightness noise, deterministic. Tiles the plane with period TEX_CHECKERS · checker_m."""
    n = size_px
    per = n // TEX_CHECKERS
    i = np.arange(n)
    parity = ((i[:, None] // per + i[None, :] // per) & 1).astype(np.float32)
    a = np.asarray(color_a_rgb, np.float32)
    b = np.asarray(color_b_rgb, np.float32)
    base = b[None, None, :] + (a - b)[None, None, :] * (1.0 - parity)[..., None]
    rng = np.random.default_rng(12345)
    fine = rng.uniform(-0.08, 0.08, (n // 2, n // 2)).astype(np.float32)
    fine = np.repeat(np.repeat(fine, 2, 0), 2, 1)
    k = max(1, n // (TEX_CHECKERS // 2))
    coarse = rng.uniform(-0.07, 0.07, (n // k, n // k)).astype(np.float32)
    coarse = np.repeat(np.repeat(coarse, k, 0), k, 1)
    # soften the coarse blocks (box blur, wraps around the tile)
    for sh in range(1, k // 2 + 1):
        coarse = (coarse + np.roll(coarse, sh, 0) + np.roll(coarse, -sh, 0)) / 3.0
        coarse = (coarse + np.roll(coarse, sh, 1) + np.roll(coarse, -sh, 1)) / 3.0
    return np.ascontiguousarray(base * (1.0 + fine + coarse)[..., None], dtype=np.float32)


# --------------------------------------------------------------------------------------------
# Vectorised numpy reference (no culling) — for tests and the benchmark ratio
# --------------------------------------------------------------------------------------------
def depth_numpy_reference(prims, cam, right, down, fwd, f, cx, cy, width, height, near,
                          max_depth):
    """Depth (H, W) float32 z-depth clipped at ``max_depth`` computed with whole-image numpy
    operations per primitive (same geometry as the numba kernels, no screen culling)."""
    uu = (np.arange(width) + 0.5 - cx) / f
    vv = (np.arange(height) + 0.5 - cy) / f
    xc, yc = np.meshgrid(uu, vv)
    d = (fwd[None, None, :] + xc[..., None] * right[None, None, :]
         + yc[..., None] * down[None, None, :])
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    ox, oy, oz = (float(c) for c in cam)
    inf = np.inf
    best = np.full((height, width), inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        if oz < 0:
            tg = np.where(dz > 1e-12, -oz / dz, inf)
            best = np.where(tg >= near, tg, inf)

        def sphere(cxs, cys, czs, r):
            rx, ry, rz = ox - cxs, oy - cys, oz - czs
            a = dx * dx + dy * dy + dz * dz
            b = rx * dx + ry * dy + rz * dz
            c = rx * rx + ry * ry + rz * rz - r * r
            h = b * b - a * c
            t = (-b - np.sqrt(np.maximum(h, 0))) / a
            return np.where((h >= 0) & (t >= near), t, inf)

        for p in prims:
            k = int(p[0])
            if k == T_BOX:
                c, s = p[11], p[12]
                rx, ry = ox - p[5], oy - p[6]
                lo = np.array([c * rx + s * ry, -s * rx + c * ry, oz - p[7]])
                ld = [c * dx + s * dy, -s * dx + c * dy, dz]
                t0 = np.full_like(dx, -inf)
                t1 = np.full_like(dx, inf)
                for ax in range(3):
                    hext = p[8 + ax]
                    a = (-hext - lo[ax]) / ld[ax]
                    b = (hext - lo[ax]) / ld[ax]
                    par = np.abs(ld[ax]) < 1e-12
                    outside = par & (abs(lo[ax]) > hext)
                    a = np.where(par, -inf, a)
                    b = np.where(par, inf, b)
                    t0 = np.maximum(t0, np.minimum(a, b))
                    t1 = np.minimum(t1, np.maximum(a, b))
                    t1 = np.where(outside, -inf, t1)
                t = np.where((t0 <= t1) & (t0 >= near), t0, inf)
            elif k == T_CYLINDER:
                rx, ry, r = ox - p[5], oy - p[6], p[11]
                a = dx * dx + dy * dy
                b = rx * dx + ry * dy
                c = rx * rx + ry * ry - r * r
                h = b * b - a * c
                sh = np.sqrt(np.maximum(h, 0))
                t0 = (-b - sh) / a
                t1 = (-b + sh) / a
                za = (p[8] - oz) / dz
                zb = (p[9] - oz) / dz
                t0 = np.maximum(t0, np.minimum(za, zb))
                t1 = np.minimum(t1, np.maximum(za, zb))
                t = np.where((h >= 0) & (t0 <= t1) & (t0 >= near), t0, inf)
            elif k == T_SPHERE:
                t = sphere(p[5], p[6], p[7], p[11])
            else:
                a_ = p[5:8]
                ba = p[8:11] - a_
                r = p[11]
                oa = np.array([ox, oy, oz]) - a_
                baba = ba @ ba
                bard = ba[0] * dx + ba[1] * dy + ba[2] * dz
                baoa = ba @ oa
                rdoa = oa[0] * dx + oa[1] * dy + oa[2] * dz
                dd = dx * dx + dy * dy + dz * dz
                qa = baba * dd - bard * bard
                qb = baba * rdoa - baoa * bard
                qc = baba * (oa @ oa) - baoa * baoa - r * r * baba
                h = qb * qb - qa * qc
                tb = (-qb - np.sqrt(np.maximum(h, 0))) / qa
                y = baoa + tb * bard
                tb = np.where((qa > 1e-12) & (h >= 0) & (tb >= near) & (y > 0) & (y < baba),
                              tb, inf)
                t = np.minimum(tb, np.minimum(sphere(p[5], p[6], p[7], r),
                                              sphere(p[8], p[9], p[10], r)))
            best = np.minimum(best, np.nan_to_num(t, nan=inf))
    return np.minimum(best, max_depth).astype(np.float32)
