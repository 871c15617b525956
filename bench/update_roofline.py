"""The D3QN update against this core's matrix-multiply rate: how much faster could the same
arithmetic run?

The learner thread's update (three forward passes of the Nature-DQN torso and dueling heads on
a batch of stacked depth states, one backward, fused Adam, the soft target update) is what
sets the learning throughput of ε-greedy (bench/train.py, BENCHMARKS.md). This bench counts
its floating-point operations with torch's own ``FlopCounterMode`` and times it on one thread
(as the learner runs), then times one-thread SGEMMs on this core: a large square one (the
core's practical peak) and the update's own largest shape. The ratio says how close the update
already is to the core's arithmetic rate, i.e. the most that any "same arithmetic, faster"
change could still buy. A profile splits the update's time by operation (convolutions forward
and backward, the fully connected layers, the optimiser and target update, the rest) with the
GFLOP/s each reaches.

    python bench/update_roofline.py [--repeats 30] [--batch 32] [--markdown]

Medians over repeats. Random states: the arithmetic does not depend on the values.
"""
from __future__ import annotations

import argparse
import itertools
import platform
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from torch.profiler import ProfilerActivity, profile  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from agent.env.actions import action_table  # noqa: E402
from agent.env.config import EnvConfig  # noqa: E402
from agent.learn.config import D3QNConfig  # noqa: E402
from agent.learn.d3qn import D3QN  # noqa: E402
from agent.learn.replay import Batch  # noqa: E402
from bench.tables import emit  # noqa: E402
from bench.timing import median_s  # noqa: E402
from mission.provenance import cpu_model  # noqa: E402

#: profiler op name → the row it is counted in (self CPU time; everything else is "other")
OP_ROWS = {
    "aten::mkldnn_convolution": "convolutions, forward",
    "aten::convolution_backward": "convolutions, backward",
    "aten::addmm": "fully connected, forward (addmm)",
    "aten::mm": "fully connected, backward (mm)",
    "aten::_fused_adam_": "Adam (fused)",
    "aten::lerp_": "soft target update (lerp)",
}
#: FlopCounterMode op → the same rows
FLOP_ROWS = {
    "convolution": "convolutions, forward",
    "convolution_backward": "convolutions, backward",
    "addmm": "fully connected, forward (addmm)",
    "mm": "fully connected, backward (mm)",
}


def random_batch(rng: np.random.Generator, batch: int, obs_shape: tuple[int, ...],
                 n_actions: int) -> Batch:
    """A replay-shaped batch of uniform random float32 states (B, *obs_shape)."""
    return Batch(obs=rng.random((batch, *obs_shape), dtype=np.float32),
                 actions=rng.integers(0, n_actions, batch),
                 rewards=rng.random(batch, dtype=np.float32),
                 next_obs=rng.random((batch, *obs_shape), dtype=np.float32),
                 terminated=np.zeros(batch, np.float32), weights=np.ones(batch, np.float32),
                 indices=np.arange(batch))


def update_flops(agent: D3QN, batch: Batch) -> dict[str, int]:
    """FLOPs of one ``agent.update(batch)`` by row (FlopCounterMode counts a multiply-add as
    2), plus "total"."""
    t = agent.tensors(batch)
    with FlopCounterMode(display=False) as fc:
        agent.update(batch, t)
    counts = {"total": int(fc.get_total_flops())}
    for op, n in fc.get_flop_counts().get("Global", {}).items():
        row = FLOP_ROWS.get(getattr(op, "__name__", str(op)).split(".")[0])
        if row is not None:
            counts[row] = counts.get(row, 0) + int(n)
    return counts


def sgemm_gflops(m: int, k: int, n: int, repeats: int, transposed_b: bool = False) -> float:
    """GFLOP/s of one-thread ``a @ b`` with a (m, k), b (k, n) (as ``F.linear`` does when
    ``transposed_b``: b is the transpose of an (n, k) weight)."""
    a = torch.rand(m, k)
    b = torch.rand(n, k).t() if transposed_b else torch.rand(k, n)
    out = torch.empty(m, n)
    torch.mm(a, b, out=out)
    return 2.0 * m * k * n / median_s(lambda: torch.mm(a, b, out=out), repeats) / 1e9


