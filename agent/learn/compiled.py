"""``torch.compile`` of the learning networks, with the compile paid up front and a way back.

:func:`compile_learners` compiles the forward of each given module in place
(``nn.Module.compile``: the state_dict keys stay as they are, so checkpoints do not change)
and runs it once in each way an update will (with gradients and a backward, without
gradients) on a zero batch of the real batch size, so the compile happens there, once per
run, and is timed, instead of inside the first updates. The warm-up changes no weight, no
optimiser state and no RNG state. If anything in it fails (no C++ compiler, an unsupported
op), every module goes back to eager with a warning and the run goes on.

Only the learning networks are compiled, after the acting copies exist (a deep copy of a
compiled module would call the original's compiled forward).
"""
from __future__ import annotations

import logging
import time
from typing import Callable

import torch
from torch import nn

log = logging.getLogger(__name__)

Warmup = Callable[[], None]
"""Runs the compiled modules as an update does (forward with and without gradients,
backward); must not step an optimiser."""


def compile_learners(modules: list[nn.Module], warmups: list[Warmup]) -> tuple[bool, float]:
    """Compile ``modules`` in place and run ``warmups``; returns (compiled, seconds).

    On any failure the modules are eager again (``compiled`` False) and a warning says why."""
    t0 = time.perf_counter()
    rng = torch.get_rng_state()
    try:
        for m in modules:
            m.compile(dynamic=False)
        for warm in warmups:
            warm()
        ok = True
    except Exception as exc:  # noqa: BLE001 - any compile failure: fall back, keep training
        log.warning("torch.compile of the learner failed (%s: %s): the networks run eager",
                    type(exc).__name__, exc)
        for m in modules:
            m._compiled_call_impl = None  # nn.Module.compile's handle: back to eager
        ok = False
    finally:
        torch.set_rng_state(rng)
        for m in modules:
            m.zero_grad(set_to_none=True)
    return ok, time.perf_counter() - t0


def is_compiled(module: nn.Module) -> bool:
    """Whether ``module``'s calls go through ``torch.compile``."""
    return getattr(module, "_compiled_call_impl", None) is not None
