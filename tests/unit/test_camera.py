"""Camera: real renders of small worlds checked against geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.camera import (
    Camera,
    CameraConfig,
    decode_depth_png,
    decode_rgb_jpeg,
    encode_depth_png,
    encode_rgb_jpeg,
    euler_to_quaternion,
)
from sim_bridge.camera import raycast as rc
from sim_bridge.world import (
    PERSON_ID,
    BoxSpec,
    PersonBehaviour,
    PersonSpec,
    StartPose,
    World,
    WorldSpec,
    load_world,
)

LEVEL = (1.0, 0.0, 0.0, 0.0)
HIRES = CameraConfig(rgb_width_px=256, rgb_height_px=256)  # fine enough for pixel-count checks
ODD = CameraConfig(depth_width_px=85, depth_height_px=85, rgb_width_px=255, rgb_height_px=255)


def _world(*obstacles, person=None, lighting_vary=False) -> World:
    from sim_bridge.world import LightingSpec

    spec = WorldSpec(name="t", seed=0, obstacles=tuple(obstacles),
                     start=StartPose((0.0, 0.0, -1.5), 0.0),
                     person=person or PersonSpec(behaviour=PersonBehaviour.NONE),
                     lighting=LightingSpec(vary=lighting_vary))
    return World(spec, seed=0)


def _standing_person(north: float, east: float = 0.0, height: float = 1.8) -> PersonSpec:
    return PersonSpec(behaviour=PersonBehaviour.PATH, speed_mps=0.0, height_m=height,
                      waypoints_ne_m=((north, east), (north, east + 1.0)))


def test_box_straight_ahead_depth_matches_geometry():
    w = _world(BoxSpec(1, "b", (10.0, 0.0, -1.5), (2.0, 4.0, 3.0)))
    cam = Camera(ODD)
    d = cam.render_depth(w, (0.0, 0.0, -1.5), LEVEL)
    assert d.dtype == np.float32 and d.shape == (85, 85)
    assert abs(d[42, 42] - 9.0) < 0.01


def test_z_depth_not_ray_distance_at_corners():
    # a huge wall perpendicular to the optical axis: z-depth is the same in every pixel
    w = _world(BoxSpec(1, "wall", (9.5, 0.0, -50.0), (1.0, 200.0, 200.0)))
    d = Camera().render_depth(w, (0.0, 0.0, -50.0), LEVEL)
    assert np.allclose(d, 9.0, atol=1e-3)
    # ground from a level camera: z-depth depends on the row only, h / yc
    cfg = CameraConfig()
    d = Camera(cfg).render_depth(_world(), (0.0, 0.0, -1.5), LEVEL)
    f = cfg.focal_depth_px
    v = cfg.depth_height_px - 1
    yc = (v + 0.5 - cfg.depth_height_px / 2) / f
    expect = 1.5 / yc
    assert abs(d[v, 0] - expect) < 1e-3 and abs(d[v, -1] - expect) < 1e-3
    assert abs(d[v, cfg.depth_width_px // 2] - expect) < 1e-3
    # the corner ray is longer than its z-depth by |d| = sqrt(1 + xc² + yc²)
    xc = (0.5 - cfg.depth_width_px / 2) / f
    assert math.sqrt(1 + xc * xc + yc * yc) * expect > d[v, 0] * 1.3


@pytest.mark.parametrize("how", ["mount", "vehicle"])
def test_ground_depth_pitched_camera(how):
    if how == "mount":
        cfg = CameraConfig(depth_width_px=85, depth_height_px=85, mount_pitch_deg=-30.0)
        q = LEVEL
    else:
        cfg = ODD
        q = euler_to_quaternion(0.0, math.radians(-30.0), math.radians(40.0))
    d = Camera(cfg).render_depth(_world(), (3.0, -2.0, -2.0), q)
    assert abs(d[42, 42] - 2.0 / math.sin(math.radians(30.0))) < 0.01


def test_sky_is_max_range():
    cfg = CameraConfig(mount_pitch_deg=60.0)
    d = Camera(cfg).render_depth(_world(), (0.0, 0.0, -1.5), LEVEL)
    assert np.all(d == np.float32(cfg.max_depth_m))
    # level camera: upper half sky (max), lower half ground (< max near the bottom)
    d = Camera().render_depth(_world(), (0.0, 0.0, -1.5), LEVEL)
    assert np.all(d[:42] == 20.0) and d[-1].max() < 2.0


def test_yaw_turns_the_view():
    w = _world(BoxSpec(1, "east box", (0.0, 8.0, -1.5), (2.0, 2.0, 3.0)))
    cam = Camera(ODD)
    east = euler_to_quaternion(0.0, 0.0, math.pi / 2)
    assert abs(cam.render_depth(w, (0.0, 0.0, -1.5), east)[42, 42] - 7.0) < 0.01
    assert cam.render_depth(w, (0.0, 0.0, -1.5), LEVEL)[42, 42] == 20.0


def test_rgb_has_content_and_person_pixels():
    w = _world(BoxSpec(1, "b", (15.0, 6.0, -2.0), (3.0, 3.0, 4.0), color_rgb=(0.7, 0.2, 0.2)),
               person=_standing_person(8.0))
    assert Camera().render(w, (0.0, 0.0, -1.5), LEVEL).rgb.shape == (160, 160, 3)  # the default
    fr = Camera(HIRES).render(w, (0.0, 0.0, -1.5), LEVEL)
    assert fr.rgb.shape == (256, 256, 3) and fr.rgb.dtype == np.uint8
    assert fr.rgb.std() > 10.0
    ids = fr.instance_ids_rgb
    assert (ids == PERSON_ID).sum() > 50 and (ids == 1).sum() > 0 and (ids == 0).sum() > 0
    assert (ids == -1).sum() > 0
    assert fr.person_box_rgb_px is not None and fr.person_visible_fraction > 0.95
    assert abs(fr.person_distance_m - 8.0) < 0.01
    # the person is drawn in several colours (skin, clothes), not one blob
    person_px = fr.rgb[ids == PERSON_ID].astype(int)
    assert len(np.unique(person_px // 16, axis=0)) >= 3


def test_person_box_matches_projection():
    h = 1.8
    w = _world(person=_standing_person(7.0, 1.0, height=h))
    cam = Camera()
    pos = (0.0, 0.0, -1.5)
    fr = cam.render(w, pos, LEVEL)
    x0, y0, x1, y1 = fr.person_box_rgb_px
    _, v_top, _ = cam.project((7.0, 1.0, -h), pos, LEVEL)
    u_mid, v_feet, _ = cam.project((7.0, 1.0, 0.0), pos, LEVEL)
    assert abs(y0 - v_top) <= 3 and abs(y1 - v_feet) <= 3
    assert x0 < u_mid < x1
    width_m = (x1 - x0) * 7.0 / cam.config.focal_rgb_px
    assert 0.3 < width_m < 0.9
    # scaling the RGB box by depth/RGB size gives the person's pixels in the depth image
    d = cam.render_depth(w, pos, LEVEL)
    s = cam.config.depth_width_px / cam.config.rgb_width_px
    cx, cy = int((x0 + x1) / 2 * s), int((y0 + y1) / 2 * s)
    assert abs(d[cy, cx] - 7.0) < 0.3


def test_occluded_person_has_no_box():
    person = _standing_person(10.0)
    wall = BoxSpec(1, "wall", (5.0, 0.0, -2.0), (0.3, 6.0, 4.0))
    fr = Camera().render(_world(wall, person=person), (0.0, 0.0, -1.5), LEVEL)
    assert fr.person_box_rgb_px is None and fr.person_visible_fraction == 0.0
    assert fr.person_distance_m == pytest.approx(10.0, abs=0.01)
    # a low wall hides the legs only: box shrinks to the upper body, fraction in (0, 1)
    low = BoxSpec(1, "low wall", (5.0, 0.0, -0.5), (0.3, 6.0, 1.0))
    fr = Camera(HIRES).render(_world(low, person=person), (0.0, 0.0, -1.5), LEVEL)
    assert fr.person_box_rgb_px is not None and 0.2 < fr.person_visible_fraction < 0.9


def test_person_out_of_view_has_no_box():
    fr = Camera().render(_world(person=_standing_person(-8.0)), (0.0, 0.0, -1.5), LEVEL)
    assert fr.person_box_rgb_px is None and fr.person_visible_px == 0


@pytest.mark.parametrize("name", ["simple", "complex"])
def test_numba_depth_matches_numpy_reference(name):
    w = World(load_world(name, 4), seed=2)
    cam = Camera()
    for k in range(3):
        pos = np.array(w.start.position_ned_m) + np.array([0.5 * k, -0.3 * k, 0.1 * k])
        q = euler_to_quaternion(0.05 * k, -0.1 * k, w.start.yaw_rad + 0.7 * k)
        d = cam.render_depth(w, pos, q)
        prims, _ = cam._scene(w)
        c, r, dn, f = cam.pose(pos, q)
        cfg = cam.config
        ref = rc.depth_numpy_reference(prims, c, r, dn, f, cfg.focal_depth_px,
                                       cfg.depth_width_px / 2, cfg.depth_height_px / 2,
                                       cfg.depth_width_px, cfg.depth_height_px, cfg.near_m,
                                       cfg.max_depth_m)
        assert np.abs(d - ref).max() < 1e-3


def test_screen_culling_is_exact_beside_and_against_rotated_boxes():
    """Culling (each primitive's screen rectangle, narrowed per row to its screen hull) only
    skips rays that cannot hit: the camera grazing a long fence, beside a yawed block, at its
    face, inside it — every depth and hit index equals tracing every primitive at every
    pixel, and the row spans did narrow."""
    fence = BoxSpec(1, "fence", (0.0, 6.0, -1.0), (60.0, 0.2, 2.0), yaw_rad=0.0)
    block = BoxSpec(2, "block", (3.0, -2.0, -1.5), (2.0, 3.0, 3.0), yaw_rad=0.6)
    tower = BoxSpec(3, "tower", (9.0, 1.0, -3.0), (1.0, 1.0, 6.0), yaw_rad=-1.1)
    w = _world(fence, block, tower, person=_standing_person(7.0, 0.5))
    cfg = CameraConfig(parallel=False)
    cam = Camera(cfg)
    W, H, F = cfg.rgb_width_px, cfg.rgb_height_px, cfg.focal_rgb_px
    poses = [((0.0, 4.5, -1.5), euler_to_quaternion(0.0, 0.0, 0.3)),  # grazing the fence
             ((1.2, -0.6, -1.5), euler_to_quaternion(0.1, 0.0, 0.9)),  # beside the block
             ((2.0, -0.2, -1.5), euler_to_quaternion(0.0, 0.2, -1.2)),  # at its face
             ((3.0, -2.0, -1.5), LEVEL),  # inside it
             ((-5.0, 0.0, -4.0), euler_to_quaternion(-0.2, 0.3, 0.1))]
    narrowed = 0
    for pos, q in poses:
        prims, aabbs = cam._scene(w)
        n = len(prims)
        pose = cam.pose(pos, q)
        geo = (F, W / 2, H / 2)
        rects, hulls, hull_n = cam._screen_buffers(n)
        rc.project_rects(prims, aabbs, *pose, *geo, W, H, cfg.near_m, cfg.max_depth_m, rects,
                         hulls, hull_n)
        out = []
        for r, hn in ((rects, hull_n), (np.tile(np.int32([0, 0, W - 1, H - 1]), (n, 1)),
                                        np.zeros(n, np.int32))):  # culled, then none
            t, idx = np.empty((H, W), np.float32), np.empty((H, W), np.int32)
            person = np.empty((H, W), np.uint8)
            rc.trace_serial(prims, r, hulls, hn, *pose, *geo, cfg.near_m, cfg.max_depth_m, t,
                            idx, person, True)
            out.append((t, idx, person))
        for got, want in zip(out[0], out[1]):
            assert np.array_equal(got, want)
        for i in range(n):
            if rects[i, 0] > rects[i, 2]:  # culled: empty in both axes, every field written
                assert tuple(rects[i]) == (1, 1, 0, 0)
            for v in range(rects[i, 1], rects[i, 3] + 1):
                u0, u1 = rc._row_span(hulls, hull_n, i, v, rects[i, 0], rects[i, 2])
                narrowed += (u1 - u0) < (rects[i, 2] - rects[i, 0])
    assert narrowed > 100


def test_serial_and_parallel_agree():
    """The parallel kernels (rows interleaved over however many threads) draw what the serial
    ones draw, bit for bit, with 1 and 2 threads and from the split shoot/depth/rgb calls."""
    import numba

    w = World(load_world("complex", 1), seed=3)
    pos, q = w.start.position_ned_m, euler_to_quaternion(0, 0, w.start.yaw_rad)
    a = Camera(CameraConfig(parallel=False)).render(w, pos, q)
    threads = numba.get_num_threads()
    try:
        for nt in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(nt)
            b = Camera(CameraConfig(parallel=True)).render(w, pos, q)
            assert np.array_equal(a.depth_m, b.depth_m) and np.array_equal(a.rgb, b.rgb)
            assert np.array_equal(a.instance_ids_rgb, b.instance_ids_rgb)
            assert a.person_box_rgb_px == b.person_box_rgb_px
    finally:
        numba.set_num_threads(threads)
    cam = Camera(CameraConfig(parallel=True))
    shot = cam.shoot(w, pos, q)
    rgb, ids, box, frac, vis = cam.rgb(shot)
    assert np.array_equal(cam.depth(shot), a.depth_m)
    assert np.array_equal(rgb, a.rgb) and box == a.person_box_rgb_px and vis == a.person_visible_px
    with pytest.raises(ValueError, match="depth-only"):
        cam.rgb(cam.shoot(w, pos, q, with_rgb=False))


def test_lighting_varies_with_episode_seed():
    spec = load_world("simple", 0)
    cam = Camera()
    imgs = []
    for seed in (1, 2):
        w = World(spec, seed=0)
        w.reset(seed)
        imgs.append(cam.render(w, (0.0, 0.0, -1.5), LEVEL).rgb.astype(int))
    assert np.abs(imgs[0] - imgs[1]).mean() > 2.0


def test_encode_roundtrip():
    w = _world(BoxSpec(1, "b", (10.0, 0.0, -1.5), (2.0, 4.0, 3.0)), person=_standing_person(6))
    cam = Camera()
    fr = cam.render(w, (0.0, 0.0, -1.5), LEVEL)
    png = encode_depth_png(fr.depth_m, cam.config.max_depth_m)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    back = decode_depth_png(png)
    assert back.shape == (84, 84) and np.abs(back - fr.depth_m).max() <= 0.0006
    over = encode_depth_png(np.full((4, 4), 99.0, np.float32), 20.0)
    assert decode_depth_png(over).max() == pytest.approx(20.0)
    jpg = encode_rgb_jpeg(fr.rgb, 90)
    assert jpg[:2] == b"\xff\xd8"
    rgb = decode_rgb_jpeg(jpg)
    assert rgb.shape == fr.rgb.shape and np.abs(rgb.astype(int) - fr.rgb).mean() < 4.0
    # channel order survives (a red box stays red)
    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 220
    assert decode_rgb_jpeg(encode_rgb_jpeg(red))[8, 8, 0] > 200


def test_render_depth_matches_render():
    """The depth-only path gives the same image as the full capture."""
    w = _world(BoxSpec(1, "b", (9.0, -2.0, -1.0), (2.0, 2.0, 2.0), color_rgb=(0.2, 0.6, 0.3)),
               person=_standing_person(6.0, 0.5))
    cam = Camera()
    for yaw in (-0.4, 0.0, 0.3):
        q = euler_to_quaternion(0.02, -0.05, yaw)
        fr = cam.render(w, (0.0, 0.0, -1.5), q)
        assert np.array_equal(cam.render_depth(w, (0.0, 0.0, -1.5), q), fr.depth_m)


@pytest.mark.parametrize("bad", [dict(depth_width_px=0), dict(rgb_height_px=2.5),
                                 dict(hfov_deg=180.0), dict(near_m=0.0),
                                 dict(near_m=30.0, max_depth_m=20.0), dict(fog_distance_m=0.0),
                                 dict(jpeg_quality=0), dict(rgb_max_distance_m=0.01),
                                 dict(depth_unit_m=0.0), dict(depth_unit_m=1e-4)])
def test_bad_camera_config_is_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        CameraConfig(**bad)


def test_depth_png_in_another_unit_round_trips_within_half_a_unit():
    d = np.random.default_rng(3).uniform(0.0, 19.0, (84, 84)).astype(np.float32)
    for unit in (0.001, 0.005, 0.01):
        back = decode_depth_png(encode_depth_png(d, 20.0, unit), unit)
        assert np.abs(back - d).max() <= unit / 2 + 1e-6
    coarse = encode_depth_png(d, 20.0, 0.005)
    assert len(coarse) < len(encode_depth_png(d, 20.0))  # fewer bytes to send
