"""mission.proc_stats.tree_cpu_s: the CPU of a process and the children it started (the
bench's "CPU ms/step" counts the bridge this way)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from mission.proc_stats import descendants, read_proc, tree_cpu_s

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

# burns about 0.6 s of CPU, then says so and sleeps (alive, so its time is still readable)
_BURN = ("import time, sys\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass\n"
         "print('done', flush=True)\ntime.sleep(30)\n")


def test_a_busy_child_and_grandchild_are_counted():
    # a child that starts a burning grandchild, then sleeps: both are descendants
    launcher = ("import subprocess, sys, time\n"
                f"p = subprocess.Popen([sys.executable, '-c', {_BURN!r}], stdout=sys.stdout)\n"
                "time.sleep(30)\n")
    before = tree_cpu_s()
    child = subprocess.Popen([sys.executable, "-c", launcher], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "done"  # the grandchild burnt its 0.6 s
        kids = descendants(os.getpid())
        assert child.pid in kids and len(kids) >= 2, kids
        grown = tree_cpu_s() - before
        assert grown >= 0.5, grown  # the grandchild's 0.6 s (clock ticks: 10 ms)
        own = read_proc(os.getpid()).cpu_s
        assert tree_cpu_s(child.pid) >= 0.5 and tree_cpu_s() >= own + 0.5
    finally:
        for pid in descendants(child.pid):
            os.kill(pid, signal.SIGKILL)
        child.kill()
        child.wait()


def test_a_missing_process_reads_none():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()  # reaped: its /proc entry is gone
    assert tree_cpu_s(p.pid) is None
