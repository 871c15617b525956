"""Where the trainer's env comes from: an :class:`EnvSource` builds it and brings it back.

The trainer knows nothing of links, bridges or worlds: it asks the source for an env, for
the reset options that start a given world, and — after an episode that ended with a lost
link (the status ``link_lost``, or a ``LinkError`` at reset: the one policy of
agent/env/episode_runner.py, which the trainer flies every episode through) — to make the
vehicle reachable again. The trainer itself never imports the link. :class:`GymEnvSource` serves any registered
gymnasium id; the Kestrel env's source lives in ``mission/train.py`` (it owns the bridge).
"""
from __future__ import annotations

from typing import Protocol

import gymnasium as gym


class EnvSource(Protocol):
    """Builds the env the trainer flies and brings it back after a lost link."""

    frame_stack: int
    """Frames the env's observation stacks (newest last); 1: the obs is one frame."""

    def make(self) -> gym.Env: ...

    def reset_options(self, world_seed: int, episode: int | None) -> dict | None:
        """The ``options`` of the reset that starts world ``world_seed`` (e.g. its layout)."""
        ...

    def recover(self) -> bool:
        """After a lost link: make the vehicle reachable again; True if it was restarted."""
        ...

    def close(self) -> None: ...


class GymEnvSource:
    """A registered gymnasium id (vector or single-frame observations; no frame stack)."""

    frame_stack = 1

    def __init__(self, env_id: str, max_episode_steps: int | None = None) -> None:
        self.env_id = env_id
        self.max_episode_steps = max_episode_steps
        if env_id.startswith("Kestrel/"):
            from agent.env.chain import register
            register()
        try:
            gym.spec(env_id)
        except gym.error.Error as exc:
            raise ValueError(f"--env-id {env_id!r}: not a registered gymnasium id ({exc})") from None

    def make(self) -> gym.Env:
        kw = {"max_episode_steps": self.max_episode_steps} if self.max_episode_steps else {}
        return gym.make(self.env_id, **kw)

    def reset_options(self, world_seed: int, episode: int | None) -> dict | None:
        return {"episode": episode} if episode is not None else None

    def recover(self) -> bool:
        return False

    def close(self) -> None:
        pass
