"""The training loop: act, store, learn, evaluate, checkpoint — resumable after any crash.

``Trainer(config, run_dir, envs).run()`` trains on whatever gymnasium env ``envs.make()``
builds (the Kestrel avoidance env through its link, or any registered id with a ``Discrete``
action space). Per env step: the exploration strategy picks the action, the transition goes
into the replay (only the newest frame is stored), and every ``train_every_steps`` steps one
D3QN update (and, for guidance, one domain-network update on the same batch) runs.

Writes in ``run_dir``: ``config.toml`` (the resolved config), ``episodes.csv`` (one row per
training episode, flushed as it ends, with what the exploration did:
:mod:`agent.learn.diagnostics`), ``choices.csv`` (every training step's action, whether it
was explored and what guided it), ``eval.csv`` (greedy episodes: ``split`` ``val`` during
training, ``test`` once at the end for ``best.pt``), TensorBoard events (CleanRL's keys)
and ``checkpoints/``. Worlds (:mod:`agent.learn.world_seeds`): training episode i flies
``train_world_seed(seed, i)``; evaluations fly the validation worlds, which pick ``best.pt``;
the final test flies ``best.pt`` on the test worlds. The three sets never meet, and the
held-out ones are the same for every trial.

Resume: a fresh run writes ``ckpt-000000.pt`` before its first episode, so every row on
disk has a checkpoint to go on from; the newest readable checkpoint is loaded (every
counter, network, optimiser, replay, exploration state and RNG); rows of the CSVs after it are dropped and TensorBoard purges the
events after its step, so no episode is lost or counted twice and the step axis stays one line.
"""
from __future__ import annotations

import csv
import enum
import io
from concurrent.futures import Future, ThreadPoolExecutor
import logging
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import gymnasium as gym
import numpy as np
import torch

from . import atomic
from .checkpoint import CheckpointManager
from .config import Device, ExploreKind, LearnThread, TargetUpdate, TrainConfig, to_toml
from .d3qn import D3QN, Diverged
from .diagnostics import DIAG_FIELDS, EpisodeDiagnostics
from .compiled import compile_learners
from .explore import make_explorer
from .helper import Helper
from .memory import keep_freed_memory
from .replay import FrameReplay, ReplayConfig, StorageDtype
from .world_seeds import (SEED_SPACE, WorldSet, test_world_seed, train_world_seed,
                          validation_world_seed)

log = logging.getLogger(__name__)

__all__ = ["SEED_SPACE", "Trainer", "train_world_seed", "validation_world_seed",
           "test_world_seed"]

EPISODE_FIELDS = ("episode", "global_step", "steps", "reward", "status", "explore_share",
                  "epsilon", "wall_s", "sim_s", "world_seed") + DIAG_FIELDS
EVAL_FIELDS = ("after_episode", "global_step", "split", "eval_episode", "steps", "reward",
               "status", "world_seed")
CHOICE_FIELDS = ("global_step", "episode", "action", "explored", "guided", "loglik_range",
                 "pred_spread")
"""choices.csv: one row per training step (global_step counts from 1)."""


class RunStatus(enum.Enum):
    """How a training run ended."""

    COMPLETED = "completed"  #: the episode / step budget was reached
    STOPPED = "stopped"  #: a clean stop was asked (SIGINT/SIGTERM); checkpoint written
    DIVERGED = "diverged"  #: a NaN/Inf appeared; the last good checkpoint is kept
    NO_UPDATES = "no_updates"  #: the budget was reached without a single gradient update


class ResumeError(ValueError):
    """``resume=True`` but the run cannot go on exactly (rows without a checkpoint)."""


def count_rows(path: Path) -> int:
    """Data rows of a CSV file (0 when it does not exist or cannot be read)."""
    try:
        with open(path, newline="") as f:
            return max(sum(1 for _ in f) - 1, 0)
    except OSError:
        return 0


class EnvSource(Protocol):
    """Builds the env the trainer flies and brings it back after a lost link."""

    frame_stack: int
    """Frames the env's observation stacks (newest last); 1: the obs is one frame."""

    def make(self) -> gym.Env: ...

    def reset_options(self, world_seed: int, episode: int | None) -> dict | None:
        """The ``options`` of the reset that starts world ``world_seed`` (e.g. its layout)."""
        ...

    def recover(self) -> bool:
        """After a lost link: make the vehicle reachable again; True if it was restarted."""
        ...

    def close(self) -> None: ...


class GymEnvSource:
    """A registered gymnasium id (vector or single-frame observations; no frame stack)."""

    frame_stack = 1

    def __init__(self, env_id: str, max_episode_steps: int | None = None) -> None:
        self.env_id = env_id
        self.max_episode_steps = max_episode_steps
        if env_id.startswith("Kestrel/"):
            from agent.env.chain import register
            register()
        try:
            gym.spec(env_id)
        except gym.error.Error as exc:
            raise ValueError(f"--env-id {env_id!r}: not a registered gymnasium id ({exc})") from None

    def make(self) -> gym.Env:
        kw = {"max_episode_steps": self.max_episode_steps} if self.max_episode_steps else {}
        return gym.make(self.env_id, **kw)

    def reset_options(self, world_seed: int, episode: int | None) -> dict | None:
        return {"episode": episode} if episode is not None else None

    def recover(self) -> bool:
        return False

    def close(self) -> None:
        pass


