"""The reactive baseline (agent.policies.reactive) on depth states rendered by the bridge's own
camera from simple scenes (flat ground, sky, walls, a person), then one real-bridge flight.

The states go through the env's pipeline as far as the policy sees it: the camera's z-depth,
the person's box shaped closer (FILL_NEAR, as the env does with a detection), normalised to
[0, 1]. The open-ground cases fail on the old policy, whose band (rows 25–75 %, to 26.6°
below the horizon) read flat ground at 3–3.5 m and never flew fast.
"""
from __future__ import annotations

import collections
import math

import numpy as np
import pytest

from agent.env import (
    EnvConfig,
    ShapingRule,
    action_index,
    action_table,
    make_avoid_env,
    normalise_depth,
    scale_box,
    shape_depth,
)
from agent.policies import ReactiveConfig, ReactivePolicy
from agent.policies.reactive import ground_depth_m
from mission.runner import BridgeRunner
from sim_bridge.camera.camera import Camera, CameraConfig, euler_to_quaternion
from sim_bridge.world.spec import BoxSpec, PersonBehaviour, PersonSpec, StartPose, WorldSpec
from sim_bridge.world.world import World

CAM = Camera(CameraConfig(parallel=False))
MAX_DEPTH_M = EnvConfig().max_depth_m
FAST, SLOW = action_index("forward_fast"), action_index("forward_slow")
YAW_LEFT, YAW_RIGHT = action_index("yaw_left"), action_index("yaw_right")
UP, UP_LEFT, UP_RIGHT = (action_index(n) for n in ("up", "up_left", "up_right"))


def wall(oid: int, north_m: float, east_from_m: float, east_to_m: float,
         height_m: float = 4.0) -> BoxSpec:
    """A 0.3 m thick wall whose near face is ``north_m`` ahead of the origin, from east_from to
    east_to (m), on the ground."""
    return BoxSpec(oid, f"wall {oid}", (north_m + 0.15, 0.5 * (east_from_m + east_to_m),
                                        -0.5 * height_m),
                   (0.3, east_to_m - east_from_m, height_m))


def render_state(obstacles=(), altitude_m: float = 1.5, pitch_deg: float = 0.0,
                 person_ne_m: tuple[float, float] | None = None) -> np.ndarray:
    """The (84, 84) state at (0, 0, −altitude) facing north, pitched ``pitch_deg`` (+ nose up),
    over flat ground; a person standing at ``person_ne_m`` is shaped as the env shapes a
    detection (its true box, factor 0.5)."""
    person = (PersonSpec(behaviour=PersonBehaviour.NONE) if person_ne_m is None else
              PersonSpec(behaviour=PersonBehaviour.PATH, speed_mps=0.0, height_m=1.75,
                         waypoints_ne_m=(person_ne_m, (person_ne_m[0], person_ne_m[1] + 0.5))))
    spec = WorldSpec(name="scene", seed=0, obstacles=tuple(obstacles), person=person,
                     start=StartPose((0.0, 0.0, -altitude_m), 0.0))
    world = World(spec, seed=0)
    q = euler_to_quaternion(0.0, math.radians(pitch_deg), 0.0)
    frame = CAM.render(world, (0.0, 0.0, -altitude_m), q)
    depth = frame.depth_m
    if person_ne_m is not None:
        assert frame.person_box_rgb_px is not None, "the person is not in view"
        box = scale_box(frame.person_box_rgb_px, frame.rgb.shape[:2], depth.shape)
        depth = shape_depth(depth, box, 0.5, ShapingRule.FILL_NEAR)
    return normalise_depth(depth, MAX_DEPTH_M)


# ------------------------------------------------------------------ geometry
def test_ground_mask_rows_follow_the_camera_geometry():
    g = ground_depth_m(84, 84, ReactiveConfig())
    assert np.isinf(g[:35]).all() and np.isfinite(g[35:]).all()  # above row 35: no ground
    # the numbers of the docstring: rows 44, 51, 62 at 1.5 m with 10° of nose-down margin
    assert g[44] == pytest.approx(6.5, abs=0.05)
    assert g[51] == pytest.approx(3.8, abs=0.05)
    assert g[62] == pytest.approx(2.3, abs=0.05)
    level = render_state()
    for v in (44, 51, 62):  # the level camera's ground there is farther: masked
        assert level[v, 42] * MAX_DEPTH_M > g[v]


@pytest.mark.parametrize("altitude_m", [1.5, 2.4, 2.9])
@pytest.mark.parametrize("pitch_deg", [-15.0, -10.0, 0.0, 8.0])
def test_altitude_is_read_from_the_ground_whatever_the_pitch(altitude_m, pitch_deg):
    p = ReactivePolicy()
    assert p.altitude_m(render_state(altitude_m=altitude_m, pitch_deg=pitch_deg)) == \
        pytest.approx(altitude_m, abs=0.03)


# ------------------------------------------------------------------ decisions
@pytest.mark.parametrize("altitude_m, pitch_deg", [(2.45, 0.0), (2.9, 0.0), (2.45, -9.0),
                                                   (2.45, 8.0)])
