"""The unit tier stays in-process: a test here that starts a Python process (a bridge, the
CLI, a client) fails at once — those belong in tests/e2e. (Library helpers are let through:
ctypes asking ldconfig where libc is, torch.compile's compiler and its compile workers.)"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

_REAL_INIT = subprocess.Popen.__init__


@pytest.fixture(autouse=True)
def no_python_subprocesses(monkeypatch):
    def guarded(self, args, *a, **kw):
        argv = [args] if isinstance(args, (str, bytes, os.PathLike)) else list(args)
        first = os.fsdecode(argv[0]) if argv else ""
        name = os.path.basename(first.split()[0]) if first else ""
        torch_worker = any("torch" in os.fsdecode(x) for x in argv[1:])
        if (first == sys.executable or name.startswith(("python", "kestrel"))) \
                and not torch_worker:
            raise AssertionError(f"tests/unit is in-process: start {argv!r} in tests/e2e")
        _REAL_INIT(self, args, *a, **kw)
    monkeypatch.setattr(subprocess.Popen, "__init__", guarded)
