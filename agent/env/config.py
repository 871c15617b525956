"""Configuration of ``KestrelAvoidEnv`` (one dataclass, validated on creation)."""
from __future__ import annotations

import enum
from dataclasses import dataclass

from agent.link.config import ClockMode

from .actions import ActionTable


class ShapingRule(enum.Enum):
    """How a detected person's box makes the person look closer in the depth state."""

    FILL_NEAR = "fill_near"
    """Inside the box: depth = min(depth, factor × near), near = the box's 20th-percentile
    depth (≈ the person's distance): the box becomes a solid obstacle (default)."""
    SCALE = "scale"
    """Inside the box: depth = factor × depth (everything in the box looks closer)."""


class GeofenceShape(enum.Enum):
    """Shape of the out-of-bounds area around home."""

    CIRCLE = "circle"  #: PX4's GF_MAX_HOR_DIST meaning: horizontal distance from home
    SQUARE = "square"  #: |north| and |east| each ≤ the radius (Kestrel worlds' square bounds)


@dataclass
class EnvConfig:
    """Everything the env needs besides the link and the detector."""

    step_s: float = 0.2
    """δt of the reward (s). Must equal the vehicle's KS_STEP_S (sim time per lockstep step,
    relative tolerance 1e-6): checked at env construction, EnvConfigMismatch if not."""

    lambda_bb: float = 0.1
    """λ: reward weight (per step) of BB_distance (0..1, how far the person's box is from the
    image centre)."""

    rho_bb: float = 0.5
    """ρ: reward weight (per step) of BB_penalty (0..1, grows as the person gets closer)."""

    collision_reward: float = -10.0
    """Reward of a collision step (replaces the shaped reward; terminal)."""

    out_of_bounds_reward: float = -10.0
    """Reward of the step that leaves the geofence (terminal)."""

    max_steps: int = 500
    """Steps per episode before truncation (TIME_LIMIT)."""

    frame_stack: int = 4
    """Size of the frame-stack wrapper ``make_avoid_env`` puts around the env: consecutive
    depth states per observation, (frame_stack, H, W), newest last. ``KestrelAvoidEnv``
    itself emits one state (H, W) and does not use it."""

    state_height_px: int = 84
    """Height of one depth state (pixels)."""

    state_width_px: int = 84
    """Width of one depth state (pixels)."""

    max_depth_m: float = 20.0
    """Depth (m) that maps to 1.0; farther (and invalid) pixels are clipped to it. At most the
    depth camera's range KS_CAM_MAX_M (checked at env construction, EnvConfigMismatch if
    larger: the camera never sees beyond it); smaller clips the depth."""

    person_depth_factor: float = 0.5
    """Shaping factor (0 < f ≤ 1): the person appears at f × its distance."""

    shaping_rule: ShapingRule = ShapingRule.FILL_NEAR
    """Rule applying ``person_depth_factor`` inside the box (see ``ShapingRule``)."""

    min_detection_score: float = 0.0
    """Detections scoring below this (0..1) are ignored (0: keep what the detector returns;
    PersonDetector applies its own threshold, stored with its weights)."""

    detector_threads: int | None = 1
    """torch threads for the default detector (process-wide ``torch.set_num_threads``; None:
    torch's default). 1, because torch's default threads fight the bridge for the cores of
    a small machine (BENCHMARKS.md, "Person detector")."""

    action_table: ActionTable = ActionTable.SLOW_TURNS
    """Which reading of the paper's actions (see docs/env.md)."""

    geofence_radius_m: float | None = None
    """Out-of-bounds radius from home (m). None: read GF_MAX_HOR_DIST from the autopilot
    (0 or unreadable → no geofence); 0: no geofence."""

    geofence_shape: GeofenceShape = GeofenceShape.CIRCLE
    """Shape of the geofence (see ``GeofenceShape``)."""

    max_altitude_m: float = 3.0
    """Altitude above home (m) beyond which the episode is OUT_OF_BOUNDS (0: no ceiling).
    3 m, so that climbing over an obstacle is not a way around it: the vehicle (collision
    sphere 0.25 m, KS_COLL_RADIUS) clears only obstacles lower than 2.75 m. In the built-in
    worlds that leaves in the way every block (3–7 m) and the 5 m fence of ``simple`` and all
    but its lowest walls (2.5–4 m; 14 % are under 2.75 m), and in ``complex`` every tree
    (3.85–6.9 m), pole (3–6 m), the 3 and 4 m walls and the boxes over 2.75 m (0.8–6 m; 63 %),
    while its 1 and 2 m walls stay passable, as that world means them to be. It leaves room:
    the start altitude (1.5 m) is midway between the ground and the ceiling, a vehicle can
    pass over the tallest person (1.9 m: its centre above 2.15 m) in a 0.85 m band, and PX4's
    default takeoff altitude (MIS_TAKEOFF_ALT 2.5 m) is inside. The bridge's own vertical
    fence (GF_MAX_VER_DIST) is 0, none, as PX4's default. (It was 30 m, above every
    obstacle: a policy could climb over everything.)"""

    end_on_mode_loss: bool = True
    """End the episode (MODE_LOST, truncated) when the autopilot leaves OFFBOARD."""

    step_timeout_s: float = 5.0
    """Seconds one step may wait for the vehicle before LINK_LOST (lockstep: its step reply;
    real time: its clock advancing ``step_s``)."""

    clock: ClockMode = ClockMode.LOCKSTEP
    """The vehicle's clock (``kestrel bridge --clock``), for the link the env opens itself:
    LOCKSTEP — each step advances the simulation ``step_s`` (= KS_STEP_S) and waits for its
    reply (deterministic); REALTIME — a vehicle in real time (``--clock realtime``, PX4 SITL, a
    real one): the action's setpoint streams while each step waits for ``step_s`` of the
    vehicle's clock, and the step sees the frames and events that arrived meanwhile."""

    def __post_init__(self) -> None:
        if isinstance(self.shaping_rule, str):
            self.shaping_rule = ShapingRule(self.shaping_rule)
        if isinstance(self.action_table, str):
            self.action_table = ActionTable(self.action_table)
        if isinstance(self.geofence_shape, str):
            self.geofence_shape = GeofenceShape(self.geofence_shape)
        if isinstance(self.clock, str):
            self.clock = ClockMode(self.clock)
        for name in ("step_s", "max_depth_m", "step_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if not 0 < self.person_depth_factor <= 1:
            raise ValueError("person_depth_factor must be in (0, 1]")
        if self.max_steps < 1 or self.frame_stack < 1:
            raise ValueError("max_steps and frame_stack must be >= 1")
        if self.state_height_px < 8 or self.state_width_px < 8:
            raise ValueError("state size must be >= 8x8 pixels")
        if self.geofence_radius_m is not None and self.geofence_radius_m < 0:
            raise ValueError("geofence_radius_m must be >= 0 or None")
