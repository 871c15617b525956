"""``EpisodeRunner``: one episode to its end and the one link-loss policy, on a small in-process
gym env whose vehicle can refuse resets, lose the link mid-episode or end ``link_lost``."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agent.env import (EpisodeEnd, EpisodeRunner, EpisodeStatus, RecoveryConfig, VehicleLost,
                       VehicleResetUnsupported)
from agent.link import LinkError, LinkLost
from agent.link.health import LinkHealth


class Vehicle:
    """What the envs fly: a script of failures, shared by every env built on it (as a bridge
    outlives the env that lost its link)."""

    def __init__(self, *, reset_failures=0, length=4, last_status=EpisodeStatus.COLLISION,
                 step_error_at=None, refuse_reset=False):
        self.reset_failures = reset_failures
        self.length = length
        self.last_status = last_status
        self.step_error_at = step_error_at
        self.refuse_reset = refuse_reset
        self.resets: list[tuple[int, dict | None]] = []
        self.recoveries = 0
        self.built = 0


class Link:
    def __init__(self):
        self.setpoints = 0

    def health(self):
        return LinkHealth(setpoints_sent=self.setpoints, heartbeats_received=1)


class ScriptedEnv(gym.Env):
    observation_space = gym.spaces.Box(0.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(3)

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        self.link = Link()
        self.closed = False
        self.t = 0
        vehicle.built += 1

    def reset(self, *, seed=None, options=None):
        v = self.vehicle
        v.resets.append((seed, options))
        if v.refuse_reset:
            raise VehicleResetUnsupported("a real vehicle")
        if v.reset_failures:
            v.reset_failures -= 1
            raise LinkLost("no answer to the sim reset")
        self.t = 0
        return np.zeros(2, np.float32), {"status": EpisodeStatus.RUNNING, "world_seed": seed + 100,
                                         "sim_time_s": 0.0}

    def step(self, action):
        v = self.vehicle
        self.t += 1
        self.link.setpoints += 1
        if v.step_error_at == self.t:
            raise LinkError("the socket went away")
        end = self.t >= v.length
        status = v.last_status if end else EpisodeStatus.RUNNING
        obs = np.full(2, self.t / 10, np.float32)
        info = {"status": status, "sim_time_s": 0.2 * self.t}
        return obs, 1.0 + action, end and status.terminal, end and not status.terminal, info

    def close(self):
        self.closed = True


def runner_for(vehicle: Vehicle, restarted=False, recover_error=None, **kw):
    envs: list[ScriptedEnv] = []

    def make():
        envs.append(ScriptedEnv(vehicle))
        return envs[-1]

    def recover():
        vehicle.recoveries += 1
        if recover_error is not None:
            raise recover_error
        return restarted

    return EpisodeRunner(make, recover, **kw), envs


def test_an_episode_runs_to_its_end_and_says_how():
    v = Vehicle(length=4)
    r, envs = runner_for(v)
    seen = []
    res = r.run(lambda obs, info: 1, 7, options={"episode": 0},
                on_step=lambda obs, rew, info: seen.append(rew))
    assert res.end is EpisodeEnd.TERMINATED and res.status == "collision"
    assert (res.steps, res.episode_return, res.world_seed) == (4, 8.0, 107)
    assert res.sim_time_s == pytest.approx(0.8) and res.reset_attempts == 1
    assert not res.vehicle_restarted and res.info["status"] is EpisodeStatus.COLLISION
    assert res.link_counters["setpoints_sent"] == 4
    assert seen == [None, 2.0, 2.0, 2.0, 2.0]  # after the reset, then every step
    assert v.resets == [(7, {"episode": 0})] and v.recoveries == 0 and len(envs) == 1
    v.last_status = EpisodeStatus.TIME_LIMIT
    res = r.run(lambda obs, info: 0, 8)
    assert res.end is EpisodeEnd.TRUNCATED and res.status == "time_limit"
    assert len(envs) == 1 and r.env is envs[0]  # the same env flies on


def test_a_reset_that_loses_the_link_is_recovered_and_tried_again():
    v = Vehicle(reset_failures=2)
    r, envs = runner_for(v)
    res = r.run(lambda obs, info: 0, 3)
    assert res.end is EpisodeEnd.TERMINATED and res.reset_attempts == 3
    assert v.recoveries == 2 and len(envs) == 3
    assert envs[0].closed and envs[1].closed and not envs[2].closed
    assert [s for s, _ in v.resets] == [3, 3, 3]


def test_a_vehicle_that_never_comes_back_is_a_clear_error_after_three_resets():
    v = Vehicle(reset_failures=99)
    r, _ = runner_for(v)
    with pytest.raises(VehicleLost, match="the vehicle did not come back after 3 resets") as ei:
        r.run(lambda obs, info: 0, 3)
    assert isinstance(ei.value, RuntimeError) and ei.value.result is None
    assert len(v.resets) == 3 and v.recoveries == 3
    r2, _ = runner_for(Vehicle(reset_failures=99), config=RecoveryConfig(reset_attempts=1))
    with pytest.raises(VehicleLost, match="after 1 resets"):
        r2.reset(0)
    with pytest.raises(ValueError):
        RecoveryConfig(reset_attempts=0)


def test_an_episode_that_ends_link_lost_is_recovered_before_it_returns():
    v = Vehicle(length=2, last_status=EpisodeStatus.LINK_LOST)
    r, envs = runner_for(v, restarted=True)
    res = r.run(lambda obs, info: 0, 5)
    assert res.end is EpisodeEnd.LINK_LOST and res.status == "link_lost" and res.steps == 2
    assert res.vehicle_restarted and v.recoveries == 1
    assert envs[0].closed and r.env is envs[1] and not envs[1].closed
    assert res.link_counters["setpoints_sent"] == 2  # the lost link's, read before recovery
    v.last_status = EpisodeStatus.COLLISION
    res = r.run(lambda obs, info: 0, 6)
    assert res.end is EpisodeEnd.TERMINATED and not res.vehicle_restarted and v.recoveries == 1
    # the run's totals: the closed env's link and the current one
    assert r.link_totals()["setpoints_sent"] == 4
    r.close()
    assert envs[1].closed and r.env is None and r.link_totals()["setpoints_sent"] == 4


def test_a_link_error_out_of_step_is_a_lost_link_too():
    v = Vehicle(length=9, step_error_at=3)
    r, envs = runner_for(v)
    res = r.run(lambda obs, info: 0, 1)
    assert res.end is EpisodeEnd.LINK_LOST and res.status == "link_lost"
    assert res.steps == 2 and res.episode_return == 2.0 and v.recoveries == 1 and len(envs) == 2


def test_a_failed_recovery_carries_the_episode_that_lost_the_link():
    v = Vehicle(length=3, last_status=EpisodeStatus.LINK_LOST)
    r, _ = runner_for(v, recover_error=OSError("the bridge would not start"))
    with pytest.raises(VehicleLost, match="could not get it back: the bridge would not start") \
            as ei:
        r.run(lambda obs, info: 0, 2)
    assert ei.value.result is not None and ei.value.result.steps == 3
    assert ei.value.result.end is EpisodeEnd.LINK_LOST
    assert isinstance(ei.value.__cause__, OSError)


def test_a_vehicle_that_cannot_be_reset_is_never_retried():
    v = Vehicle(refuse_reset=True)
    r, envs = runner_for(v)
    with pytest.raises(VehicleResetUnsupported):
        r.run(lambda obs, info: 0, 0)
    assert v.recoveries == 0 and len(envs) == 1


class Deadline(BaseException):
    pass


def test_a_stop_request_a_stop_exception_and_a_step_cap_end_it_early():
    v = Vehicle(length=50)
    r, _ = runner_for(v)
    res = r.run(lambda obs, info: 0, 0, max_steps=5)
    assert res.end is EpisodeEnd.STEP_CAP and res.steps == 5 and res.status == "running"
    n = iter(range(100))
    res = r.run(lambda obs, info: 0, 0, should_stop=lambda: next(n) >= 3)
    assert res.end is EpisodeEnd.STOPPED and res.steps == 3 and res.status == "running"

    def act(obs, info):
        if info["sim_time_s"] >= 0.4:
            raise Deadline()
        return 2
    res = r.run(act, 0, stop_on=(Deadline,))
    assert res.end is EpisodeEnd.STOPPED and res.steps == 2 and res.episode_return == 6.0
    with pytest.raises(Deadline):  # not asked for: it propagates
        r.run(act, 0)
    assert v.recoveries == 0


def test_a_failing_step_check_propagates():
    class Diverged(RuntimeError):
        pass

    def check(obs, reward, info):
        if not np.isfinite(obs).all() or (reward is not None and reward > 1.5):
            raise Diverged("non-finite")
    r, _ = runner_for(Vehicle())
    with pytest.raises(Diverged):
        r.run(lambda obs, info: 1, 0, on_step=check)
    assert r.run(lambda obs, info: 0, 0, on_step=check).end is EpisodeEnd.TERMINATED


def test_a_plain_gymnasium_env_without_a_link():
    r = EpisodeRunner(lambda: gym.make("CartPole-v1"))
    res = r.run(lambda obs, info: 0, 0)
    assert res.end is EpisodeEnd.TERMINATED and res.status == "terminated"
    assert res.link_counters == {} and res.world_seed == 0 and res.steps > 3
    r.close()
