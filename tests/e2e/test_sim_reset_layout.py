"""The sim reset's layout seed (p4): held-out obstacle layouts, not only held-out episodes.

The contract's encoding; the simulation rebuilding what it renders and collides with; through
a real bridge (``BridgeRunner``) and the real link: different layouts are different obstacles,
a layout flown again after others is the same episode, a reset without one keeps the layout;
``kestrel fly --worlds test`` flies (and records) the test set's world and layout seeds."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

import mavlink_contract as mc
from agent.env import EnvConfig, KestrelAvoidEnv
from agent.learn import world_seeds
from agent.link import ClockMode, LinkConfig, StartState, Stream, VelocitySetpoint
from agent.link.mavlink_link import MavlinkLink
from mission.runner import BridgeRunner
from sim_bridge.mavlink_io.commands import execute
from sim_bridge.simulation import Simulation, SimulationConfig
from sim_bridge.world import builtin_world

NAN = float("nan")
BRIDGE_SEED = 0
"""The bridge's own seed: its starting layout."""
WORLD_SEED = 5
"""The episode (world seed) every reset below names."""


# --------------------------------------------------------------------------- the contract
def test_layout_seed_is_p4_and_decodes_to_what_was_encoded():
    p = mc.encode_sim_reset(3, StartState.HOVER_OFFBOARD, 2, layout=12_000_001)
    assert len(p) == 7 and p[3] == 12_000_001.0 and all(math.isnan(v) for v in p[4:])
    got = mc.decode_sim_reset(p)
    assert got == (3, StartState.HOVER_OFFBOARD, 2, 12_000_001) and got.layout == 12_000_001
    assert math.isnan(mc.encode_sim_reset(3)[3])  # no layout: NaN, keep the current one
    assert mc.decode_sim_reset(mc.encode_sim_reset(3)).layout is None
    assert mc.decode_sim_reset([1.0, 1.0, NAN, -1.0, NAN, NAN, NAN]).layout is None
    assert mc.decode_sim_reset([1.0, 1.0, NAN, 0.0, NAN, NAN, NAN]).layout == 0
    assert mc.decode_sim_reset(mc.encode_sim_reset(layout=mc.MAX_SEED)).layout == mc.MAX_SEED
    assert mc.SimResetRequest(1, StartState.GROUND, None).layout is None  # appended, optional


@pytest.mark.parametrize("p4", [1.5, 2.0 ** 31, math.inf])
def test_a_layout_seed_that_is_not_an_integer_in_range_is_refused(p4):
    with pytest.raises(mc.SimResetParamError, match="Sim reset: layout must be an integer"):
        mc.decode_sim_reset([1.0, 1.0, NAN, p4, NAN, NAN, NAN])
    sim = Simulation(SimulationConfig(world="empty", seed=0))
    reply = execute(sim, None, mc.SIM_RESET_COMMAND, [1.0, 1.0, NAN, p4, NAN, NAN, NAN])
    assert reply.outcome.result is mc.CommandResult.DENIED and not reply.was_reset
    assert reply.outcome.text == "Sim reset: layout must be an integer"


@pytest.mark.parametrize("layout", [-1, mc.MAX_SEED + 1, 2.0, "3"])
def test_encoding_refuses_a_layout_the_command_cannot_carry(layout):
    with pytest.raises(ValueError, match="layout"):
        mc.encode_sim_reset(1, layout=layout)


# --------------------------------------------------------------------------- in process
def test_a_layout_reset_renders_and_collides_with_that_layout():
    """Simulation.reset(layout=L) on a simulation built for seed 0 is the simulation built for
    seed L: its spec, what the camera renders (it caches the packed scene), what it collides
    with and the geofence."""
    sim = Simulation(SimulationConfig(world="simple", seed=BRIDGE_SEED))
    first = sim.world
    sim.render()  # the camera packs layout 0's obstacles
    assert sim.reset(WORLD_SEED, StartState.HOVER_OFFBOARD, layout=7) == WORLD_SEED
    assert sim.world is not first and sim.world.spec == builtin_world("simple", 7)
    assert sim.world.spec.obstacles != first.spec.obstacles
    ref = Simulation(SimulationConfig(world="simple", seed=7))
    ref.reset(WORLD_SEED, StartState.HOVER_OFFBOARD)
    assert np.array_equal(sim.state.position_ned_m, ref.state.position_ned_m)
    assert np.array_equal(sim.render().depth_m, ref.render().depth_m)
    assert sim.params["GF_MAX_HOR_DIST"] == ref.params["GF_MAX_HOR_DIST"]
    for o in ref.world.spec.obstacles[:3]:  # inside each of layout 7's first obstacles
        c = getattr(o, "center_ned_m", None) or (*o.center_ne_m, -o.bottom_m - 0.5)
        hit = sim.world.collide_static(c, 0.25)
        assert hit is not None and hit.id == o.id
    same = sim.world
    sim.reset(WORLD_SEED + 1, StartState.HOVER_OFFBOARD, layout=7)  # the current layout
    sim.reset(WORLD_SEED + 2, StartState.HOVER_OFFBOARD)  # none: keep it
    assert sim.world is same and sim.world.spec.seed == 7


