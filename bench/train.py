"""Learning throughput: env steps/s while training, per exploration, against SB3's DQN.

Each row is one training run of the real trainer (``agent.learn.trainer.Trainer``) with a
step budget (``--steps``, of which the first ``--learning-starts`` fill the replay before the
first update), no evaluation and no periodic checkpoints, in a FRESH Python process (so that
process-wide state, e.g. the trainer's glibc ``mallopt`` or torch's thread pool, does not leak
from one row into the next, and each row's peak RSS is its own):

* ``kestrel/epsilon``, ``kestrel/convergence``, ``kestrel/guidance``: the avoidance env as
  ``kestrel train`` builds it (``mission.train.KestrelEnvSource``: its own lockstep bridge on
  the simple world, the trained person detector, 4 stacked 84x84 depth states, 10 actions),
  the config's defaults otherwise (replay 5,000, batch 32, an update every 4 steps, 1 torch
  thread);
* ``kestrel/SB3 DQN``: Stable-Baselines3's ``DQN`` with ``CnnPolicy`` on the same env, built
  the same way, with the same budget, learning_starts, replay capacity, batch, train frequency,
  learning rate, gamma, gradient clip, epsilon schedule and world seeds, and 1 torch thread;
* ``kestrel/env alone, no learner``: the same env stepped with random actions and nothing
  else (``--no-env-alone`` leaves it out): the ceiling of every learning row on this machine
  in its present state; the "× env alone" column is each row's SPS over it;
* ``cartpole/epsilon`` and ``cartpole/SB3 DQN`` (``MlpPolicy``, net_arch [256, 256]): no bridge.

SPS is env steps per second of wall time from the first reset to the end of the last step
(resets, acting, learning all inside; process start, bridge start, network construction, the
trainer's final checkpoint and its teardown outside, both for ours and for SB3). "SPS
learning" is the same over the steps after learning starts only. The stage columns are
milliseconds per env step over the whole run: the trainer's own timers (``Trainer.timers``),
the env's per-step ``info["timing_s"]`` for the detector, and for guidance the BGMM fits
(``Familiarity.step``), timed by wrapping them in this process. For SB3 the same env wrapper
gives env and detector; its ``train()`` (sample + update), ``_sample_action`` and
``_store_transition`` are timed by a subclass.

Columns (ms per env step): act (the exploration's action choice; for guidance without its
BGMM fits, but with its S_V sampling, BGMM scoring and domain prediction), env (the env step
less the detector: link wait incl. the bridge, shaping, reward), detector, replay (add, sample,
priority update), update (D3QN; SB3: ``train()`` less its replay sample), domain (the guidance
domain network's update), BGMM fit, learner wait+sync (``d3qn.overlap``: waiting for the
learner thread and copying its weights into the acting networks), other (the loop's wall time
less the in-line stages: episode bookkeeping, resets; with overlap the update and domain
columns run on the learner thread and are not subtracted, so "other" may read slightly
negative). Peak RSS is the row process's VmHWM.

Thread columns (ms per env step), where the bottleneck is read: learner busy (the thread that
runs the updates: its update jobs' wall time less its waits for the helper; SB3: ``train()``),
helper busy (``d3qn.helper_thread``: the idle-priority helper's share, e.g. the target
network's forward and guidance's domain update, run while a CPU would idle), acting busy (the
loop's wall time less its waits for the learner: act, env incl. the bridge, detector, replay,
sync; without overlap, or for SB3, it includes the updates). The row's ms per env step is
1000 / SPS: the thread whose busy column comes nearest to it sets the pace.

CPU columns: CPU ms/step is the user + system CPU time, over the same window, of the row's
process (every thread) and its children (the bridge and its renderer), read from /proc
(``mission.proc_stats.tree_cpu_s``), per env step; SPS ceiling is CPUs × 1000 / that — the
rate the row would reach if every CPU were busy all the time. A goal above a row's ceiling
cannot be met by overlap or scheduling, only by less work per step: the "CPU budget" lines
under the table say this for each of issue 23's goals.

``--variant LABEL:KEY=VALUE[,...]`` adds, beside each exploration's row, the same run with those
overrides (row ``<explore> [LABEL]``), interleaved with the others in every repeat: how each
candidate speed-up was measured (BENCHMARKS.md).

What differs in SB3's DQN (its own design, kept): no dueling heads (NatureCNN's 512 features,
then ``net_arch=[512]``: 1.95 M parameters against our 3.30 M), no double-Q target, a hard
target copy every ``d3qn.target_period_steps`` (1,000) env steps instead of our soft update,
a uniform replay of float32 (obs, next_obs) stacks (1.1 GB allocated for 5,000) instead of our
uint8 single frames, and glibc's default heap trimming (the trainer raises the thresholds).
Guidance uses prioritized replay (the config's default for Algorithm 2); SB3 cannot.

A last table measures the peak RSS of a 50,000-entry prioritized ``FrameReplay`` (filled, one
batch sampled), then with the learner's networks and one D3QN and domain update, in a fresh
process.

The machine is noisy (±20 % between runs is usual, far more while other work runs): use
``--repeats`` (medians; the row order alternates between repeats) and compare rows of one run.

    python3 bench/train.py [--env kestrel|cartpole|all] [--steps 1500] [--learning-starts 200]
                           [--repeats 1] [--explore epsilon,convergence,guidance] [--no-sb3]
                           [--skip-rss] [--set KEY=VALUE ...] [--variant LABEL:KEY=VALUE,...]
                           [--markdown] [--in-process]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402

from bench.tables import emit  # noqa: E402
from mission.proc_stats import tree_cpu_s  # noqa: E402
from mission.provenance import cpu_model  # noqa: E402

RESULT_TAG = "BENCH_TRAIN_RESULT "
EXPLORES = ("epsilon", "convergence", "guidance")
RSS_CAPACITY = 50_000
RSS_LIMIT_MB = 1536.0  # the 1.5 GB
GOAL_SPS = 50.0
GOAL_RATIO = 1.5
GOAL_EPS_RATIO = 2.0  # issue 23: ε-greedy ≥ 2× SB3 DQN
GOAL_ALONE = 0.6  # issue 23: guidance ≥ 0.6× the env alone
SB3 = "SB3 DQN"
ENV_ALONE = "env alone, no learner"


# ---------------------------------------------------------------------------- one row (child)
@dataclass
class StepClock:
    """What the env wrapper records: steps, env/detector seconds, timestamps."""

    learning_starts: int = 0
    steps: int = 0
    resets: int = 0
    env_s: float = 0.0
    detect_s: float = 0.0
    link_s: float = 0.0
    t_first: float | None = None  # first reset's start
    t_learn: float | None = None  # end of step number learning_starts
    t_last: float | None = None  # end of the last step
    wait_now: Callable[[], float] | None = None  # the trainer's learner_wait so far, s (ours)
    wait_at_last: float = 0.0  # learner_wait at the end of the last step: waits in the window
    total_steps: int = 0  # the run's budget: the step at which the CPU is read a second time
    cpu_first: float | None = None  # CPU s of this process and its children at the first reset
    cpu_last: float | None = None  # the same at the end of step total_steps

    def cpu_window_s(self) -> float | None:
        """CPU seconds that this process (every thread) and its children (the bridge) spent
        between the first reset and the last step: the work the window's steps cost."""
        if self.cpu_first is None or self.cpu_last is None:
            return None
        return self.cpu_last - self.cpu_first


