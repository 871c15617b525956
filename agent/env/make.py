"""``make_avoid_env``: the avoidance env as a learner and ``kestrel fly`` see it — one
``KestrelAvoidEnv`` (one shaped depth state per step) inside gymnasium's
``FrameStackObservation`` (the last ``frame_stack`` states, newest last)."""
from __future__ import annotations

import dataclasses

import gymnasium as gym
from gymnasium.wrappers import FrameStackObservation

from .config import EnvConfig
from .uav_env import KestrelAvoidEnv


def make_avoid_env(link, *, config: EnvConfig | None = None,
                   detector="auto", render_mode: str | None = None,
                   frame_stack: int | None = None, connect_timeout_s: float = 30.0) -> gym.Env:
    """``KestrelAvoidEnv(link, …)`` (``link``: a link URL, or an open link) wrapped in
    ``FrameStackObservation(env, stack, padding_type="reset")``.

    Observation: float32 (stack, H, W) in [0, 1], oldest first, newest LAST; ``stack`` =
    ``frame_stack`` or ``config.frame_stack`` (4), H × W = state_height_px × state_width_px.
    At reset the first state fills the stack; each step shifts one state in (a dropped depth
    frame, and a LINK_LOST step, shift in a repeat of the newest). The env's config records
    the stack size used (``env.unwrapped.config.frame_stack``).

    ``render()`` is forwarded by the wrapper; everything else of the env (``last_rgb``,
    ``last_state``, ``world_seed``, ``detector``, ``link``, ``config``) is on
    ``env.unwrapped``. Raises what ``KestrelAvoidEnv`` raises (DetectorUnavailable,
    EnvConfigMismatch, LinkError) and ValueError for a stack size < 1.
    """
    cfg = config or EnvConfig()
    stack = cfg.frame_stack if frame_stack is None else frame_stack
    if isinstance(stack, bool) or not isinstance(stack, int) or stack < 1:
        raise ValueError(f"frame_stack must be an int >= 1, got {stack!r}")
    if stack != cfg.frame_stack:
        cfg = dataclasses.replace(cfg, frame_stack=stack)
    env = KestrelAvoidEnv(link, config=cfg, detector=detector,
                          render_mode=render_mode, connect_timeout_s=connect_timeout_s)
    return FrameStackObservation(env, stack, padding_type="reset")
