"""The learning half of the loop: draw batches, update, hand the new weights to acting.

:class:`Updater` owns everything about *where* and *when* the updates run, so that the
training loop (agent/learn/trainer.py) reads as the algorithm: ``updater.learn(step)`` on the
schedule, ``updater.join()`` before anything that needs the newest weights.

Three ways to run, chosen by ``d3qn.overlap`` and ``d3qn.learner_thread``:

- **inline** (``overlap = false``, CleanRL's loop): each training call updates at once and
  acting uses the new weights from the next step on;
- **overlapped on a learner thread** (the default): the call's updates run on a second thread
  while the env steps on; acting keeps copies of the networks (and of the exploration's own,
  e.g. guidance's domain network), refreshed only when the updates are *handed over* — at the
  next training call, a hard target copy, the end of every episode, a checkpoint (always at
  an episode's end, so it adds no hand-over of its own and where checkpoints fall does not
  change the run) or an evaluation. Acting is therefore one update behind, deterministically;
- **overlapped, inline** (``learner_thread = false``): the same hand-overs, the updates run on
  the acting thread when they are submitted. Same batches, same operations, same hand-overs:
  the run equals the threaded one bit for bit (tests/unit/test_updater.py).

Pinning (``d3qn.pin_learner``): the acting thread — and the bridge process it starts next —
keeps all CPUs but the last, the learner thread gets the last one; restored by :meth:`close`.
The optional helper thread (``d3qn.helper_thread``, agent/learn/helper.py) lives here too.

Nothing the acting thread reads is written by the learner thread between hand-overs: the
networks acting uses are copies, the exploration's counters are handed over by its
``sync_acting`` hook, and each update is given the env step it was submitted at.
"""
from __future__ import annotations

import logging
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable

from .compiled import compile_learners
from .config import D3QNConfig, LearnThread
from .d3qn import D3QN, Diverged
from .helper import Helper
from .replay import FrameReplay
from .schedules import Schedules

log = logging.getLogger(__name__)

Scalar = Callable[[str, float], None]
"""Logs one TensorBoard scalar at the current step."""


class _Done:
    """A finished job with the interface of a ``Future`` (inline overlapped updates)."""

    def __init__(self, value) -> None:
        self._value = value

    def result(self):
        return self._value