def _timed_env(env, clock: StepClock, reseed=None):
    """A gymnasium wrapper that times env.step and sums the env's own stage timings.
    ``reseed(i)``: world seed of reset i when the caller passes none (SB3's auto-resets)."""
    import gymnasium as gym

    class TimedEnv(gym.Wrapper):
        def reset(self, *, seed=None, options=None):
            if clock.t_first is None:
                clock.cpu_first = tree_cpu_s()
                clock.t_first = time.perf_counter()
            if reseed is not None:
                if seed is None:
                    seed = reseed(clock.resets)
                if not options:
                    options = {"episode": clock.resets}
            clock.resets += 1
            return self.env.reset(seed=seed, options=options)

        def step(self, action):
            t0 = time.perf_counter()
            out = self.env.step(action)
            t1 = time.perf_counter()
            clock.env_s += t1 - t0
            clock.steps += 1
            ts = out[4].get("timing_s")
            if ts is not None:
                clock.detect_s += float(ts.get("detect_s", 0.0))
                clock.link_s += float(ts.get("link_s", 0.0))
            if clock.steps == clock.learning_starts:
                clock.t_learn = t1
            clock.t_last = t1
            if clock.steps == clock.total_steps:
                clock.cpu_last = tree_cpu_s()
            if clock.wait_now is not None:
                clock.wait_at_last = clock.wait_now()
            return out

    return TimedEnv(env)


def _config(env: str, explore: str, steps: int, learning_starts: int, seed: int,
            sets: list[str] = ()):
    """The trainer's config for a row: defaults, the bench's budget, then ``--set``s."""
    from agent.learn.config import TrainConfig, apply_overrides
    from mission.train import _literal
    over = {"episodes": None, "total_steps": steps, "eval_every_episodes": 0,
            "checkpoint_every_episodes": 0, "d3qn.learning_starts_steps": learning_starts,
            "explore.kind": explore, "seed": seed, "device": "cpu"}
    if env == "cartpole":
        over["env_id"] = "CartPole-v1"
    for item in sets:
        k, _, v = item.partition("=")
        over[k.strip()] = _literal(v.strip())
    return apply_overrides(TrainConfig(), over)


def _env_source(cfg, run_dir: Path, clock: StepClock, reseed: bool):
    """The trainer's env source for ``cfg`` with every env it makes wrapped in the clock."""
    from agent.learn.trainer import GymEnvSource, train_world_seed
    from mission.train import KestrelEnvSource
    seeds = (lambda i: train_world_seed(cfg.seed, i)) if reseed else None
    if cfg.env_id:
        class Source(GymEnvSource):
            def make(self):
                return _timed_env(super().make(), clock)
        return Source(cfg.env_id)

    class Source(KestrelEnvSource):
        def make(self):
            return _timed_env(super().make(), clock, seeds)
    return Source(cfg, run_dir)


def _rates(clock: StepClock) -> tuple[float, float, float]:
    """(loop wall s, SPS over all steps, SPS over the learning steps)."""
    wall = (clock.t_last or 0.0) - (clock.t_first or 0.0)
    sps = clock.steps / wall if wall > 0 else float("nan")
    if clock.t_learn is not None and clock.t_last > clock.t_learn:
        sps_learn = (clock.steps - clock.learning_starts) / (clock.t_last - clock.t_learn)
    else:
        sps_learn = float("nan")
    return wall, sps, sps_learn


