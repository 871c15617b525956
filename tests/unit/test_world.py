"""World: built-in worlds, world files, the person, collision."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_bridge.world import (
    PERSON_ID,
    BoxSpec,
    CylinderSpec,
    ObstacleKind,
    PersonBehaviour,
    PersonSpec,
    SphereSpec,
    StartPose,
    World,
    WorldFileError,
    WorldSpec,
    load_world,
)
from sim_bridge.world.loader import parse_world

YARD = "sim_bridge/worlds/yard.toml"


@pytest.mark.parametrize("name", ["simple", "complex"])
def test_builtin_deterministic_per_seed_and_varied_across(name):
    assert load_world(name, 7) == load_world(name, 7)
    assert load_world(name, 7).obstacles != load_world(name, 8).obstacles
    spec = load_world(name, 7)
    ids = [o.id for o in spec.obstacles]
    assert ids == list(range(1, len(ids) + 1))
    assert spec.bounds_half_extent_m == 30.0
    assert [o.name for o in spec.obstacles[-4:]][0].startswith("fence")


def test_builtin_sizes():
    assert load_world("empty", 0).obstacles == ()
    simple = load_world("simple", 0)
    cplx = load_world("complex", 0)
    assert 4 + 4 <= len(simple.obstacles) <= 12
    assert len(cplx.obstacles) >= 60
    kinds = {type(o) for o in cplx.obstacles}
    assert kinds == {BoxSpec, CylinderSpec, SphereSpec}
    assert simple.person.behaviour == PersonBehaviour.AHEAD


def test_episode_reset_deterministic():
    spec = load_world("complex", 3)
    a, b = World(spec, seed=0), World(spec, seed=0)
    a.reset(11)
    b.reset(11)
    assert a.start == b.start and a.lighting == b.lighting
    assert np.array_equal(a.person.position_ne_m, b.person.position_ne_m)
    assert np.array_equal(a.person.limbs(), b.person.limbs())
    for _ in range(20):
        a.step(0.2, a.start.position_ned_m, a.start.yaw_rad)
        b.step(0.2, b.start.position_ned_m, b.start.yaw_rad)
    assert np.array_equal(a.person.position_ne_m, b.person.position_ne_m)
    b.reset(12)
    assert a.start != b.start and a.lighting != b.lighting


@pytest.mark.parametrize("name", ["simple", "complex"])
def test_start_pose_free_with_clear_space_ahead(name):
    for wseed in range(3):
        w = World(load_world(name, wseed), seed=0)
        for ep in range(5):
            st = w.reset(ep)
            p = np.array(st.position_ned_m)
            assert -2.0 <= p[2] <= -1.5
            assert w.collide(p, 0.8) is None
            assert w.clear_distance_m(p, st.yaw_rad, 6.0, radius_m=0.5) >= 6.0


def test_collision_box_and_yawed_box():
    w = World(WorldSpec("t", 0, obstacles=(
        BoxSpec(1, "crate", (10.0, 0.0, -1.0), (2.0, 2.0, 2.0)),
        BoxSpec(2, "diamond", (0.0, 10.0, -1.0), (2.0, 2.0, 2.0), yaw_rad=math.pi / 4),
    )))
    c = w.collide((8.8, 0.0, -1.0), 0.25)
    assert c is not None and c.id == 1 and c.kind == ObstacleKind.BOX and c.name == "crate"
    assert c.point_ned_m == pytest.approx((9.0, 0.0, -1.0))
    assert w.collide((8.7, 0.0, -1.0), 0.25) is None
    assert w.collide((10.0, 0.0, -2.2), 0.25) is not None  # on top
    # corner of the unrotated footprint is outside the diamond
    assert w.collide((0.9, 10.9, -1.0), 0.25) is None
    # along the diagonal the diamond reaches sqrt(2) m
    c = w.collide((0.0, 10.0 + 1.5, -1.0), 0.25)
    assert c is not None and c.id == 2
    assert c.point_ned_m[1] == pytest.approx(10.0 + math.sqrt(2.0), abs=1e-6)
    assert w.collide((0.0, 10.0 + 1.7, -1.0), 0.25) is None


def test_collision_cylinder_sphere_and_ground_clearance():
    w = World(WorldSpec("t", 0, obstacles=(
        CylinderSpec(1, "pole", (5.0, 0.0), 0.2, 3.0),
        SphereSpec(2, "ball", (0.0, -5.0, -3.0), 1.0),
    )))
    c = w.collide((5.0, 0.4, -1.5), 0.25)
    assert c is not None and c.kind == ObstacleKind.CYLINDER and c.id == 1
    assert w.collide((5.0, 0.5, -1.5), 0.25) is None
    assert w.collide((5.0, 0.0, -3.3), 0.25) is None  # above the top
    c = w.collide((0.0, -5.0, -1.8), 0.25)
    assert c is not None and c.kind == ObstacleKind.SPHERE
    assert w.collide((0.0, -5.0, -1.7), 0.25) is None
    assert w.ground_clearance_m((0.0, 0.0, -1.5)) == pytest.approx(1.5)


def test_collision_person_and_fence():
    spec = WorldSpec("t", 0, person=PersonSpec(
        behaviour=PersonBehaviour.PATH, speed_mps=0.0, height_m=1.8,
        waypoints_ne_m=((6.0, 0.0), (6.0, 1.0))))
    w = World(spec)
    c = w.collide((5.5, 0.0, -1.5), 0.25)
    assert c is not None and c.id == PERSON_ID and c.kind == ObstacleKind.PERSON
    assert w.collide((5.4, 0.0, -1.5), 0.25) is None
    assert w.collide((6.0, 0.0, -2.1), 0.25) is None  # above the head
    simple = World(load_world("simple", 0))
    hit = simple.collide((30.1, 0.0, -1.5), 0.25)
    assert hit is not None and hit.name.startswith("fence")
    assert simple.collide((30.1, 0.0, -6.0), 0.25) is None  # above the fence (5 m)


def test_person_stays_ahead_of_forward_flying_vehicle():
    spec = WorldSpec("t", 0, start=StartPose((0.0, 0.0, -1.5), 0.3),
                     person=PersonSpec(behaviour=PersonBehaviour.AHEAD, speed_mps=1.2))
    w = World(spec, seed=4)
    yaw = 0.3
    pos = np.array([0.0, 0.0, -1.5])
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    prev = w.person.position_ne_m.copy()
    walked = []
    for _ in range(600):  # 120 s at 1.2 m/s
        pos = pos + 1.2 * 0.2 * fwd
        n_before = w.person.replacements
        w.step(0.2, pos, yaw)
        rel = w.person.position_ne_m - pos[:2]
        along = rel @ fwd[:2]
        # ahead, or so close that a real vehicle would be colliding with the person now
        assert along > 0.0 or np.hypot(*rel) < 1.0
        assert np.hypot(*rel) <= spec.person.ahead_max_m + 5.0
        if w.person.replacements == n_before:
            walked.append(np.linalg.norm(w.person.position_ne_m - prev))
        prev = w.person.position_ne_m.copy()
    assert w.person.replacements >= 3
    assert np.median(walked) == pytest.approx(1.2 * 0.2, abs=0.02)
    # limbs swing: the body changes shape while walking
    a = w.person.limbs()
    w.step(0.2, pos, yaw)
    b = w.person.limbs()
    assert a.shape == b.shape and not np.allclose(a[:, 1:7] - a[0, 1:7], b[:, 1:7] - b[0, 1:7])


def test_person_looks_plausible():
    w = World(load_world("simple", 0), seed=0)
    heights = []
    for ep in range(10):
        w.reset(ep)
        lim = w.person.limbs()
        top = -(lim[:, 3] - np.where(lim[:, 0] == 2, lim[:, 6] / 2, lim[:, 7])).min()
        heights.append(top)
        assert len(lim) >= 10
    assert 1.55 < min(heights) and max(heights) < 1.95
    assert len({round(h, 3) for h in heights}) > 5


def test_person_in_builtin_world_stays_in_bounds():
    w = World(load_world("complex", 2), seed=1)
    st = w.start
    for _ in range(300):
        w.step(0.2, st.position_ned_m, st.yaw_rad)
        assert np.all(np.abs(w.person.position_ne_m) < 30.0)


def test_path_person_walks_waypoints():
    w = World(load_world(YARD, 0))
    start = w.person.position_ne_m.copy()
    assert start == pytest.approx((-3.0, -8.0))
    for _ in range(50):
        w.step(0.2, w.start.position_ned_m, 0.0)
    assert w.person.position_ne_m == pytest.approx((-3.0, -8.0 + 1.3 * 10.0))
    for _ in range(60):
        w.step(0.2, w.start.position_ned_m, 0.0)
    # 1.3 * 22 = 28.6 m: 16 m there, 12.6 m back
    assert w.person.position_ne_m == pytest.approx((-3.0, 8.0 - 12.6), abs=1e-6)


def test_example_world_file_loads():
    spec = load_world(YARD, 5)
    assert spec.name == "yard" and spec.seed == 5
    assert [o.name for o in spec.obstacles[:5]] == ["container", "brick wall", "oak trunk",
                                                    "oak crown", "lamp post"]
    assert len(spec.obstacles) == 9  # + 4 fence walls
    wall = spec.obstacles[1]
    assert wall.size_m == pytest.approx((12.0, 0.3, 2.5))
    assert wall.center_ned_m == pytest.approx((8.0, 8.0, -1.25))
    assert spec.obstacles[0].color_rgb == pytest.approx((0x2F / 255, 0x5F / 255, 0x8F / 255))
    w = World(spec)
    assert w.collide(w.start.position_ned_m, 0.5) is None


def test_json_world_file(tmp_path):
    p = tmp_path / "w.json"
    p.write_text(json.dumps({"bounds_half_extent_m": 10, "fence": True,
                             "obstacles": [{"kind": "cylinder", "position_ne_m": [3, 0],
                                            "radius_m": 0.5, "height_m": 2}]}))
    spec = load_world(p, 0)
    assert spec.name == "w" and len(spec.obstacles) == 5
    assert spec.obstacles[0].id == 1 and spec.obstacles[0].name == "cylinder 1"


BAD = [
    ('[[obstacles]]\nkind = "box"\nposition_ne_m = [1, 2]\n', "obstacles[0]", "size_m",
     "missing"),
    ('[[obstacles]]\nkind = "cylinder"\nposition_ne_m = [1, 2]\nradius_m = "big"\n'
     'height_m = 2\n', "obstacles[0]", "radius_m", "expected a number"),
    ('[[obstacles]]\nkind = "box"\nposition_ne_m = [1, 2]\nsize_m = [1, -2, 3]\n',
     "obstacles[0]", "size_m", "> 0"),
    ('[[obstacles]]\nkind = "box"\nposition_ne_m = [1, 2]\nsize_m = [1, 2, 3]\ncolour = 1\n',
     "obstacles[0]", "colour", "unknown key"),
    ('bounds_half_extent_m = 10\nfnce = true\n', "", "fnce", "unknown key"),
    ('[start]\nposition_ned_m = [0, 0, 1.5]\n', "start", "position_ned_m", "negative"),
    ('[person]\nbehaviour = "path"\n', "person", "waypoints_ne_m", "at least 2"),
    ('[person]\nbehaviour = "dance"\n', "person", "behaviour", "expected one of"),
    ('[[obstacles]]\nkind = "pyramid"\n', "obstacles[0]", "kind", "unknown obstacle kind"),
    ('[lighting]\nambient = 2.0\n', "lighting", "ambient", "<= 1"),
    ('[[obstacles]]\nkind = "wall"\nfrom_ne_m = [0, 0]\nto_ne_m = [0, 0]\nheight_m = 2\n',
     "obstacles[0]", "to_ne_m", "zero-length"),
    ('[[obstacles]]\nkind = "box"\nposition_ne_m = [1]\nsize_m = [1, 2, 3]\n',
     "obstacles[0]", "position_ne_m", "list of 2 numbers"),
    ('fence = "yes"\n', "", "fence", "true or false"),
]


@pytest.mark.parametrize("text,where,field,problem", BAD)
def test_bad_world_files_name_the_field(tmp_path, text, where, field, problem):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(WorldFileError) as ei:
        load_world(p, 0)
    msg = str(ei.value)
    assert str(p) in msg and field in msg and problem in msg and where in msg
    assert isinstance(ei.value, ValueError)


def test_unreadable_world_files(tmp_path):
    p = tmp_path / "syntax.toml"
    p.write_text("[[obstacles]\nkind = box\n")
    with pytest.raises(WorldFileError, match="invalid TOML"):
        load_world(p)
    j = tmp_path / "syntax.json"
    j.write_text("{ 'a': 1 }")
    with pytest.raises(WorldFileError, match="invalid JSON.*line 1"):
        load_world(j)
    with pytest.raises(WorldFileError, match="no such world file"):
        load_world(tmp_path / "missing.toml")
    y = tmp_path / "w.yaml"
    y.write_text("a: 1")
    with pytest.raises(WorldFileError, match="unsupported"):
        load_world(y)
    with pytest.raises(WorldFileError, match="top level"):
        parse_world([1, 2], "inline")


@pytest.mark.parametrize("name", ["simple", "complex"])
def test_update_is_step_then_collide(name):
    """World.update (the person's step and the vehicle's contact in one numba call) gives
    exactly what step() followed by collide() gives: every contact (static obstacles through
    one kernel, the person through another) bit for bit, and asking for the contact does not
    change the walk or the re-placements."""
    spec = load_world(name, 2)
    a, b = World(spec, 2), World(spec, 2)
    rng = np.random.default_rng(7)
    pos = np.array(a.start.position_ned_m, float)
    yaw = a.start.yaw_rad
    contacts = 0
    for k in range(900):
        yaw += 0.02 * math.sin(k / 40.0)
        pos[:2] += 0.06 * np.array([math.cos(yaw), math.sin(yaw)])
        near = a.person.position_ne_m  # probe around the person and along the flight
        probe = ((float(near[0]) + rng.normal(0, 0.5), float(near[1]) + rng.normal(0, 0.5),
                  -rng.uniform(0.0, 2.2)) if k % 2 else (pos[0], pos[1], pos[2] - 0.15))
        radius = 0.3 + 0.2 * rng.uniform()
        a.step(0.025, pos, yaw)
        want = a.collide(probe, radius)
        got = b.update(0.025, pos, yaw, probe, radius)
        assert a.time_s == b.time_s
        assert np.array_equal(a.person.position_ne_m, b.person.position_ne_m)
        assert (a.person.heading_rad, a.person.phase_rad) == (b.person.heading_rad,
                                                              b.person.phase_rad)
        assert got == want
        contacts += want is not None
    assert contacts > 50 and a.person.replacements == b.person.replacements > 0
