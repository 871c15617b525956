"""A hand-written depth-sector policy: the baseline a learned policy must beat.

The newest shaped depth state (H, W, [0, 1] = depth / max_depth; the last of a stacked
observation) is cut into a horizontal band around the horizon and split into left / centre /
right sectors. Each sector's "clearance" is a low percentile of its depth (robust to a few
near pixels), in metres.
Clear centre → fly fast; somewhat clear → slow; blocked → turn (yaw) toward the side with
more clearance; everything blocked → climb while turning. A person's box is already in the
shaped depth, so the policy avoids it like any obstacle.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.env.actions import action_index


@dataclass
class ReactiveConfig:
    """Thresholds of ``ReactivePolicy``."""

    max_depth_m: float = 20.0
    """Depth (m) that the state's 1.0 stands for (EnvConfig.max_depth_m)."""
    fast_clear_m: float = 6.0
    """Centre clearance (m) above which the policy flies fast."""
    slow_clear_m: float = 3.5
    """Centre clearance (m) above which it flies slowly ahead; below it turns."""
    blocked_m: float = 1.5
    """If every sector's clearance (m) is below this, climb while turning."""
    band_frac: tuple[float, float] = (0.25, 0.75)
    """Rows (fractions of H, top→bottom) the sectors look at (the ground is excluded)."""
    centre_frac: float = 0.34
    """Width of the centre sector (fraction of W)."""
    percentile: float = 5.0
    """Percentile of a sector's depth taken as its clearance."""


class ReactivePolicy:
    """Depth-sector reactive avoidance (see module docstring)."""

    def __init__(self, config: ReactiveConfig | None = None) -> None:
        self.config = config or ReactiveConfig()
        self._a = {n: action_index(n) for n in ("forward_fast", "forward_slow", "yaw_left",
                                                 "yaw_right", "up_left", "up_right")}
        self._last_turn = "yaw_left"

    def clearances_m(self, state: np.ndarray) -> tuple[float, float, float]:
        """(left, centre, right) clearance in metres of a (H, W) state."""
        c = self.config
        h, w = state.shape
        band = state[int(c.band_frac[0] * h):max(int(c.band_frac[1] * h), 1)]
        cw = max(1, int(round(c.centre_frac * w)))
        x0 = (w - cw) // 2
        secs = (band[:, :x0], band[:, x0:x0 + cw], band[:, x0 + cw:])
        return tuple(float(np.percentile(s, c.percentile)) * c.max_depth_m if s.size else 0.0
                     for s in secs)

    def act(self, obs: np.ndarray, info: dict) -> int:
        """Action for ``obs``: a stack (stack, H, W), newest last (``make_avoid_env``), or one
        state (H, W) (``KestrelAvoidEnv``); only the newest state is looked at."""
        c = self.config
        obs = np.asarray(obs)
        left, centre, right = self.clearances_m(obs if obs.ndim == 2 else obs[-1])
        if centre >= c.fast_clear_m:
            return self._a["forward_fast"]
        if centre >= c.slow_clear_m:
            return self._a["forward_slow"]
        if abs(left - right) > 0.25:  # hysteresis: keep the previous turn on near-ties
            self._last_turn = "yaw_left" if left > right else "yaw_right"
        if max(left, centre, right) < c.blocked_m:
            return self._a["up_left" if self._last_turn == "yaw_left" else "up_right"]
        return self._a[self._last_turn]
