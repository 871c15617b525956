"""The training loop: act, step, store, learn on schedule, log, evaluate — resumable after any crash.

``Trainer(config, run_dir, envs).run()`` trains on whatever gymnasium env ``envs.make()``
builds (the Kestrel avoidance env through its link, or any registered id with a ``Discrete``
action space; agent/learn/env_source.py). Read :meth:`Trainer.run` and
:meth:`Trainer.train_episode` top to bottom: that is the algorithm. Per env step the
exploration strategy picks the action (agent/learn/explore.py), the transition goes into the
replay (only the newest frame is stored), and on the schedule (agent/learn/schedules.py) the
updater (agent/learn/updater.py) runs a D3QN update — and, for guidance, a domain-network
update on the same batch — in line or on a learner thread.

Writes in ``run_dir`` (agent/learn/run_log.py): ``config.toml`` (the resolved config),
``episodes.csv``, ``choices.csv``, ``eval.csv``, TensorBoard events and ``checkpoints/``.
Worlds (:mod:`agent.learn.world_seeds`): training episode i flies ``train_world_seed(seed,
i)``; evaluations fly the validation worlds, which pick ``best.pt``; the final test flies
``best.pt`` on the test worlds. The three sets never meet, and the held-out ones are the same
for every trial.

Resume: a fresh run writes ``ckpt-000000.pt`` before its first episode, so every row on disk
has a checkpoint to go on from; the newest readable checkpoint is loaded (every counter,
network, optimiser, replay, exploration state and RNG) and the records after it are dropped.
"""
from __future__ import annotations

import enum
import logging
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from . import atomic
from agent.env.episode_runner import LINK_LOST_STATUS, EpisodeRunner, status_name

from .checkpoint import CheckpointManager
from .config import Device, TrainConfig, to_toml
from .d3qn import D3QN, Diverged
from .diagnostics import EpisodeDiagnostics
from .env_source import EnvSource, GymEnvSource
from .explore import make_explorer
from .memory import keep_freed_memory
from .replay import FrameReplay, ReplayConfig, StorageDtype
from .run_log import EpisodeRow, RunLog, count_rows, rounded
from .schedules import Schedules
from .stage_timers import StageTimers
from .updater import Updater
from .world_seeds import (SEED_SPACE, WorldSet, test_world_seed, train_world_seed,
                          validation_world_seed)

log = logging.getLogger(__name__)

__all__ = ["SEED_SPACE", "Trainer", "TrainResult", "RunStatus", "ResumeError", "GymEnvSource",
           "EnvSource", "count_rows", "train_world_seed", "validation_world_seed",
           "test_world_seed", "resolve_device"]


class RunStatus(enum.Enum):
    """How a training run ended."""

    COMPLETED = "completed"  #: the episode / step budget was reached
    STOPPED = "stopped"  #: a clean stop was asked (SIGINT/SIGTERM); checkpoint written
    DIVERGED = "diverged"  #: a NaN/Inf appeared; the last good checkpoint is kept
    NO_UPDATES = "no_updates"  #: the budget was reached without a single gradient update


