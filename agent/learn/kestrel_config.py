"""The Kestrel env's settings on top of the learner's: :class:`KestrelTrainConfig`.

:class:`agent.learn.config.TrainConfig` is the learner's config — networks, replay,
exploration, budgets, evaluation, checkpoints — and nothing of any env. A run that flies the
Kestrel env (``env_id`` unset) carries two more sections, read by its env source
(``mission/train.py``) and by a trained policy rebuilding its observations, never by the
trainer: ``[kestrel]`` (which world, which bridge) and ``[env]`` (the env's reward, state and
episode settings). A gymnasium run's config is a plain ``TrainConfig`` and has neither;
``config_from_dict`` picks the class from ``env_id``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from agent.env.config import EnvConfig

from .config import ConfigError, TrainConfig


@dataclass
class KestrelEnvSpec:
    """Which world the Kestrel env flies and how the bridge is started."""

    world: str = "simple"
    """empty | simple | complex | a world file (own bridge only)."""
    connect: str | None = None
    """URL of a running lockstep bridge; None: start and supervise one."""
    detector: bool = True
    """Use the person detector (False: fly without, no box shaping)."""
    bridge_render_threads: int = 1
    """Render threads of the bridge the trainer starts."""
    layout_per_episode: bool = True
    """Each episode's obstacle layout comes from its world seed (the sim reset's layout
    seed), so training, validation and test worlds are different layouts, not only other
    starts and persons in one layout. False: every episode flies the bridge's own layout."""


ENV_SECTIONS = ("kestrel", "env")
"""The sections a Kestrel run adds to the learner's config (and a gymnasium run refuses)."""


@dataclass
class KestrelTrainConfig(TrainConfig):
    """A training run of the Kestrel env: the learner's config and the env source's."""

    kestrel: KestrelEnvSpec = field(default_factory=KestrelEnvSpec)
    """The Kestrel env's world and bridge (its env source's settings, mission/train.py)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The Kestrel env's config (reward weights, state size, frame_stack, max_steps…)."""

    def __post_init__(self) -> None:
        if self.env_id is not None:
            refuse_env_sections({"env_id": self.env_id, "kestrel": self.kestrel, "env": self.env})
        super().__post_init__()


def refuse_env_sections(data: dict) -> None:
    """A gymnasium run's settings (``env_id`` given) that also set a Kestrel section:
    ConfigError naming them — nothing of the Kestrel env applies there."""
    given = [f"[{n}]" for n in ENV_SECTIONS if data.get(n) is not None]
    if given:
        raise ConfigError(
            f"{' and '.join(given)} configure the Kestrel env, but this run flies "
            f"env_id = {data['env_id']!r}, which uses none of it: remove "
            f"{'them' if len(given) > 1 else 'it'} (or drop env_id to fly Kestrel)")
