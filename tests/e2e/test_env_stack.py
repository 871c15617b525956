"""make_avoid_env (KestrelAvoidEnv inside gymnasium's FrameStackObservation), the config
checks against the vehicle (EnvConfigMismatch) and the detector errors (DetectorUnavailable),
through a real bridge that runs with a non-default ``KS_STEP_S`` = 0.1 s."""
from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
from gymnasium.wrappers import FrameStackObservation

from agent.env import (DetectorUnavailable, EnvConfig, EnvConfigMismatch, EpisodeStatus,
                       KestrelAvoidEnv, NoDetector, detectors, make_avoid_env)
from agent.link import ClockMode, LinkConfig, ParamError, Stream, open_link
from agent.policies import RandomPolicy
from mission.runner import BridgeRunner

STEP_S = 0.1
"""The bridge's KS_STEP_S in this module (`--param KS_STEP_S=0.1`)."""


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    """A lockstep bridge on the simple world with KS_STEP_S = 0.1 s."""
    log = tmp_path_factory.mktemp("stack") / "bridge.log"
    with BridgeRunner("simple", seed=0, extra_args=("--param", f"KS_STEP_S={STEP_S}"),
                      log_path=log) as br:
        yield br


def _cfg(**kw) -> EnvConfig:
    return EnvConfig(step_s=STEP_S, **kw)


class LinkProxy:
    """A real, connected link with test-side faults: ``drop_depth_at`` (step numbers, 1 = the
    first step after a reset) lose their depth frame as a dropped frame would, and parameters
    in ``missing_params`` are unknown (as on a real PX4)."""

    def __init__(self, url: str, drop_depth_at=(), missing_params=()) -> None:
        self._link = open_link(LinkConfig(url=url, clock=ClockMode.LOCKSTEP))
        self._link.connect(timeout_s=30.0)
        self.drop_depth_at = set(drop_depth_at)
        self.missing_params = set(missing_params)
        self.params_asked: list[str] = []
        self._steps = 0

    def __getattr__(self, name):
        return getattr(self._link, name)

    def get_param(self, name, timeout_s=None):
        self.params_asked.append(name)
        if name in self.missing_params:
            raise ParamError(f"parameter {name!r}: no PARAM_VALUE")
        return self._link.get_param(name, timeout_s)

    def sim_reset(self, *a, **kw):
        self._steps = 0
        return self._link.sim_reset(*a, **kw)

    def step(self, *a, **kw):
        r = self._link.step(*a, **kw)
        self._steps += 1
        if self._steps in self.drop_depth_at:
            r = dataclasses.replace(r, frames=tuple(f for f in r.frames
                                                    if f.stream is not Stream.DEPTH))
        return r

    def close(self) -> None:
        self._link.close()


def _hand_stack(frames: list[np.ndarray], k: int, n: int) -> np.ndarray:
    """The stack the old env returned after frame ``k``: frames k-n+1..k, oldest first, the
    first frame (reset) repeated where there are fewer."""
    return np.stack([frames[max(0, i)] for i in range(k - n + 1, k + 1)])


def _fly(env, seed: int, actions: list[int]):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        assert not (term or trunc)
    return out, info


# ------------------------------------------------------------------ the stack
def test_spaces_and_stack_size(bridge):
    env = make_avoid_env(bridge.url, config=_cfg(), detector=False)
    try:
        assert isinstance(env, FrameStackObservation)
        assert env.observation_space.shape == (4, 84, 84)
        assert env.observation_space.dtype == np.float32
        assert env.unwrapped.observation_space.shape == (84, 84)
        assert env.action_space.n == 10
        obs, info = env.reset(seed=5)
        assert obs.shape == (4, 84, 84) and obs.dtype == np.float32 and obs in env.observation_space
        assert env.unwrapped.world_seed == info["world_seed"] == 5
    finally:
        env.close()
    env = make_avoid_env(bridge.url, config=_cfg(state_height_px=64, state_width_px=48),
                         detector=False, frame_stack=1)
    try:
        assert env.observation_space.shape == (1, 64, 48)
        assert env.unwrapped.config.frame_stack == 1  # the config records the stack used
        obs, _ = env.reset(seed=5)
        assert obs.shape == (1, 64, 48)
        assert np.array_equal(obs[0], env.unwrapped.last_state)
    finally:
        env.close()
    with pytest.raises(ValueError, match="frame_stack"):
        make_avoid_env(bridge.url, config=_cfg(), detector=False, frame_stack=0)