class ResumeError(ValueError):
    """``resume=True`` but the run cannot go on exactly (rows without a checkpoint)."""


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
        self.device = resolve_device(config.device)
        self.schedules = Schedules(config.d3qn, config.explore, config.replay.beta0)
        self.timers = StageTimers()
        self.episode_runner: EpisodeRunner | None = None
        """Resets and flies the env with the one link-loss policy (agent/env/episode_runner.py)."""
        self.episode = 0  # completed training episodes
        self.global_step = 0  # env steps taken in training
        self.best_eval: float | None = None
        self.steps_per_s = 0.0
        self.updater: Updater | None = None
        self.records: RunLog | None = None
        self._choices: list[tuple] = []  # this episode's choices.csv rows

    # ================================================================== the loop
    def run(self) -> TrainResult:
        """Train until the budget (episodes or env steps) is spent; test ``best.pt``."""
        cfg = self.cfg
        found = self._checkpoint_to_resume()
        try:
            self._start(found)
        except BaseException:
            self._close()  # the env (and a bridge it started) goes with the failed start
            raise
        bar = self._progress_bar()
        status, message, test_return = RunStatus.COMPLETED, "", None
        self._last_eval_step = max((step for _, step in self.records.kept_val), default=0)
        t_start = time.perf_counter()
        self._sps_t0, self._sps_step0 = t_start, self.global_step
        try:
            if self.resume and self._missed_eval():
                self._evaluate()  # due when the run stopped (Ctrl-C): as the run would have
            while not self._budget_done():
                row = self.train_episode()
                self._record(row)
                # every episode end is a hand-over, so that where checkpoints fall (each
                # checkpoint hands over) does not change the run: with prioritized replay an
                # early hand-over changed guidance's choices after the first checkpoint
                self.updater.join(self.global_step)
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
                test_return = self._final_test()
                if self.schedules.updates_possible(self.global_step) and self.agent.updates == 0:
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
        dt = time.perf_counter() - t_start
        self.timers.add("total", dt)
        self.steps_per_s = (self.global_step - self._sps_step0) / dt if dt > 0 else 0.0
        return TrainResult(status, self.episode, self.global_step, list(self.records.rows),
                           message, self.best_eval, test_return)

    def train_episode(self) -> EpisodeRow:
        """One training episode: act → step → store → learn on schedule, until it ends."""
        cfg, explorer, replay, updater, tm = (self.cfg, self.explorer, self.replay,
                                               self.updater, self.timers)
        t0 = time.perf_counter()
        ep_index = self.episode
        world_seed = train_world_seed(cfg.seed, ep_index)
        obs, info = self._reset(world_seed, ep_index)
        env = self.episode_runner.env
        _check_finite("observation at reset", obs)
        replay.start_episode(self._frame(obs))
        diag = EpisodeDiagnostics(self.n_actions)
        diag.position(info.get("position_ned_m"))
        steps, total, explored, sim_s = 0, 0.0, 0, 0.0
        while True:
            # act
            ta = time.perf_counter()
            choice = explorer.act(obs, self.global_step, ep_index + 1)
            tb = time.perf_counter()
            # step
            obs, reward, terminated, truncated, info = env.step(choice.action)
            tc = time.perf_counter()
            tm.add("act", tb - ta)
            tm.add("env", tc - tb)
            _check_finite("observation", obs)
            _check_finite("reward", reward)
            self.global_step += 1
            steps += 1
            total += float(reward)
            explored += int(choice.explored)
            sim_s = float(info.get("sim_time_s", sim_s))
            diag.choice(choice)
            diag.position(info.get("position_ned_m"))
            self._choices.append((self.global_step, ep_index, choice.action, int(choice.explored),
                                  int(choice.guided), rounded(choice.loglik_range, 4),
                                  rounded(choice.pred_spread, 6)))
            # store
            replay.add(choice.action, float(reward), self._frame(obs), bool(terminated),
                       bool(truncated))
            tm.add("replay_add", time.perf_counter() - tc)
            # learn on schedule
            if self.schedules.learn_due(self.global_step, len(replay)):
                updater.learn(self.global_step)
            if self.schedules.hard_target_due(self.global_step):
                updater.hard_target_update(self.global_step)
            # end of episode?
            if terminated or truncated:
                status = status_name(info, terminated, truncated)
                break
            if self.should_stop():
                status = "interrupted"
                break
            if cfg.total_steps is not None and self.global_step >= cfg.total_steps:
                status = "step_budget"
                break
        if status == LINK_LOST_STATUS and self.episode_runner.recover():
            status = "bridge_restarted"
        self._log_link(info)
        return EpisodeRow(ep_index, self.global_step, steps, total, status,
                          explored / max(steps, 1), explorer.rate(self.global_step, ep_index + 1),
                          time.perf_counter() - t0, sim_s, world_seed, diag.row())

    def _record(self, row: EpisodeRow) -> None:
        """The episode's row, choices and TensorBoard scalars (agent/learn/run_log.py)."""
        self.episode += 1
        scalars = {"charts/SPS": self._sps(),
                   "charts/learning_rate": self.agent.optimizer.param_groups[0]["lr"]}
        scalars.update({f"explore/{k}": v for k, v in self.explorer.stats.items()})
        self.records.episode(row, self._choices, scalars)
        self._choices = []

    # ================================================================== evaluation
    def _evaluate(self) -> float:
        """``eval_episodes`` greedy episodes on the validation worlds; keeps best.pt."""
        cfg = self.cfg
        self.updater.join(self.global_step)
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

    def _final_test(self) -> float | None:
        """The final test's mean return (None without ``test_episodes``); a complete test
        kept on resume is not flown again."""
        n = self.cfg.test_episodes
        if not n:
            return None
        if len(self.records.kept_test) == n:
            return statistics.fmean(self.records.kept_test)  # tested already
        return self._test()

    def _test(self) -> float:
        """The final test: ``best.pt`` (the best validation return; the final weights if no
        validation ran) greedy on ``test_episodes`` test worlds. Returns the mean return."""
        t0 = time.perf_counter()
        self.updater.join(self.global_step)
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

    def _greedy_episodes(self, which: WorldSet, n: int, greedy: Callable[[np.ndarray], int]
                         ) -> tuple[list[float], list[int]]:
        """``n`` greedy episodes on the first ``n`` worlds of ``which``; rows → eval.csv."""
        rets, lens = [], []

        def finite(obs, reward, info) -> None:  # reward None: the reset
            _check_finite("observation at reset" if reward is None else "observation", obs)

        for j in range(n):
            ws = (validation_world_seed(j) if which is WorldSet.VALIDATION
                  else test_world_seed(j))
            res = self.episode_runner.run(lambda obs, info: greedy(obs), ws,
                                    options=self.envs.reset_options(ws, None), on_step=finite)
            rets.append(res.episode_return)
            lens.append(res.steps)
            self.records.eval_row(after_episode=self.episode, global_step=self.global_step,
                                  split=which.value, eval_episode=j, steps=res.steps,
                                  reward=round(res.episode_return, 5), status=res.status,
                                  world_seed=ws)
        self.records.flush_eval()
        return rets, lens

    # ================================================================== schedule of the run
    def _budget_done(self) -> bool:
        c = self.cfg
        return ((c.episodes is not None and self.episode >= c.episodes)
                or (c.total_steps is not None and self.global_step >= c.total_steps))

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
        return not any(ep == self.episode for ep, _ in self.records.kept_val)

    # ================================================================== building
    def _checkpoint_to_resume(self) -> tuple[Path, dict] | None:
        """With ``resume``: the checkpoint to go on from (None: start from scratch). Refused
        before anything is built or written when the run directory has rows but none."""
        if not self.resume:
            return None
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
        return found

    def _start(self, found: tuple[Path, dict] | None) -> None:
        """Build everything, load ``found`` (a checkpoint), write config.toml, open the
        records and (a fresh run) write ``ckpt-000000.pt``."""
        self._build()
        atomic.clean_stale(self.run_dir)
        atomic.clean_stale(self.ckpts.dir)
        if found is not None:
            path, state = found
            self.load_state_dict(state)
            log.info("resumed from %s (episode %d, step %d)", path.name, self.episode,
                     self.global_step)
        self._resume_state = None
        atomic.write_text(self.run_dir / "config.toml", self.config_toml)
        self.records = RunLog(self.run_dir, resume=self.resume, episode=self.episode,
                              global_step=self.global_step, test_episodes=self.cfg.test_episodes,
                              tensorboard=self.tensorboard)
        if not self.resume:
            self.checkpoint()  # ckpt-000000: from the first row on, there is one to resume from

    def _build(self) -> None:
        """The updater (it pins the acting thread first: the bridge inherits that), the env,
        the replay, the networks and the exploration."""
        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        self.updater = Updater(cfg.d3qn, self.timers)
        self.episode_runner = EpisodeRunner(self._make_env, self.envs.recover)
        env = self.episode_runner.open()
        space = env.action_space
        if not isinstance(space, gym.spaces.Discrete):
            raise ValueError(f"the env's action space is {space}: the learner needs Discrete")
        obs_space = env.observation_space
        if not isinstance(obs_space, gym.spaces.Box):
            raise ValueError(f"the env's observation space is {obs_space}: expected a Box")
        self.obs_shape = tuple(obs_space.shape)
        self.stack = int(self.envs.frame_stack)
        frame_shape = self.obs_shape[1:] if self.stack > 1 else self.obs_shape
        self.replay = FrameReplay(self._replay_config(obs_space), frame_shape, self.stack,
                                  seed=cfg.seed + 1)
        if self.replay.obs_shape != self.obs_shape:
            raise ValueError(f"replay rebuilds {self.replay.obs_shape}, env gives {self.obs_shape}")
        self.n_actions = int(space.n)
        self.agent = D3QN(self.obs_shape, self.n_actions, cfg.d3qn, self.device)
        self.explorer = make_explorer(cfg.explore, self.agent, cfg.seed + 2, self.replay,
                                      self.obs_shape)
        keep_freed_memory()
        self.updater.bind(self.agent, self.explorer, self.replay, self.schedules,
                          lambda key, value: self._scalar(key, value))

    def _replay_config(self, obs_space: gym.spaces.Box) -> ReplayConfig:
        rc = self.cfg.replay
        unit = bool(np.all(obs_space.low >= 0) and np.all(obs_space.high <= 1))
        if rc.storage is StorageDtype.UINT8 and not unit:
            log.info("observations are not in [0, 1]: replay stores float32 frames")
            return ReplayConfig(**{**rc.__dict__, "storage": StorageDtype.FLOAT32})
        return rc

    def _close(self) -> None:
        if self.updater is not None:
            self.updater.close()
        if self.records is not None:
            self.records.close()
        if self.episode_runner is not None:
            self.episode_runner.close()
        self.envs.close()

    # ================================================================== state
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
        """Hand the updates in flight over, then save everything (and policy.pt)."""
        self.updater.join(self.global_step)
        t0 = time.perf_counter()
        path = self.ckpts.save(self.state_dict(), self.episode)
        self.ckpts.save_policy("policy.pt", self.agent.online.state_dict(),
                               self.agent.online.spec(), episode=self.episode,
                               global_step=self.global_step, config=self.config_toml)
        self.timers.add("checkpoint", time.perf_counter() - t0)
        return path

    @property
    def learner_busy_s(self) -> float:
        """Wall seconds the thread running the updates spent on them (bench/train.py)."""
        return self.updater.learner_busy_s if self.updater is not None else 0.0

    @property
    def compiled(self) -> bool:
        """Whether the learning networks run compiled (``d3qn.compile_update`` and it worked)."""
        return self.updater is not None and self.updater.compiled

    # ================================================================== env and link
    def _make_env(self) -> gym.Env:
        env = self.envs.make()
        torch.set_num_threads(self.cfg.torch_threads)  # after the env: the detector sets its own
        return env

    def _reset(self, world_seed: int, episode: int | None):
        """Reset to ``world_seed``; a lost link is recovered (the runner's policy: 3 tries)."""
        obs, info, _ = self.episode_runner.reset(world_seed, self.envs.reset_options(world_seed, episode))
        return obs, info

    @property
    def env(self) -> gym.Env | None:
        """The env flying now."""
        return self.episode_runner.env if self.episode_runner is not None else None

    def _frame(self, obs: np.ndarray) -> np.ndarray:
        return obs[-1] if self.stack > 1 else obs

    def _log_link(self, info: dict) -> None:
        link = info.get("link")
        if not link:
            return
        for k in ("frame_drops", "packets_lost", "heartbeat_losses", "frames_ok"):
            if k in link:
                self._scalar(f"link/{k}", float(link[k]))

    # ================================================================== progress
    def _scalar(self, key: str, value: float) -> None:
        if self.records is not None:
            self.records.scalar(key, value, self.global_step)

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
        rows = self.records.rows
        block = rows[-self.cfg.block_episodes:]
        return {"block_R": f"{statistics.fmean(r.reward for r in block):.2f}" if block else "-",
                "SPS": f"{self._sps():.0f}",
                "explore": f"{rows[-1].explore_share:.2f}" if rows else "-"}

    def _sps(self) -> float:
        dt = time.perf_counter() - self._sps_t0
        return (self.global_step - self._sps_step0) / dt if dt > 0 else 0.0


def resolve_device(d: Device) -> torch.device:
    """The torch device of ``device = cpu | cuda | auto``."""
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
