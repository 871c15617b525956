"""A hand-written depth-sector policy: the baseline a learned policy must beat.

The newest shaped depth state (H, W, [0, 1] = depth / max_depth; the last of a stacked
observation) is cut into a horizontal band around the horizon (rows 25–75 %) and split into
left / centre / right sectors. Each sector's "clearance" is a low percentile of its depth, in
metres, after **ground-like pixels are ignored**: a pixel at least as far as flat ground could
be in its row (:func:`ground_depth_m`) is ground and counts as far. In order:

1. centre clearance ≥ ``fast_clear_m`` (6 m): the way is clear — climb ("up") while below
   ``cruise_altitude_m`` (2.4 m), else fly fast;
2. centre ≥ ``slow_clear_m`` (3.5 m): fly slowly ahead;
3. otherwise turn (yaw) toward the side with more clearance (hysteresis on near-ties), and
   climb while turning when every sector is under ``blocked_m`` (1.5 m) and the vehicle is
   below ``max_climb_altitude_m`` (2.6 m; the env's ceiling is 3 m).

A person's box is already in the shaped depth (at half the person's distance), so the policy
turns from it like from any obstacle. The altitude comes from the depth too
(:meth:`ReactivePolicy.altitude_m`: the ground in the bottom rows; while they show no
ground, the last altitude seen).

Why the ground mask: the band reaches 26.6° below the horizon, where flat ground at 1.5 m
reads 3.1 m, under the 6 m 'fast' and the 3.5 m 'slow' thresholds; without the mask the
policy took the ground for an obstacle and (nearly) never flew ahead at all (0.11 reward per
step, circling). Cutting
the band off above the ground instead would also cut off the person, whose body is mostly
below the horizon (feet 1.5 m below the camera).

Why the cruise altitude: flying ahead, nearly every collision left was the walking person,
who crosses the vehicle's path and often arrives from outside the camera's 90° (it is
re-placed only beyond 70° off the heading). At 2.4 m the vehicle's collision sphere (0.25 m)
passes over the tallest person (1.9 m) and still under the ceiling; the obstacles that matter
(simple: all; complex: all but the 1–2 m walls and low boxes) stand taller and are avoided.
``cruise_altitude_m = 0`` flies at the start altitude (docs/env.md has both variants' numbers).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.env.actions import action_index


@dataclass
class ReactiveConfig:
    """Thresholds and camera geometry of ``ReactivePolicy``."""

    max_depth_m: float = 20.0
    """Depth (m) that the state's 1.0 stands for (EnvConfig.max_depth_m)."""
    fast_clear_m: float = 6.0
    """Centre clearance (m) at or above which the way is clear (cruise climb or fast)."""
    slow_clear_m: float = 3.5
    """Centre clearance (m) at or above which it flies slowly ahead; below it turns."""
    blocked_m: float = 1.5
    """If every sector's clearance (m) is below this, climb while turning."""
    cruise_altitude_m: float = 2.4
    """Altitude (m above the ground, as seen in the depth) the policy climbs to while the way
    is clear: above the tallest person (1.9 m) by the collision radius (0.25 m) and a margin.
    0: no cruise climb (it flies at the start altitude)."""
    max_climb_altitude_m: float = 2.6
    """No climbing (cruise or climb-turn) at or above this altitude (m), below the env's
    ceiling (EnvConfig.max_altitude_m, 3 m) by the climb's overshoot: the highest altitude
    measured in 20 episodes per world was 2.5 m (simple) and 2.7 m (complex)."""
    band_frac: tuple[float, float] = (0.25, 0.75)
    """Rows (fractions of H, top→bottom) the sectors look at (26.6° above to 26.6° below the
    optical axis at 90°); the ground in them is masked (``ground_depth_m``)."""
    centre_frac: float = 0.34
    """Width of the centre sector (fraction of W)."""
    percentile: float = 5.0
    """Percentile of a sector's (ground-masked) depth taken as its clearance."""
    hfov_deg: float = 90.0
    """Horizontal field of view of the depth camera (deg; sim_bridge's CameraConfig.hfov_deg,
    which the state keeps when resized). Square pixels, principal point at the image centre:
    the state's focal length is f = (W/2)/tan(hfov/2) pixels both ways (42 for 84 px)."""
    min_altitude_m: float = 1.5
    """Lowest height above flat ground (m) the ground mask assumes: the built-in worlds' start
    altitude. The policy never descends; higher up the ground reads farther and is still
    masked. Below it, near ground would count as an obstacle."""
    pitch_margin_deg: float = 10.0
    """Nose-down pitch (deg) the ground mask allows for (nose down, the ground rises in the
    image and reads nearer). Measured on the bridge's F450 (empty world): within ±0.5° in
    steady flight; −9.7° for one 0.2-s step when speeding up from slow to fast, +8° nose up
    braking from fast to a turn; only the first step from a hover start pitches more (−15°)."""
    altitude_rows: int = 12
    """Bottom rows of the state the altitude is fitted to (``ReactivePolicy.altitude_m``)."""
    max_fit_pitch_deg: float = 25.0
    """A ground fit whose pitch is beyond this (deg) is not ground
    (``ReactivePolicy.altitude_m``); the policy then keeps the last altitude it saw."""


