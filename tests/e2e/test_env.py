"""KestrelAvoidEnv (one state per step) and make_avoid_env (the frame-stacked env) through
the real bridge (``python -m sim_bridge`` via BridgeRunner) and the real link, plus unit
tests of the shaping / reward / action functions. The stack wrapper, the config checks
against the vehicle and the detector errors: tests/e2e/test_env_stack.py."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agent.env import (ActionTable, EnvConfig, EpisodeStatus, KestrelAvoidEnv, ShapingRule,
                       action_index, action_table, box_features, forward_speed,
                       make_avoid_env, normalise_depth, scale_box, shape_depth, step_reward)
from agent.env.shaping import NO_BOX
from agent.policies import RandomPolicy, ReactivePolicy
from mission.runner import BridgeRunner
from sim_bridge.camera.camera import Camera, CameraConfig, euler_to_quaternion

WALL_WORLD = """
name = "wall_ahead"
[start]
position_ned_m = [0.0, 0.0, -1.5]
yaw_deg = 0.0
randomize = false
[[obstacles]]
kind = "wall"
name = "wall"
from_ne_m = [4.0, -6.0]
to_ne_m = [4.0, 6.0]
height_m = 4.0
thickness_m = 0.3
"""

PERSON_NE_M = (7.0, 2.0)
"""Where PERSON_WORLD's person stands (north, east m): 7 m ahead, 2 m right of the start."""
PERSON_HEIGHT_M = 1.75
PERSON_WORLD = f"""
name = "person_ahead"
[start]
position_ned_m = [0.0, 0.0, -1.5]
yaw_deg = 0.0
randomize = false
[lighting]
vary = false
[person]
behaviour = "path"
speed_mps = 0.0
height_m = {PERSON_HEIGHT_M}
waypoints_ne_m = [[{PERSON_NE_M[0]}, {PERSON_NE_M[1]}], [{PERSON_NE_M[0]}, {PERSON_NE_M[1] + 0.5}]]
"""


@dataclass
class _Det:
    box_px: tuple
    score: float = 0.9


class FixedDetector:
    """Always 'detects' the same box (RGB pixels)."""

    def __init__(self, box) -> None:
        self.box = box

    def detect_best(self, rgb):
        return _Det(self.box)


@pytest.fixture(scope="module")
def simple_bridge(tmp_path_factory):
    with BridgeRunner("simple", log_path=tmp_path_factory.mktemp("b") / "bridge.log") as br:
        yield br


def _world_bridge(tmp_path_factory, name: str, world_toml: str):
    """A bridge flying the world file ``world_toml`` (written to a fresh folder)."""
    d = tmp_path_factory.mktemp(name)
    (d / f"{name}.toml").write_text(world_toml)
    with BridgeRunner(str(d / f"{name}.toml"), log_path=d / "bridge.log") as br:
        yield br


@pytest.fixture(scope="module")
def person_bridge(tmp_path_factory):
    """A world with nothing but a person standing still at PERSON_NE_M."""
    yield from _world_bridge(tmp_path_factory, "person", PERSON_WORLD)


@pytest.fixture(scope="module")
def wall_bridge(tmp_path_factory):
    yield from _world_bridge(tmp_path_factory, "wall", WALL_WORLD)


# ------------------------------------------------------------------ unit: functions
def test_action_table_has_ten_forward_facing_actions():
    for kind in ActionTable:
        acts = action_table(kind)
        assert len(acts) == 10 and len({a.name for a in acts}) == 10
        assert all(a.forward_m_s > 0 for a in acts)
        assert {round(abs(a.yaw_rate_rad_s), 6) for a in acts} == {0.0, round(math.pi / 6, 6)}
    a = action_table()
    assert (a[0].forward_m_s, a[1].forward_m_s) == (1.2, 0.6)
    assert a[action_index("up")].down_m_s < 0 < a[action_index("down_right")].down_m_s
    assert a[action_index("yaw_left")].yaw_rate_rad_s < 0 < a[action_index("yaw_right")].yaw_rate_rad_s


def test_box_features():
    hw = (256, 256)
    assert box_features(None, hw) == NO_BOX
    small = box_features((118, 108, 138, 148), hw)  # centred, small
    large = box_features((78, 28, 178, 228), hw)  # centred, large
    assert small.bb_distance == pytest.approx(0.0, abs=0.01)
    assert large.bb_distance == pytest.approx(0.0, abs=0.01)
    assert large.bb_penalty > small.bb_penalty > 0
    corner = box_features((0, 0, 10, 10), hw)
    assert corner.bb_distance > 0.9
    assert box_features((0, 0, 256, 256), hw).bb_penalty == pytest.approx(1.0)