def profile_rows(agent: D3QN, batches: list[Batch], tensors: list[dict]) -> tuple[dict, float]:
    """Self CPU seconds per row over one update of each batch, and the profiled total."""
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for b, t in zip(batches, tensors):
            agent.update(b, t)
    rows: dict[str, float] = {}
    total = 0.0
    for ev in prof.key_averages():
        s = ev.self_cpu_time_total / 1e6
        total += s
        row = OP_ROWS.get(ev.key, "other (activations, norms, copies, Python)")
        rows[row] = rows.get(row, 0.0) + s
    n = len(batches)
    return {k: v / n for k, v in rows.items()}, total / n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--batch", type=int, default=None, help="default: d3qn.batch_size")
    ap.add_argument("--markdown", action="store_true", help="print the tables as Markdown")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)  # the learner thread's setting
    cfg = D3QNConfig()
    env = EnvConfig()
    obs_shape = (env.frame_stack, env.state_height_px, env.state_width_px)
    n_actions = len(action_table(env.action_table))
    batch = args.batch or cfg.batch_size
    torch.manual_seed(0)
    agent = D3QN(obs_shape, n_actions, cfg)
    rng = np.random.default_rng(0)
    batches = [random_batch(rng, batch, obs_shape, n_actions) for _ in range(8)]
    tensors = [agent.tensors(b) for b in batches]
    for b, t in zip(batches, tensors):  # warm: oneDNN primitives, Adam state
        agent.update(b, t)
    flops = update_flops(agent, batches[0])
    pairs = itertools.cycle(zip(batches, tensors))
    upd_s = median_s(lambda: agent.update(*next(pairs)), args.repeats)
    feat = agent.online.advantage[0].in_features
    hidden = agent.online.advantage[0].out_features
    square = sgemm_gflops(1024, 1024, 1024, max(5, args.repeats // 3))
    own = sgemm_gflops(batch, feat, hidden, args.repeats * 3, transposed_b=True)
    rows_s, prof_total = profile_rows(agent, batches, tensors)
    scale = upd_s / prof_total  # the profiler's own overhead, spread evenly

    gflop = flops["total"] / 1e9
    achieved = gflop / upd_s
    cpu = cpu_model() or platform.machine()
    console = Console()
    per_step = cfg.train_every_steps
    emit(console, f"one D3QN update, batch {batch} of {obs_shape}, {n_actions} actions, one "
         f"thread, {cpu}, torch {torch.__version__}, medians of {args.repeats}",
         ["quantity", "value"],
         [["update, ms", f"{upd_s * 1e3:.2f}"],
          [f"update, ms per env step (one every {per_step})", f"{upd_s * 1e3 / per_step:.2f}"],
          ["GFLOP per update (FlopCounterMode)", f"{gflop:.3f}"],
          ["update, GFLOP/s", f"{achieved:.1f}"],
          ["SGEMM 1024³, GFLOP/s (this core's practical peak)", f"{square:.1f}"],
          [f"SGEMM {batch}×{feat}×{hidden} (the heads' shape), GFLOP/s", f"{own:.1f}"],
          ["update ÷ peak SGEMM rate", f"{achieved / square:.2f}"],
          ["update at the peak SGEMM rate, ms (a floor for the same FLOPs)",
           f"{gflop / square * 1e3:.2f}"]],
         args.markdown)
    order = list(OP_ROWS.values()) + ["other (activations, norms, copies, Python)"]
    table = []
    for row in order:
        s = rows_s.get(row, 0.0) * scale
        f = flops.get(row)
        rate = f"{f / 1e9 / s:.1f}" if f and s > 0 else ""
        table.append([row, f"{s * 1e3:.2f}", f"{100 * s / upd_s:.0f}",
                      f"{f / 1e9:.3f}" if f else "", rate])
    emit(console, "the update by operation (profiler self time, scaled to the timed update)",
         ["operation", "ms", "% of update", "GFLOP", "GFLOP/s"], table, args.markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