@dataclass
class EpisodeRow:
    """One row of episodes.csv."""

    episode: int
    global_step: int
    steps: int
    reward: float
    status: str
    explore_share: float
    epsilon: float
    wall_s: float
    sim_s: float
    world_seed: int
    diag: dict = field(default_factory=dict)
    """What the exploration did (:data:`agent.learn.diagnostics.DIAG_FIELDS`)."""

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "diag"}
        for k in ("reward", "explore_share", "epsilon", "wall_s", "sim_s"):
            d[k] = round(float(d[k]), 5)
        d.update(self.diag)
        return d


@dataclass
class TrainResult:
    """What ``Trainer.run`` returns."""

    status: RunStatus
    episodes: int
    global_step: int
    rows: list[EpisodeRow] = field(default_factory=list)
    message: str = ""
    best_eval_return: float | None = None
    test_return: float | None = None
    """Mean return of ``best.pt`` (or the final weights) on the test worlds; None: no test."""


def _status_name(info: dict, terminated: bool, truncated: bool) -> str:
    s = info.get("status")
    if isinstance(s, enum.Enum):
        return str(s.value)
    if isinstance(s, str):
        return s
    return "terminated" if terminated else ("truncated" if truncated else "running")


def _resolve_device(d: Device) -> torch.device:
    if d is Device.CUDA:
        if not torch.cuda.is_available():
            raise ValueError("device = 'cuda' but no CUDA device is available (use auto or cpu)")
        return torch.device("cuda")
    if d is Device.AUTO and torch.cuda.is_available():
        return torch.device("cuda")
    return torch.device("cpu")


def _check_finite(what: str, value) -> None:
    arr = np.asarray(value)
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise Diverged(f"non-finite {what}")


class _Timers:
    """Wall seconds per stage, summed (bench/train.py reads them)."""

    def __init__(self) -> None:
        self.s: dict[str, float] = {}

    def add(self, name: str, dt: float) -> None:
        self.s[name] = self.s.get(name, 0.0) + dt


