"""Resident memory, CPU time, threads and open files of a process, read from Linux's /proc.

No psutil: ``/proc/PID/status`` (``VmRSS``, ``Threads``), ``/proc/PID/stat`` (``utime`` +
``stime``, fields 14 and 15, in clock ticks) and ``/proc/PID/fd``. ``CpuMeter`` turns two
readings into a CPU percentage over the wall time between them (100 % = one core busy).
Elsewhere than Linux (or for a process that is gone) the readings are None.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

_TICK_S = 1.0 / (os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100)


@dataclass(frozen=True)
class ProcSample:
    """One reading of a process."""

    pid: int
    rss_mb: float  #: VmRSS, MiB
    cpu_s: float  #: user + system CPU time since the process started, s
    threads: int
    open_fds: int  #: entries in /proc/PID/fd (-1 when unreadable)
    wall_s: float  #: time.monotonic() of the reading


def read_proc(pid: int) -> ProcSample | None:
    """A reading of ``pid``, or None if it does not exist (or is a zombie) or /proc is absent."""
    base = Path("/proc") / str(pid)
    try:
        stat = (base / "stat").read_text()
        status = (base / "status").read_text()
    except OSError:
        return None
    # comm (field 2) is in parentheses and may hold spaces: split after the last ')'
    fields = stat.rsplit(")", 1)[1].split()
    if fields[0] in ("Z", "X"):
        return None
    cpu_s = (int(fields[11]) + int(fields[12])) * _TICK_S  # utime, stime (fields 14, 15)
    rss_kb, threads = 0, 0
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
        elif line.startswith("Threads:"):
            threads = int(line.split()[1])
    try:
        fds = len(os.listdir(base / "fd"))
    except OSError:
        fds = -1
    return ProcSample(pid, rss_kb / 1024.0, cpu_s, threads, fds, time.monotonic())


class CpuMeter:
    """CPU % of one process between successive :meth:`sample` calls (100 % = one core)."""

    def __init__(self, pid: int | None) -> None:
        self.pid = pid
        self._last: ProcSample | None = read_proc(pid) if pid else None

    def retarget(self, pid: int | None) -> None:
        """Follow another process (a restarted bridge); the next CPU % starts from now."""
        if pid != self.pid:
            self.pid = pid
            self._last = read_proc(pid) if pid else None

    def sample(self) -> tuple[ProcSample | None, float | None]:
        """(reading, CPU % since the previous reading) — None where unknown or when the
        readings are less than 0.5 s apart (clock ticks make that figure noise)."""
        if not self.pid:
            return None, None
        s = read_proc(self.pid)
        pct = None
        if s is not None and self._last is not None and s.wall_s - self._last.wall_s >= 0.5:
            pct = 100.0 * (s.cpu_s - self._last.cpu_s) / (s.wall_s - self._last.wall_s)
        self._last = s
        return s, pct


def descendants(pid: int) -> list[int]:
    """The live descendants of ``pid`` (children, their children, …), from each thread's
    ``/proc/PID/task/TID/children``; [] where that is unreadable."""
    out, seen, todo = [], {pid}, [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for tid in tasks:
            try:
                kids = Path(f"/proc/{p}/task/{tid}/children").read_text().split()
            except OSError:
                continue
            for k in map(int, kids):
                if k not in seen:
                    seen.add(k)
                    out.append(k)
                    todo.append(k)
    return out


def tree_cpu_s(pid: int | None = None) -> float | None:
    """User + system CPU seconds of ``pid`` (default: this process, all its threads) and of
    its live descendants (a bridge it started, the bridge's own children), or None where
    /proc is absent. Clock-tick resolution (10 ms): difference two readings seconds apart."""
    pid = os.getpid() if pid is None else pid
    root = read_proc(pid)
    if root is None:
        return None
    return root.cpu_s + sum(s.cpu_s for s in map(read_proc, descendants(pid)) if s is not None)
