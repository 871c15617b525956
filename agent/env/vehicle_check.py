"""Checks of an ``EnvConfig`` against the vehicle's parameters, done at env construction.

A config that disagrees with the vehicle trains on a wrong MDP without any error: a reward
δt (``step_s``) other than the sim time one lockstep step advances (``KS_STEP_S``), or a
``max_depth_m`` beyond the depth camera's range (``KS_CAM_MAX_M``: the camera clips there, so
the state's 1.0 "far" would never be reached and every far pixel would look nearer than it
is). Both are refused with ``EnvConfigMismatch``. A smaller ``max_depth_m`` than the camera's
range is a legitimate clip and accepted. A vehicle without the parameter (a real PX4 or
ArduPilot) skips that check (logged at INFO).
"""
from __future__ import annotations

import logging
import math

from mavlink_contract.params import KS_CAM_MAX_M, KS_STEP_S
from agent.link import ClockMode, NotSupportedByBackend, ParamError

from .config import EnvConfig
from .errors import EnvConfigMismatch

log = logging.getLogger(__name__)

REL_TOL = 1e-6
"""Relative tolerance of the comparisons (the parameters travel as float32)."""


def read_param(link, name: str) -> float | None:
    """Parameter ``name`` of the vehicle as a float, or None when the vehicle does not have
    it (no PARAM_VALUE: ParamError) or the link cannot read parameters (logged at INFO)."""
    try:
        return float(link.get_param(name))
    except (ParamError, NotSupportedByBackend, AttributeError) as exc:
        log.info("vehicle parameter %s unreadable (%s): its EnvConfig check is skipped",
                 name, exc)
        return None


def check_step_s(config: EnvConfig, ks_step_s: float | None) -> None:
    """EnvConfig.step_s (s) must equal the vehicle's KS_STEP_S (s of sim time per lockstep
    step) within REL_TOL; None (no such parameter) passes."""
    if ks_step_s is None or math.isclose(config.step_s, ks_step_s, rel_tol=REL_TOL):
        return
    raise EnvConfigMismatch(
        f"EnvConfig.step_s = {config.step_s:g} s but the vehicle's KS_STEP_S = {ks_step_s:.6g} s "
        "(sim time per lockstep step): the reward's δt would not be the step's duration. Use "
        f"EnvConfig(step_s={ks_step_s:.6g}), or start the bridge with "
        f"`kestrel bridge --param KS_STEP_S={config.step_s:g}`.")


def check_max_depth(config: EnvConfig, cam_max_m: float | None) -> None:
    """EnvConfig.max_depth_m (m) must not exceed the depth camera's range KS_CAM_MAX_M (m)
    (REL_TOL); smaller is a clip and passes, so does None (no such parameter)."""
    if cam_max_m is None or config.max_depth_m <= cam_max_m * (1.0 + REL_TOL):
        return
    raise EnvConfigMismatch(
        f"EnvConfig.max_depth_m = {config.max_depth_m:g} m but the vehicle's depth camera "
        f"reaches only KS_CAM_MAX_M = {cam_max_m:.6g} m: depths beyond it are never seen, so "
        f"the state would never read 1.0 (far). Use EnvConfig(max_depth_m={cam_max_m:.6g}) or "
        "less (a smaller value clips the depth), or a camera with a longer range.")


def check_vehicle(link, config: EnvConfig) -> None:
    """Refuse (EnvConfigMismatch) a ``config`` that disagrees with the vehicle behind
    ``link``: ``step_s`` vs KS_STEP_S (lockstep only: in real time the env's ``step_s``
    decides how long a step is), ``max_depth_m`` vs KS_CAM_MAX_M."""
    if config.clock is ClockMode.LOCKSTEP:
        check_step_s(config, read_param(link, KS_STEP_S))
    check_max_depth(config, read_param(link, KS_CAM_MAX_M))