def _peak_rss_mb() -> float:
    """This process's peak RSS in MB: VmHWM of /proc/self/status. (Not getrusage's
    ru_maxrss: Linux carries it across exec, so a child would report its parent's RSS at the
    fork when that was larger.)"""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def run_ours(env: str, explore: str, steps: int, learning_starts: int, seed: int,
             sets: list[str] = ()) -> dict:
    """One training run of our trainer; the numbers of one table row."""
    import torch

    from agent.learn.trainer import Trainer

    cfg = _config(env, explore, steps, learning_starts, seed, sets)
    clock = StepClock(learning_starts=learning_starts, total_steps=steps)
    extra = {"bgmm_fit_s": 0.0, "bgmm_score_s": 0.0, "domain_predict_s": 0.0}

    def timed(fn, key, result_ms=False):
        def wrapper(*a, **kw):
            t0 = time.perf_counter()
            r = fn(*a, **kw)
            if not result_ms:
                extra[key] += time.perf_counter() - t0
            elif r is not None:  # Familiarity.step returns the fit's ms when it fitted
                extra[key] += r / 1e3
            return r
        return wrapper

    class BenchTrainer(Trainer):
        def _build(self):  # the trainer's build step: the explorer exists after it
            super()._build()
            self.hooked = True
            fam = getattr(self.explorer, "familiarity", None)
            if fam is not None:
                fam.step = timed(fam.step, "bgmm_fit_s", result_ms=True)
                fam.least_familiar = timed(fam.least_familiar, "bgmm_score_s")
            dom = getattr(self.explorer, "domain", None)
            if dom is not None:
                dom.predict_all_actions = timed(dom.predict_all_actions, "domain_predict_s")

    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        run_dir = Path(tmp)
        envs = _env_source(cfg, run_dir, clock, reseed=False)  # the trainer seeds every reset
        tr = BenchTrainer(cfg, run_dir, envs, progress=False, tensorboard=False)
        # the acting thread's waits inside the timed window (first reset → last step), not the
        # final join or evaluation after it: acting busy = window − these, never negative
        clock.wait_now = lambda: tr.timers.s.get("learner_wait", 0.0)
        result = tr.run()
        if not getattr(tr, "hooked", False):  # a renamed build step must not leave 0 ms columns
            raise RuntimeError("bench/train.py: the timing hooks did not attach to the trainer")
        timers = dict(tr.timers.s)
        fam = getattr(tr.explorer, "familiarity", None)
        params = sum(p.numel() for p in tr.agent.online.parameters())
        dom = getattr(tr.explorer, "domain", None)
        out = {
            "row": explore, "env": env, "status": result.status.value,
            "episodes": result.episodes, "steps": clock.steps, "resets": clock.resets,
            "trainer_sps": tr.steps_per_s, "timers_s": timers,
            "env_s": timers.get("env", 0.0), "detect_s": clock.detect_s, "link_s": clock.link_s,
            "n_fits": fam.n_fits if fam is not None else None,
            "bgmm_last_fit_ms": tr.explorer.stats.get("bgmm_fit_ms") if fam is not None else None,
            "updates": tr.agent.updates, "q_params": params,
            "domain_params": (sum(p.numel() for p in dom.net.parameters())
                              if dom is not None else None),
            "overlap": bool(getattr(cfg.d3qn, "overlap", False)),
            # the thread guidance's domain update ran on (with overlap): on "acting" it is
            # acting-thread time, part of the step, not of "other"
            "explorer_on": cfg.d3qn.explorer_learns_on.value,
            "torch_threads": torch.get_num_threads(),
            "learner_busy_s": tr.learner_busy_s,
            "learner_wait_in_window_s": clock.wait_at_last,
            "helper": bool(cfg.d3qn.helper_thread),
            **extra,
        }
    out["wall_s"], out["sps"], out["sps_learn"] = _rates(clock)
    out["cpu_window_s"] = clock.cpu_window_s()
    out["peak_rss_mb"] = _peak_rss_mb()
    return out


def run_env_alone(env: str, steps: int, learning_starts: int, seed: int,
                  sets: list[str] = ()) -> dict:
    """The env the trainer makes, stepped with uniformly random actions and NO learner: the
    most env steps/s any learner can reach on this machine now (the ceiling column)."""
    import numpy as np
    import torch

    from agent.learn.trainer import train_world_seed
    cfg = _config(env, "epsilon", steps, learning_starts, seed, sets)
    clock = StepClock(learning_starts=learning_starts, total_steps=steps)
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory(prefix="bench-train-env-") as tmp:
        envs = _env_source(cfg, Path(tmp), clock, reseed=False)
        gym_env = envs.make()
        try:
            torch.set_num_threads(cfg.torch_threads)
            n_actions = int(gym_env.action_space.n)
            episode = 0
            gym_env.reset(seed=train_world_seed(cfg.seed, episode),
                          options={"episode": episode})
            while clock.steps < steps:
                _, _, terminated, truncated, _ = gym_env.step(int(rng.integers(n_actions)))
                if (terminated or truncated) and clock.steps < steps:
                    episode += 1
                    gym_env.reset(seed=train_world_seed(cfg.seed, episode),
                                  options={"episode": episode})
        finally:
            gym_env.close()
            envs.close()
    out = {"row": ENV_ALONE, "env": env, "status": "completed", "steps": clock.steps,
           "resets": clock.resets, "env_s": clock.env_s, "detect_s": clock.detect_s,
           "link_s": clock.link_s}
    out["wall_s"], out["sps"], out["sps_learn"] = _rates(clock)
    out["cpu_window_s"] = clock.cpu_window_s()
    out["peak_rss_mb"] = _peak_rss_mb()
    return out


