"""The agent's gymnasium environment: obstacle avoidance over a MAVLink link (docs/env.md)."""
from .chain import register as _register_chain
from .registry import AVOID_ID, register_avoid as _register_avoid
from .actions import Action, ActionTable, action_index, action_table
from .config import EnvConfig, GeofenceShape, ShapingRule
from .detectors import WEIGHTS_PATH, Detector, NoDetector, default_detector, resolve_detector
from .errors import DetectorUnavailable, EnvConfigMismatch, VehicleResetUnsupported
from .episode_runner import (EpisodeEnd, EpisodeResult, EpisodeRunner, RecoveryConfig,
                             VehicleLost)
from .make import make_avoid_env
from .reward import RewardTerms, forward_speed, step_reward, terminal_reward
from .shaping import BoxFeatures, box_features, normalise_depth, scale_box, shape_depth
from .status import EpisodeStatus
from .uav_env import KestrelAvoidEnv, compose_frame
from .vehicle_check import check_vehicle

_register_chain()  # Kestrel/ImageChain-v0, Kestrel/VectorChain-v0 (an exploration check)
_register_avoid()  # Kestrel/Avoid-v0: gymnasium.make starts its own bridge (mission.gym_avoid)

__all__ = [
    "AVOID_ID", "Action", "ActionTable", "BoxFeatures", "Detector", "DetectorUnavailable", "EnvConfig",
    "EnvConfigMismatch", "EpisodeEnd", "EpisodeResult", "EpisodeRunner", "EpisodeStatus", "GeofenceShape", "KestrelAvoidEnv", "NoDetector",
    "RecoveryConfig", "RewardTerms", "ShapingRule", "VehicleLost", "VehicleResetUnsupported", "WEIGHTS_PATH", "action_index",
    "action_table", "box_features", "check_vehicle", "compose_frame", "default_detector",
    "forward_speed", "make_avoid_env", "normalise_depth", "resolve_detector", "scale_box",
    "shape_depth", "step_reward", "terminal_reward",
]