def test_stacked_obs_equal_a_hand_built_stack_of_single_frames(bridge):
    """Same seed, same actions (lockstep is repeatable): the wrapped env's observations are
    the unwrapped env's frames stacked as the old env did (reset fills, then each step shifts
    one frame in, newest last); the sim clock runs the vehicle's KS_STEP_S."""
    actions = RandomPolicy(seed=11).rng.integers(10, size=7).tolist()
    single = KestrelAvoidEnv(bridge.url, config=_cfg(max_steps=20), detector=False)
    try:
        frames, info = _fly(single, 3, actions)
        assert all(f.shape == (84, 84) and f.dtype == np.float32 for f in frames)
        assert info["sim_time_s"] == pytest.approx(STEP_S * len(actions))
    finally:
        single.close()
    assert not np.array_equal(frames[0], frames[-1])  # the test needs frames that differ
    env = make_avoid_env(bridge.url, config=_cfg(max_steps=20), detector=False)
    try:
        stacks, _ = _fly(env, 3, actions)
        assert np.array_equal(stacks[-1][-1], env.unwrapped.last_state)
    finally:
        env.close()
    for k, stack in enumerate(stacks):
        assert np.array_equal(stack, _hand_stack(frames, k, 4)), k
    assert all(np.array_equal(f, stacks[0][0]) for f in stacks[0])  # reset fills the stack


def test_a_dropped_depth_frame_repeats_the_newest(bridge):
    link = LinkProxy(bridge.url, drop_depth_at={2, 3})
    env = make_avoid_env(link=link, config=_cfg(), detector=False)
    try:
        stacks, info = _fly(env, 4, [1, 1, 1, 1])
        assert info["status"] is EpisodeStatus.RUNNING
        newest = [s[-1] for s in stacks]
        assert np.array_equal(newest[2], newest[1]) and np.array_equal(newest[3], newest[1])
        assert not np.array_equal(newest[4], newest[1])  # frames come back at step 4
        for k in range(1, 5):
            assert np.array_equal(stacks[k][:3], stacks[k - 1][1:])  # shifted each step
    finally:
        env.close()
        link.close()  # a link= given to the env is the caller's to close


def test_unwrapped_attributes_and_render_through_the_wrapper(bridge):
    env = make_avoid_env(bridge.url, config=_cfg(), detector=False, render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=6)
        env.step(0)
        u = env.unwrapped
        assert u.last_rgb.shape == (160, 160, 3) and u.last_state.shape == (84, 84)
        assert isinstance(u.detector, NoDetector)
        frame = env.render()
        assert frame.shape == (160, 320, 3) and frame.dtype == np.uint8
    finally:
        env.close()


# ------------------------------------------------------------------ config vs vehicle
def test_step_s_other_than_ks_step_s_is_refused(bridge):
    with pytest.raises(EnvConfigMismatch) as ei:
        make_avoid_env(bridge.url, config=EnvConfig(step_s=0.2), detector=False)
    msg = str(ei.value)
    assert "step_s" in msg and "KS_STEP_S" in msg and "0.2" in msg and "0.1" in msg
    assert "--param KS_STEP_S=0.2" in msg and "EnvConfig(step_s=0.1)" in msg
    assert isinstance(ei.value, ValueError)


def test_max_depth_beyond_the_cameras_range_is_refused_a_smaller_one_clips(bridge):
    with pytest.raises(EnvConfigMismatch) as ei:
        KestrelAvoidEnv(bridge.url, config=_cfg(max_depth_m=25.0), detector=False)
    msg = str(ei.value)
    assert "max_depth_m" in msg and "KS_CAM_MAX_M" in msg and "25" in msg and "20" in msg
    env = make_avoid_env(bridge.url, config=_cfg(max_depth_m=10.0), detector=False)
    try:
        obs, _ = env.reset(seed=2)
        assert obs.max() == 1.0  # the sky (20 m) is clipped to 10 m = 1.0
    finally:
        env.close()