# --------------------------------------------------------------------------- real bridge
@pytest.fixture(scope="module")
def layout_bridge(tmp_path_factory):
    with BridgeRunner("simple", seed=BRIDGE_SEED,
                      log_path=tmp_path_factory.mktemp("b") / "bridge.log") as br:
        yield br


def _first_and_steps(link, layout=None, n_steps: int = 3):
    """A reset into WORLD_SEED (with ``layout``, if given) and ``n_steps`` steps of the same
    setpoint: [(position, depth)] of the first observation and each step."""
    kw = {} if layout is None else {"layout": layout}
    r = link.sim_reset(seed=WORLD_SEED, start_state=StartState.HOVER_OFFBOARD, **kw)
    assert r.seed == WORLD_SEED
    out = []
    for k in range(n_steps + 1):
        lp = r.telemetry.local
        out.append(((lp.x_m, lp.y_m, lp.z_m), r.frame(Stream.DEPTH).image.copy()))
        if k < n_steps:
            r = link.step(VelocitySetpoint.body(1.0, 0.0, 0.0, 0.2))
    return out


def _same(a, b) -> bool:
    return all(pa == pb and np.array_equal(da, db) for (pa, da), (pb, db) in zip(a, b))


@pytest.mark.timeout(120)
def test_through_the_bridge_layouts_differ_repeat_exactly_and_stay(layout_bridge):
    link = MavlinkLink(LinkConfig(url=layout_bridge.url, clock=ClockMode.LOCKSTEP,
                                    step_timeout_s=10.0))
    try:
        link.connect(timeout_s=60.0)
        own = _first_and_steps(link)  # the bridge's own layout (its --seed)
        a = _first_and_steps(link, layout=101)
        b = _first_and_steps(link, layout=202)
        kept = _first_and_steps(link)  # no layout: 202 stays
        a_again = _first_and_steps(link, layout=101)  # after 0, 101, 202, 202
        own_again = _first_and_steps(link, layout=BRIDGE_SEED)
    finally:
        link.close()
    assert not np.array_equal(a[0][1], b[0][1]) and not np.array_equal(a[0][1], own[0][1])
    assert _same(kept, b) and not _same(kept, own)
    assert _same(a_again, a)
    assert _same(own_again, own)
    # what the bridge flew in layout 101 is layout 101's obstacles: the start it drew among
    # them and the depth it rendered are those of a simulation built for seed 101
    ref = Simulation(SimulationConfig(world="simple", seed=101))
    ref.reset(WORLD_SEED, StartState.HOVER_OFFBOARD)
    assert np.allclose(a[0][0], ref.state.position_ned_m, atol=1e-3)
    depth = ref.render().depth_m
    assert np.mean(np.abs(a[0][1] - depth) < 0.01) > 0.99  # mm PNG units, 1-thread render
    other = Simulation(SimulationConfig(world="simple", seed=202))
    other.reset(WORLD_SEED, StartState.HOVER_OFFBOARD)
    assert np.mean(np.abs(b[0][1] - other.render().depth_m) < 0.01) > 0.99


@pytest.mark.timeout(120)
def test_the_env_passes_its_layout_option_and_reports_it(layout_bridge):
    env = KestrelAvoidEnv(layout_bridge.url, config=EnvConfig(max_steps=3), detector=False)
    try:
        obs_a, info = env.reset(seed=WORLD_SEED, options={"layout": 101})
        assert info["layout_seed"] == 101 and info["world_seed"] == WORLD_SEED
        _, _, _, _, info = env.step(0)
        assert info["layout_seed"] == 101
        obs_b, info = env.reset(seed=WORLD_SEED, options={"layout": 202})
        assert info["layout_seed"] == 202 and not np.array_equal(obs_a, obs_b)
        obs_kept, info = env.reset(seed=WORLD_SEED)
        assert info["layout_seed"] is None and np.array_equal(obs_kept, obs_b)
        obs_a2, _ = env.reset(seed=WORLD_SEED, options={"layout": 101, "episode": 9})
        assert np.array_equal(obs_a2, obs_a)
    finally:
        env.close()


# --------------------------------------------------------------------------- kestrel fly
@pytest.mark.timeout(180)
def test_fly_worlds_test_flies_and_records_the_test_world_and_layout_seeds(tmp_path):
    from mission import fly
    out = tmp_path / "o"
    assert fly.main(["--quiet", "--no-detector", "--policy", "random", "--episodes", "2",
                     "--max-steps", "3", "--worlds", "test", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    want = [str(world_seeds.test_world_seed(0)), str(world_seeds.test_world_seed(1))]
    assert [r["world_seed"] for r in rows] == want == ["12000000", "12000001"]
    assert [r["layout_seed"] for r in rows] == want
    s = json.loads((out / "summary.json").read_text())
    assert s["worlds"] == "test" and s["episodes"] == 2 and s["complete"]
    prov = s["provenance"]  # where the result came from and what it cost
    assert prov["cpu_count"] >= 1 and prov["wall_s"] > 0 and "numpy" in prov["libraries"]