def run_sb3(env: str, steps: int, learning_starts: int, seed: int,
            sets: list[str] = ()) -> dict:
    """SB3 DQN on the same env, budget and hyper-parameters as ours."""
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    cfg = _config(env, "epsilon", steps, learning_starts, seed, sets)
    d, e = cfg.d3qn, cfg.explore
    clock = StepClock(learning_starts=learning_starts, total_steps=steps)
    tm = {"act": 0.0, "replay_add": 0.0, "replay_sample": 0.0, "train": 0.0}

    class TimedDQN(DQN):
        def train(self, *a, **kw):
            t0 = time.perf_counter()
            super().train(*a, **kw)
            tm["train"] += time.perf_counter() - t0

        def _sample_action(self, *a, **kw):
            t0 = time.perf_counter()
            r = super()._sample_action(*a, **kw)
            tm["act"] += time.perf_counter() - t0
            return r

        def _store_transition(self, *a, **kw):
            t0 = time.perf_counter()
            super()._store_transition(*a, **kw)
            tm["replay_add"] += time.perf_counter() - t0

    with tempfile.TemporaryDirectory(prefix="bench-train-sb3-") as tmp:
        envs = _env_source(cfg, Path(tmp), clock, reseed=not cfg.env_id)
        gym_env = envs.make()
        try:
            torch.set_num_threads(cfg.torch_threads)  # after the env, as the trainer does
            if cfg.env_id:
                policy, pk = "MlpPolicy", {"net_arch": [256, 256]}
            else:
                policy, pk = "CnnPolicy", {"net_arch": [d.hidden], "normalize_images": False,
                                           "features_extractor_kwargs": {"normalized_image": True}}
            model = TimedDQN(
                policy, gym_env, learning_rate=d.learning_rate, buffer_size=cfg.replay.capacity,
                learning_starts=learning_starts, batch_size=d.batch_size, tau=1.0,
                gamma=d.gamma, train_freq=d.train_every_steps, gradient_steps=1,
                target_update_interval=d.target_period_steps,
                exploration_fraction=e.epsilon_decay_steps / steps,
                exploration_initial_eps=e.epsilon_start, exploration_final_eps=e.epsilon_end,
                max_grad_norm=d.max_grad_norm, optimize_memory_usage=False,
                policy_kwargs=pk, device="cpu", seed=seed, verbose=0)
            sample = model.replay_buffer.sample

            def timed_sample(*a, **kw):
                t0 = time.perf_counter()
                r = sample(*a, **kw)
                tm["replay_sample"] += time.perf_counter() - t0
                return r
            model.replay_buffer.sample = timed_sample

            class NoCallback(BaseCallback):
                def _on_step(self) -> bool:
                    return True
            t0 = time.perf_counter()
            model.learn(total_timesteps=steps, callback=NoCallback())
            learn_wall = time.perf_counter() - t0
            params = sum(p.numel() for p in model.q_net.parameters())
            threads = torch.get_num_threads()
            updates = int(model._n_updates)
        finally:
            gym_env.close()
            envs.close()
    out = {"row": SB3, "env": env, "status": "completed", "steps": clock.steps,
           "resets": clock.resets, "learn_wall_s": learn_wall,
           "learn_sps": steps / learn_wall, "env_s": clock.env_s, "detect_s": clock.detect_s,
           "link_s": clock.link_s, "sb3_s": tm, "updates": updates, "q_params": params,
           "torch_threads": threads, "policy": policy}
    out["wall_s"], out["sps"], out["sps_learn"] = _rates(clock)
    out["cpu_window_s"] = clock.cpu_window_s()
    out["peak_rss_mb"] = _peak_rss_mb()
    return out


def run_rss(capacity: int = RSS_CAPACITY, seed: int = 0) -> dict:
    """Peak RSS of a filled prioritized FrameReplay (+ the guidance learner's networks)."""
    import numpy as np

    from agent.learn.replay import FrameReplay, ReplayConfig
    rss0 = _peak_rss_mb()
    replay = FrameReplay(ReplayConfig(capacity=capacity, prioritized=True), (84, 84), 4,
                         seed=seed)
    rng = np.random.default_rng(seed)
    frames = (rng.integers(0, 256, size=(97, 84, 84), dtype=np.uint8) / 255.0).astype(np.float32)
    t0 = time.perf_counter()
    for t in range(capacity):
        if t % 500 == 0:
            replay.start_episode(frames[t % len(frames)])
        replay.add(t % 10, 0.1, frames[(t + 1) % len(frames)], False,
                   truncated=t % 500 == 499)
    fill_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    batch = replay.sample(32, beta=0.5)
    sample_ms = (time.perf_counter() - t0) * 1e3
    rss_replay = _peak_rss_mb()
    # the learner beside it: D3QN online + target + Adam, the domain network, one update each
    import torch

    from agent.learn.config import D3QNConfig, ExploreConfig
    from agent.learn.d3qn import D3QN
    from agent.learn.domain import DomainLearner
    torch.set_num_threads(1)
    rss_torch = _peak_rss_mb()
    agent = D3QN((4, 84, 84), 10, D3QNConfig(), "cpu")
    dom = DomainLearner((4, 84, 84), 10, ExploreConfig().domain, "cpu")
    tens = agent.tensors(batch)
    stats = agent.update(batch, tens)
    replay.update_priorities(batch.indices, stats.td_errors)
    dom.update(tens["obs"], tens["actions"], tens["next_obs"])
    return {"capacity": capacity, "nbytes": replay.nbytes, "fill_s": fill_s,
            "sample_ms": sample_ms, "rss_start_mb": rss0, "rss_replay_mb": rss_replay,
            "rss_torch_mb": rss_torch, "rss_learner_mb": _peak_rss_mb(),
            "float32_pairs_bytes": capacity * 2 * 4 * 84 * 84 * 4}


