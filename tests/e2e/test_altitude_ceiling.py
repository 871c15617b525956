"""The env's altitude ceiling (EnvConfig.max_altitude_m): low enough that climbing over the
built-in worlds' obstacles is not a way around them, and enforced through the real bridge on
the simulated clock."""
from __future__ import annotations

import pytest

from agent.env import EnvConfig, EpisodeStatus, KestrelAvoidEnv, action_index, action_table
from mission.runner import BridgeRunner
from sim_bridge.world.builtin import builtin_world
from sim_bridge.world.spec import BoxSpec, CylinderSpec, SphereSpec

COLLISION_RADIUS_M = 0.25
"""The bridge's default KS_COLL_RADIUS: the vehicle clears an obstacle only this far above it."""
START_ALTITUDE_M = 1.5
"""The built-in worlds' start altitude above home."""


def _tops_m(world: str, seed: int) -> dict[str, float]:
    """Top (m above ground) of each obstacle of a built-in world, a tree's crown and trunk as
    one, keyed by name ('block 3', 'tree 7', 'fence …')."""
    tops: dict[str, float] = {}
    for o in builtin_world(world, seed).obstacles:
        name = o.name.replace(" trunk", "").replace(" crown", "")
        if isinstance(o, BoxSpec):
            top = -o.center_ned_m[2] + o.size_m[2] / 2.0
        elif isinstance(o, CylinderSpec):
            top = o.bottom_m + o.height_m
        else:
            assert isinstance(o, SphereSpec)
            top = -o.center_ned_m[2] + o.radius_m
        tops[name] = max(tops.get(name, 0.0), top)
    return tops


def test_default_ceiling_keeps_the_tall_obstacles_in_the_way():
    ceiling = EnvConfig().max_altitude_m
    assert 0 < ceiling
    clear_below = ceiling - COLLISION_RADIUS_M  # only obstacles lower than this can be overflown
    must_block = {"simple": ("block", "fence"), "complex": ("tree", "pole", "fence")}
    for world, kinds in must_block.items():
        for seed in range(30):
            for name, top in _tops_m(world, seed).items():
                if name.split()[0].lower() in kinds:
                    assert top >= clear_below, (world, seed, name, top, ceiling)
    # room to fly: above the start altitude, over the tallest person (1.9 m) with the sphere
    assert ceiling > START_ALTITUDE_M + 1.0
    assert ceiling - COLLISION_RADIUS_M > 1.9 + 0.5


@pytest.fixture(scope="module")
def empty_bridge(tmp_path_factory):
    """The empty world: no obstacles, no geofence, start 1.5 m up."""
    with BridgeRunner("empty", log_path=tmp_path_factory.mktemp("ceil") / "bridge.log") as br:
        yield br


def test_climbing_ends_the_episode_out_of_bounds_at_the_ceiling(empty_bridge):
    cfg = EnvConfig(max_steps=80)  # the default ceiling: 16 s of sim time to reach it
    ceiling = cfg.max_altitude_m
    up = action_table()[action_index("up")]
    climb_m_s = -up.down_m_s  # 0.3 m/s
    env = KestrelAvoidEnv(empty_bridge.url, config=cfg, detector=False)
    try:
        _, info = env.reset(seed=0)
        assert -info["position_ned_m"][2] == pytest.approx(START_ALTITUDE_M, abs=0.05)
        altitudes = []
        for _ in range(cfg.max_steps):
            _, r, term, trunc, info = env.step(action_index("up"))
            altitudes.append(-info["position_ned_m"][2])
            if term or trunc:
                break
        assert info["status"] is EpisodeStatus.OUT_OF_BOUNDS, (info["status"], altitudes[-3:])
        assert term and not trunc and r == cfg.out_of_bounds_reward
        # it ends on the first step above the ceiling, not before and not much after
        assert altitudes[-1] > ceiling >= max(altitudes[:-1])
        assert altitudes[-1] < ceiling + climb_m_s * cfg.step_s + 0.05
        # on the simulated clock: the climb at 0.3 m/s from 1.5 m, plus the controller's lag
        t_expect = (ceiling - START_ALTITUDE_M) / climb_m_s
        assert t_expect <= info["sim_time_s"] <= t_expect + 1.5, info["sim_time_s"]
    finally:
        env.close()
