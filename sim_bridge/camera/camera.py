"""Forward-looking pinhole camera on the vehicle: depth (z-depth, metres) and shaded RGB by
ray casting the world's primitives, plus person ground truth for dataset export.

Frames: world NED; vehicle attitude quaternion (w, x, y, z) rotating NED → body FRD (its
rotation matrix R has the body axes, expressed in NED, as columns: v_ned = R · v_body).
The camera looks along body +x; image right = body +y, image down = body +z; an optional
mount offset (body metres) and mount pitch (degrees, positive = nose up) move it.
Pixel (u, v) = (column, row), origin top-left, pixel centres at +0.5; principal point at the
image centre; square pixels; vertical FOV follows from the aspect ratio.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit

from ..world.person import LIMB_BOX, LIMB_CAPSULE
from ..world.spec import PERSON_ID, BoxSpec, CylinderSpec, SphereSpec
from ..world.world import World
from . import raycast as rc


@dataclass(frozen=True)
class CameraConfig:
    """Camera intrinsics, mount, output sizes and rendering options."""

    depth_width_px: int = 84
    """Depth image width, pixels."""
    depth_height_px: int = 84
    """Depth image height, pixels."""
    rgb_width_px: int = 160
    """RGB image width, pixels (same FOV as depth: boxes scale between the two)."""
    rgb_height_px: int = 160
    """RGB image height, pixels."""
    hfov_deg: float = 90.0
    """Horizontal field of view, degrees (square pixels; vertical FOV from the aspect)."""
    max_depth_m: float = 20.0
    """Depth clip range, metres (sky and anything farther read this value)."""
    near_m: float = 0.05
    """Near clipping distance along the optical axis, metres."""
    jpeg_quality: int = 90
    """JPEG quality for RGB encoding, 1–100."""
    depth_unit_m: float = 0.001
    """Metres per unit of the 16-bit depth PNG sent over MAVLink (0.001: millimetres; the
    frame's ``scale`` says it). A coarser unit compresses better — 5 mm: 14 → 10 MAVLink
    packets per 84×84 frame — and must still carry ``max_depth_m`` in 65535 units."""
    mount_offset_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Camera position relative to the vehicle centre, body FRD metres."""
    mount_pitch_deg: float = 0.0
    """Camera pitch relative to the body, degrees (positive looks up)."""
    rgb_max_distance_m: float = 250.0
    """Farthest surface drawn in RGB along the optical axis, metres (beyond: sky)."""
    fog_distance_m: float = 140.0
    """Aerial-perspective distance scale for RGB, metres (colour → horizon by 1−e^(−d/fog))."""
    sky_zenith_rgb: tuple[float, float, float] = (0.30, 0.50, 0.85)
    """Sky colour straight up, RGB in [0, 1]."""
    sky_horizon_rgb: tuple[float, float, float] = (0.78, 0.85, 0.93)
    """Sky colour at the horizon (and fog colour), RGB in [0, 1]."""
    person_box_min_px: int = 4
    """Fewest visible person pixels in RGB for ``person_box_rgb_px`` to be reported."""
    parallel: bool = True
    """True: distribute image rows over numba threads (prange, rows interleaved; about half
    the render time on 2 cores, BENCHMARKS.md "Rendering"). False: one thread (use it when
    many simulators share the cores)."""

    def __post_init__(self) -> None:
        bad = []
        for name in ("depth_width_px", "depth_height_px", "rgb_width_px", "rgb_height_px"):
            v = getattr(self, name)
            if not (isinstance(v, numbers.Integral) and 1 <= v <= 4096):
                bad.append(f"{name}={v!r} (an integer 1–4096)")
        if not 1.0 <= self.hfov_deg <= 170.0:
            bad.append(f"hfov_deg={self.hfov_deg!r} (1–170)")
        if not 0.0 < self.near_m < self.max_depth_m:
            bad.append(f"near_m={self.near_m!r}, max_depth_m={self.max_depth_m!r} (0 < near < max)")
        if not self.near_m < self.rgb_max_distance_m:
            bad.append(f"rgb_max_distance_m={self.rgb_max_distance_m!r} (> near_m)")
        if not self.fog_distance_m > 0.0:
            bad.append(f"fog_distance_m={self.fog_distance_m!r} (> 0)")
        if not 1 <= self.jpeg_quality <= 100:
            bad.append(f"jpeg_quality={self.jpeg_quality!r} (1–100)")
        if not 1e-5 <= self.depth_unit_m <= 1.0:
            bad.append(f"depth_unit_m={self.depth_unit_m!r} (1e-5–1 m)")
        elif self.max_depth_m > 65535 * self.depth_unit_m:
            bad.append(f"max_depth_m={self.max_depth_m!r} does not fit 65535 units of "
                       f"depth_unit_m={self.depth_unit_m!r}")
        if bad:
            raise ValueError("camera config: " + "; ".join(bad))

    @property
    def focal_depth_px(self) -> float:
        """Depth-image focal length, pixels."""
        return 0.5 * self.depth_width_px / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def focal_rgb_px(self) -> float:
        """RGB-image focal length, pixels."""
        return 0.5 * self.rgb_width_px / math.tan(math.radians(self.hfov_deg) / 2.0)


@dataclass(frozen=True)
class CameraFrame:
    """One capture: depth, RGB and ground truth."""

    depth_m: np.ndarray
    """Z-depth, float32 (depth_height_px, depth_width_px), metres, clipped to max_depth_m."""
    rgb: np.ndarray | None
    """Colour image, uint8 (rgb_height_px, rgb_width_px, 3), RGB order (None if not drawn)."""
    instance_ids_rgb: np.ndarray | None
    """Obstacle id per RGB pixel, int32 (H, W): -1 sky, 0 ground, 1… obstacles, 1000 person."""
    person_box_rgb_px: tuple[int, int, int, int] | None
    """(x0, y0, x1, y1) of the visible person pixels in RGB, x1/y1 exclusive; None when the
    person is absent, out of view, or fewer than person_box_min_px pixels are visible."""
    person_visible_fraction: float
    """Visible person pixels / person pixels ignoring occlusion (0 when not in view)."""
    person_visible_px: int
    """Visible person pixels in RGB."""
    person_distance_m: float | None
    """Distance camera → nearest point of the person's vertical axis (feet to head), metres;
    None without a person."""
    position_ned_m: tuple[float, float, float]
    """Vehicle position at capture, NED metres."""
    quaternion_wxyz: tuple[float, float, float, float]
    """Vehicle attitude at capture (NED → body FRD)."""


_ROW_GROUPS = max(1, int(numba.config.NUMBA_NUM_THREADS))
"""Interleaved row groups of the parallel kernels: numba's most threads. With fewer threads
set (``numba.set_num_threads``) each thread takes a run of whole groups, still interleaved."""


def _rotation(q_wxyz) -> tuple[float, ...]:
    """Row-major elements (r00, r01, … r22) of the rotation of a quaternion (w, x, y, z),
    normalised first: v_ned = R · v_body."""
    w, x, y, z = (float(c) for c in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def quaternion_to_matrix(q_wxyz) -> np.ndarray:
    """Rotation matrix R (3, 3) of a unit quaternion (w, x, y, z): v_ned = R · v_body."""
    return np.array(_rotation(q_wxyz)).reshape(3, 3)


def euler_to_quaternion(roll_rad: float, pitch_rad: float, yaw_rad: float):
    """(w, x, y, z) for ZYX Euler angles (yaw, then pitch, then roll), NED → body FRD."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def pack_static(world_spec) -> tuple[np.ndarray, np.ndarray]:
    """Static obstacles → (prims (N, PRIM_COLS), aabbs (N, 6)) float64 (see raycast)."""
    obs = world_spec.obstacles
    prims = np.zeros((len(obs), rc.PRIM_COLS))
    aabbs = np.zeros((len(obs), 6))
    for i, o in enumerate(obs):
        row = prims[i]
        row[1] = o.id
        row[2:5] = o.color_rgb
        if isinstance(o, BoxSpec):
            c, s = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
            hx, hy, hz = (0.5 * v for v in o.size_m)
            row[0] = rc.T_BOX
            row[5:8] = o.center_ned_m
            row[8:11] = (hx, hy, hz)
            row[11], row[12] = c, s
            ex = abs(c) * hx + abs(s) * hy
            ey = abs(s) * hx + abs(c) * hy
            cx, cy, cz = o.center_ned_m
            aabbs[i] = (cx - ex, cy - ey, cz - hz, cx + ex, cy + ey, cz + hz)
        elif isinstance(o, CylinderSpec):
            ztop, zbot = -(o.bottom_m + o.height_m), -o.bottom_m
            row[0] = rc.T_CYLINDER
            row[5:7] = o.center_ne_m
            row[8], row[9] = ztop, zbot
            row[11] = o.radius_m
            x, y = o.center_ne_m
            r = o.radius_m
            aabbs[i] = (x - r, y - r, ztop, x + r, y + r, zbot)
        elif isinstance(o, SphereSpec):
            row[0] = rc.T_SPHERE
            row[5:8] = o.center_ned_m
            row[11] = o.radius_m
            c3 = np.asarray(o.center_ned_m)
            aabbs[i, :3] = c3 - o.radius_m
            aabbs[i, 3:] = c3 + o.radius_m
    return prims, aabbs


@njit(cache=True)
def pack_limbs(limbs: np.ndarray, prims: np.ndarray, aabbs: np.ndarray) -> None:
    """Person limbs (L, LIMB_COLS) → prims/aabbs rows (L, …) with id 1000 (in place)."""
    for k in range(limbs.shape[0]):
        shape = limbs[k, 0]
        ax, ay, az = limbs[k, 1], limbs[k, 2], limbs[k, 3]
        bx, by, bz = limbs[k, 4], limbs[k, 5], limbs[k, 6]
        r = limbs[k, 7]
        prims[k, 1] = PERSON_ID
        prims[k, 2] = limbs[k, 8]
        prims[k, 3] = limbs[k, 9]
        prims[k, 4] = limbs[k, 10]
        prims[k, 5] = ax
        prims[k, 6] = ay
        prims[k, 7] = az
        if shape == LIMB_BOX:
            c, s = math.cos(r), math.sin(r)
            hx, hy, hz = 0.5 * bx, 0.5 * by, 0.5 * bz
            prims[k, 0] = rc.T_BOX
            prims[k, 8] = hx
            prims[k, 9] = hy
            prims[k, 10] = hz
            prims[k, 11] = c
            prims[k, 12] = s
            ex = abs(c) * hx + abs(s) * hy
            ey = abs(s) * hx + abs(c) * hy
            lo = (ax - ex, ay - ey, az - hz)
            hi = (ax + ex, ay + ey, az + hz)
        else:
            prims[k, 0] = rc.T_CAPSULE if shape == LIMB_CAPSULE else rc.T_SPHERE
            prims[k, 8] = bx
            prims[k, 9] = by
            prims[k, 10] = bz
            prims[k, 11] = r
            prims[k, 12] = 0.0
            if shape == LIMB_CAPSULE:
                lo = (min(ax, bx) - r, min(ay, by) - r, min(az, bz) - r)
                hi = (max(ax, bx) + r, max(ay, by) + r, max(az, bz) + r)
            else:
                lo = (ax - r, ay - r, az - r)
                hi = (ax + r, ay + r, az + r)
        aabbs[k, 0] = lo[0]
        aabbs[k, 1] = lo[1]
        aabbs[k, 2] = lo[2]
        aabbs[k, 3] = hi[0]
        aabbs[k, 4] = hi[1]
        aabbs[k, 5] = hi[2]


@dataclass(frozen=True)
class Shot:
    """One capture's frozen inputs (from :meth:`Camera.shoot`): the packed scene and the
    camera's pose, all world NED."""

    prims: np.ndarray
    """Packed primitives (N, PRIM_COLS) float64 (see raycast)."""
    aabbs: np.ndarray
    """Their bounding boxes (N, 6) float64, metres."""
    cam: np.ndarray
    """Camera centre (3,), NED metres."""
    right: np.ndarray
    """Image-right unit axis (3,) in NED."""
    down: np.ndarray
    """Image-down unit axis (3,) in NED."""
    fwd: np.ndarray
    """Optical axis (3,) in NED, unit."""
    light: np.ndarray | None
    """The RGB shader's lighting vector (see raycast._shade_row); None: a depth-only shot."""
    ground_tex: np.ndarray | None
    """Ground texture tile, float32 (S, S, 3) RGB; None: a depth-only shot."""


class Camera:
    """Renders :class:`CameraFrame` s of a :class:`World` (static geometry packed once per
    world spec, person limbs packed per render)."""

    def __init__(self, config: CameraConfig | None = None):
        self.config = config or CameraConfig()
        c = self.config
        self._static_key = None
        self._tex_key = None
        self._tex = None
        self._limb_key = None
        self._prims = np.zeros((0, rc.PRIM_COLS))
        self._aabbs = np.zeros((0, 6))
        self._n_static = 0
        self._d_t = np.empty((c.depth_height_px, c.depth_width_px), np.float32)
        self._d_idx = np.empty((c.depth_height_px, c.depth_width_px), np.int32)
        self._r_t = np.empty((c.rgb_height_px, c.rgb_width_px), np.float32)
        self._r_idx = np.empty((c.rgb_height_px, c.rgb_width_px), np.int32)
        self._r_person = np.empty((c.rgb_height_px, c.rgb_width_px), np.uint8)
        self._dummy_person = np.empty((1, 1), np.uint8)
        self._r_norm, self._r_inv_norm = rc.ray_norms(c.rgb_width_px, c.rgb_height_px,
                                                      c.focal_rgb_px, c.rgb_width_px / 2,
                                                      c.rgb_height_px / 2)
        self._rects = np.empty((0, 4), np.int32)
        self._hulls = np.empty((0, rc.HULL_MAX, 2))
        self._hull_n = np.empty(0, np.int32)

    # ------------------------------------------------------------------ public
    def render(self, world: World, position_ned_m, quaternion_wxyz,
               with_rgb: bool = True) -> CameraFrame:
        """Depth (and RGB unless ``with_rgb`` is False) at a vehicle pose (NED m, w x y z)."""
        shot = self.shoot(world, position_ned_m, quaternion_wxyz)
        depth = self.depth(shot)
        rgb = ids = box = None
        frac, vis = 0.0, 0
        if with_rgb:
            rgb, ids, box, frac, vis = self.rgb(shot)
        dist = None
        if world.person is not None:
            cam = shot.cam
            p = world.person
            dz = cam[2] - min(max(cam[2], -p.height_m), 0.0)
            dist = float(math.sqrt((cam[0] - p.position_ne_m[0]) ** 2
                                   + (cam[1] - p.position_ne_m[1]) ** 2 + dz * dz))
        return CameraFrame(depth, rgb, ids, box, frac, vis, dist,
                           tuple(float(v) for v in position_ned_m),
                           tuple(float(v) for v in quaternion_wxyz))

    def render_depth(self, world: World, position_ned_m, quaternion_wxyz) -> np.ndarray:
        """Only the depth image, float32 (H, W) metres."""
        return self.depth(self.shoot(world, position_ned_m, quaternion_wxyz, with_rgb=False))

    def shoot(self, world: World, position_ned_m, quaternion_wxyz,
              with_rgb: bool = True) -> Shot:
        """Freeze the scene and the camera pose for one capture (the person's limbs packed
        now): what :meth:`depth` and (unless ``with_rgb`` is False) :meth:`rgb` draw. Valid
        until the next ``shoot``."""
        prims, aabbs = self._scene(world)
        cam, right, down, fwd = self.pose(position_ned_m, quaternion_wxyz)
        if not with_rgb:
            return Shot(prims, aabbs, cam, right, down, fwd, None, None)
        return Shot(prims, aabbs, cam, right, down, fwd, self._light(world),
                    self._ground_tex(world))

    def depth(self, shot: Shot) -> np.ndarray:
        """The depth image of ``shot``: z-depth, float32 (H, W) metres, clipped to
        max_depth_m."""
        c = self.config
        w, h, f = self._intr(False)
        rects, hulls, hull_n = self._screen_buffers(len(shot.prims))
        rc.project_rects(shot.prims, shot.aabbs, shot.cam, shot.right, shot.down, shot.fwd, f,
                         w / 2, h / 2, w, h, c.near_m, c.max_depth_m, rects, hulls, hull_n)
        args = (shot.prims, rects, hulls, hull_n, shot.cam, shot.right, shot.down, shot.fwd, f,
                w / 2, h / 2, c.near_m, c.max_depth_m, self._d_t, self._d_idx,
                self._dummy_person, False)
        if not c.parallel:
            rc.trace_serial(*args)
        else:
            rc.trace_parallel(*args, _ROW_GROUPS)
        out = np.empty((h, w), np.float32)
        rc.finish_depth(self._d_t, c.max_depth_m, out)
        return out

    def rgb(self, shot: Shot):
        """The RGB image of ``shot`` and its ground truth: (rgb uint8 (H, W, 3), instance ids
        int32 (H, W), person box or None, person visible fraction, visible person px)."""
        if shot.light is None:
            raise ValueError("Camera.rgb: a depth-only shot (shoot(..., with_rgb=False))")
        c = self.config
        w, h, f = self._intr(True)
        far = c.rgb_max_distance_m
        rects, hulls, hull_n = self._screen_buffers(len(shot.prims))
        rc.project_rects(shot.prims, shot.aabbs, shot.cam, shot.right, shot.down, shot.fwd, f,
                         w / 2, h / 2, w, h, c.near_m, far, rects, hulls, hull_n)
        rgb = np.empty((h, w, 3), np.uint8)
        ids = np.empty((h, w), np.int32)
        args = (shot.prims, rects, hulls, hull_n, shot.cam, shot.right, shot.down, shot.fwd, f,
                w / 2, h / 2, c.near_m, far, self._r_t, self._r_idx, self._r_person, shot.light,
                shot.ground_tex, rgb, ids, self._r_norm, self._r_inv_norm)
        if not c.parallel:
            rc.trace_shade_serial(*args)
        else:
            rc.trace_shade_parallel(*args, _ROW_GROUPS)
        x0, y0, x1, y1, vis, tot = rc.person_stats(ids, self._r_person, c.person_box_min_px)
        box = None if x0 < 0 else (int(x0), int(y0), int(x1), int(y1))
        frac = float(vis) / tot if tot > 0 else 0.0
        return rgb, ids, box, frac, int(vis)

    def pose(self, position_ned_m, quaternion_wxyz):
        """Camera centre and its right/down/forward unit axes in NED, each float64 (3,).
        (Scalar arithmetic: once per frame, numpy's small-array overhead would be most of it.)"""
        c = self.config
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation(quaternion_wxyz)
        th = math.radians(c.mount_pitch_deg)
        ct, st = math.cos(th), math.sin(th)
        fwd = np.array((r00 * ct - r02 * st, r10 * ct - r12 * st, r20 * ct - r22 * st))
        down = np.array((r00 * st + r02 * ct, r10 * st + r12 * ct, r20 * st + r22 * ct))
        right = np.array((r01, r11, r21))
        ox, oy, oz = c.mount_offset_body_m
        px, py, pz = (float(v) for v in position_ned_m)
        cam = np.array((px + (r00 * ox + r01 * oy + r02 * oz), py + (r10 * ox + r11 * oy + r12 * oz),
                        pz + (r20 * ox + r21 * oy + r22 * oz)))
        return cam, right, down, fwd

    def project(self, point_ned_m, position_ned_m, quaternion_wxyz, rgb: bool = True):
        """Pixel (u, v) (continuous, pixel centres at +0.5) and z-depth of a world point, or
        None if it is behind the near plane."""
        cam, right, down, fwd = self.pose(position_ned_m, quaternion_wxyz)
        r = np.asarray(point_ned_m, float) - cam
        z = float(r @ fwd)
        if z < self.config.near_m:
            return None
        w, h, f = self._intr(rgb)
        return (w / 2 + f * float(r @ right) / z, h / 2 + f * float(r @ down) / z, z)

    # ------------------------------------------------------------------ internals
    def _intr(self, rgb: bool):
        c = self.config
        if rgb:
            return c.rgb_width_px, c.rgb_height_px, c.focal_rgb_px
        return c.depth_width_px, c.depth_height_px, c.focal_depth_px

    def _scene(self, world: World):
        if self._static_key is not world.spec:
            sp, sa = pack_static(world.spec)
            self._n_static = len(sp)
            self._prims = np.concatenate([sp, np.zeros((24, rc.PRIM_COLS))])
            self._aabbs = np.concatenate([sa, np.zeros((24, 6))])
            self._static_key = world.spec
            self._limb_key = None
        n = self._n_static
        if world.person is None:
            return self._prims[:n], self._aabbs[:n]
        per = world.person
        key = (id(per), per.phase_rad, float(per.position_ne_m[0]), float(per.position_ne_m[1]),
               per.heading_rad)
        if key == self._limb_key:
            m = self._n_limbs_end
            return self._prims[:m], self._aabbs[:m]
        limbs = per.limbs()
        m = n + len(limbs)
        if m > len(self._prims):
            self._prims = np.concatenate([self._prims, np.zeros((m - len(self._prims),
                                                                 rc.PRIM_COLS))])
            self._aabbs = np.concatenate([self._aabbs, np.zeros((m - len(self._aabbs), 6))])
        pack_limbs(limbs, self._prims[n:m], self._aabbs[n:m])
        self._limb_key = key
        self._n_limbs_end = m
        return self._prims[:m], self._aabbs[:m]

    def _screen_buffers(self, n: int):
        """Scratch (rects, hulls, hull_n) for n primitives (re-used; grown when needed)."""
        if self._rects.shape[0] < n:
            self._rects = np.empty((n, 4), np.int32)
            self._hulls = np.empty((n, rc.HULL_MAX, 2))
            self._hull_n = np.empty(n, np.int32)
        return self._rects[:n], self._hulls[:n], self._hull_n[:n]

    def _light(self, world: World) -> np.ndarray:
        li = world.lighting
        g = world.spec.ground
        c = self.config
        az, el = math.radians(li.sun_azimuth_deg), math.radians(li.sun_elevation_deg)
        sun = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el))
        return np.array([*sun, li.brightness, li.ambient, *c.sky_zenith_rgb, *c.sky_horizon_rgb,
                         *g.color_a_rgb, *g.color_b_rgb, g.checker_m, c.fog_distance_m])

    def _ground_tex(self, world: World) -> np.ndarray:
        g = world.spec.ground
        key = (g.color_a_rgb, g.color_b_rgb)
        if self._tex_key != key:
            self._tex = rc.ground_texture(g.color_a_rgb, g.color_b_rgb)
            self._tex_key = key
        return self._tex
