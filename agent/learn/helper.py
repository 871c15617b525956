"""A helper thread for the learner's independent pieces of work (``d3qn.helper_thread``, off by
default: on a quiet 2-core machine it did not pay, BENCHMARKS.md).

Meant for when the learner thread is the bottleneck of a training step and the acting
thread's CPU idles while the acting thread waits for it. Parts of an update that do not
depend on each other (the target and online networks' forwards on the next states, guidance's
domain-network update) can be handed to this thread, which the OS runs on whichever CPU is
free (at normal priority by default; ``idle_priority``: ``SCHED_IDLE``, only on CPU time no
other thread wants — which starved it on a loaded machine). The learner asks for a piece's
result when it needs it
(:meth:`Task.result`): a piece the helper has not started is run by the learner itself, on the
spot, so nothing waits on a starved helper for long, and a piece is run exactly once.

The pieces are the same operations on the same tensors whichever thread runs them (one torch
thread each), so results do not depend on who ran what (tests/unit/test_update_equivalence.py).
"""
from __future__ import annotations

import logging
import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable

log = logging.getLogger(__name__)


class Task:
    """One piece of work handed to the helper; :meth:`result` gives its value once."""

    def __init__(self, helper: "Helper", fn: Callable[..., Any], args: tuple) -> None:
        self._helper, self._fn, self._args = helper, fn, args
        self.ran_on_helper = False
        """True once the helper thread (not the caller) ran it."""
        self._future: Future = helper._pool.submit(self._run_on_helper)

    def _run_on_helper(self) -> Any:
        t0 = time.perf_counter()
        try:
            return self._fn(*self._args)
        finally:
            self.ran_on_helper = True
            self._helper._add("helper_busy_s", time.perf_counter() - t0)

    def discard(self) -> None:
        """Drop the task: cancel it if not started, else wait for it (ignoring its errors)."""
        if not self._future.cancel():
            try:
                self._future.result()
            except BaseException:  # noqa: BLE001 - the caller is already raising its own
                pass

    def result(self) -> Any:
        """The piece's value: run here if the helper has not started it, else its result
        (waiting for the helper to finish it; the wait is counted in ``helper_wait_s``)."""
        if self._future.cancel():  # not started: the caller does it now
            return self._fn(*self._args)
        t0 = time.perf_counter()
        try:
            return self._future.result()
        finally:
            self._helper._add("helper_wait_s", time.perf_counter() - t0)


class Helper:
    """One worker thread that runs :class:`Task`s (see the module docstring).

    ``cpus``: the CPUs it may run on (None: the process's affinity when it starts);
    ``idle_priority``: ``SCHED_IDLE`` where the OS has it (Linux), else normal priority."""

    def __init__(self, cpus: set[int] | None = None, idle_priority: bool = False) -> None:
        self._cpus = set(cpus) if cpus else None
        self._idle = idle_priority
        self._lock = threading.Lock()
        self.timers: dict[str, float] = {"helper_busy_s": 0.0, "helper_wait_s": 0.0}
        """Seconds the helper spent running tasks, and the callers spent waiting for it."""
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="kestrel-helper",
                                        initializer=self._init_thread)

    def _init_thread(self) -> None:
        if self._cpus and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, self._cpus)
        if self._idle and hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
            try:
                os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            except OSError as exc:  # not allowed here: normal priority, still correct
                log.warning("helper thread: SCHED_IDLE refused (%s); normal priority", exc)

    def _add(self, key: str, dt: float) -> None:
        with self._lock:
            self.timers[key] += dt

    def submit(self, fn: Callable[..., Any], *args: Any) -> Task:
        """Queue ``fn(*args)``; the helper takes queued tasks in order."""
        return Task(self, fn, args)

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
