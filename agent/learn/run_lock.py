"""One process per run directory: an exclusive ``fcntl.flock`` on ``DIR/.lock``.

The lock is held for the whole run (``with RunLock(dir, "kestrel train"):``) and released by
the kernel when the process ends, ``kill -9`` included, so a stale ``.lock`` file never blocks
anyone. The file holds the holder's PID and command, which a refused process names.
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_NAME = ".lock"
"""The lock file's name inside the run directory."""


class RunLocked(RuntimeError):
    """Another live process holds the run directory's lock."""


class RunLock:
    """An exclusive, non-blocking lock on ``folder`` (created if missing)."""

    def __init__(self, folder: str | Path, what: str = "kestrel") -> None:
        self.folder = Path(folder)
        self.what = what
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        """Take the lock; RunLocked naming the holder's PID if another process has it."""
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "?"
            finally:
                os.close(fd)
            raise RunLocked(f"{self.folder} is in use by another process (PID {holder}): wait "
                            f"for it to end or stop it, or use another directory") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {self.what}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
