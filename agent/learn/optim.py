"""The optimiser the learner's networks use."""
from __future__ import annotations

import torch


def make_adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has one (CPU and CUDA): one kernel for all
    parameters instead of a loop over them (several times faster a step: BENCHMARKS.md,
    "Optimiser")."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)