def test_a_url_gives_the_env_its_own_link_an_open_link_stays_the_callers(bridge):
    """One way to say which link: a URL (the env opens it with its config's clock and step,
    and closes it) or an open link (used as it is, never closed by the env)."""
    with pytest.raises(ValueError, match="link: give a link URL or an open link"):
        KestrelAvoidEnv(None, config=_cfg(), detector=False)
    env = KestrelAvoidEnv(bridge.url, config=_cfg(), detector=False)
    own = env.link
    assert own.config.url == bridge.url and own.config.clock is ClockMode.LOCKSTEP
    assert own.config.step_s == env.config.step_s
    env.close()
    assert env.link is None
    link = LinkProxy(bridge.url)
    closed = []
    link.close = lambda: closed.append(True)  # what the env would call
    try:
        env = KestrelAvoidEnv(link, config=_cfg(), detector=False)
        assert env.link is link
        env.close()
        assert closed == [] and env.link is link
    finally:
        link._link.close()


def test_a_vehicle_without_the_parameters_skips_the_checks(bridge, caplog):
    """A real PX4 has no KS_STEP_S / KS_CAM_MAX_M: each check is skipped (logged at INFO)
    and a config that would mismatch a Kestrel bridge is accepted."""
    link = LinkProxy(bridge.url, missing_params={"KS_STEP_S", "KS_CAM_MAX_M"})
    caplog.set_level(logging.INFO, logger="agent.env")
    try:
        env = KestrelAvoidEnv(link, config=EnvConfig(step_s=0.2, max_depth_m=30.0),
                              detector=False)
        env.close()
        assert {"KS_STEP_S", "KS_CAM_MAX_M"} <= set(link.params_asked)
        skipped = [r for r in caplog.records if r.levelno == logging.INFO
                   and "check is skipped" in r.getMessage()]
        assert {n for n in ("KS_STEP_S", "KS_CAM_MAX_M")
                if any(n in r.getMessage() for r in skipped)} == {"KS_STEP_S", "KS_CAM_MAX_M"}
    finally:
        link.close()


# ------------------------------------------------------------------ detector
def test_missing_weights_are_an_error_naming_the_path(tmp_path, monkeypatch):
    missing = tmp_path / "nowhere" / "person_detector.pt"
    monkeypatch.setattr(detectors, "WEIGHTS_PATH", missing)
    with pytest.raises(DetectorUnavailable) as ei:  # before any link: no url needed
        make_avoid_env("udpout:127.0.0.1:9", config=_cfg())
    msg = str(ei.value)
    assert str(missing) in msg and "no weights file" in msg and "detector=False" in msg
    assert isinstance(ei.value, RuntimeError)


def test_a_detector_that_fails_to_build_is_an_error_with_the_cause(tmp_path, monkeypatch):
    broken = tmp_path / "person_detector.pt"
    broken.write_bytes(b"not a torch file")
    monkeypatch.setattr(detectors, "WEIGHTS_PATH", broken)
    with pytest.raises(DetectorUnavailable) as ei:
        KestrelAvoidEnv("udpout:127.0.0.1:9", config=_cfg(), detector="auto")
    msg = str(ei.value)
    assert str(broken) in msg and "DetectorWeightsError" in msg and "unreadable" in msg


def test_detector_false_flies_without_weights(bridge, tmp_path, monkeypatch):
    monkeypatch.setattr(detectors, "WEIGHTS_PATH", tmp_path / "missing.pt")
    env = make_avoid_env(bridge.url, config=_cfg(max_steps=3), detector=False)
    try:
        assert isinstance(env.unwrapped.detector, NoDetector)
        obs, info = env.reset(seed=1)
        for _ in range(3):
            obs, r, term, trunc, info = env.step(0)
        assert info["status"] is EpisodeStatus.TIME_LIMIT and info["detection_box_px"] is None
    finally:
        env.close()
