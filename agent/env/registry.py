"""``Kestrel/Avoid-v0`` in gymnasium's registry (``gymnasium.make``, ``gymnasium.make_vec``).

The entry point, ``mission.gym_avoid:make_avoid``, starts and owns a lockstep bridge per env
(or connects to ``url=``): starting processes is mission's job, so it is named here by its
path only — gymnasium imports it when an env is made, and ``agent`` never imports
``mission`` or ``sim_bridge``.
"""
from __future__ import annotations

import gymnasium as gym

AVOID_ID = "Kestrel/Avoid-v0"
AVOID_ENTRY_POINT = "mission.gym_avoid:make_avoid"


def register_avoid() -> None:
    """Register ``Kestrel/Avoid-v0`` (idempotent). No ``max_episode_steps``: the env ends an
    episode itself at ``EnvConfig.max_steps`` (500) with ``truncated``."""
    if AVOID_ID not in gym.registry:
        gym.register(id=AVOID_ID, entry_point=AVOID_ENTRY_POINT)