def test_shaping_makes_the_box_closer_and_normalises():
    depth = np.full((84, 84), 10.0, np.float32)
    depth[30:60, 35:50] = 8.0  # the person
    box_d = scale_box((100, 80, 160, 200), (256, 256), (84, 84))
    for rule in ShapingRule:
        shaped = shape_depth(depth, box_d, 0.5, rule)
        x0, y0, x1, y1 = (int(v) for v in box_d)
        assert shaped[y0 + 1:y1 - 1, x0 + 1:x1 - 1].max() <= 5.0 + 1e-5
        assert shaped[0, 0] == 10.0 and shaped[83, 83] == 10.0
    assert np.array_equal(shape_depth(depth, None, 0.5), depth)
    s = normalise_depth(np.array([[0.0, 10.0], [20.0, 50.0]], np.float32), 20.0, (2, 2))
    assert s.dtype == np.float32 and s.tolist() == [[0.0, 0.5], [1.0, 1.0]]
    assert normalise_depth(np.full((100, 120), np.nan, np.float32), 20.0).shape == (84, 84)


def test_reward_terms():
    assert forward_speed(1.0, 0.0, 0.0) == pytest.approx(1.0)
    assert forward_speed(0.0, 1.0, 0.0) == pytest.approx(0.0, abs=1e-9)  # sideways: ψ = 90°
    assert forward_speed(-1.0, 0.0, 0.0) == pytest.approx(-1.0)
    assert forward_speed(float("nan"), 0, 0) == 0.0
    near = box_features((28, 0, 228, 256), (256, 256))
    far = box_features((120, 110, 136, 146), (256, 256))
    r_near = step_reward(1.2, 0, 0, near, 0.2, 0.1, 0.5)
    r_far = step_reward(1.2, 0, 0, far, 0.2, 0.1, 0.5)
    assert r_far.progress == pytest.approx(0.24)
    assert r_near.total < r_far.total < 0.24 + 1e-9


def test_reactive_policy_turns_toward_the_open_side():
    p = ReactivePolicy()
    clear = np.ones((4, 84, 84), np.float32)
    assert p.act(clear, {}) == action_index("forward_fast")
    blocked = clear.copy()
    blocked[-1, :, 28:84] = 0.05  # centre and right blocked at 1 m, left open
    assert p.act(blocked, {}) == action_index("yaw_left")
    assert p.act(blocked[-1], {}) == action_index("yaw_left")  # one state (H, W) works too
    stale = blocked.copy()
    stale[-1] = 1.0  # only the newest state counts
    assert p.act(stale, {}) == action_index("forward_fast")
    assert 0 <= RandomPolicy(seed=1).act(clear, {}) < 10


# ------------------------------------------------------------------ through the bridge
def test_check_env_passes(simple_bridge):
    env = KestrelAvoidEnv(simple_bridge.url, config=EnvConfig(max_steps=50), detector=False)
    try:
        check_env(env, skip_render_check=True)
        assert env.observation_space.shape == (84, 84)
        obs, info = env.reset(seed=2)
        assert obs.shape == (84, 84) and obs.dtype == np.float32
        assert 0.0 <= obs.min() and obs.max() <= 1.0
        assert info["status"] is EpisodeStatus.RUNNING
    finally:
        env.close()


def test_same_seed_same_observations_and_time_limit(simple_bridge):
    env = make_avoid_env(simple_bridge.url, config=EnvConfig(max_steps=6), detector=False)
    try:
        runs = []
        for _ in range(2):
            obs, info = env.reset(seed=7)
            seq = [obs]
            pol = RandomPolicy(seed=3)
            for k in range(6):
                obs, r, term, trunc, info = env.step(pol.act(obs, info))
                assert obs.shape == (4, 84, 84)
                seq.append(obs)
                assert not term
                assert trunc == (k == 5)
            assert info["status"] is EpisodeStatus.TIME_LIMIT
            assert info["sim_time_s"] == pytest.approx(1.2)
            for key in ("bb_distance", "bb_penalty", "detection_box_px", "position_ned_m",
                        "link", "timing_s"):
                assert key in info
            runs.append(seq)
        for a, b in zip(*runs):
            assert np.array_equal(a, b)
        other, _ = env.reset(seed=8)
        assert not np.array_equal(other, runs[0][0])
    finally:
        env.close()


