"""``EpisodeRunner``: fly one episode of a gymnasium env, with the one link-loss policy.

Everything that flies whole episodes — ``kestrel fly``, ``kestrel endurance``, the trainer's
greedy evaluation — does it the same way:

1. reset the env to a world seed (``env.reset(seed=world_seed, options=options)``);
2. step a policy (``act(obs, info) -> action``) until the env says terminated or truncated,
   a stop is asked for (``should_stop()``, or an exception of ``stop_on`` out of the env), or a
   step cap is reached;
3. return an :class:`EpisodeResult`: steps, return, how it ended (:class:`EpisodeEnd`), the
   env's status name, the last ``info``, the link's counters.

The link-loss policy, the same for all of them:

- a ``LinkError`` out of ``reset`` (or out of building the env) → :meth:`EpisodeRunner.recover`,
  then the reset again, at most ``RecoveryConfig.reset_attempts`` tries in all; then
  :class:`VehicleLost` ("the vehicle did not come back after N resets");
- an episode that ends with status ``link_lost`` (or with a ``LinkError`` out of ``step``) →
  :meth:`~EpisodeRunner.recover` before the result is returned (its ``vehicle_restarted``
  says whether the vehicle had to be restarted);
- :meth:`~EpisodeRunner.recover`: the env is closed (its link's counters kept in
  :meth:`~EpisodeRunner.link_totals`), the ``recover`` callback brings the vehicle back (True:
  it was restarted), ``make_env`` builds the env again; an exception from either is a
  :class:`VehicleLost` ("lost the link and could not get it back: …") carrying the episode;
- a vehicle that cannot be reset at all (:class:`~agent.env.errors.VehicleResetUnsupported`,
  a real autopilot) is never retried: that error propagates at once.

The env comes from a callback (``make_env``), so the runner flies whatever builds it: a
``kestrel fly`` URL, ``kestrel endurance``'s real-time stepper, the trainer's ``EnvSource``.
Never imports ``mission`` or ``sim_bridge``.
"""
from __future__ import annotations

import dataclasses
import enum
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agent.link import LinkError

from .errors import VehicleResetUnsupported
from .link_counters import add_counters, env_link_counters

log = logging.getLogger(__name__)

LINK_LOST_STATUS = "link_lost"
"""The status name (``info["status"]``, ``EpisodeStatus.LINK_LOST.value``) of an episode that
lost its link."""


class EpisodeEnd(enum.Enum):
    """How :meth:`EpisodeRunner.run` ended an episode."""

    TERMINATED = "terminated"  #: the env said terminated (an MDP terminal: collision, …)
    TRUNCATED = "truncated"  #: the env said truncated, not for a lost link (time limit, …)
    LINK_LOST = "link_lost"  #: status link_lost, or a LinkError out of step; recovered since
    STOPPED = "stopped"  #: ``should_stop()`` said so, or an exception of ``stop_on`` came
    STEP_CAP = "step_cap"  #: ``max_steps`` steps were flown without an end


@dataclass(frozen=True)
class RecoveryConfig:
    """The link-loss policy's one setting."""

    reset_attempts: int = 3
    """Resets tried for one episode (a LinkError at each; :meth:`EpisodeRunner.recover`
    after each) before :class:`VehicleLost`; at least 1."""

    def __post_init__(self) -> None:
        if self.reset_attempts < 1:
            raise ValueError(f"reset_attempts must be >= 1, got {self.reset_attempts}")


