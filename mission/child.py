"""Run a Python module as a child process that dies with its parent.

``python -m mission.child PARENT_PID SIGNAL MODULE [ARG ...]`` asks Linux to send ``SIGNAL``
to this process when its parent dies (``prctl(PR_SET_PDEATHSIG)``), checks that the parent
is still ``PARENT_PID`` (it may have died before the request took effect), then runs
``MODULE`` as ``python -m MODULE ARG ...`` would, in this same process. ``BridgeRunner`` starts
the bridge this way so that a ``kestrel fly`` or ``kestrel train`` killed with SIGKILL leaves no
bridge behind.

Linux only (``supported()``); the signal is sent when the *thread* that started the child
ends, so start children from a thread that lives as long as they should (the main thread).
"""
from __future__ import annotations

import os
import sys

PR_SET_PDEATHSIG = 1


def supported() -> bool:
    """True where the parent-death signal exists (Linux)."""
    return sys.platform.startswith("linux")


def set_parent_death_signal(signum: int) -> bool:
    """Ask for ``signum`` when the parent dies; False where that is not possible."""
    if not supported():
        return False
    import ctypes
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def command(module: str, args: list[str] | tuple[str, ...], signum: int) -> list[str]:
    """The command line that runs ``python -m module args`` as a child of this process that
    gets ``signum`` when this process dies (the plain command where that is unsupported)."""
    if not supported():
        return [sys.executable, "-m", module, *args]
    return [sys.executable, "-m", "mission.child", str(os.getpid()), str(int(signum)), module,
            *args]


def stop(proc, timeout_s: float = 20.0) -> str:
    """SIGTERM ``proc`` (a ``subprocess.Popen`` with text pipes) if it still runs, collect its
    output, SIGKILL it if it has not ended within ``timeout_s``; returns the output ("" if none)."""
    import signal
    import subprocess
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out or ""


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print("usage: python -m mission.child PARENT_PID SIGNAL MODULE [ARG ...]",
              file=sys.stderr)
        return 2
    parent, signum, module = int(argv[0]), int(argv[1]), argv[2]
    set_parent_death_signal(signum)
    if os.getppid() != parent:  # orphaned before the request took effect
        return 1
    import runpy
    sys.argv = [module, *argv[3:]]
    runpy.run_module(module, run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