def test_injected_detector_shapes_depth_and_feeds_the_reward(simple_bridge):
    box = (49, 18, 111, 142)  # centred, large (RGB 160x160)
    cfg = EnvConfig(max_steps=5)
    # one client at a time: the bridge's endpoint latches its partner (docs/mavlink.md)
    plain = KestrelAvoidEnv(simple_bridge.url, config=cfg, detector=False)
    try:
        obs_p, _ = plain.reset(seed=4)
        _, r_p, *_ = plain.step(1)
    finally:
        plain.close()
    env = KestrelAvoidEnv(simple_bridge.url, config=cfg, detector=FixedDetector(box))
    try:
        obs, info = env.reset(seed=4)
        obs2, r, term, trunc, info = env.step(1)
        assert info["bb_distance"] == pytest.approx(0.0, abs=0.01)
        assert info["bb_penalty"] > 0.5 and info["detection_box_px"] == box
        assert r == pytest.approx(r_p - cfg.rho_bb * info["bb_penalty"]
                                  + cfg.lambda_bb * info["bb_distance"], abs=1e-6)
        assert obs[20:60, 35:50].mean() < obs_p[20:60, 35:50].mean()
    finally:
        env.close()


def test_flying_into_a_wall_is_a_collision(wall_bridge):
    env = KestrelAvoidEnv(wall_bridge.url, config=EnvConfig(max_steps=60), detector=False)
    try:
        env.reset(seed=0)
        for _ in range(60):
            obs, r, term, trunc, info = env.step(action_index("forward_fast"))
            if term or trunc:
                break
        assert info["status"] is EpisodeStatus.COLLISION
        assert term and not trunc and r == -10.0
        assert info["collision_id"] == 1
    finally:
        env.close()


def test_geofence_out_of_bounds(wall_bridge):
    cfg = EnvConfig(max_steps=60, geofence_radius_m=1.5)
    env = KestrelAvoidEnv(wall_bridge.url, config=cfg, detector=False)
    try:
        env.reset(seed=0)
        for _ in range(60):
            obs, r, term, trunc, info = env.step(action_index("forward_fast"))
            if term or trunc:
                break
        assert info["status"] is EpisodeStatus.OUT_OF_BOUNDS and term
        assert math.hypot(*info["position_ned_m"][:2]) > 1.5
    finally:
        env.close()


def test_link_lost_ends_the_episode_without_hanging():
    cfg = EnvConfig(max_steps=100, step_timeout_s=1.5)
    logs = []
    with BridgeRunner("empty") as br:  # no log_path: a temp log per launch, removed on stop
        logs.append(br.log_path)
        assert br.log_path.exists()
        env = make_avoid_env(br.url, config=cfg, detector=False)
        try:
            obs, _ = env.reset(seed=0)
            for _ in range(3):
                obs, *_ = env.step(0)
            br.kill()
            lost, r, term, trunc, info = env.step(0)
            assert info["status"] is EpisodeStatus.LINK_LOST
            # ended by the step's own timeout, named (a hang is pytest-timeout's to catch)
            assert "within 1.5 s (step_timeout_s)" in info["error"]["message"]
            assert trunc and not term and r == 0.0 and lost.shape == (4, 84, 84)
            # no new frame: the newest state is repeated, like a dropped depth frame
            assert np.array_equal(lost[:3], obs[1:]) and np.array_equal(lost[3], obs[3])
        finally:
            env.close()
        # as kestrel fly and the trainer do: close the lost link, restart, connect anew (a
        # link still sending would be latched as the new bridge's partner before the probe)
        assert br.ensure_running() and br.restarts == 1
        logs.append(br.log_path)
        env = make_avoid_env(br.url, config=cfg, detector=False)
        try:
            env.reset(seed=0)
            _, _, _, _, info = env.step(0)
            assert info["status"] is not EpisodeStatus.LINK_LOST
        finally:
            env.close()
    assert not any(p.exists() for p in logs), logs  # nothing left in the temp folder