def focal_px(width_px: int, config: ReactiveConfig) -> float:
    """The state's focal length in pixels (both axes): (W/2)/tan(hfov/2)."""
    return 0.5 * width_px / math.tan(math.radians(config.hfov_deg) / 2.0)


def ground_depth_m(height_px: int, width_px: int, config: ReactiveConfig) -> np.ndarray:
    """Per row of a (height_px, width_px) state: the nearest z-depth (m) at which flat ground
    can appear in it, with the vehicle ``min_altitude_m`` up and pitched at most
    ``pitch_margin_deg`` nose down (inf where no ground can appear). A pixel at least this far
    is ground-like and ignored by the sectors.

    Row v's centre is ``dy = v + 0.5 − H/2`` pixels below the optical axis; its ray
    (x/f, dy/f, 1) in camera axes, pitched down by θ, descends ``dy/f·cos θ + sin θ`` per metre
    of z-depth, so it meets ground h below at

        z = h / (dy/f · cos θ + sin θ)    (no ground where that is ≤ 0),

    the same in every column (level: z = f·h/dy). With the defaults (84 px, 90°: f = 42;
    h = 1.5 m, θ = 10°): row 44 (dy = 2.5) 6.5 m, row 51 (dy = 9.5) 3.8 m, row 62, the band's
    last (dy = 20.5), 2.3 m; rows above 35 never show ground. Level at 1.5 m the ground there
    actually reads 25.2, 6.6 and 3.1 m — masked, where the unmasked 5th percentile of the old
    band read ≈ 3.5 m and kept the policy from flying fast.

    What the mask costs: an obstacle at distance D is seen in the rows where D is nearer than
    the ground could be — for D = 6 m down to row 44 (3° below the axis), for 3 m to row 55,
    for 1.5 m the whole band; so an obstacle or person nearer than a threshold is always
    seen by the rows that decide that threshold.
    """
    c = config
    f = focal_px(width_px, c)
    th = math.radians(c.pitch_margin_deg)
    dy = np.arange(height_px) + 0.5 - height_px / 2.0
    descent = dy / f * math.cos(th) + math.sin(th)
    return np.where(descent > 0, c.min_altitude_m / np.maximum(descent, 1e-12), np.inf)


