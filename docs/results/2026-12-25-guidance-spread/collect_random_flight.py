"""Random-action flight in the simple world (usage: PYTHONPATH=<checkout> python collect_random_flight.py 5000 random5k.npz 0)."""
import sys, numpy as np, time
from pathlib import Path
from mission.runner import BridgeRunner
from agent.env import make_avoid_env
from agent.env.config import EnvConfig
from agent.learn.world_seeds import train_world_seed
n = int(sys.argv[1]); out = sys.argv[2]; seed = int(sys.argv[3]) if len(sys.argv) > 3 else 0
r = BridgeRunner("simple", seed=seed, log_path=Path(f"/tmp/probe/bridge{seed}.log")).start()
cfg = EnvConfig(max_altitude_m=2.5)
env = make_avoid_env(r.url, config=cfg, detector="auto")
rng = np.random.default_rng(seed)
O = np.zeros((n, 4, 84, 84), np.float16); A = np.zeros(n, np.int64); N = np.zeros((n, 4, 84, 84), np.float16)
D = np.zeros(n, bool)
ep = 0
obs, _ = env.reset(seed=seed, options={"layout": train_world_seed(seed, ep), "episode": ep})
t0 = time.time()
for i in range(n):
    a = int(rng.integers(10))
    nxt, rew, term, trunc, info = env.step(a)
    O[i] = obs; A[i] = a; N[i] = nxt; D[i] = term or trunc
    obs = nxt
    if term or trunc:
        ep += 1
        obs, _ = env.reset(options={"layout": train_world_seed(seed, ep), "episode": ep})
    if i % 500 == 0: print(i, ep, round(time.time()-t0), flush=True)
np.savez(out, obs=O, actions=A, next_obs=N, done=D)
env.close(); r.stop()
print("done", ep)