class Trainer:
    """One training run in ``run_dir`` (see module docstring)."""

    def __init__(self, config: TrainConfig, run_dir: str | Path, envs: EnvSource, *,
                 resume: bool = False, progress: bool = True,
                 should_stop: Callable[[], bool] | None = None,
                 tensorboard: bool = True,
                 resume_state: tuple[Path, dict] | None = None) -> None:
        self.cfg = config
        self._resume_state = resume_state
        """With ``resume``: the checkpoint already loaded by the caller (path, state)."""
        self.config_toml = to_toml(config)
        """The resolved config as TOML: the run's config.toml, and the copy every checkpoint
        and policy file carries (``kestrel fly --policy`` rebuilds the env from it)."""
        self.run_dir = Path(run_dir)
        self.envs = envs
        self.resume = resume
        self.progress = progress
        self.should_stop = should_stop or (lambda: False)
        self.tensorboard = tensorboard
        self.ckpts = CheckpointManager(self.run_dir, config.keep_checkpoints)
        self.device = _resolve_device(config.device)
        self.timers = _Timers()
        self.env: gym.Env | None = None
        self.episode = 0  # completed training episodes
        self.global_step = 0
        self.best_eval: float | None = None
        self.rows: list[EpisodeRow] = []
        self._kept_test: list[float] = []
        self._kept_val: list[tuple[int, int]] = []
        self.steps_per_s = 0.0
        self._pool: ThreadPoolExecutor | None = None
        self._pending: tuple[Future, list, list | None] | None = None
        """The Q updates in flight: (future, their batches, the explorer's results when it
        learnt on the acting thread)."""
        self._learner_cpus: list[int] | None = None  # d3qn.pin_learner: the learner thread's CPU
        self._helper: Helper | None = None  # d3qn.helper_thread: the learner's second thread
        self.compiled = False
        """Whether the learning networks run compiled (``d3qn.compile_update`` and it worked)."""
        self.learner_busy_s = 0.0
        """Wall seconds the thread running the updates spent on them, less its waits for the
        helper (bench/train.py's "learner busy" column)."""
        self._main_cpus: set[int] | None = None  # the affinity to restore at the end

    # ------------------------------------------------------------------ setup
    def _setup(self) -> None:
        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        all_cpus = (set(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None)
        self._pin_threads()
        self.env = self.envs.make()
        torch.set_num_threads(cfg.torch_threads)  # after the env: the detector sets its own
        space = self.env.action_space
        if not isinstance(space, gym.spaces.Discrete):
            raise ValueError(f"the env's action space is {space}: the learner needs Discrete")
        obs_space = self.env.observation_space
        if not isinstance(obs_space, gym.spaces.Box):
            raise ValueError(f"the env's observation space is {obs_space}: expected a Box")
        self.obs_shape = tuple(obs_space.shape)
        stack = int(self.envs.frame_stack)
        frame_shape = self.obs_shape[1:] if stack > 1 else self.obs_shape
        rcfg = self._replay_config(obs_space)
        self.replay = FrameReplay(rcfg, frame_shape, stack, seed=cfg.seed + 1)
        if self.replay.obs_shape != self.obs_shape:
            raise ValueError(f"replay rebuilds {self.replay.obs_shape}, env gives {self.obs_shape}")
        self.n_actions = int(space.n)
        self.agent = D3QN(self.obs_shape, self.n_actions, cfg.d3qn, self.device)
        self.explorer = make_explorer(cfg.explore, self.agent, cfg.seed + 2, self.replay,
                                      self.obs_shape)
        self.stack = stack
        keep_freed_memory()
        if cfg.d3qn.helper_thread:
            cpus = None  # not pinned: it keeps the affinity of the thread that starts it
            if self._main_cpus:  # pin_learner moved the threads: all CPUs, or the acting ones
                cpus = all_cpus if cfg.d3qn.helper_all_cpus else set(os.sched_getaffinity(0))
            self._helper = Helper(cpus, idle_priority=cfg.d3qn.helper_idle_priority)
        if cfg.d3qn.overlap:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="kestrel-learner",
                                            initializer=self._pin_learner)
            self.agent.enable_acting_copies(target_too=cfg.explore.kind is ExploreKind.CONVERGENCE)
            domain = getattr(self.explorer, "domain", None)
            if domain is not None:
                domain.enable_acting_copy()
        if cfg.d3qn.compile_update:  # after the acting copies: they stay eager
            self._compile()

    def _compile(self) -> None:
        """``d3qn.compile_update``: compile the learning networks now (timer ``compile``)."""
        b = self.cfg.d3qn.batch_size
        modules, warmups = [self.agent.online, self.agent.target], [
            lambda: self.agent.warm_compiled(b)]
        domain = getattr(self.explorer, "domain", None)
        if domain is not None:
            modules.append(domain.net)
            warmups.append(lambda: domain.warm_compiled(b))
        self.compiled, seconds = compile_learners(modules, warmups)
        self.timers.add("compile", seconds)

    def _pin_threads(self) -> None:
        """``d3qn.pin_learner``: this (the acting) thread onto all CPUs but the last — the
        bridge started next inherits it — and the learner thread, once it starts, onto the last
        (Linux: ``sched_setaffinity`` with pid 0 sets the calling thread only)."""
        d = self.cfg.d3qn
        if not (d.overlap and d.pin_learner and hasattr(os, "sched_setaffinity")):
            return
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            return
        self._main_cpus = set(cpus)
        self._learner_cpus = cpus[-1:]
        os.sched_setaffinity(0, cpus[:-1])

    def _pin_learner(self) -> None:
        if self._learner_cpus:
            os.sched_setaffinity(0, self._learner_cpus)

    def _unpin(self) -> None:
        if self._main_cpus:
            os.sched_setaffinity(0, self._main_cpus)
            self._main_cpus = None

    def _replay_config(self, obs_space: gym.spaces.Box) -> ReplayConfig:
        rc = self.cfg.replay
        unit = bool(np.all(obs_space.low >= 0) and np.all(obs_space.high <= 1))
        if rc.storage is StorageDtype.UINT8 and not unit:
            log.info("observations are not in [0, 1]: replay stores float32 frames")
            return ReplayConfig(**{**rc.__dict__, "storage": StorageDtype.FLOAT32})
        return rc

    def _frame(self, obs: np.ndarray) -> np.ndarray:
        return obs[-1] if self.stack > 1 else obs

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {"agent": self.agent.state_dict(),
                "replay": self.replay.state_dict() if self.cfg.checkpoint_replay else None,
                "explore": self.explorer.state_dict(),
                "counters": {"episode": self.episode, "global_step": self.global_step,
                             "best_eval": self.best_eval},
                "rng": {"torch": torch.get_rng_state()},
                "config": self.config_toml}

    def load_state_dict(self, d: dict) -> None:
        self.agent.load_state_dict(d["agent"])
        if d.get("replay") is not None:
            self.replay.load_state_dict(d["replay"])
        else:
            log.warning("checkpoint has no replay memory: resuming with an empty one")
        self.explorer.load_state_dict(d["explore"])
        c = d["counters"]
        self.episode, self.global_step = int(c["episode"]), int(c["global_step"])
        self.best_eval = None if c.get("best_eval") is None else float(c["best_eval"])
        torch.set_rng_state(d["rng"]["torch"])

    def checkpoint(self) -> Path:
        self._join()
        t0 = time.perf_counter()
        path = self.ckpts.save(self.state_dict(), self.episode)
        self.ckpts.save_policy("policy.pt", self.agent.online.state_dict(),
                               self.agent.online.spec(), episode=self.episode,
                               global_step=self.global_step, config=self.config_toml)
        self.timers.add("checkpoint", time.perf_counter() - t0)
        return path

    # ------------------------------------------------------------------ files
    def _open_outputs(self) -> None:
        self._csv = self._open_csv("episodes.csv", EPISODE_FIELDS, "episode", self.episode)
        self._eval_csv = self._open_csv("eval.csv", EVAL_FIELDS, "after_episode", self.episode,
                                        inclusive=True)
        self._choices_csv = self._open_csv("choices.csv", CHOICE_FIELDS, "global_step",
                                           self.global_step, inclusive=True)
        self._choices: list[tuple] = []
        self.writer = None
        if self.tensorboard:
            from torch.utils.tensorboard import SummaryWriter
            kw = {"purge_step": self.global_step} if self.resume else {}
            self.writer = SummaryWriter(str(self.run_dir / "tb"), **kw)

    def _open_csv(self, name: str, fields: tuple[str, ...], key: str, upto: int,
                  inclusive: bool = False):
        """Open ``name`` for appending; on resume first keep only rows with key < upto (≤).

        The trimmed copy is written to a temp file and renamed over the old one
        (:mod:`agent.learn.atomic`), so a kill at any moment leaves the old rows or the kept
        ones, never an empty or cut file. In eval.csv, ``test`` rows are kept only when the
        test is complete (``test_episodes`` of them at this step): a test cut by a kill is
        flown again, a complete one is not flown twice."""
        path = self.run_dir / name
        kept: list[dict] = []
        if self.resume and path.exists():
            with open(path, newline="") as f:
                for row in csv.DictReader(f):
                    try:
                        k = int(row[key])
                    except (KeyError, TypeError, ValueError):
                        continue
                    if None in row.values():
                        continue  # a row cut short by a kill
                    if k < upto or (inclusive and k == upto):
                        kept.append(row)
            if name == "eval.csv":
                tests = [r for r in kept if r.get("split") == "test"]
                if tests and (len(tests) != self.cfg.test_episodes
                              or any(int(r["global_step"]) != self.global_step for r in tests)):
                    kept = [r for r in kept if r.get("split") != "test"]
        buf = io.StringIO(newline="")
        w = csv.DictWriter(buf, fieldnames=fields)
        w.writeheader()
        for row in kept:
            w.writerow({k: row.get(k, "") for k in fields})
        atomic.write_text(path, buf.getvalue())  # a fresh run: the header alone
        f = open(path, "a", newline="")
        w = csv.DictWriter(f, fieldnames=fields)
        if name == "episodes.csv":
            base = [k for k in fields if k not in DIAG_FIELDS]
            self.rows = [EpisodeRow(**{k: _parse(k, row[k]) for k in base},
                                    diag={k: row.get(k, "") for k in DIAG_FIELDS})
                         for row in kept]
        if name == "eval.csv":
            self._kept_test = [float(r["reward"]) for r in kept if r.get("split") == "test"]
            self._kept_val = []  # (after_episode, global_step) of the validation rows kept
            for r in kept:
                if r.get("split", "val") == "val":
                    try:
                        self._kept_val.append((int(r["after_episode"]), int(r["global_step"])))
                    except (KeyError, TypeError, ValueError):
                        continue
        return f, w

    def _scalar(self, key: str, value: float, step: int | None = None) -> None:
        if self.writer is not None and value is not None and math.isfinite(value):
            self.writer.add_scalar(key, value, self.global_step if step is None else step)

    # ------------------------------------------------------------------ run
    def run(self) -> TrainResult:
        cfg = self.cfg
        found = None
        if self.resume:  # refused before anything is built or written
            found = self._resume_state or self.ckpts.load_latest()
            if found is None:
                n = count_rows(self.run_dir / "episodes.csv")
                if n:
                    raise ResumeError(
                        f"--resume: {self.run_dir} holds {n} episodes but no periodic "
                        f"checkpoint (checkpoints/ckpt-*.pt) to go on from: start fresh with "
                        f"another --run-dir (or delete {self.run_dir})")
                log.info("--resume: no checkpoint and no episode in %s: starting from scratch",
                         self.run_dir)
                self.resume = False
        try:
            self._start(found)
        except BaseException:
            self._close()  # the env (and a bridge it started) goes with the failed start
            raise
        bar = self._progress_bar()
        status, message = RunStatus.COMPLETED, ""
        test_return = None
        self._last_eval_step = max((step for _, step in self._kept_val), default=0)
        t_start = time.perf_counter()
        self._sps_t0, self._sps_step0 = t_start, self.global_step
        try:
            if self.resume and self._missed_eval():
                self._evaluate()  # due when the run stopped (Ctrl-C): as the run would have
            while not self._budget_done():
                row = self._train_episode()
                self._record(row)
                if bar is not None:
                    bar.update(1 if cfg.episodes else row.steps)
                    bar.set_postfix(self._postfix(), refresh=False)
                if row.status == "interrupted":
                    status, message = RunStatus.STOPPED, "stopped on request"
                    self.checkpoint()
                    break
                if self._eval_due():
                    self._evaluate()
                if cfg.checkpoint_every_episodes and \
                        self.episode % cfg.checkpoint_every_episodes == 0:
                    self.checkpoint()
            else:
                if self._evaluating() and self._last_eval_step != self.global_step:
                    self._evaluate()
                self.checkpoint()
                if cfg.test_episodes and len(self._kept_test) == cfg.test_episodes:
                    test_return = statistics.fmean(self._kept_test)  # tested already
                elif cfg.test_episodes:
                    test_return = self._test()
                if self._updates_due() and self.agent.updates == 0:
                    status = RunStatus.NO_UPDATES
                    message = (f"no gradient update in {self.global_step} steps (learning "
                               f"starts after {cfg.d3qn.learning_starts_steps} steps, batches of "
                               f"{cfg.d3qn.batch_size}): lower d3qn.learning_starts_steps or "
                               "d3qn.batch_size, or give a larger budget")
        except Diverged as exc:
            status, message = RunStatus.DIVERGED, str(exc)
            log.error("training stopped: %s (last good checkpoint kept)", exc)
        finally:
            if bar is not None:
                bar.close()
            self._close()
        self.timers.add("total", time.perf_counter() - t_start)
        dt = time.perf_counter() - t_start
        self.steps_per_s = (self.global_step - self._sps_step0) / dt if dt > 0 else 0.0
        return TrainResult(status, self.episode, self.global_step, list(self.rows), message,
                           self.best_eval, test_return)

    def _start(self, found: tuple[Path, dict] | None) -> None:
        """Build everything, load ``found`` (a checkpoint), write config.toml, open the
        records and (a fresh run) write ``ckpt-000000.pt``."""
        self._setup()
        atomic.clean_stale(self.run_dir)
        atomic.clean_stale(self.ckpts.dir)
        if found is not None:
            path, state = found
            self.load_state_dict(state)
            log.info("resumed from %s (episode %d, step %d)", path.name, self.episode,
                     self.global_step)
        self._resume_state = None
        atomic.write_text(self.run_dir / "config.toml", self.config_toml)
        self._open_outputs()
        if not self.resume:
            self.checkpoint()  # ckpt-000000: from the first row on, there is one to resume from

    def _updates_due(self) -> bool:
        """Whether this run's steps were enough for at least one update."""
        d = self.cfg.d3qn
        return self.global_step >= max(d.learning_starts_steps + d.train_every_steps,
                                       d.batch_size + d.train_every_steps)

    def _missed_eval(self) -> bool:
        """After loading a checkpoint: the validation due at its step had not run (the run
        was stopped right after that episode, before evaluating)."""
        c = self.cfg
        if not self._evaluating() or self.global_step == 0:
            return False
        if c.eval_every_steps:
            return self._eval_due()
        if self.episode % c.eval_every_episodes:
            return False
        return not any(ep == self.episode for ep, _ in self._kept_val)

    def _evaluating(self) -> bool:
        return bool(self.cfg.eval_every_steps or self.cfg.eval_every_episodes)

    def _eval_due(self) -> bool:
        """After an episode: by env steps (``eval_every_steps``: the first episode end at or
        past each multiple), else by episodes (``eval_every_episodes``)."""
        c = self.cfg
        if c.eval_every_steps:
            return (self.global_step // c.eval_every_steps
                    > self._last_eval_step // c.eval_every_steps)
        return bool(c.eval_every_episodes) and self.episode % c.eval_every_episodes == 0

    def _budget_done(self) -> bool:
        c = self.cfg
        return ((c.episodes is not None and self.episode >= c.episodes)
                or (c.total_steps is not None and self.global_step >= c.total_steps))

    def _progress_bar(self):
        if not self.progress:
            return None
        from tqdm import tqdm
        c = self.cfg
        if c.episodes is not None:
            return tqdm(total=c.episodes, initial=self.episode, unit="ep", desc="train",
                        dynamic_ncols=True)
        return tqdm(total=c.total_steps, initial=self.global_step, unit="step", desc="train",
                    dynamic_ncols=True)

    def _postfix(self) -> dict:
        block = self.rows[-self.cfg.block_episodes:]
        return {"block_R": f"{statistics.fmean(r.reward for r in block):.2f}" if block else "-",
                "SPS": f"{self._sps():.0f}",
                "explore": f"{self.rows[-1].explore_share:.2f}" if self.rows else "-"}

    def _sps(self) -> float:
        dt = time.perf_counter() - self._sps_t0
        return (self.global_step - self._sps_step0) / dt if dt > 0 else 0.0

    def _close(self) -> None:
        if self._pool is not None:
            try:
                self._join()
            except Diverged:
                pass
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._helper is not None:
            self._helper.shutdown()
            for key, value in self._helper.timers.items():
                self.timers.add(key.removesuffix("_s"), value)
            self._helper = None
        self._unpin()
        for f, _ in (getattr(self, "_csv", (None, None)), getattr(self, "_eval_csv", (None, None)),
                     getattr(self, "_choices_csv", (None, None))):
            if f is not None:
                f.close()
        if getattr(self, "writer", None) is not None:
            self.writer.close()
        if self.env is not None:
            self.env.close()
            self.env = None
        self.envs.close()

    # ------------------------------------------------------------------ episodes
    def _reset(self, world_seed: int, episode: int | None):
        """Reset to ``world_seed``; a lost link is recovered (up to 3 tries)."""
        from agent.link import LinkError
        options = self.envs.reset_options(world_seed, episode)
        for _ in range(3):
            if self.env is None:
                self.env = self.envs.make()
            try:
                return self.env.reset(seed=world_seed, options=options)
            except LinkError as exc:
                log.warning("reset failed (%s): recovering the vehicle", exc)
                self._recover()
        raise RuntimeError("the vehicle did not come back after 3 resets")

    def _recover(self) -> bool:
        if self.env is not None:
            self.env.close()
            self.env = None
        restarted = self.envs.recover()
        self.env = self.envs.make()
        torch.set_num_threads(self.cfg.torch_threads)
        return restarted

    def _train_episode(self) -> EpisodeRow:
        cfg, d = self.cfg, self.cfg.d3qn
        t0 = time.perf_counter()
        ep_index = self.episode
        world_seed = train_world_seed(cfg.seed, ep_index)
        obs, info = self._reset(world_seed, ep_index)
        _check_finite("observation at reset", obs)
        self.replay.start_episode(self._frame(obs))
        diag = EpisodeDiagnostics(self.n_actions)
        diag.position(info.get("position_ned_m"))
        steps, total, explored, sim_s = 0, 0.0, 0, 0.0
        status = "running"
        tm = self.timers
        while True:
            ta = time.perf_counter()
            choice = self.explorer.act(obs, self.global_step, ep_index + 1)
            tb = time.perf_counter()
            obs, reward, terminated, truncated, info = self.env.step(choice.action)
            tc = time.perf_counter()
            tm.add("act", tb - ta)
            tm.add("env", tc - tb)
            _check_finite("observation", obs)
            _check_finite("reward", reward)
            steps += 1
            total += float(reward)
            explored += int(choice.explored)
            sim_s = float(info.get("sim_time_s", sim_s))
            self.global_step += 1
            diag.choice(choice)
            diag.position(info.get("position_ned_m"))
            self._choices.append((self.global_step, ep_index, choice.action, int(choice.explored),
                                  int(choice.guided), _round(choice.loglik_range, 4),
                                  _round(choice.pred_spread, 6)))
            self.replay.add(choice.action, float(reward), self._frame(obs), bool(terminated),
                            bool(truncated))
            tm.add("replay_add", time.perf_counter() - tc)
            if self.global_step > d.learning_starts_steps and \
                    self.global_step % d.train_every_steps == 0 and len(self.replay) >= d.batch_size:
                self._learn()
            if d.target_update is TargetUpdate.HARD and self.global_step % d.target_period_steps == 0:
                self._join()
                self.agent.hard_update()
                self.agent.sync_acting()
            if terminated or truncated:
                status = _status_name(info, terminated, truncated)
                break
            if self.should_stop():
                status = "interrupted"
                break
            if cfg.total_steps is not None and self.global_step >= cfg.total_steps:
                status = "step_budget"
                break
        if status == "link_lost" and self._recover():
            status = "bridge_restarted"
        self._log_link(info)
        return EpisodeRow(ep_index, self.global_step, steps, total, status,
                          explored / max(steps, 1),
                          self.explorer.rate(self.global_step, ep_index + 1),
                          time.perf_counter() - t0, sim_s, world_seed, diag.row())

    def _learn(self) -> None:
        """Sample ``gradient_steps`` batches and update on them: in line, or on the learner
        thread (overlap), after the previous call there has finished and been taken in.

        Under uniform replay the batches are drawn BEFORE the update in flight is joined, so
        the learner thread (the slower one) does not idle while 2 x batch stacks are gathered:
        the draw does not depend on that update's results, so the batches are the same.
        Prioritized replay draws after the join, with every priority written back: drawn early
        (one update of priority lag) it changes what guidance learns from, and 3 seeds did not
        show that change harmless (docs/results/2026-12-16-priority-lag)."""
        d = self.cfg.d3qn
        if self.replay.config.prioritized:
            self._join()
            batches, tensors = self._draw(d)
        else:
            batches, tensors = self._draw(d)
            self._join()
        if d.learning_rate_end is not None:  # a function of the step: nothing to checkpoint
            self.agent.set_learning_rate(self.agent.learning_rate_at(self.global_step))
        if self._pool is None:
            self._finish(batches, self._update_job(tensors, batches))
            return
        on_acting = self.cfg.d3qn.explorer_learns_on is LearnThread.ACTING
        fut = self._pool.submit(self._update_job, tensors, batches, not on_acting)
        self._pending = (fut, batches, None)
        if on_acting:  # beside the Q updates, on this thread (see D3QNConfig.explorer_learns_on)
            self._pending = (fut, batches, self._explorer_job(tensors))

    def _draw(self, d) -> tuple[list, list[dict]]:
        """``gradient_steps`` batches at the current β, and their tensors."""
        beta0 = self.cfg.replay.beta0
        frac = min(self.global_step / d.beta_anneal_steps, 1.0)
        t0 = time.perf_counter()
        batches = [self.replay.sample(d.batch_size, beta=beta0 + frac * (1 - beta0))
                   for _ in range(d.gradient_steps)]
        tensors = [self.agent.tensors(b) for b in batches]
        self.timers.add("replay_sample", time.perf_counter() - t0)
        return batches, tensors

    def _update_job(self, tensors: list[dict], batches: list,
                    explorer_too: bool = True) -> list[tuple]:
        """The D3QN updates and (``explorer_too``) the exploration's own, e.g. guidance's
        domain network (thread-safe: touches only the learning networks and their optimisers).
        Returns (UpdateStats, explorer stats, update s, explorer s) per batch."""
        t0 = time.perf_counter()
        wait0 = self._helper.timers["helper_wait_s"] if self._helper else 0.0
        out = []
        helper = self._helper
        for t, batch in zip(tensors, batches):
            t1 = time.perf_counter()
            # with the helper: Q_tar(s', ·), then the exploration's update, queued there first
            # (the learner needs the former soonest); see agent.learn.helper
            target = self.agent.submit_target_next(t, helper) if helper else None
            explore = helper.submit(self._explorer_learn, t) if helper and explorer_too else None
            try:
                stats = self.agent.update(batch, t, target_job=target)
            except BaseException:
                if explore is not None:  # let it finish (or never start) before the run stops
                    explore.discard()
                raise
            t_update = time.perf_counter() - t1
            if explore is not None:
                extra, t_explore = explore.result()
            else:
                extra, t_explore = self._explorer_learn(t) if explorer_too else ({}, 0.0)
            out.append((stats, extra, t_update, t_explore))
        waited = (self._helper.timers["helper_wait_s"] - wait0) if self._helper else 0.0
        self.learner_busy_s += time.perf_counter() - t0 - waited  # one writer: this thread
        return out

    def _explorer_job(self, tensors: list[dict]) -> list[tuple[dict, float]]:
        """The exploration's updates on these batches: (stats, s) per batch."""
        return [self._explorer_learn(t) for t in tensors]

    def _explorer_learn(self, t: dict) -> tuple[dict, float]:
        """The exploration's update on one batch: (its stats, seconds taken)."""
        t1 = time.perf_counter()
        return self.explorer.learn(self.global_step, t), time.perf_counter() - t1

    def _join(self) -> None:
        """Wait for the update in flight (if any), take its results in, refresh acting."""
        if self._pending is None:
            return
        fut, batches, explorer = self._pending
        self._pending = None
        t0 = time.perf_counter()
        results = fut.result()  # re-raises Diverged from the learner thread
        self.timers.add("learner_wait", time.perf_counter() - t0)
        if explorer is not None:
            results = [(stats, extra, t_update, t_explore) for (stats, _, t_update, _),
                       (extra, t_explore) in zip(results, explorer)]
        self._finish(batches, results)
        t1 = time.perf_counter()
        self.agent.sync_acting()
        domain = getattr(self.explorer, "domain", None)
        if domain is not None:
            domain.sync_acting()
        self.timers.add("sync", time.perf_counter() - t1)

    def _finish(self, batches: list, results: list[tuple]) -> None:
        tm = self.timers
        first = self.agent.updates - len(results) + 1  # the update number of results[0]
        for i, (batch, (stats, extra, t_update, t_domain)) in enumerate(zip(batches, results)):
            tm.add("update", t_update)
            if extra:
                tm.add("domain", t_domain)
            t0 = time.perf_counter()
            if self.replay.config.prioritized:
                self.replay.update_priorities(batch.indices, stats.td_errors)
            tm.add("replay_sample", time.perf_counter() - t0)
            if (first + i) % 25 == 0:
                self._scalar("losses/td_loss", stats.td_loss)
                self._scalar("losses/q_values", stats.q_mean)
                self._scalar("losses/grad_norm", stats.grad_norm)
                if "domain" in extra:
                    self._scalar("losses/domain", extra["domain"])

    def _record(self, row: EpisodeRow) -> None:
        self.episode += 1
        self.rows.append(row)
        f, w = self._csv
        w.writerow(row.as_dict())
        f.flush()
        cf, cw = self._choices_csv
        for c in self._choices:
            cw.writerow(dict(zip(CHOICE_FIELDS, c)))
        cf.flush()
        self._choices = []
        s = self.global_step
        self._scalar("charts/episodic_return", row.reward, s)
        self._scalar("charts/episodic_length", row.steps, s)
        self._scalar("charts/epsilon", row.epsilon, s)
        self._scalar("charts/explore_share", row.explore_share, s)
        self._scalar("charts/SPS", self._sps(), s)
        self._scalar("charts/learning_rate", self.agent.optimizer.param_groups[0]["lr"], s)
        for k, v in self.explorer.stats.items():
            self._scalar(f"explore/{k}", v, s)
        for k in ("explore_top_share", "explore_entropy", "guide_pred_spread",
                  "guide_loglik_range", "repicks", "all_converged", "alt_min_m", "alt_max_m",
                  "coverage_cells"):
            v = row.diag.get(k)
            if isinstance(v, (int, float)):
                self._scalar(f"diagnostics/{k}", float(v), s)
        counts = row.diag.get("explore_counts")
        if isinstance(counts, str) and counts:
            c = np.array([int(x) for x in counts.split("|")], float)
            if c.sum() > 0:
                for a, share in enumerate(c / c.sum()):
                    self._scalar(f"explore_actions/{a}", float(share), s)

    def _log_link(self, info: dict) -> None:
        link = info.get("link")
        if not link:
            return
        for k in ("frame_drops", "packets_lost", "heartbeat_losses", "frames_ok"):
            if k in link:
                self._scalar(f"link/{k}", float(link[k]))

    # ------------------------------------------------------------------ evaluation
    def _greedy_episodes(self, which: WorldSet, n: int, greedy: Callable[[np.ndarray], int]
                         ) -> tuple[list[float], list[int]]:
        """``n`` greedy episodes on the first ``n`` worlds of ``which``; rows → eval.csv."""
        rets, lens = [], []
        f, w = self._eval_csv
        for j in range(n):
            ws = (validation_world_seed(j) if which is WorldSet.VALIDATION
                  else test_world_seed(j))
            obs, info = self._reset(ws, None)
            _check_finite("observation at reset", obs)
            total, steps = 0.0, 0
            while True:
                obs, r, term, trunc, info = self.env.step(greedy(obs))
                _check_finite("observation", obs)
                total += float(r)
                steps += 1
                if term or trunc:
                    break
            status = _status_name(info, term, trunc)
            if status == "link_lost":
                self._recover()
            rets.append(total)
            lens.append(steps)
            w.writerow({"after_episode": self.episode, "global_step": self.global_step,
                        "split": which.value, "eval_episode": j, "steps": steps,
                        "reward": round(total, 5), "status": status, "world_seed": ws})
        f.flush()
        return rets, lens

    def _test(self) -> float:
        """The final test: ``best.pt`` (the best validation return; the final weights if no
        validation ran) greedy on ``test_episodes`` test worlds. Returns the mean return."""
        t0 = time.perf_counter()
        self._join()
        greedy = self.agent.greedy
        best = self.ckpts.dir / "best.pt"
        if best.exists():
            from .policy import GreedyPolicy
            policy = GreedyPolicy.load(best)
            greedy = lambda obs: policy.act(obs)  # noqa: E731
        rets, lens = self._greedy_episodes(WorldSet.TEST, self.cfg.test_episodes, greedy)
        mean_ret = statistics.fmean(rets)
        self._scalar("test/episodic_return", mean_ret)
        self._scalar("test/episodic_length", statistics.fmean(lens))
        self.timers.add("test", time.perf_counter() - t0)
        return mean_ret

    def _evaluate(self) -> float:
        """``eval_episodes`` greedy episodes on the validation worlds; keeps best.pt."""
        cfg = self.cfg
        self._join()
        t0 = time.perf_counter()
        self._last_eval_step = self.global_step
        rets, lens = self._greedy_episodes(WorldSet.VALIDATION, cfg.eval_episodes,
                                           self.agent.greedy)
        mean_ret = statistics.fmean(rets)
        self._scalar("eval/episodic_return", mean_ret)
        self._scalar("eval/episodic_length", statistics.fmean(lens))
        if self.best_eval is None or mean_ret > self.best_eval:
            self.best_eval = mean_ret
            self.ckpts.save_policy("best.pt", self.agent.online.state_dict(),
                                   self.agent.online.spec(), episode=self.episode,
                                   global_step=self.global_step, eval_return=mean_ret,
                                   config=self.config_toml)
        self.timers.add("eval", time.perf_counter() - t0)
        return mean_ret


def _round(v: float, digits: int):
    return round(v, digits) if math.isfinite(v) else ""


def _parse(key: str, value: str) -> Any:
    if key in ("episode", "global_step", "steps", "world_seed"):
        return int(float(value))
    if key == "status":
        return value
    return float(value)
