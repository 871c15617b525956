"""``agent.env.EpisodeRunner`` through real parts: a lockstep bridge process that dies in the
middle of an episode is restarted by the recover callback, the episode ends LINK_LOST marked
``vehicle_restarted``, and the next episode flies on the new bridge."""
from __future__ import annotations

from agent.env import EnvConfig, EpisodeEnd, EpisodeRunner, make_avoid_env
from mission.runner import BridgeRunner


def test_a_bridge_that_dies_mid_episode_is_restarted_and_the_next_episode_flies(tmp_path):
    cfg = EnvConfig(max_steps=6, step_timeout_s=2.0)
    with BridgeRunner("empty", seed=0, log_path=tmp_path / "bridge.log") as bridge:
        runner = EpisodeRunner(lambda: make_avoid_env(bridge.url, config=cfg, detector=False),
                               bridge.ensure_running)
        try:
            def act(obs, info):
                if info["step"] == 3:
                    bridge.kill()  # a crash between two steps
                return 0
            lost = runner.run(act, 5, options={"episode": 0})
            assert lost.end is EpisodeEnd.LINK_LOST and lost.status == "link_lost"
            assert lost.vehicle_restarted and bridge.restarts == 1 and bridge.alive()
            assert lost.steps == 4 and lost.world_seed == 5  # the 4th step found no bridge
            assert lost.link_counters["frames_ok"] > 0
            ok = runner.run(lambda obs, info: 0, 6, options={"episode": 1})
            assert ok.end is EpisodeEnd.TRUNCATED and ok.status == "time_limit", ok
            assert ok.steps == 6 and not ok.vehicle_restarted and ok.world_seed == 6
            total = runner.link_totals()
            assert total["frames_ok"] == lost.link_counters["frames_ok"] + \
                ok.link_counters["frames_ok"]
        finally:
            runner.close()
