"""``KestrelAvoidEnv``: the paper's obstacle-avoidance task as a gymnasium env over a link.

One ``step(a)`` = one lockstep step of the vehicle: action ``a``'s body-frame setpoint goes out
through ``link.step`` (the bridge advances ``KS_STEP_S`` = δt of sim time and answers with
telemetry, COLLISION if any, a depth and an RGB frame). Against a vehicle in real time
(``EnvConfig.clock`` REALTIME) ``link.step`` streams the setpoint for δt of the vehicle's clock
and returns what arrived meanwhile; a step without a whole new depth frame (lost on the way)
repeats the newest state, as a dropped frame does in lockstep. The agent-side pipeline then runs:
person detection on RGB → box scaled to depth pixels → depth shaping → normalised 84×84
state → reward (equation 2) and status.

Observation: ONE state, float32 (H, W) = (state_height_px, state_width_px) in [0, 1]
(depth / max_depth_m after shaping; 0 = at the camera, 1 = far). Stacking the last
``frame_stack`` states is a wrapper's job (``agent.env.make.make_avoid_env``), so a learner
can store single frames. Action: Discrete(10), see ``agent.env.actions``. Never imports
``sim_bridge``.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping

import cv2
import gymnasium as gym
import numpy as np

from agent.link import (FlightMode, LinkConfig, LinkError, ParamError,
                        SimResetUnsupported, StartState, Stream, open_link)

from .actions import action_table
from .config import EnvConfig, GeofenceShape
from .detectors import Detector, NoDetector, default_detector, resolve_detector  # noqa: F401
from .errors import VehicleResetUnsupported
from .link_counters import link_info
from .reward import RewardTerms, step_reward, terminal_reward
from .shaping import NO_BOX, box_features, normalise_depth, scale_box, shape_depth
from .status import EpisodeStatus
from .vehicle_check import check_vehicle

log = logging.getLogger(__name__)


class Diagnostics(Mapping):
    """Wall-clock diagnostics in ``info`` (link health: ``link_counters.link_info``; stage
    timings), a read-only mapping. Not part of the MDP: they differ between two runs of the same seed, so two
    Diagnostics always compare equal (gymnasium's determinism checks ignore them)."""

    __hash__ = None

    def __init__(self, values: dict | None = None) -> None:
        self._v = dict(values or {})

    def __getitem__(self, key):
        return self._v[key]

    def __iter__(self):
        return iter(self._v)

    def __len__(self) -> int:
        return len(self._v)

    def __repr__(self) -> str:
        return f"Diagnostics({self._v!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, Diagnostics)

    def __ne__(self, other) -> bool:
        return not self.__eq__(other)


class KestrelAvoidEnv(gym.Env):
    """Vision-based obstacle avoidance over a MAVLink link (lockstep Kestrel bridge).

    Observation: one shaped depth state, float32 (state_height_px, state_width_px) in [0, 1],
    the newest; ``make_avoid_env`` stacks them. ``link``: a link URL (a string: the env opens,
    connects and closes its own link, configured from ``config``: clock, ``step_s``,
    ``step_timeout_s``) or an open, connected link (not closed by the env).

    ``detector``: ``"auto"`` (default) loads the trained PersonDetector and raises
    DetectorUnavailable when it cannot; ``False``: no detector (NoDetector); or an object
    with ``detect_best(rgb)``. At construction the config is checked against the vehicle's
    parameters (``step_s`` = KS_STEP_S, ``max_depth_m`` ≤ KS_CAM_MAX_M; a vehicle without
    them skips the check): a mismatch raises EnvConfigMismatch.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, link, *, config: EnvConfig | None = None,
                 detector="auto", render_mode: str | None = None,
                 connect_timeout_s: float = 30.0) -> None:
        super().__init__()
        self.config = cfg = config or EnvConfig()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array' is supported")
        self.render_mode = render_mode
        self.actions = action_table(cfg.action_table)
        self.action_space = gym.spaces.Discrete(len(self.actions))
        self.observation_space = gym.spaces.Box(
            0.0, 1.0, (cfg.state_height_px, cfg.state_width_px), np.float32)
        self.detector = resolve_detector(detector, cfg.detector_threads)
        if link is None:
            raise ValueError("link: give a link URL or an open link")
        self._owns_link = isinstance(link, str)
        self.link = self._open_link(link, connect_timeout_s) if self._owns_link else link
        try:
            check_vehicle(self.link, cfg)
            self.geofence_radius_m = self._geofence()
        except BaseException:
            self.close()
            raise
        self._steps = 0
        self._episode_return = 0.0
        self._ended = True
        self.world_seed: int | None = None
        self.layout_seed: int | None = None
        self._t0_sim_s = 0.0
        self.last_rgb: np.ndarray | None = None
        self.last_state: np.ndarray | None = None
        self.last_box_rgb = None
        self.timings_s: dict[str, float] = {}

    # ------------------------------------------------------------------ setup
    def _open_link(self, url: str, connect_timeout_s: float):
        """Open and connect the env's own link at ``url`` (closed on a failed connect)."""
        link = open_link(LinkConfig(url=url, clock=self.config.clock,
                                    step_timeout_s=self.config.step_timeout_s,
                                    step_s=self.config.step_s))
        try:
            link.connect(timeout_s=connect_timeout_s)
        except BaseException:
            link.close()
            raise
        return link

    def _geofence(self) -> float:
        cfg = self.config
        if cfg.geofence_radius_m is not None:
            return float(cfg.geofence_radius_m)
        try:
            return float(self.link.get_param("GF_MAX_HOR_DIST"))
        except (ParamError, LinkError, AttributeError, TypeError, ValueError) as exc:
            log.info("GF_MAX_HOR_DIST unreadable (%s): no geofence", exc)
            return 0.0

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Kestrel sim reset (world ``seed``; None → drawn from the env's RNG) to start
        state 2 (hovering armed in OFFBOARD). ``options``: ``episode`` (the index the vehicle
        records), ``layout`` (the layout seed, an int; None or absent: the vehicle keeps its
        current layout; ``info["layout_seed"]`` says which was asked for). Raises
        VehicleResetUnsupported on a real vehicle, LinkLost when the bridge does not
        answer."""
        super().reset(seed=seed)  # gymnasium's rule: a seed (re)seeds np_random, None keeps it
        world_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        episode = (options or {}).get("episode")
        layout = (options or {}).get("layout")
        # only a given layout is passed: links without one (e.g. mission.realtime_steps) work
        by_layout = {} if layout is None else {"layout": layout}
        try:
            r = self.link.sim_reset(seed=world_seed, start_state=StartState.HOVER_OFFBOARD,
                                    episode=episode, **by_layout)
        except SimResetUnsupported as exc:
            raise VehicleResetUnsupported(
                "KestrelAvoidEnv.reset() needs a Kestrel simulator: this autopilot refused the "
                "sim reset (MAV_CMD_USER_1), so it is a real vehicle. Reposition the vehicle "
                "yourself (fly it back, hover it in OFFBOARD) before an episode; the env will "
                "not move it.") from exc
        self.world_seed = r.seed if r.seed is not None else world_seed
        self.layout_seed = None if layout is None else int(layout)
        self._steps = 0
        self._episode_return = 0.0
        self._ended = False
        self.last_state = None  # a dropped depth frame at reset reads "all far" (ones)
        self._t0_sim_s = r.sim_time_s
        _, det, feats = self._perceive(r)
        info = self._info(r, EpisodeStatus.RUNNING, det, feats, None)
        return self._obs(), info

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}: expected 0..{self.action_space.n - 1}")
        cfg = self.config
        t0 = time.perf_counter()
        try:
            r = self.link.step(self.actions[int(action)].setpoint(), timeout_s=cfg.step_timeout_s)
        except LinkError as exc:  # LinkLost and friends: end cleanly, never hang
            log.warning("link lost during step: %s", exc)
            self._steps += 1
            self._ended = True
            self.timings_s = {"link_s": time.perf_counter() - t0, "detect_s": 0.0,
                              "shape_s": 0.0, "other_s": 0.0}
            info = self._info(None, EpisodeStatus.LINK_LOST, None, NO_BOX, None)
            info["error"] = Diagnostics({"message": str(exc)})
            return self._obs(), 0.0, False, True, info  # no new frame: the newest repeats
        t_link = time.perf_counter() - t0
        self._steps += 1
        _, det, feats = self._perceive(r)
        t1 = time.perf_counter()
        status = self._status(r)
        if status.terminal:
            value = (cfg.collision_reward if status is EpisodeStatus.COLLISION
                     else cfg.out_of_bounds_reward)
            terms = terminal_reward(value)
        else:
            lp, att = r.telemetry.local, r.telemetry.attitude
            terms = step_reward(lp.vx_m_s, lp.vy_m_s, att.yaw_rad, feats, cfg.step_s,
                                cfg.lambda_bb, cfg.rho_bb)
        self._episode_return += terms.total
        self._ended = status.ended
        obs = self._obs()
        info = self._info(r, status, det, feats, terms)
        t_end = time.perf_counter()
        self.timings_s["link_s"] = t_link
        self.timings_s["other_s"] = (t_end - t1)
        info["timing_s"] = Diagnostics(self.timings_s | {"step_wall_s": r.wall_s})
        terminated = status.terminal
        truncated = status.ended and not terminated
        return obs, float(terms.total), terminated, truncated, info

    def render(self):
        """rgb_array: RGB with the detection box (left) beside the shaped depth state (right),
        uint8 (h, 2w, 3); None without render_mode."""
        if self.render_mode != "rgb_array":
            return None
        return compose_frame(self.last_rgb, self.last_state, self.last_box_rgb)

    def close(self) -> None:
        if self._owns_link and self.link is not None:
            try:
                self.link.close()
            finally:
                self.link = None
        super().close()

    # ------------------------------------------------------------------ internals
    def _obs(self) -> np.ndarray:
        """The newest state, float32 (H, W) in [0, 1], as a copy (the caller may keep or
        change it); all ones (far) before the first frame."""
        if self.last_state is None:
            return np.ones(self.observation_space.shape, np.float32)
        return self.last_state.copy()

    def _perceive(self, r):
        """StepResult → (state (H, W) float32 [0,1], detection or None, BoxFeatures)."""
        cfg = self.config
        t0 = time.perf_counter()
        rgb_f, depth_f = r.frame(Stream.RGB), r.frame(Stream.DEPTH)
        det = None
        feats = NO_BOX
        if rgb_f is not None:
            self.last_rgb = rgb_f.image
            d = self.detector.detect_best(rgb_f.image)
            if d is not None and float(d.score) >= cfg.min_detection_score:
                det = d
        t1 = time.perf_counter()
        self.last_box_rgb = tuple(float(v) for v in det.box_px) if det is not None else None
        if depth_f is None:  # dropped frame: repeat the newest state (counted by the link)
            state = self.last_state if self.last_state is not None else np.ones(
                (cfg.state_height_px, cfg.state_width_px), np.float32)
        else:
            depth = depth_f.image
            box_d = None
            if det is not None and rgb_f is not None:
                box_d = scale_box(self.last_box_rgb, rgb_f.image.shape[:2], depth.shape)
                feats = box_features(self.last_box_rgb, rgb_f.image.shape[:2])
            shaped = shape_depth(depth, box_d, cfg.person_depth_factor, cfg.shaping_rule)
            state = normalise_depth(shaped, cfg.max_depth_m,
                                    (cfg.state_height_px, cfg.state_width_px))
        self.last_state = state
        self.timings_s = {"detect_s": t1 - t0, "shape_s": time.perf_counter() - t1}
        return state, det, feats

    def _status(self, r) -> EpisodeStatus:
        cfg = self.config
        tm = r.telemetry
        if r.collided:
            return EpisodeStatus.COLLISION
        lp = tm.local
        R = self.geofence_radius_m
        if R > 0 and math.isfinite(lp.x_m) and math.isfinite(lp.y_m):
            if cfg.geofence_shape is GeofenceShape.CIRCLE:
                out = math.hypot(lp.x_m, lp.y_m) > R
            else:
                out = max(abs(lp.x_m), abs(lp.y_m)) > R
            if out:
                return EpisodeStatus.OUT_OF_BOUNDS
        if cfg.max_altitude_m > 0 and math.isfinite(lp.z_m) and -lp.z_m > cfg.max_altitude_m:
            return EpisodeStatus.OUT_OF_BOUNDS
        # UNKNOWN: no heartbeat since the sim reset yet (real time: it may have been lost)
        if cfg.end_on_mode_loss and tm.flight_mode not in (FlightMode.OFFBOARD,
                                                           FlightMode.UNKNOWN):
            return EpisodeStatus.MODE_LOST
        if self._steps >= cfg.max_steps:
            return EpisodeStatus.TIME_LIMIT
        return EpisodeStatus.RUNNING

    def _info(self, r, status: EpisodeStatus, det, feats, terms: RewardTerms | None) -> dict:
        info = {"status": status, "step": self._steps, "world_seed": self.world_seed,
                "layout_seed": self.layout_seed,
                "bb_distance": feats.bb_distance, "bb_penalty": feats.bb_penalty,
                "detection_box_px": self.last_box_rgb if det is not None else None,
                "detection_score": float(det.score) if det is not None else None,
                "episode_return": self._episode_return,
                "link": Diagnostics(link_info(self.link))}
        if r is not None:
            lp = r.telemetry.local
            info.update(position_ned_m=(lp.x_m, lp.y_m, lp.z_m),
                        velocity_ned_m_s=(lp.vx_m_s, lp.vy_m_s, lp.vz_m_s),
                        yaw_rad=r.telemetry.attitude.yaw_rad,
                        sim_time_s=round(r.sim_time_s - self._t0_sim_s, 6),
                        sim_clock=Diagnostics({"sim_time_boot_s": r.sim_time_s}),
                        collision_id=(r.collisions[-1].obstacle_id if r.collisions else None))
        if terms is not None:
            info.update(reward_progress=terms.progress, reward_bb_bonus=terms.bb_bonus,
                        reward_bb_penalty=terms.bb_penalty)
        return info


def compose_frame(rgb: np.ndarray | None, state: np.ndarray | None, box_px=None) -> np.ndarray:
    """RGB (with ``box_px`` drawn) beside the depth state (grey, near = dark), uint8."""
    if rgb is None:
        rgb = np.zeros((160, 160, 3), np.uint8)
    h, w = rgb.shape[:2]
    left = np.ascontiguousarray(rgb).copy()
    if box_px is not None:
        x0, y0, x1, y1 = (int(round(v)) for v in box_px)
        cv2.rectangle(left, (x0, y0), (x1 - 1, y1 - 1), (255, 40, 40), 2)
    if state is None:
        right = np.zeros_like(left)
    else:
        g = (np.clip(state, 0, 1) * 255).astype(np.uint8)
        g = cv2.resize(g, (w, h), interpolation=cv2.INTER_NEAREST)
        right = np.repeat(g[:, :, None], 3, axis=2)
    return np.concatenate([left, right], axis=1)