def child(spec: str, a: argparse.Namespace) -> dict:
    if spec == "rss":
        return run_rss()
    env, row = spec.split(":", 1)
    if row == "sb3":
        return run_sb3(env, a.steps, a.learning_starts, a.seed, a.set)
    if row == "env":
        return run_env_alone(env, a.steps, a.learning_starts, a.seed, a.set)
    row, _, label = row.partition("@")
    sets = [*a.set, *(a.variants[label] if label else [])]
    return run_ours(env, row, a.steps, a.learning_starts, a.seed, sets)


# ---------------------------------------------------------------------------- parent
def run_child(spec: str, a: argparse.Namespace, console: Console) -> dict | None:
    """Run one row in a fresh interpreter (or in this one with --in-process; the RSS row
    always gets its own)."""
    if a.in_process and spec != "rss":
        return child(spec, a)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--_child", spec,
           "--steps", str(a.steps), "--learning-starts", str(a.learning_starts),
           "--seed", str(a.seed), *[f"--set={x}" for x in a.set],
           *[f"--variant={x}" for x in a.variant]]
    p = subprocess.run(cmd, check=False, capture_output=True, text=True)
    for line in reversed(p.stdout.splitlines()):
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG):])
    tail = "\n".join((p.stdout + p.stderr).splitlines()[-25:])
    console.print(f"[red]bench.train: {spec} failed (exit {p.returncode}):[/]\n{tail}")
    return None


def machine_info() -> dict:
    import torch

    from agent.learn.config import TrainConfig
    try:
        import stable_baselines3
        sb3 = stable_baselines3.__version__
    except ImportError:
        sb3 = "not installed"
    return {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "nproc": n_cpus(), "cpu": cpu_model() or platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "torch": torch.__version__, "sb3": sb3, "torch_threads": TrainConfig().torch_threads,
            "load": " ".join(f"{x:.2f}" for x in os.getloadavg())}


def _med(xs):
    xs = [x for x in xs if x is not None and not math.isnan(x)]
    return statistics.median(xs) if xs else float("nan")


def _fmt(x, nd=2):
    return "–" if x is None or math.isnan(x) else f"{x:.{nd}f}"


def _stage_ms(r: dict) -> dict:
    """ms per env step of each column for one result."""
    n = max(r["steps"], 1)

    def ms(s):
        return 1e3 * s / n
    if r["row"] == SB3:
        s = r["sb3_s"]
        update = s["train"] - s["replay_sample"]
        cols = {"act": ms(s["act"]), "env": ms(r["env_s"] - r["detect_s"]),
                "detector": ms(r["detect_s"]), "replay": ms(s["replay_add"] + s["replay_sample"]),
                "update": ms(update), "domain": None, "bgmm": None, "wait": None}
        cols["other"] = ms(r["wall_s"] - s["act"] - r["env_s"] - s["replay_add"] - s["train"])
        # one thread does everything: learner busy is its train() (sample + update)
        cols.update({"learner busy": ms(s["train"]), "helper busy": None,
                     "acting busy": ms(r["wall_s"])})
        return cols
    if r["row"] == ENV_ALONE:
        cols = dict.fromkeys(STAGE_COLS)
        cols.update(env=ms(r["env_s"] - r["detect_s"]), detector=ms(r["detect_s"]),
                    other=ms(r["wall_s"] - r["env_s"]))
        return cols
    t = r["timers_s"]
    act = t.get("act", 0.0) - r["bgmm_fit_s"]
    replay = t.get("replay_add", 0.0) + t.get("replay_sample", 0.0)
    wait = t.get("learner_wait", 0.0) + t.get("sync", 0.0)
    cols = {"act": ms(act), "env": ms(t.get("env", 0.0) - r["detect_s"]),
            "detector": ms(r["detect_s"]), "replay": ms(replay), "update": ms(t.get("update", 0.0)),
            "domain": ms(t["domain"]) if "domain" in t else None,
            "bgmm": ms(r["bgmm_fit_s"]) if r.get("n_fits") is not None else None,
            "wait": ms(wait) if ("learner_wait" in t or "sync" in t) else None}
    inline = t.get("act", 0.0) + t.get("env", 0.0) + replay + wait
    if not r.get("overlap"):
        inline += t.get("update", 0.0) + t.get("domain", 0.0)
    elif r.get("explorer_on") == "acting":
        inline += t.get("domain", 0.0)
    cols["other"] = ms(r["wall_s"] - inline)
    cols.update(_busy_ms(r, ms))
    return cols


def _busy_ms(r: dict, ms) -> dict:
    """The threads' busy ms per env step (our rows): the learner thread (its update jobs
    less its waits for the helper; in line, without overlap, the acting thread runs them),
    the helper thread (its tasks, ``d3qn.helper_thread``) and the acting thread (the loop's
    wall time less its waits for the learner at the hand-overs inside that window — the final
    join after the last step is outside it)."""
    t = r["timers_s"]
    return {"learner busy": ms(r.get("learner_busy_s", 0.0)),
            "helper busy": ms(t.get("helper_busy", 0.0)) if r.get("helper") else None,
            "acting busy": ms(r["wall_s"] - r.get("learner_wait_in_window_s",
                                                    t.get("learner_wait", 0.0)))}


