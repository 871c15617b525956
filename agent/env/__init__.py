"""The agent's gymnasium environment: obstacle avoidance over a MAVLink link (docs/env.md)."""
from .actions import Action, ActionTable, action_index, action_table
from .config import EnvConfig, GeofenceShape, ShapingRule
from .reward import RewardTerms, forward_speed, step_reward, terminal_reward
from .shaping import BoxFeatures, box_features, normalise_depth, scale_box, shape_depth
from .status import EpisodeStatus
from .uav_env import (WEIGHTS_PATH, Detector, KestrelAvoidEnv, NoDetector, VehicleResetUnsupported,
                      compose_frame, default_detector)

__all__ = [
    "Action", "ActionTable", "BoxFeatures", "Detector", "EnvConfig", "EpisodeStatus",
    "GeofenceShape", "KestrelAvoidEnv", "NoDetector", "RewardTerms", "ShapingRule",
    "VehicleResetUnsupported", "WEIGHTS_PATH", "action_index", "action_table", "box_features",
    "compose_frame", "default_detector", "forward_speed", "normalise_depth", "scale_box",
    "shape_depth", "step_reward", "terminal_reward",
]
