"""Reward (paper, equation 2): r = v·cos(ψ)·δt + λ·BB_distance − ρ·BB_penalty; −10 on collision.

v = horizontal speed (m/s, LOCAL_POSITION_NED vx, vy); ψ = angle between the horizontal
velocity and the heading (ATTITUDE yaw). So v·cos ψ = the forward (along-heading) horizontal
speed, negative when flying backwards; v·cos(ψ)·δt is the metres made good along the heading.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .shaping import BoxFeatures


@dataclass(frozen=True)
class RewardTerms:
    """The terms of one step's reward."""

    progress: float  #: v·cos(ψ)·δt (m)
    bb_bonus: float  #: λ·BB_distance
    bb_penalty: float  #: ρ·BB_penalty (subtracted)
    total: float


def forward_speed(vn_m_s: float, ve_m_s: float, yaw_rad: float) -> float:
    """v·cos(ψ): horizontal velocity (NED, m/s) projected on the heading ``yaw_rad``
    (0 on NaN input)."""
    v = vn_m_s * math.cos(yaw_rad) + ve_m_s * math.sin(yaw_rad)
    return v if math.isfinite(v) else 0.0


def step_reward(vn_m_s: float, ve_m_s: float, yaw_rad: float, feats: BoxFeatures,
                step_s: float, lambda_bb: float, rho_bb: float) -> RewardTerms:
    """Equation 2 for a non-terminal step."""
    prog = forward_speed(vn_m_s, ve_m_s, yaw_rad) * step_s
    bonus = lambda_bb * feats.bb_distance
    pen = rho_bb * feats.bb_penalty
    return RewardTerms(prog, bonus, pen, prog + bonus - pen)


def terminal_reward(value: float) -> RewardTerms:
    """A terminal step (collision, out of bounds): the reward is ``value`` alone."""
    return RewardTerms(0.0, 0.0, 0.0, float(value))
