"""Stable-Baselines3's DQN on Kestrel/Avoid-v0: the env starts its own lockstep bridge and
stops it on close. ``python examples/sb3_dqn.py [STEPS]`` (default 5,000: a few minutes)."""
import sys

import gymnasium as gym
from stable_baselines3 import DQN

import agent.env  # noqa: F401 - registers Kestrel/Avoid-v0

steps = int(sys.argv[1]) if len(sys.argv) > 1 else 5_000
env = gym.make("Kestrel/Avoid-v0", world="simple", seed=0)  # obs (4, 84, 84) in [0, 1]
model = DQN("CnnPolicy", env, buffer_size=5_000, learning_starts=min(500, steps // 2),
            policy_kwargs={"normalize_images": False}, seed=0)  # already scaled: no /255
model.learn(total_timesteps=steps)
obs, info = env.reset(seed=1_000)  # a world it did not train on
done, ret = False, 0.0
while not done:
    obs, reward, terminated, truncated, info = env.step(int(model.predict(obs, deterministic=True)[0]))
    ret, done = ret + reward, terminated or truncated
print(f"trained {steps} steps ({model._n_updates} updates); greedy return {ret:.1f}, {info['status'].name}")
env.close()