@dataclass(frozen=True)
class EpisodeResult:
    """What one episode did."""

    end: EpisodeEnd
    """How it ended."""
    status: str
    """The env's status name at the end (``info["status"]``: ``collision``, ``time_limit``,
    ``link_lost``, ``running`` for a stopped or capped one, …; for an env without one:
    ``terminated`` / ``truncated`` / ``running``)."""
    steps: int
    """Env steps taken (a step that raised LinkError is not one)."""
    episode_return: float
    """Sum of the rewards."""
    world_seed: int
    """The world the env says it reset to (``info["world_seed"]``), else the one asked for."""
    info: dict = field(repr=False)
    """The last ``info`` (the reset's when no step was taken)."""
    link_counters: dict[str, int] = field(repr=False)
    """``LinkHealth.counters()`` of the env's link at the end, before any recovery (cumulative
    since that link opened); {} for an env without a link."""
    sim_time_s: float
    """The newest ``info["sim_time_s"]`` seen (the vehicle's time since the reset); 0.0 when
    the env reports none."""
    wall_s: float
    """Wall seconds of the reset(s) and the steps (not of the recovery after the end)."""
    reset_attempts: int
    """Resets it took to start (1: the first worked; 0: stopped before a reset worked)."""
    vehicle_restarted: bool = False
    """After a LINK_LOST end: the ``recover`` callback restarted the vehicle (a crashed bridge
    started again)."""


class VehicleLost(RuntimeError):
    """The vehicle could not be brought back after a lost link. ``result``: the episode that
    lost it (None when no episode started: the resets failed)."""

    def __init__(self, message: str, result: EpisodeResult | None = None) -> None:
        super().__init__(message)
        self.result = result


def status_name(info: dict, terminated: bool, truncated: bool) -> str:
    """``info["status"]`` as a string (an enum's value), or, for an env without one,
    ``terminated`` / ``truncated`` / ``running``."""
    s = info.get("status")
    if isinstance(s, enum.Enum):
        return str(s.value)
    if isinstance(s, str):
        return s
    return "terminated" if terminated else ("truncated" if truncated else "running")


Act = Callable[[Any, dict], Any]
"""A policy: (observation, info) → action."""
OnStep = Callable[[Any, "float | None", dict], None]
"""Called after the reset (reward None) and after every step with (obs, reward, info); it may
raise (e.g. ``Diverged`` on a non-finite observation): the exception propagates."""


