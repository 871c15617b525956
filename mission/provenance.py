"""Where a result came from: the code (git commit, dirty tree), the software (Python and the
libraries that shape a run), the machine (CPU, cores, device, host) and what it cost (wall and
CPU seconds since a start). Written under ``"provenance"`` in a ``summary.json``.

Nothing here may fail a run: each item that cannot be found (no git, not a repository, a
library not installed, no ``/proc/cpuinfo``) is ``None``.
"""
from __future__ import annotations

import datetime as _dt
import os
import platform
import socket
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
"""The checkout this module was imported from (the git work tree, when it is one)."""

LIBRARIES = ("torch", "numpy", "jsbsim", "pymavlink", "gymnasium", "scikit-learn", "rliable",
             "kestrel")
"""Distributions whose versions are recorded (``None`` when not installed)."""


def _git(repo: Path, *args: str) -> str | None:
    try:
        p = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True,
                           timeout=10, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.SubprocessError):
        return None
    return p.stdout if p.returncode == 0 else None


def git_state(repo: Path | None = None) -> dict:
    """``{"commit", "dirty"}`` of the git work tree at ``repo`` (default: this checkout);
    ``dirty`` is whether tracked files differ from the commit. Both ``None`` without git or
    outside a repository."""
    repo = REPO_ROOT if repo is None else Path(repo)
    head = _git(repo, "rev-parse", "HEAD")
    if head is None or not head.strip():
        return {"commit": None, "dirty": None}
    status = _git(repo, "status", "--porcelain", "--untracked-files=no")
    return {"commit": head.strip(), "dirty": None if status is None else bool(status.strip())}


def library_versions(names: tuple[str, ...] = LIBRARIES) -> dict[str, str | None]:
    """Installed version of each distribution in ``names`` (``None``: not installed)."""
    out: dict[str, str | None] = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = None
    return out


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str | None:
    """The first ``model name`` of ``cpuinfo``, else ``platform.processor()``, else None."""
    try:
        for line in cpuinfo.read_text(errors="replace").splitlines():
            key, sep, value = line.partition(":")
            if sep and key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or None


def device() -> dict:
    """``{"torch_cuda_available", "cuda_device_count", "name"}``: the accelerator torch sees
    (``name`` is the first CUDA device's, or ``"cpu"``); all ``None`` without torch."""
    try:
        import torch
    except Exception:  # noqa: BLE001 - no torch (or a broken one) is not this module's failure
        return {"torch_cuda_available": None, "cuda_device_count": None, "name": None}
    try:
        ok = bool(torch.cuda.is_available())
        n = int(torch.cuda.device_count()) if ok else 0
        name = torch.cuda.get_device_name(0) if ok and n else "cpu"
    except Exception:  # noqa: BLE001 - a driver that cannot answer is recorded, not raised
        ok, n, name = False, 0, "cpu"
    return {"torch_cuda_available": ok, "cuda_device_count": n, "name": name}


def provenance(start_wall: float, start_cpu: float, *, repo: Path | None = None) -> dict:
    """Everything needed to say where a result came from and what it cost.

    ``start_wall``: ``time.time()`` at the start of the work; ``start_cpu``:
    ``time.process_time()`` then. Keys: ``git_commit``, ``git_dirty``, ``python``,
    ``python_implementation``, ``libraries`` ({distribution: version or None}), ``platform``,
    ``cpu_model``, ``cpu_count`` (``os.cpu_count()``), ``cpu_affinity`` (cores this process may
    use, or None), ``device`` (see :func:`device`), ``hostname``, ``started_utc`` (ISO 8601),
    ``wall_s`` (since ``start_wall``), ``cpu_s`` (this process since ``start_cpu``),
    ``children_cpu_s`` (user + system seconds of the child processes waited for, over this
    process's life: ``os.times()``), ``recorded_utc``.
    """
    try:
        affinity: int | None = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    g = git_state(repo)
    dev = device()
    now, cpu, t = time.time(), time.process_time(), os.times()
    return {
        "git_commit": g["commit"],
        "git_dirty": g["dirty"],
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "executable": sys.executable,
        "libraries": library_versions(),
        "platform": platform.platform(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "device": dev,
        "hostname": socket.gethostname(),
        "started_utc": _dt.datetime.fromtimestamp(start_wall, _dt.timezone.utc).isoformat(),
        "recorded_utc": _dt.datetime.fromtimestamp(now, _dt.timezone.utc).isoformat(),
        "wall_s": round(now - start_wall, 3),
        "cpu_s": round(cpu - start_cpu, 3),
        "children_cpu_s": round(t.children_user + t.children_system, 3),
    }
