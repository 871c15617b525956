import sys, torch, numpy as np, gymnasium as gym, time
torch.set_num_threads(1)
from stable_baselines3 import DQN
from stable_baselines3.common.monitor import Monitor
seed=int(sys.argv[1]); steps=int(sys.argv[2])
env=Monitor(gym.make("CartPole-v1"))
m=DQN("MlpPolicy", env, learning_rate=2.3e-3, batch_size=64, buffer_size=100000, learning_starts=1000, gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128, exploration_fraction=0.16, exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256,256]), seed=seed, verbose=0)
t=time.time(); m.learn(steps)
r=np.array(env.get_episode_rewards()); L=np.cumsum(env.get_episode_lengths())
m20=np.convolve(r,np.ones(20)/20,'valid')
hit=np.nonzero(m20>=400)[0]
print(f"sb3 seed {seed}: {len(r)} eps, last20 {r[-20:].mean():.1f}, max trailing20 {m20.max():.1f}, first>=400 at {L[hit[0]+19] if len(hit) else None}, {time.time()-t:.0f}s")