def summarise(results: dict[str, list[dict]]) -> dict[str, dict]:
    """Median over repeats of every figure, per row key."""
    out = {}
    for key, rs in results.items():
        rs = [r for r in rs if r is not None]
        if not rs:
            continue
        stages = [_stage_ms(r) for r in rs]
        s = {"n": len(rs), "sps": _med([r["sps"] for r in rs]),
             "sps_learn": _med([r["sps_learn"] for r in rs]),
             "sps_all": [r["sps"] for r in rs],
             "peak_rss_mb": _med([r["peak_rss_mb"] for r in rs]),
             "cpu_ms": _med([1e3 * r["cpu_window_s"] / r["steps"] for r in rs
                             if r.get("cpu_window_s") is not None and r["steps"]]),
             "stages": {k: (None if stages[0][k] is None else _med([st[k] for st in stages]))
                        for k in stages[0]},
             "last": rs[-1]}
        if rs[-1].get("n_fits") is not None:
            s["n_fits"] = _med([r["n_fits"] for r in rs])
            s["bgmm_last_fit_ms"] = _med([r["bgmm_last_fit_ms"] for r in rs])
            fits = [1e3 * r["bgmm_fit_s"] / r["n_fits"] for r in rs if r["n_fits"]]
            s["bgmm_mean_fit_ms"] = _med(fits)
            s["bgmm_score_ms"] = _med([1e3 * r["bgmm_score_s"] / r["steps"] for r in rs])
            s["domain_predict_ms"] = _med([1e3 * r["domain_predict_s"] / r["steps"] for r in rs])
        if "trainer_sps" in rs[-1]:
            s["trainer_sps"] = _med([r["trainer_sps"] for r in rs])
            s["checkpoint_s"] = _med([r["timers_s"].get("checkpoint", 0.0) for r in rs])
            if "compile" in rs[-1]["timers_s"]:  # d3qn.compile_update: paid once, before the loop
                s["compile_s"] = _med([r["timers_s"].get("compile", 0.0) for r in rs])
        out[key] = s
    return out


STAGE_COLS = ("act", "env", "detector", "replay", "update", "domain", "bgmm", "wait", "other",
              "learner busy", "helper busy", "acting busy")


def n_cpus() -> int:
    """The CPUs this process may run on (its affinity), else os.cpu_count()."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def cpu_ceiling_sps(cpu_ms: float, cpus: int) -> float:
    """The most env steps/s that ``cpu_ms`` of CPU work per step (every thread of the row's
    process and the bridge) allows on ``cpus`` CPUs, were every CPU busy all the time: the
    bound no overlap or scheduling can pass — only less work per step can."""
    return cpus * 1e3 / cpu_ms if cpu_ms and not math.isnan(cpu_ms) else float("nan")


def throughput_rows(summary: dict, cpus: int | None = None) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the throughput table (strings). ``cpus``: the CPU count of the
    "SPS ceiling" column (default: this process's)."""
    cpus = cpus or n_cpus()
    head = ["row", "SPS", "SPS learning", "× SB3", "× env alone",
            *[{"bgmm": "BGMM fit", "wait": "learner wait+sync"}.get(c, c) for c in STAGE_COLS],
            "CPU ms/step", f"SPS ceiling ({cpus} CPUs)", "BGMM fits / last ms", "peak RSS MB"]
    rows = []
    for key, s in summary.items():
        env, row = key.split(":", 1)
        sb3 = summary.get(f"{env}:sb3")
        ratio = (s["sps"] / sb3["sps"]) if sb3 and row not in ("sb3", "env") else None
        alone = summary.get(f"{env}:env")
        ceiling = (s["sps"] / alone["sps"]) if alone and row != "env" else None
        st = s["stages"]
        fits = (f"{s['n_fits']:.0f} / {_fmt(s['bgmm_last_fit_ms'], 1)}" if "n_fits" in s else "")
        label = {"sb3": SB3, "env": ENV_ALONE}.get(row, row)
        if "@" in row:  # a --variant: the same exploration with other settings
            base, _, variant = row.partition("@")
            label = f"{base} [{variant}]"
        rows.append([f"{env}/{label}", _fmt(s["sps"], 1),
                     _fmt(s["sps_learn"], 1), _fmt(ratio) if ratio is not None else "",
                     _fmt(ceiling) if ceiling is not None else "",
                     *[_fmt(st[c]) if st[c] is not None else "" for c in STAGE_COLS],
                     _fmt(s.get("cpu_ms", float("nan"))),
                     _fmt(cpu_ceiling_sps(s.get("cpu_ms", float("nan")), cpus), 1), fits,
                     _fmt(s["peak_rss_mb"], 0)])
    return head, rows


