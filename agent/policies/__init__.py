"""Hand-written policies and the ``Policy`` protocol: ``act(obs, info) -> action index``."""
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    """Maps an observation and the step's ``info`` to an action index of
    ``agent.env.actions``. The observation is what ``make_avoid_env`` gives: float32
    (stack, H, W), shaped depth in [0, 1], newest last (policies that look at one state read
    ``obs[-1]``)."""

    def act(self, obs: np.ndarray, info: dict) -> int: ...


from .random_policy import RandomPolicy  # noqa: E402
from .reactive import ReactiveConfig, ReactivePolicy  # noqa: E402

__all__ = ["Policy", "RandomPolicy", "ReactiveConfig", "ReactivePolicy"]
