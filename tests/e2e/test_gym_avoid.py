"""``gymnasium.make("Kestrel/Avoid-v0")``: the env starts its own bridge and stops it on close,
passes gymnasium's checker, vectorises with one bridge per sub-env, takes ``url=`` for a
vehicle someone else runs, and Stable-Baselines3's DQN learns through it
(``examples/sb3_dqn.py`` runs too)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agent.env  # noqa: F401 - registers Kestrel/Avoid-v0
from agent.env import AVOID_ID, EpisodeStatus
from mission.runner import BridgeRunner

ROOT = Path(__file__).resolve().parents[2]


def _bridge_of(env: gym.Env):
    return env.get_wrapper_attr("bridge")


def test_the_id_is_registered_with_agent_env():
    assert AVOID_ID == "Kestrel/Avoid-v0" and AVOID_ID in gym.registry
    assert gym.spec(AVOID_ID).entry_point == "mission.gym_avoid:make_avoid"


@pytest.mark.timeout(240)
def test_make_starts_a_bridge_passes_check_env_and_close_stops_it():
    env = gym.make(AVOID_ID, world="empty", seed=3, detector=False)
    bridge = _bridge_of(env)
    proc = bridge.proc
    try:
        assert proc.poll() is None and bridge.url.startswith("udpout:127.0.0.1:")
        assert env.observation_space.shape == (4, 84, 84)
        assert env.observation_space.dtype == np.float32 and env.action_space.n == 10
        check_env(env.unwrapped, skip_render_check=True)  # the checker's own reset/step rules
        obs, info = env.reset(seed=5)
        assert obs.shape == (4, 84, 84) and info["world_seed"] == 5
        obs, reward, terminated, truncated, info = env.step(0)
        assert isinstance(info["status"], EpisodeStatus) and np.isfinite(reward)
        assert env.observation_space.contains(obs)
    finally:
        env.close()
    assert proc.poll() is not None, "env.close() left the bridge running"
    env.close()  # twice is harmless


@pytest.mark.timeout(240)
def test_url_connects_to_a_running_vehicle_and_leaves_it_running(tmp_path):
    with BridgeRunner("empty", log_path=tmp_path / "bridge.log") as br:
        env = gym.make(AVOID_ID, url=br.url, detector=False)
        with pytest.raises(AttributeError):
            env.get_wrapper_attr("bridge")  # it started none
        obs, _ = env.reset(seed=2)
        assert obs.shape == (4, 84, 84)
        env.close()
        assert br.alive()


@pytest.mark.timeout(300)
def test_a_vector_env_has_one_bridge_per_sub_env_on_distinct_ports():
    venv = gym.make_vec(AVOID_ID, num_envs=2, vectorization_mode="sync", world="empty",
                        seed=0, detector=False)
    try:
        assert isinstance(venv, gym.vector.SyncVectorEnv)
        bridges = [_bridge_of(e) for e in venv.envs]
        procs = [b.proc for b in bridges]
        assert len({b.port for b in bridges}) == 2 and all(p.poll() is None for p in procs)
        obs, info = venv.reset(seed=10)
        assert obs.shape == (2, 4, 84, 84)
        assert list(info["world_seed"]) == [10, 11]  # gymnasium: sub-env i gets seed + i
        obs, reward, terminated, truncated, info = venv.step(np.array([0, 5]))
        assert obs.shape == (2, 4, 84, 84) and reward.shape == (2,)
    finally:
        venv.close()
    assert all(p.poll() is not None for p in procs)


@pytest.mark.timeout(300)
def test_sb3_dqn_learns_through_gymnasium_make():
    sb3 = pytest.importorskip("stable_baselines3")
    env = gym.make(AVOID_ID, world="simple", seed=0, detector=False)
    try:
        model = sb3.DQN("CnnPolicy", env, buffer_size=500, learning_starts=100, train_freq=4,
                        policy_kwargs={"normalize_images": False}, seed=0, device="cpu")
        before = [p.detach().clone() for p in model.q_net.parameters()]
        model.learn(total_timesteps=200)
        assert model.num_timesteps == 200 and model._n_updates >= 20
        after = list(model.q_net.parameters())
        assert any(not np.allclose(a.detach().numpy(), b.numpy())
                   for a, b in zip(after, before)), "no weight moved"
    finally:
        env.close()


@pytest.mark.timeout(400)
def test_the_sb3_example_runs(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "sb3_dqn.py"), "200"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=380)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    last = p.stdout.strip().splitlines()[-1]
    assert last.startswith("trained 200 steps (") and "greedy return" in last, last