def rss_rows(rss: dict) -> tuple[list[str], list[list[str]]]:
    pairs = rss["float32_pairs_bytes"]
    rows = [
        ["replay.nbytes", f"{rss['nbytes'] / 2**20:.0f} MiB",
         f"float32 stack pairs: {pairs / 1e9:.1f} GB ({pairs / rss['nbytes']:.0f}×)"],
        ["peak RSS, process start (numpy + replay module)", f"{rss['rss_start_mb']:.0f} MB", ""],
        ["peak RSS, replay filled + one batch sampled", f"{rss['rss_replay_mb']:.0f} MB",
         f"limit {RSS_LIMIT_MB:.0f} MB: {rss['rss_replay_mb'] / RSS_LIMIT_MB:.2f}"],
        ["peak RSS, + torch, D3QN, domain network, one update each",
         f"{rss['rss_learner_mb']:.0f} MB",
         f"limit {RSS_LIMIT_MB:.0f} MB: {rss['rss_learner_mb'] / RSS_LIMIT_MB:.2f}"],
        [f"fill {rss['capacity']:,} adds / one sample(32)",
         f"{rss['fill_s']:.1f} s / {rss['sample_ms']:.1f} ms", ""],
    ]
    return ["measure", "value", "against"], rows


def notes(summary: dict) -> list[str]:
    out = []
    for key, s in summary.items():
        last = s["last"]
        if key.endswith(":env"):
            out.append(f"{key}: random actions, no learner, {last['resets']} resets: the "
                       "ceiling of every learning row on this machine now")
        elif key.endswith(":sb3"):
            out.append(f"{key}: {last['policy']}, {last['q_params']:,} Q-net parameters, "
                       f"{last['updates']} updates, learn() wall {last['learn_wall_s']:.1f} s "
                       f"(SPS by learn() wall: {last['learn_sps']:.1f}), {last['resets']} resets, "
                       f"torch threads {last['torch_threads']}")
        else:
            extra = ""
            if "bgmm_mean_fit_ms" in s:
                extra = (f"; BGMM mean fit {_fmt(s['bgmm_mean_fit_ms'], 1)} ms, score "
                         f"{_fmt(s['bgmm_score_ms'], 3)} ms/step, domain predict "
                         f"{_fmt(s['domain_predict_ms'], 3)} ms/step (both inside act)")
            out.append(f"{key}: {last['q_params']:,} Q-net parameters, {last['updates']} "
                       f"updates, {last['episodes']} episodes, overlap={last['overlap']}, "
                       f"trainer's own SPS {_fmt(s['trainer_sps'], 1)} (incl. final checkpoint "
                       f"{_fmt(s['checkpoint_s'], 2)} s and teardown){extra}"
                       + (f"; torch.compile {_fmt(s['compile_s'], 1)} s once at start (outside "
                          "SPS)" if "compile_s" in s else ""))
        if s["n"] > 1:
            out.append(f"    SPS of each repeat: {', '.join(f'{x:.1f}' for x in s['sps_all'])}")
    g = summary.get("kestrel:guidance")
    if g is not None:
        sb3 = summary.get("kestrel:sb3")
        ok = "met" if g["sps"] >= GOAL_SPS else "NOT met"
        line = f"goal ≥ {GOAL_SPS:.0f} SPS with guidance: {g['sps']:.1f} → {ok}"
        if sb3 is not None:
            r = g["sps"] / sb3["sps"]
            line += (f"; goal ≥ {GOAL_RATIO}× SB3 DQN: {r:.2f}× → "
                     f"{'met' if r >= GOAL_RATIO else 'NOT met'}")
        alone = summary.get("kestrel:env")
        if alone is not None:
            line += (f"; the env alone (no learner) runs {alone['sps']:.1f} SPS"
                     + (f" — below {GOAL_SPS:.0f}, so no learner can meet the SPS goal on "
                        "this machine now" if alone["sps"] < GOAL_SPS else ""))
        out.append(line)
    out += budget_lines(summary)
    return out


def budget_lines(summary: dict, cpus: int | None = None) -> list[str]:
    """For each of issue 23's goals, the SPS it needs (from the SB3 and env-alone rows of
    this run) against the row's CPU ceiling (``cpu_ceiling_sps``): a goal above the ceiling
    cannot be met by overlapping or scheduling the same work, only by less CPU per step."""
    cpus = cpus or n_cpus()
    sb3, alone = summary.get("kestrel:sb3"), summary.get("kestrel:env")
    goals = [("kestrel:epsilon", "ε-greedy", sb3, GOAL_EPS_RATIO, "SB3 DQN"),
             ("kestrel:guidance", "guidance", sb3, GOAL_RATIO, "SB3 DQN"),
             ("kestrel:guidance", "guidance", alone, GOAL_ALONE, "the env alone")]
    out = []
    for key, name, ref, factor, ref_name in goals:
        row = summary.get(key)
        if row is None or ref is None:
            continue
        need = factor * ref["sps"]
        ceiling = cpu_ceiling_sps(row.get("cpu_ms", float("nan")), cpus)
        if math.isnan(ceiling):
            continue
        verdict = ("within it: better overlap could reach the goal" if need <= ceiling else
                   f"above it: the goal needs ≤ {cpus * 1e3 / need:.1f} CPU ms per step "
                   f"(now {row['cpu_ms']:.1f}), i.e. less work, not better overlap")
        line = (f"CPU budget: {name} ≥ {factor}× {ref_name} needs {need:.1f} SPS; its "
                f"{row['cpu_ms']:.1f} CPU ms per step (every thread and the bridge) allow "
                f"at most {ceiling:.1f} SPS on {cpus} CPUs — {verdict}")
        st = row.get("stages", {})
        busy = [(st.get(k), k) for k in ("learner busy", "acting busy") if st.get(k)]
        if busy:
            ms, which = max(busy)
            line += (f"; its busiest thread ({which.split()[0]}, {ms:.1f} ms per step) alone "
                     f"allows at most {1e3 / ms:.1f} SPS"
                     + (" — below the goal unless work moves off that thread"
                        if 1e3 / ms < need else ""))
        out.append(line)
    return out