def test_open_ground_at_cruise_altitude_flies_fast(altitude_m, pitch_deg):
    """Flat ground below the horizon, open sky above: nothing is in the way. (The old policy
    did not fly fast here: its band took the ground 4–5 m ahead for an obstacle.)"""
    p = ReactivePolicy()
    s = render_state(altitude_m=altitude_m, pitch_deg=pitch_deg)
    left, centre, right = p.clearances_m(s)
    assert min(left, centre, right) >= p.config.fast_clear_m
    assert p.act(s[None].repeat(4, 0), {}) == FAST


@pytest.mark.parametrize("pitch_deg", [0.0, -9.0, 8.0])
def test_open_ground_at_the_start_altitude_flies_fast_without_cruise(pitch_deg):
    """The same at 1.5 m, where the ground is nearest (the old policy turned here)."""
    p = ReactivePolicy(ReactiveConfig(cruise_altitude_m=0.0))
    assert p.act(render_state(altitude_m=1.5, pitch_deg=pitch_deg), {}) == FAST


def test_open_ground_below_cruise_altitude_climbs():
    p = ReactivePolicy()
    for altitude_m in (1.5, 2.0, 2.3):
        assert p.act(render_state(altitude_m=altitude_m), {}) == UP
    assert p.act(render_state(altitude_m=2.45), {}) == FAST


def test_a_distant_wall_is_flown_at_fast_then_slow():
    p = ReactivePolicy()
    far = render_state([wall(1, 8.0, -20.0, 20.0)], altitude_m=2.45)
    assert p.act(far, {}) == FAST
    near = render_state([wall(1, 4.5, -20.0, 20.0)], altitude_m=2.45)
    assert p.clearances_m(near)[1] == pytest.approx(4.5, abs=0.1)
    assert p.act(near, {}) == SLOW


@pytest.mark.parametrize("sign, turn", [(+1, YAW_LEFT), (-1, YAW_RIGHT)])
def test_a_wall_ahead_turns_toward_the_open_side(sign, turn):
    """A wall 2.5 m ahead over the centre and one side; the other side open."""
    p = ReactivePolicy()
    lo, hi = sorted((sign * -0.6, sign * 15.0))
    s = render_state([wall(1, 2.5, lo, hi)])
    left, centre, right = p.clearances_m(s)
    assert centre < p.config.slow_clear_m
    assert (left if turn == YAW_LEFT else right) >= p.config.fast_clear_m
    assert p.act(s, {}) == turn


def test_everything_near_climbs_while_turning_below_the_climb_limit():
    """A wall 1 m ahead across the whole view: climb while turning, the way it last turned;
    near the env's ceiling (above max_climb_altitude_m) only turn."""
    p = ReactivePolicy()
    s = render_state([wall(1, 1.0, -20.0, 20.0)])
    assert max(p.clearances_m(s)) < p.config.blocked_m
    assert p.act(s, {}) in (UP_LEFT, UP_RIGHT)
    p.act(render_state([wall(1, 2.5, -15.0, 0.6)]), {})  # a wall on the left: turn right
    assert p.act(s, {}) == UP_RIGHT
    # the wall hides the ground: the altitude is the last one seen (here 2.7 m, open ground)
    assert p.config.max_climb_altitude_m < 2.7 < EnvConfig().max_altitude_m
    assert p.act(render_state(altitude_m=2.7), {}) == FAST
    high = render_state([wall(1, 1.0, -20.0, 20.0)], altitude_m=2.7)
    assert p.altitude_m(high) is None and p.last_altitude_m == pytest.approx(2.7, abs=0.03)
    assert p.act(high, {}) == YAW_RIGHT


def test_a_person_ahead_is_avoided_though_mostly_below_the_horizon():
    """A 1.75 m person 5 m ahead at 1.5 m altitude spans rows 40–55: a band cut off above the
    ground would keep only its head. Shaped to 2.5 m, it is an obstacle to turn from."""
    p = ReactivePolicy()
    s = render_state(person_ne_m=(5.0, 0.0))
    assert p.clearances_m(s)[1] < p.config.slow_clear_m
    assert p.act(s, {}) in (YAW_LEFT, YAW_RIGHT)


# ------------------------------------------------------------------ through the bridge
FAST_SHARE_MIN = 0.35
"""Least share of forward_fast over the flight below. Measured 2026-12-22: 0.65 (450 steps,
all three episodes to the time limit; the rest forward_slow 0.12, the cruise climb 0.11,
turns 0.12). The old policy with its ground-blind band: 0.00 (it only turned)."""


def test_flies_fast_a_substantial_share_of_steps_in_the_simple_world(tmp_path):
    names = [a.name for a in action_table()]
    counts: collections.Counter = collections.Counter()
    with BridgeRunner("simple", log_path=tmp_path / "bridge.log") as br:
        env = make_avoid_env(br.url, config=EnvConfig(max_steps=150), detector="auto")
        try:
            policy = ReactivePolicy()
            for seed in range(3):
                obs, info = env.reset(seed=seed)
                while True:
                    a = policy.act(obs, info)
                    counts[names[a]] += 1
                    obs, _, term, trunc, info = env.step(a)
                    if term or trunc:
                        break
        finally:
            env.close()
    share = counts["forward_fast"] / sum(counts.values())
    assert share >= FAST_SHARE_MIN, dict(counts)
