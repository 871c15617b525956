"""Keep freed heap memory in the process (glibc), so per-batch arrays are not faulted in anew.

Each replay batch makes ~7 MB of new float32 arrays; with glibc's defaults that memory goes
back to the OS when freed and the next batch page-faults it in again (~2,000 faults, ~7 ms of
a ~10 ms ``sample(32)``; bench/replay.py). Raising the mmap and trim thresholds keeps it.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3


def keep_freed_memory(threshold_bytes: int = 256 << 20) -> bool:
    """Set glibc's mmap and trim thresholds to ``threshold_bytes``; False where there is no
    glibc (macOS, musl): nothing changes there but speed."""
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    ok = mallopt(M_MMAP_THRESHOLD, int(threshold_bytes)) == 1
    ok = mallopt(M_TRIM_THRESHOLD, int(threshold_bytes)) == 1 and ok
    if not ok:
        log.info("mallopt refused the thresholds; replay batches will page-fault")
    return ok
