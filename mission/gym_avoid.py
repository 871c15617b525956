"""``Kestrel/Avoid-v0``: the avoidance env as ``gymnasium.make`` gives it, owning its vehicle.

``gymnasium.make("Kestrel/Avoid-v0", world="simple", seed=0)`` (after ``import agent.env``,
or with the id ``"agent.env:Kestrel/Avoid-v0"``) starts a lockstep bridge of ``world`` on a
free loopback port (:class:`~mission.runner.BridgeRunner`), connects
:func:`~agent.env.make_avoid_env` to it and stops the bridge in ``env.close()``. With
``url=`` it connects to a vehicle someone else runs and starts nothing. Each sub-env of
``gymnasium.make_vec`` / ``gymnasium.vector.SyncVectorEnv`` gets a bridge of its own on its
own port (the vector env's ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i``).

Starting a process is ``mission``'s job (DESIGN.md): ``agent.env`` registers the id with
this module's path as the entry point, and never imports ``mission`` or ``sim_bridge``.

Observation: float32 (4, 84, 84) in [0, 1], the shaped depth states, newest last; with
Stable-Baselines3's ``CnnPolicy`` pass ``policy_kwargs={"normalize_images": False}`` (the
states are already in [0, 1], channel-first): ``examples/sb3_dqn.py``.
"""
from __future__ import annotations

from pathlib import Path

import gymnasium as gym

from agent.env import EnvConfig, make_avoid_env
from mission.runner import BridgeRunner

class OwnedBridge(gym.Wrapper):
    """An env together with the bridge it flies: ``close()`` closes the env (its link), then
    stops the bridge. ``bridge`` is the :class:`BridgeRunner` (its ``url``, ``port``,
    ``log_path``)."""

    def __init__(self, env: gym.Env, bridge: BridgeRunner) -> None:
        super().__init__(env)
        self.bridge = bridge

    def close(self) -> None:
        try:
            super().close()
        finally:
            if self.bridge is not None:
                self.bridge.stop()
                self.bridge = None


def make_avoid(world: str = "simple", seed: int | None = 0, *, url: str | None = None,
               config: EnvConfig | None = None, detector="auto",
               render_mode: str | None = None, frame_stack: int | None = None,
               bridge_log: str | Path | None = None, start_timeout_s: float = 180.0,
               connect_timeout_s: float = 30.0) -> gym.Env:
    """The ``Kestrel/Avoid-v0`` entry point.

    ``world``: ``empty`` | ``simple`` | ``complex`` | a world file (ignored with ``url=``).
    ``seed``: the bridge's layout seed and the seed of the first ``reset()`` that gets none
    (:class:`FirstResetSeed`; None: nondeterministic).
    ``url``: a running vehicle's link URL (then no bridge is started and ``close()`` leaves
    it running). ``config``, ``detector`` (``"auto"``: the trained person detector; False:
    none), ``render_mode``, ``frame_stack``: as :func:`agent.env.make_avoid_env`.
    ``bridge_log``: where the bridge's output goes (None: a temp file removed on a clean stop).
    ``start_timeout_s``: how long the bridge may take to answer its first heartbeat, wall s
    (a fresh clone compiles numba kernels first). ``connect_timeout_s``: the link's, wall s.
    """
    cfg = config or EnvConfig()
    kwargs = dict(config=cfg, detector=detector, render_mode=render_mode,
                  frame_stack=frame_stack, connect_timeout_s=connect_timeout_s)
    if url is not None:
        return FirstResetSeed(make_avoid_env(url, **kwargs), seed)
    bridge = BridgeRunner(str(world), seed=0 if seed is None else int(seed),
                          log_path=bridge_log, start_timeout_s=start_timeout_s)
    bridge.start()
    try:
        env = make_avoid_env(bridge.url, **kwargs)
    except BaseException:
        bridge.stop()
        raise
    return OwnedBridge(FirstResetSeed(env, seed), bridge)


class FirstResetSeed(gym.Wrapper):
    """The first ``reset()`` without a seed gets ``seed`` (gymnasium's rule then carries the
    world-seed sequence on from the env's ``np_random``); an explicit ``reset(seed=)`` always
    wins. None: the first unseeded reset is nondeterministic, as gymnasium's."""

    def __init__(self, env: gym.Env, seed: int | None) -> None:
        super().__init__(env)
        self._first_seed = None if seed is None else int(seed)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None:
            seed = self._first_seed
        self._first_seed = None
        return self.env.reset(seed=seed, options=options)
