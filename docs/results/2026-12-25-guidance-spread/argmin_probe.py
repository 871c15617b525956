"""Offline: which action does guidance's argmin take on held-out random-flight states, per reading of D and S_V.

Usage: PYTHONPATH=<checkout> python argmin_probe.py random5k.npz {plain|residual|predsv|mixsv|actual}
(random5k.npz from collect_random_flight.py; see README.md)."""
import sys, numpy as np, torch, collections
from agent.learn.domain import DomainLearner, DomainConfig, state_features
from agent.learn.familiarity import Familiarity, FamiliarityConfig
torch.manual_seed(0); torch.set_num_threads(1)
d = np.load(sys.argv[1]); variant = sys.argv[2] if len(sys.argv) > 2 else "plain"
O, A, N = d["obs"], d["actions"], d["next_obs"]
n = len(A); ntr = int(n * 0.8)
rng = np.random.default_rng(0)
phi = lambda x: state_features(torch.as_tensor(np.asarray(x, np.float32))).double().numpy()
PO, PN = phi(O), phi(N)
fam = Familiarity(FamiliarityConfig(), 256)
sv = rng.choice(ntr, 512, replace=False)
fam.add(PO[sv]); fam._fit()
T = fam.mixture_space
names = ["ff","fs","yl","yr","ul","ur","dl","dr","uyl","uyr"][:10]
# actual displacement per action in mixture space and loglik of true next states
te = np.arange(ntr, n)
disp = np.linalg.norm(T(PN[te]) - T(PO[te]), axis=1)
ll_next = fam.log_likelihood(PN[te]); ll_now = fam.log_likelihood(PO[te])
print("actual: action  n  mean|disp|  mean ll(next)-ll(now)  median ll(next)-ll(now)")
for a in range(10):
    m = A[te] == a
    print(f"  {a:2d} {m.sum():4d} {disp[m].mean():6.2f} {np.mean(ll_next[m]-ll_now[m]):8.2f} {np.median(ll_next[m]-ll_now[m]):8.2f}")
if variant == "actual":
    sys.exit(0)
dl = DomainLearner((4, 84, 84), 10, DomainConfig())
if variant.endswith("residual"):
    import types, torch.nn.functional as F
    net = dl.net
    def fwd(self, obs, actions):
        one_hot = F.one_hot(actions.long(), self.n_actions).to(obs.dtype)
        base = state_features(obs)
        return (base + self.predictor(torch.cat([self._encode(obs), one_hot], 1))).clamp(0, 1)
    def paa(self, obs):
        if obs.ndim == 3: obs = obs.unsqueeze(0)
        enc = self._encode(obs).expand(self.n_actions, -1)
        base = state_features(obs).expand(self.n_actions, -1)
        return (base + self.predictor(torch.cat([enc, torch.eye(self.n_actions)], 1))).clamp(0, 1)
    net.forward = types.MethodType(fwd, net); net.predict_all_actions = types.MethodType(paa, net)
def evaluate(k):
    global fam, T
    if variant.startswith("predsv") or variant.startswith("mixsv"):
        with torch.no_grad():
            p = dl.net(torch.as_tensor(O[sv].astype(np.float32)), torch.as_tensor(A[sv])).double().numpy()
        fam = Familiarity(FamiliarityConfig(), 256)
        fam.add(np.concatenate([p, PN[sv]]) if variant.startswith("mixsv") else p); fam._fit(); T = fam.mixture_space
    cnt = collections.Counter(); sp = []; pd = np.zeros(10)
    for i in te[::2]:
        c = dl.predict_all_actions(O[i].astype(np.float32))
        ll, rows = fam.score(c)
        cnt[int(np.argmin(ll))] += 1
        sp.append(np.sqrt(np.mean(np.var(rows, axis=0))))
        pd += np.linalg.norm(rows - T(PO[i:i+1]), axis=1)
    tot = sum(cnt.values())
    share = {a: round(cnt[a]/tot, 2) for a in range(10)}
    # prediction error in mixture space on test transitions
    with torch.no_grad():
        p = dl.net(torch.as_tensor(O[te].astype(np.float32)), torch.as_tensor(A[te])).double().numpy()
    err = np.linalg.norm(T(p) - T(PN[te]), axis=1).mean()
    base = np.linalg.norm(T(PO[te]) - T(PN[te]), axis=1).mean()
    print(f"updates {k}: argmin share {share} spread {np.median(sp):.3f} pred|disp| {np.round(pd/len(te[::2]),2)} err {err:.2f} (copy-state err {base:.2f})", flush=True)
k = 0
for target in (200, 1000, 3000, 6000):
    while k < target:
        b = rng.integers(0, ntr, 32)
        dl.update(O[b].astype(np.float32), A[b], N[b].astype(np.float32)); k += 1
    evaluate(k)