class Updater:
    """Runs the D3QN updates and the exploration's own on replay batches (module docstring).

    Build it before the env (it pins the acting thread, whose affinity the bridge inherits),
    then :meth:`bind` the learner's parts once they exist."""

    def __init__(self, config: D3QNConfig, timers) -> None:
        self.cfg = config
        self.timers = timers
        """The trainer's timers: ``update``, ``domain``, ``replay_sample``, ``learner_wait``,
        ``sync``, ``compile`` and the helper's, in seconds."""
        self.learner_busy_s = 0.0
        """Wall seconds the thread running the updates spent on them, less its waits for the
        helper (bench/train.py's "learner busy" column)."""
        self.compiled = False
        """Whether the learning networks run compiled (``d3qn.compile_update`` and it worked)."""
        self._all_cpus = (set(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                          else None)
        self._main_cpus: set[int] | None = None  # the affinity to restore at the end
        self._learner_cpus: list[int] | None = None
        self._pool: ThreadPoolExecutor | None = None
        self._helper: Helper | None = None
        self._pending: tuple[Future | _Done, list, list | None] | None = None
        """The updates not yet handed over: (their job, their batches, the explorer's
        results when it learnt on the acting thread)."""
        self._last_step = 0  # the env step of the last training call
        self._pin_acting()

    # ------------------------------------------------------------------ setup
    def _pin_acting(self) -> None:
        d = self.cfg
        if not (d.overlap and d.learner_thread and d.pin_learner
                and hasattr(os, "sched_setaffinity")):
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

    def bind(self, agent: D3QN, explorer, replay: FrameReplay, schedules: Schedules,
             scalar: Scalar) -> None:
        """Attach the networks, the exploration, the replay and the schedules; start the
        threads the config asks for, make the acting copies, compile if asked."""
        self.agent, self.explorer, self.replay = agent, explorer, replay
        self.schedules, self.scalar = schedules, scalar
        d = self.cfg
        if d.helper_thread:
            cpus = None  # not pinned: it keeps the affinity of the thread that starts it
            if self._main_cpus:  # pinning moved the threads: all CPUs, or the acting ones
                cpus = self._all_cpus if d.helper_all_cpus else set(os.sched_getaffinity(0))
            self._helper = Helper(cpus, idle_priority=d.helper_idle_priority)
        if d.overlap:
            if d.learner_thread:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="kestrel-learner",
                                                initializer=self._pin_learner)
            agent.enable_acting_copies(target_too=explorer.acts_with_target)
            explorer.enable_acting_copies()
        if d.compile_update:  # after the acting copies: they stay eager
            modules = [agent.online, agent.target]
            warmups = [lambda: agent.warm_compiled(d.batch_size)]
            for module, warm in explorer.learning_modules(d.batch_size):
                modules.append(module)
                warmups.append(warm)
            self.compiled, seconds = compile_learners(modules, warmups)
            self.timers.add("compile", seconds)

    # ------------------------------------------------------------------ learning
    def learn(self, step: int) -> None:
        """One training call after env step ``step``: ``gradient_steps`` batches, updated on.

        Under uniform replay the batches are drawn BEFORE the updates in flight are handed
        over, so the learner thread (the slower one) does not idle while the stacks are
        gathered: the draw does not depend on those updates' results, so the batches are
        the same. Prioritized replay draws after the hand-over, with every priority written
        back: drawn early (one update of priority lag) it changes what guidance learns from,
        and 3 seeds did not show that change harmless (docs/results/2026-12-16-priority-lag)."""
        self._last_step = step
        if self.replay.config.prioritized:
            self.join(step)
            batches, tensors = self._draw(step)
        else:
            batches, tensors = self._draw(step)
            self.join(step)
        lr = self.schedules.learning_rate(step)
        if lr is not None:
            self.agent.set_learning_rate(lr)
        d = self.cfg
        if not d.overlap:
            self._finish(batches, self._update_job(tensors, batches, step), step)
            return
        on_acting = d.explorer_learns_on is LearnThread.ACTING
        if self._pool is not None:
            job = self._pool.submit(self._update_job, tensors, batches, step, not on_acting)
        else:
            job = _Done(self._update_job(tensors, batches, step, not on_acting))
        self._pending = (job, batches, self._explorer_job(tensors, step) if on_acting else None)

    def _draw(self, step: int) -> tuple[list, list[dict]]:
        """``gradient_steps`` batches at β(step), and their tensors."""
        d = self.cfg
        beta = self.schedules.beta(step)
        t0 = time.perf_counter()
        batches = [self.replay.sample(d.batch_size, beta=beta) for _ in range(d.gradient_steps)]
        tensors = [self.agent.tensors(b) for b in batches]
        self.timers.add("replay_sample", time.perf_counter() - t0)
        return batches, tensors

    def _update_job(self, tensors: list[dict], batches: list, step: int,
                    explorer_too: bool = True) -> list[tuple]:
        """The D3QN updates and (``explorer_too``) the exploration's own (thread-safe: it
        touches only the learning networks and their optimisers). Returns (UpdateStats,
        explorer stats, update s, explorer s) per batch."""
        t0 = time.perf_counter()
        helper = self._helper
        wait0 = helper.timers["helper_wait_s"] if helper else 0.0
        out = []
        for t, batch in zip(tensors, batches):
            t1 = time.perf_counter()
            # with the helper: Q_tar(s', ·), then the exploration's update, queued there first
            # (the learner needs the former soonest); see agent.learn.helper
            target = self.agent.submit_target_next(t, helper) if helper else None
            explore = (helper.submit(self._explorer_learn, t, step)
                       if helper and explorer_too else None)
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
                extra, t_explore = self._explorer_learn(t, step) if explorer_too else ({}, 0.0)
            out.append((stats, extra, t_update, t_explore))
        waited = (helper.timers["helper_wait_s"] - wait0) if helper else 0.0
        self.learner_busy_s += time.perf_counter() - t0 - waited  # one writer: this thread
        return out

    def _explorer_job(self, tensors: list[dict], step: int) -> list[tuple[dict, float]]:
        """The exploration's updates on these batches: (stats, s) per batch."""
        return [self._explorer_learn(t, step) for t in tensors]

    def _explorer_learn(self, t: dict, step: int) -> tuple[dict, float]:
        """The exploration's update on one batch: (its stats, seconds taken)."""
        t1 = time.perf_counter()
        return self.explorer.learn(step, t), time.perf_counter() - t1

    def join(self, step: int) -> None:
        """Hand the updates not yet handed over (if any) to acting: wait for them, write
        their priorities back, refresh the acting copies. ``step``: the env step now (the
        TensorBoard step of their losses)."""
        if self._pending is None:
            return
        job, batches, explorer = self._pending
        self._pending = None
        t0 = time.perf_counter()
        results = job.result()  # re-raises Diverged from the learner thread
        self.timers.add("learner_wait", time.perf_counter() - t0)
        if explorer is not None:
            results = [(stats, extra, t_update, t_explore) for (stats, _, t_update, _),
                       (extra, t_explore) in zip(results, explorer)]
        self._finish(batches, results, step)

    def _finish(self, batches: list, results: list[tuple], step: int) -> None:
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
                self.scalar("losses/td_loss", stats.td_loss)
                self.scalar("losses/q_values", stats.q_mean)
                self.scalar("losses/grad_norm", stats.grad_norm)
                if "domain" in extra:
                    self.scalar("losses/domain", extra["domain"])
        t1 = time.perf_counter()
        self.agent.sync_acting()
        self.explorer.sync_acting()
        tm.add("sync", time.perf_counter() - t1)

    def hard_target_update(self, step: int) -> None:
        """θ_tar ← θ after the updates in flight (``d3qn.target_update = hard``)."""
        self.join(step)
        self.agent.hard_update()
        self.agent.sync_acting()

    # ------------------------------------------------------------------ end
    def close(self) -> None:
        """Let the updates in flight finish, stop the threads, restore the CPU affinity."""
        try:
            self.join(self._last_step)  # it clears _pending, whatever the job raised
        except Diverged:
            pass
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._helper is not None:
            self._helper.shutdown()
            for key, value in self._helper.timers.items():
                self.timers.add(key.removesuffix("_s"), value)
            self._helper = None
        if self._main_cpus:
            os.sched_setaffinity(0, self._main_cpus)
            self._main_cpus = None
