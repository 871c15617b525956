"""World files whose layout cannot be flown are refused with the offending entry named: a
start inside an obstacle or outside the bounds, an obstacle outside the bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.world import World, WorldFileError, load_world
from sim_bridge.world.loader import (
    VEHICLE_CG_ABOVE_POSITION_M,
    VEHICLE_RADIUS_M,
    _sphere_hits,
    parse_world,
)

START = '[start]\nposition_ned_m = [{n}, {e}, -1.5]\n'
BOX = ('[[obstacles]]\nkind = "box"\nname = "crate"\nposition_ne_m = [{n}, {e}]\n'
       'size_m = [2.0, 1.0, 3.0]\nyaw_deg = {yaw}\n')
WALL = ('[[obstacles]]\nkind = "wall"\nname = "hedge"\nfrom_ne_m = [{n}, -5.0]\n'
        'to_ne_m = [{n}, 5.0]\nheight_m = 3.0\n')
CYL = ('[[obstacles]]\nkind = "cylinder"\nname = "pole"\nposition_ne_m = [{n}, {e}]\n'
       'radius_m = 0.3\nheight_m = 4.0\n')
SPHERE = ('[[obstacles]]\nkind = "sphere"\nname = "crown"\ncenter_ned_m = [{n}, {e}, {d}]\n'
          'radius_m = 1.0\n')


def _load(tmp_path, text: str, name: str = "w.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_world(p, 0)


def _refused(tmp_path, text: str) -> str:
    with pytest.raises(WorldFileError) as ei:
        _load(tmp_path, text)
    msg = str(ei.value)
    assert "w.toml" in msg
    return msg


@pytest.mark.parametrize("obstacle,where", [
    (BOX.format(n=0.5, e=0.0, yaw=0), "obstacles[0] (box 'crate')"),
    (BOX.format(n=0.6, e=0.9, yaw=90), "obstacles[0] (box 'crate')"),  # unyawed it would miss
    (WALL.format(n=0.2), "obstacles[0] (wall 'hedge')"),
    (CYL.format(n=0.0, e=0.4), "obstacles[0] (cylinder 'pole')"),
    (SPHERE.format(n=0.0, e=0.0, d=-2.5), "obstacles[0] (sphere 'crown')"),
])
def test_start_inside_an_obstacle_is_refused(tmp_path, obstacle, where):
    free = CYL.format(n=9.0, e=9.0).replace('"pole"', '"far pole"')
    msg = _refused(tmp_path, START.format(n=0.0, e=0.0) + free + obstacle)
    assert "start.position_ned_m" in msg and "start inside" in msg
    assert where.replace("[0]", "[1]") in msg


@pytest.mark.parametrize("obstacle", [
    BOX.format(n=1.8, e=0.0, yaw=0),     # 0.8 m face to sphere centre, radius 0.25
    BOX.format(n=1.2, e=0.0, yaw=90),    # yawed: 0.5 m deep towards the start; unyawed a hit
    WALL.format(n=0.5),
    CYL.format(n=0.0, e=0.6),
    SPHERE.format(n=0.0, e=0.0, d=-3.0),
])
def test_start_beside_an_obstacle_loads(tmp_path, obstacle):
    spec = _load(tmp_path, START.format(n=0.0, e=0.0) + obstacle)
    assert len(spec.obstacles) == 1


def test_start_outside_the_bounds_or_in_the_fence(tmp_path):
    msg = _refused(tmp_path, "bounds_half_extent_m = 10.0\n" + START.format(n=12.0, e=0.0))
    assert "start.position_ned_m" in msg and "outside the bounds" in msg and "9.75" in msg
    msg = _refused(tmp_path, "bounds_half_extent_m = 10.0\nfence = true\n"
                   + START.format(n=0.0, e=-9.9))
    assert "start.position_ned_m" in msg and "outside the bounds" in msg
    spec = _load(tmp_path, "bounds_half_extent_m = 10.0\nfence = true\n"
                 + START.format(n=9.7, e=-9.7))
    assert len(spec.obstacles) == 4  # the fence


def test_a_drawn_start_is_not_checked(tmp_path):
    text = ("bounds_half_extent_m = 10.0\n[start]\nposition_ned_m = [0.0, 0.0, -1.5]\n"
            "randomize = true\n" + BOX.format(n=0.0, e=0.0, yaw=0))
    assert len(_load(tmp_path, text).obstacles) == 1


@pytest.mark.parametrize("obstacle,where,field", [
    (BOX.format(n=9.5, e=3.0, yaw=0), "obstacles[0] (box 'crate')", "position_ne_m"),
    (BOX.format(n=3.0, e=-9.8, yaw=45), "obstacles[0] (box 'crate')", "position_ne_m"),
    (WALL.format(n=10.2), "obstacles[0] (wall 'hedge')", "from_ne_m"),
    (CYL.format(n=-30.0, e=0.0), "obstacles[0] (cylinder 'pole')", "position_ne_m"),
    (SPHERE.format(n=0.0, e=9.5, d=-3.0), "obstacles[0] (sphere 'crown')", "center_ned_m"),
])
def test_obstacle_outside_the_bounds_is_refused(tmp_path, obstacle, where, field):
    msg = _refused(tmp_path, "bounds_half_extent_m = 10.0\nfence = true\n"
                   + START.format(n=-5.0, e=0.0) + obstacle)
    assert f"{where}.{field}" in msg and "outside the bounds" in msg


def test_obstacle_on_the_bounds_and_unbounded_worlds_load(tmp_path):
    spec = _load(tmp_path, "bounds_half_extent_m = 10.0\n" + START.format(n=-5.0, e=0.0)
                 + BOX.format(n=9.0, e=9.5, yaw=0))  # touches the corner exactly
    assert len(spec.obstacles) == 1
    assert len(_load(tmp_path, START.format(n=0.0, e=0.0)
                     + CYL.format(n=500.0, e=-800.0)).obstacles) == 1


def test_json_world_is_checked_too():
    with pytest.raises(WorldFileError, match=r"obstacles\[0\] \(cylinder 'cylinder 1'\)"):
        parse_world({"bounds_half_extent_m": 5, "obstacles": [
            {"kind": "cylinder", "position_ne_m": [6, 0], "radius_m": 0.5, "height_m": 2}]},
            "inline.json")


def test_example_and_builtin_worlds_pass():
    load_world("sim_bridge/worlds/yard.toml", 0)
    for name in ("simple", "complex"):
        for seed in range(3):
            spec = load_world(name, seed)  # procedural: never through the file checks
            world = World(spec, seed)
            p = world.start.position_ned_m
            assert world.is_free((p[0], p[1], p[2] - VEHICLE_CG_ABOVE_POSITION_M),
                                 VEHICLE_RADIUS_M, include_person=False)


def test_overlap_test_agrees_with_the_collision_kernel():
    """The loader's pure-Python sphere test says what the bridge's collision kernel says."""
    spec = load_world("complex", 11)
    world = World(spec, 0)
    rng = np.random.default_rng(3)
    b = spec.bounds_half_extent_m
    hits = 0
    for _ in range(3000):
        p = (float(rng.uniform(-b, b)), float(rng.uniform(-b, b)), float(rng.uniform(-5, -0.2)))
        mine = any(_sphere_hits(o, p, 0.25) for o in spec.obstacles)
        kernel = world.collide_static(p, 0.25)
        if kernel is not None and kernel.penetration_m < 1e-9:
            continue  # grazing contact: either answer is right
        assert mine == (kernel is not None), (p, kernel)
        hits += mine
    assert 50 < hits < 2950 and math.isfinite(hits)