def _person_pixels(info) -> tuple[float, float, float]:
    """Ground truth from the simulator's camera model: (u of the person's axis, v of its
    head, v of its feet) in RGB pixels, for the vehicle pose in ``info`` (level attitude:
    roll and pitch are not in info; they are ~0 hovering and small while turning)."""
    cam = Camera(CameraConfig())  # the bridge's default camera: 160x160 RGB, 90° HFOV
    q = euler_to_quaternion(0.0, 0.0, info["yaw_rad"])
    n, e = PERSON_NE_M
    u, v_feet, _ = cam.project((n, e, 0.0), info["position_ned_m"], q)
    _, v_head, _ = cam.project((n, e, -PERSON_HEIGHT_M), info["position_ned_m"], q)
    return u, v_head, v_feet


def test_real_detector_finds_the_person_where_the_world_put_them(person_bridge):
    """The trained detector in the loop: at reset (hovering level) its box is on the person's
    projected pixels; yawing right sweeps the person from the right of the image to the
    left, and the box follows the projection (horizontal only: a turn rolls and pitches the
    vehicle, which moves the image vertically)."""
    env = KestrelAvoidEnv(person_bridge.url, config=EnvConfig(max_steps=20))
    try:
        obs, info = env.reset(seed=1)
        u, v_head, v_feet = _person_pixels(info)
        assert u > 95  # the world put the person right of the image centre (80)
        x0, y0, x1, y1 = info["detection_box_px"]
        assert abs(0.5 * (x0 + x1) - u) < 3.0
        assert abs(y0 - v_head) < 5.0 and abs(y1 - v_feet) < 5.0
        assert info["bb_penalty"] > 0 and info["bb_distance"] > 0
        found, sides = 0, set()
        for _ in range(9):  # 9 × 0.2 s × 30°/s: the person ends up ~40° left of the heading
            obs, r, term, trunc, info = env.step(action_index("yaw_right"))
            assert not (term or trunc)
            u, _, _ = _person_pixels(info)
            if info["detection_box_px"] is not None:
                x0, _, x1, _ = info["detection_box_px"]
                assert abs(0.5 * (x0 + x1) - u) < 6.0, (info["detection_box_px"], u)
                found += 1
                sides.add("right" if u > 80 else "left")
        assert found >= 7 and sides == {"left", "right"}
    finally:
        env.close()


def _bearing_column(info, width_px: int = 160, hfov_deg: float = 90.0) -> float:
    """The image column (RGB pixels) of the person's standing axis from its bearing relative
    to the vehicle's heading (pinhole: u = cx + f·tan(bearing), f = (W/2)/tan(HFOV/2)), from
    the vehicle's own telemetry in ``info`` (NED position, yaw); right of the heading > cx."""
    n, e, _ = info["position_ned_m"]
    bearing = math.atan2(PERSON_NE_M[1] - e, PERSON_NE_M[0] - n) - info["yaw_rad"]
    bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
    f = 0.5 * width_px / math.tan(math.radians(hfov_deg) / 2)
    return 0.5 * width_px + f * math.tan(bearing)


def test_closer_person_is_a_larger_box_on_the_bearing_side(person_bridge):
    """Flying straight at the person's side of the world: the real detector's box stays on
    the column the person's bearing gives (right of centre: the world put them 2 m right),
    it grows as the range shrinks (height ~ 1/range), and BB_penalty grows with it while
    BB_distance grows as the bearing opens."""
    env = KestrelAvoidEnv(person_bridge.url, config=EnvConfig(max_steps=20))
    try:
        _, info = env.reset(seed=1)
        seen = []
        for _ in range(12):  # 12 × 0.2 s at up to 1.2 m/s: from ~7.3 m to ~4.7 m range
            _, _, term, trunc, info = env.step(action_index("forward_fast"))
            assert not (term or trunc), info["status"]
            box = info["detection_box_px"]
            if box is None:  # a frame may be missed while the vehicle pitches to accelerate
                continue
            u = _bearing_column(info)
            assert u > 90 and abs(0.5 * (box[0] + box[2]) - u) < 5.0, (box, u)
            n, e, _ = info["position_ned_m"]
            seen.append((math.hypot(PERSON_NE_M[0] - n, PERSON_NE_M[1] - e), box[3] - box[1],
                         info["bb_penalty"], info["bb_distance"]))
        assert len(seen) >= 10, f"the person in front was detected in {len(seen)} of 12 frames"
        (r0, h0, p0, d0), (r1, h1, p1, d1) = seen[0], seen[-1]
        assert r1 < r0 - 1.5, seen  # it did get closer
        assert h1 * r1 == pytest.approx(h0 * r0, rel=0.2), seen  # height ∝ 1/range
        assert p1 > p0 * (r0 / r1) * 0.8 and d1 > d0, seen
    finally:
        env.close()
