"""Replay memory cost: ``FrameReplay`` with 84x84 uint8 frames, stack 4, 500-step episodes.

For capacity 5,000 and 50,000, uniform and rank-based prioritized: the median µs of add(), the
median ms of sample(32) and of update_priorities(32 ids) (and of both together, what one
learner update costs the replay), minor page faults per sample, nbytes, and the growth of the
process's RSS while filling (VmRSS from /proc/self/status). Runs in well under a minute.

Page faults: a batch is ~7 MB of fresh float32 arrays; glibc returns freed heap memory of that
size to the kernel (M_TRIM_THRESHOLD) so every sample faults it in again, which on a VM can cost
more than the sampling itself. The last column re-times sample+update after
mallopt(M_MMAP_THRESHOLD / M_TRIM_THRESHOLD = 256 MB) (what MALLOC_MMAP_THRESHOLD_ /
MALLOC_TRIM_THRESHOLD_ in the environment do), i.e. the replay's own cost.

    python3 bench/replay.py [--repeats 200]
"""
from __future__ import annotations

import argparse
import ctypes
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from agent.learn.replay import FrameReplay, ReplayConfig  # noqa: E402

FRAME = (84, 84)
STACK = 4
EPISODE = 500  # the env's max_steps
BATCH = 32


def proc_status_mb(key: str) -> float:
    """A memory line of /proc/self/status (kB) in MB; NaN where there is none."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def fill(replay: FrameReplay, n: int, frames: np.ndarray) -> list[float]:
    """Add n transitions (episodes of EPISODE steps); returns each add()'s seconds."""
    times = []
    for t in range(n):
        if t % EPISODE == 0:
            replay.start_episode(frames[t % len(frames)])
        frame = frames[(t + 1) % len(frames)]
        t0 = time.perf_counter()
        replay.add(t % 3, 0.1, frame, False, truncated=t % EPISODE == EPISODE - 1)
        times.append(time.perf_counter() - t0)
    return times


def time_sampling(replay: FrameReplay, repeats: int) -> dict:
    """Median ms of sample(32) and update_priorities, and minor page faults per sample."""
    rng = np.random.default_rng(0)
    sample_s, update_s = [], []
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(repeats):
        t0 = time.perf_counter()
        batch = replay.sample(BATCH, beta=0.5)
        t1 = time.perf_counter()
        replay.update_priorities(batch.indices, rng.normal(size=BATCH))
        t2 = time.perf_counter()
        sample_s.append(t1 - t0)
        update_s.append(t2 - t1)
        del batch
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0
    return {"sample_ms": statistics.median(sample_s) * 1e3,
            "update_ms": statistics.median(update_s) * 1e3,
            "both_ms": statistics.median([a + b for a, b in zip(sample_s, update_s)]) * 1e3,
            "faults": faults / repeats}


def bench(capacity: int, prioritized: bool, repeats: int, frames: np.ndarray) -> dict:
    rss0 = proc_status_mb("VmRSS")
    replay = FrameReplay(ReplayConfig(capacity=capacity, prioritized=prioritized), FRAME, STACK,
                         seed=0)
    add_s = fill(replay, capacity, frames)
    rss = proc_status_mb("VmRSS")
    # steady state of a learning run: every transition replayed once (distinct priorities)
    td = np.random.default_rng(2).exponential(size=capacity)
    replay.update_priorities(np.arange(capacity), td)
    return {"replay": replay, "capacity": capacity, "prioritized": prioritized,
            "nbytes": replay.nbytes, "add_us": statistics.median(add_s) * 1e6,
            "rss_mb": rss, "rss_growth_mb": rss - rss0,
            **time_sampling(replay, repeats)}


def tune_malloc() -> bool:
    """Keep freed memory in glibc's heap (no trimming/mmap below 256 MB); False if not glibc."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(libc.mallopt(m_mmap_threshold, 256 << 20)
                and libc.mallopt(m_trim_threshold, 256 << 20))


def argsort_ms(n: int, repeats: int = 50) -> float:
    """Median ms of the rank computation alone (argsort of n float64 priorities)."""
    p = np.random.default_rng(0).random(n)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.argsort(-p)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200, help="sample+update repeats per row")
    args = ap.parse_args()
    frames = np.random.default_rng(1).random((64, *FRAME), dtype=np.float32)
    base_mb = proc_status_mb("VmRSS")
    rows = [bench(capacity, prioritized, args.repeats, frames)
            for capacity in (5_000, 50_000) for prioritized in (False, True)]
    tuned = tune_malloc()
    for r in rows:
        r["tuned_ms"] = time_sampling(r["replay"], args.repeats)["both_ms"] if tuned else None
    table = Table(title=f"FrameReplay: {FRAME[0]}x{FRAME[1]} uint8 frames, stack {STACK}, "
                        f"batch {BATCH} (medians)")
    for col in ("capacity", "sampling", "add() µs", "sample ms", "update ms",
                "sample+update ms", "faults/sample", "nbytes MB", "RSS growth MB",
                "sample+update ms, malloc tuned"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(f"{r['capacity']:,}", "prioritized" if r["prioritized"] else "uniform",
                      f"{r['add_us']:.1f}", f"{r['sample_ms']:.3f}", f"{r['update_ms']:.3f}",
                      f"{r['both_ms']:.3f}", f"{r['faults']:.0f}", f"{r['nbytes'] / 1e6:.1f}",
                      f"{r['rss_growth_mb']:.0f}",
                      "n/a" if r["tuned_ms"] is None else f"{r['tuned_ms']:.3f}")
    console = Console(width=150)
    console.print(table)
    first_50k = next(r for r in rows if r["capacity"] == 50_000)
    console.print(f"process RSS: {base_mb:.0f} MB before any replay; after filling the first "
                  f"50,000-transition replay {first_50k['rss_mb']:.0f} MB (+"
                  f"{first_50k['rss_growth_mb']:.0f} MB for it, the two 5,000 ones alive)")
    console.print("argsort of the priorities alone: " + ", ".join(
        f"{n:,}: {argsort_ms(n):.2f} ms" for n in (5_000, 50_000)))


if __name__ == "__main__":
    main()
