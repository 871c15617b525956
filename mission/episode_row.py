"""A row of ``episodes.csv`` from an ``EpisodeResult``: the columns ``kestrel fly`` and
``kestrel endurance`` share (each adds its own after them)."""
from __future__ import annotations

EPISODE_COLUMNS = ("episode", "steps", "reward", "status", "sim_s", "wall_s", "world_seed")
"""episode (index from 0), steps, reward (the return), status (how it ended: the env's status,
or ``bridge_restarted`` when the vehicle crashed and was restarted), sim_s (vehicle seconds
since the reset), wall_s (wall seconds of the reset and the steps), world_seed."""


def episode_row(episode: int, result) -> dict:
    """The :data:`EPISODE_COLUMNS` of episode ``episode`` (an ``agent.env.EpisodeResult``)."""
    from agent.env import EpisodeStatus
    status = (EpisodeStatus.BRIDGE_RESTARTED.value if result.vehicle_restarted
              else result.status)
    return {"episode": episode, "steps": result.steps,
            "reward": round(result.episode_return, 4), "status": status,
            "sim_s": round(result.sim_time_s, 3), "wall_s": round(result.wall_s, 3),
            "world_seed": result.world_seed}
