"""Atomic writes of run-directory records: a temp file in the same folder, fsync, rename.

A crash or ``kill -9`` at any moment leaves either the old file or the new one, never an
empty or cut one. The temp file is ``.NAME.tmp-PID`` beside the target; ``clean_stale``
removes those a killed process left behind (only when that PID is gone). Errors are
``OSError`` as the OS gave them (``ENOSPC`` for a full disk, ``EROFS``/``EACCES`` for a
read-only folder) with ``filename`` set to the target; :func:`describe_os_error` turns one
into the one-line message the CLIs print.
"""
from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
from pathlib import Path

__all__ = ["tmp_path", "write_bytes", "write_text", "fsync_dir", "clean_stale",
           "describe_os_error", "DiskError"]

_TMP_RE = re.compile(r"^\.(.+)\.tmp-(\d+)$")


class DiskError(OSError):
    """A write that the file system refused (full disk, read-only folder, permissions)."""


def tmp_path(path: Path) -> Path:
    """The temp name ``path`` is written under before the rename (``.NAME.tmp-PID``)."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def fsync_dir(folder: Path) -> None:
    """fsync a folder so a rename in it survives a power cut (no-op where unsupported)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def _replacing(path: Path):
    """Yield a temp path beside ``path``; on a clean exit rename it over ``path`` and fsync
    the folder; a temp file left by an error is removed."""
    tmp = tmp_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass
    fsync_dir(path.parent)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file, fsync, ``os.replace``, fsync dir)."""
    path = Path(path)
    try:
        with _replacing(path) as tmp:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
    except OSError as exc:
        if exc.filename is None or str(exc.filename) == str(tmp_path(path)):
            exc.filename = str(path)
        exc.needed_bytes = len(data)  # what describe_os_error reports for a full disk
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    """``write_bytes`` of ``text`` in UTF-8."""
    return write_bytes(path, text.encode("utf-8"))


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(folder: str | Path) -> list[Path]:
    """Remove ``.*.tmp-PID`` files in ``folder`` whose PID is no longer running; returns them."""
    folder = Path(folder)
    removed: list[Path] = []
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        m = _TMP_RE.match(p.name)
        if m and p.is_file() and not _pid_alive(int(m.group(2))):
            try:
                p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed


def describe_os_error(exc: OSError, needed_bytes: int | None = None) -> str:
    """One line: which path, what the file system said, and what to do about it."""
    path = exc.filename or "?"
    code = exc.errno
    needed_bytes = needed_bytes or getattr(exc, "needed_bytes", None)
    if code == errno.ENOSPC or code == errno.EDQUOT:
        where = Path(path).parent if path != "?" else Path(".")
        try:
            free = shutil.disk_usage(where).free
            free_s = f"{free / 1e6:.1f} MB free"
        except OSError:
            free_s = "free space unknown"
        need = f", about {needed_bytes / 1e6:.1f} MB needed" if needed_bytes else ""
        return (f"disk full writing {path} ({free_s}{need}): free some space and run again "
                "(with --resume to go on; nothing already written was lost)")
    if code in (errno.EROFS, errno.EACCES, errno.EPERM):
        return (f"cannot write {path} ({exc.strerror}): give a writable --run-dir/--out "
                "or fix the folder's permissions")
    return f"cannot write {path} ({exc.strerror or exc}): check the file system and run again"


def save_figure(fig, path: str | Path, **savefig_kw) -> Path:
    """``fig.savefig`` to a temp name beside ``path`` and rename it over: a whole plot or
    the old one (the format is taken from ``path``'s suffix)."""
    path = Path(path)
    fmt = savefig_kw.pop("format", None) or path.suffix.lstrip(".") or "png"
    with _replacing(path) as tmp:
        fig.savefig(tmp, format=fmt, **savefig_kw)
    return path