class ReactivePolicy:
    """Depth-sector reactive avoidance (see module docstring)."""

    def __init__(self, config: ReactiveConfig | None = None) -> None:
        self.config = config or ReactiveConfig()
        self._a = {n: action_index(n) for n in ("forward_fast", "forward_slow", "yaw_left",
                                                 "yaw_right", "up", "up_left", "up_right")}
        self._last_turn = "yaw_left"
        self.last_altitude_m = self.config.min_altitude_m
        """The last altitude seen in a state (used while the ground is hidden)."""
        self._ground: dict[tuple[int, int], np.ndarray] = {}

    def clearances_m(self, state: np.ndarray) -> tuple[float, float, float]:
        """(left, centre, right) clearance in metres of a (H, W) state, ground masked."""
        c = self.config
        h, w = state.shape
        if (h, w) not in self._ground:
            self._ground[(h, w)] = ground_depth_m(h, w, c)
        r0, r1 = int(c.band_frac[0] * h), max(int(c.band_frac[1] * h), 1)
        band = np.asarray(state[r0:r1], np.float64) * c.max_depth_m
        band = np.where(band >= self._ground[(h, w)][r0:r1, None], c.max_depth_m, band)
        cw = max(1, round(c.centre_frac * w))
        x0 = (w - cw) // 2
        secs = (band[:, :x0], band[:, x0:x0 + cw], band[:, x0 + cw:])
        return tuple(float(np.percentile(s, c.percentile)) if s.size else 0.0 for s in secs)

    def altitude_m(self, state: np.ndarray) -> float | None:
        """Height above the ground (m) seen in a (H, W) state's bottom ``altitude_rows`` rows,
        or None when they do not show flat ground.

        Flat ground h below a camera pitched θ nose down reads, in the row dy pixels below
        the axis, 1/z = (dy/f)·cos θ/h + sin θ/h (see :func:`ground_depth_m`): a line in dy/f
        with slope a = cos θ/h and intercept b = sin θ/h, so h = 1/√(a² + b²) and
        θ = atan2(b, a), whatever the pitch. Each row's farthest pixel is taken as its ground
        (obstacles read nearer) and a line fitted through them; a fitted pitch beyond
        ``max_fit_pitch_deg`` means they are not ground (a wall close ahead reads the same
        depth in every row: θ ≈ 90°). Bottom rows all beyond the depth range: at least the
        height that puts the bottom row's ground there (≈ max_depth_m). Measured on the
        bridge's camera: exact for pitch −15…+8°, within 2 % with 5° of roll."""
        c = self.config
        h, w = state.shape
        n = max(2, min(c.altitude_rows, h // 2))
        z = np.asarray(state[h - n:], np.float64).max(axis=1) * c.max_depth_m
        x = (np.arange(h - n, h) + 0.5 - h / 2.0) / focal_px(w, c)
        if z.min() >= 0.999 * c.max_depth_m:  # no ground in range: at least this high
            return float(c.max_depth_m * x[-1])
        a, b = np.polyfit(x, 1.0 / np.maximum(z, 1e-3), 1)
        if a <= 0 or abs(math.degrees(math.atan2(b, a))) > c.max_fit_pitch_deg:
            return None
        return float(1.0 / math.hypot(a, b))

    def act(self, obs: np.ndarray, info: dict) -> int:
        """Action for ``obs``: a stack (stack, H, W), newest last (``make_avoid_env``), or one
        state (H, W) (``KestrelAvoidEnv``); only the newest state is looked at."""
        c = self.config
        obs = np.asarray(obs)
        state = obs if obs.ndim == 2 else obs[-1]
        left, centre, right = self.clearances_m(state)
        seen = self.altitude_m(state)
        if seen is not None:
            self.last_altitude_m = seen
        alt = self.last_altitude_m
        if centre >= c.fast_clear_m:
            if alt < min(c.cruise_altitude_m, c.max_climb_altitude_m):
                return self._a["up"]
            return self._a["forward_fast"]
        if centre >= c.slow_clear_m:
            return self._a["forward_slow"]
        if abs(left - right) > 0.25:  # hysteresis: keep the previous turn on near-ties
            self._last_turn = "yaw_left" if left > right else "yaw_right"
        if max(left, centre, right) < c.blocked_m and alt < c.max_climb_altitude_m:
            return self._a["up_left" if self._last_turn == "yaw_left" else "up_right"]
        return self._a[self._last_turn]