def print_tables(console: Console, summary: dict, a: argparse.Namespace,
                 rss: dict | None) -> dict:
    """Print the tables; returns {"throughput": (head, rows), "rss": (head, rows) | None}."""
    title = (f"Learning throughput: {a.steps} env steps per run (learning starts after "
             f"{a.learning_starts}), {a.repeats} repeat(s), medians; stages in ms per env step"
             + (f"; --set {' '.join(a.set)}" if a.set else ""))
    tables = {"throughput": throughput_rows(summary), "rss": None}
    emit(console, title, *tables["throughput"], a.markdown)
    for n in notes(summary):
        console.print(n, markup=False, highlight=False)
    if rss is not None:
        tables["rss"] = rss_rows(rss)
        emit(console, f"RSS with a {rss['capacity']:,}-entry prioritized FrameReplay (84×84 "
                       "uint8 frames, stack 4), fresh process", *tables["rss"], a.markdown)
    return tables


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", choices=["kestrel", "cartpole", "all"], default="kestrel")
    p.add_argument("--steps", type=int, default=1500, help="env steps per run (default 1500)")
    p.add_argument("--learning-starts", type=int, default=200,
                   help="env steps before the first update (default 200)")
    p.add_argument("--repeats", type=int, default=1, help="runs per row; medians (default 1)")
    p.add_argument("--explore", default=",".join(EXPLORES),
                   help="comma-separated subset of epsilon,convergence,guidance (Kestrel rows)")
    p.add_argument("--no-sb3", action="store_true", help="leave out the SB3 DQN peer")
    p.add_argument("--no-env-alone", action="store_true",
                   help="leave out the env-alone row (random actions, no learner: the ceiling)")
    p.add_argument("--skip-rss", action="store_true", help="leave out the 50,000-entry RSS row")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--in-process", action="store_true",
                   help="run every row in this process (faster start; rows share process state)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a TrainConfig field for every row, as kestrel train --set "
                        "(e.g. d3qn.overlap=false); SB3 reads the shared ones (d3qn.*, "
                        "replay.capacity, explore.epsilon_*)")
    p.add_argument("--variant", action="append", default=[], metavar="LABEL:KEY=VALUE[,...]",
                   help="also run each --explore row with these overrides, as a row "
                        "'<explore> [LABEL]' next to it, interleaved with the others in every "
                        "repeat (e.g. plain:d3qn.helper_thread=false): candidates compared "
                        "in one run")
    p.add_argument("--markdown", action="store_true", help="print the tables as Markdown")
    p.add_argument("--_child", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    a.explores = [x.strip() for x in a.explore.split(",") if x.strip()]
    bad = [x for x in a.explores if x not in EXPLORES]
    bad_set = [x for x in a.set if "=" not in x]
    a.variants = {}
    for v in a.variant:
        label, _, sets = v.partition(":")
        items = [x.strip() for x in sets.split(",") if x.strip()]
        if not label or "@" in label or not items or any("=" not in x for x in items):
            p.error(f"--variant {v!r}: expected LABEL:KEY=VALUE[,KEY=VALUE...]")
        a.variants[label.strip()] = items
    if bad_set:
        p.error(f"--set {bad_set[0]!r}: expected KEY=VALUE")
    if bad or a.steps < 1 or a.learning_starts < 0 or a.repeats < 1:
        p.error(f"bad --explore {bad}" if bad else "--steps, --repeats >= 1, "
                "--learning-starts >= 0")
    return a


def run_bench(a: argparse.Namespace) -> dict:
    """Every row (and the RSS row), printed; returns the summary, raw results and tables."""
    console = Console(width=max(Console().width, 250))
    info = machine_info()
    console.print(f"bench/train.py — {info['date']}; {info['nproc']} CPUs ({info['cpu']}), "
                  f"load {info['load']}; Python {info['python']}, torch {info['torch']} "
                  f"({info['torch_threads']} torch thread(s), ours and SB3), SB3 {info['sb3']}")
    specs = []
    if a.env in ("kestrel", "all"):
        specs += ([f"kestrel:{x}{v}" for x in a.explores for v in ["", *(f"@{k}" for k in a.variants)]]
                  + ([] if a.no_sb3 else ["kestrel:sb3"])
                  + ([] if a.no_env_alone else ["kestrel:env"]))
    if a.env in ("cartpole", "all"):
        specs += ([f"cartpole:epsilon{v}" for v in ["", *(f"@{k}" for k in a.variants)]]
                  + ([] if a.no_sb3 else ["cartpole:sb3"]))
    results: dict[str, list] = {s: [] for s in specs}
    for r in range(a.repeats):
        for spec in (specs if r % 2 == 0 else specs[::-1]):  # alternate the order vs drift
            results[spec].append(run_child(spec, a, console))
    rss = None if a.skip_rss else run_child("rss", a, console)
    summary = summarise(results)
    return {"summary": summary, "results": results, "rss": rss, "info": info,
            "tables": print_tables(console, summary, a, rss)}


def main(argv=None) -> int:
    a = parse_args(argv)
    if a._child:
        print(RESULT_TAG + json.dumps(child(a._child, a)), flush=True)
        return 0
    run_bench(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