class EpisodeRunner:
    """Flies episodes of the env ``make_env()`` builds, with the link-loss policy above.

    ``make_env``: builds the env (called when there is none: at the first reset and after
    every recovery). ``recover``: brings the vehicle back after a lost link, before the env is
    built again; returns True when the vehicle was restarted (None: nothing to do, the env is
    only built again). ``env``: an env already built, flown first.
    """

    def __init__(self, make_env: Callable[[], Any], recover: Callable[[], bool] | None = None,
                 config: RecoveryConfig | None = None, env=None) -> None:
        self._make_env = make_env
        self._recover = recover
        self.config = config or RecoveryConfig()
        self._env = env
        self._retired: dict[str, int] = {}

    # ------------------------------------------------------------------ the env
    @property
    def env(self):
        """The env flying now (None before :meth:`open`, after :meth:`close`)."""
        return self._env

    def open(self):
        """The env, built if there is none (a LinkError of ``make_env`` propagates)."""
        if self._env is None:
            self._env = self._make_env()
        return self._env

    def link_totals(self) -> dict[str, int]:
        """The link counters of every env this runner flew (closed ones and the current one),
        summed."""
        total = dict(self._retired)
        if self._env is not None:
            add_counters(total, env_link_counters(self._env))
        return total

    def close(self) -> None:
        """Close the env (its counters stay in :meth:`link_totals`)."""
        env, self._env = self._env, None
        if env is not None:
            add_counters(self._retired, env_link_counters(env))
            env.close()

    def recover(self) -> bool:
        """Close the env, call ``recover``, build the env again. True when ``recover`` says
        the vehicle was restarted; :class:`VehicleLost` when either step fails."""
        try:
            self.close()
        except Exception as exc:  # noqa: BLE001 - a dead link may not close cleanly
            log.warning("closing the env after a lost link: %s", exc)
        try:
            restarted = bool(self._recover()) if self._recover is not None else False
            self._env = self._make_env()
        except Exception as exc:
            raise VehicleLost(f"lost the link and could not get it back: {exc}") from exc
        return restarted

    # ------------------------------------------------------------------ episodes
    def reset(self, world_seed: int, options: dict | None = None) -> tuple[Any, dict, int]:
        """Reset the env to ``world_seed`` (``options`` passed on): (obs, info, attempts).
        A LinkError → :meth:`recover` and again, ``config.reset_attempts`` tries in all, then
        :class:`VehicleLost`. VehicleResetUnsupported propagates at once."""
        n = self.config.reset_attempts
        for attempt in range(1, n + 1):
            try:
                obs, info = self.open().reset(seed=world_seed, options=options)
                return obs, info, attempt
            except VehicleResetUnsupported:
                raise
            except LinkError as exc:
                log.warning("reset %d of %d failed (%s): recovering the vehicle", attempt, n, exc)
                self.recover()
        raise VehicleLost(f"the vehicle did not come back after {n} resets")

    def run(self, act: Act, world_seed: int, *, options: dict | None = None,
            on_step: OnStep | None = None, should_stop: Callable[[], bool] | None = None,
            stop_on: tuple[type[BaseException], ...] = (),
            max_steps: int | None = None) -> EpisodeResult:
        """One episode in world ``world_seed`` (see the module docstring).

        ``act(obs, info)``: the action. ``on_step``: see :data:`OnStep`. ``should_stop()``:
        asked before every step; True ends the episode STOPPED. ``stop_on``: exceptions out of
        the env (reset or step) that end it STOPPED, keeping what was flown (e.g. a run's
        deadline). ``max_steps``: at most this many steps (STEP_CAP). A LINK_LOST episode is
        recovered before this returns (VehicleLost, carrying the result, if it cannot be)."""
        t0 = time.perf_counter()
        steps, total, sim_s, attempts = 0, 0.0, 0.0, 0
        info: dict = {}
        ws = world_seed
        end: EpisodeEnd | None = None
        status = "running"
        try:
            obs, info, attempts = self.reset(world_seed, options)
            ws = info.get("world_seed", world_seed)
            if on_step is not None:
                on_step(obs, None, info)
            env = self._env
            while True:
                if max_steps is not None and steps >= max_steps:
                    end = EpisodeEnd.STEP_CAP
                    break
                if should_stop is not None and should_stop():
                    end = EpisodeEnd.STOPPED
                    break
                try:
                    obs, reward, terminated, truncated, info = env.step(act(obs, info))
                except LinkError as exc:
                    log.warning("link lost during a step: %s", exc)
                    end, status = EpisodeEnd.LINK_LOST, LINK_LOST_STATUS
                    break
                steps += 1
                total += float(reward)
                sim_s = float(info.get("sim_time_s", sim_s))
                if on_step is not None:
                    on_step(obs, reward, info)
                if terminated or truncated:
                    status = status_name(info, terminated, truncated)
                    end = (EpisodeEnd.LINK_LOST if status == LINK_LOST_STATUS
                           else EpisodeEnd.TERMINATED if terminated else EpisodeEnd.TRUNCATED)
                    break
        except stop_on:
            end = EpisodeEnd.STOPPED
        if end in (EpisodeEnd.STOPPED, EpisodeEnd.STEP_CAP):
            status = status_name(info, False, False)
        result = EpisodeResult(
            end=end, status=status, steps=steps, episode_return=total, world_seed=ws,
            info=info, link_counters=env_link_counters(self._env) if self._env else {},
            sim_time_s=sim_s, wall_s=time.perf_counter() - t0, reset_attempts=attempts)
        if end is EpisodeEnd.LINK_LOST:
            try:
                restarted = self.recover()
            except VehicleLost as exc:
                exc.result = result
                raise
            result = dataclasses.replace(result, vehicle_restarted=restarted)
        return result
