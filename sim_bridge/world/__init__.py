"""The simulated world: obstacle specs, built-in procedural worlds, world files, the walking
person, and the runtime :class:`World` (episode reset, person motion, collision).

Public API: :func:`load_world`, :class:`World`, :class:`Collision`, :class:`WorldFileError`,
the spec dataclasses (:class:`WorldSpec`, :class:`BoxSpec`, :class:`CylinderSpec`,
:class:`SphereSpec`, :class:`PersonSpec`, :class:`StartPose`, :class:`LightingSpec`,
:class:`GroundSpec`) and the enums :class:`ObstacleKind`, :class:`PersonBehaviour`.
"""

from .builtin import BUILTIN_WORLDS, builtin_world
from .loader import WorldFileError, load_world, parse_world
from .spec import (
    GROUND_ID,
    PERSON_ID,
    BoxSpec,
    CylinderSpec,
    GroundSpec,
    LightingSpec,
    ObstacleKind,
    PersonBehaviour,
    PersonSpec,
    SphereSpec,
    StartPose,
    WorldSpec,
)
from .world import Collision, World

__all__ = [
    "BUILTIN_WORLDS", "builtin_world", "WorldFileError", "load_world", "parse_world",
    "GROUND_ID", "PERSON_ID", "BoxSpec", "CylinderSpec", "GroundSpec", "LightingSpec",
    "ObstacleKind", "PersonBehaviour", "PersonSpec", "SphereSpec", "StartPose", "WorldSpec",
    "Collision", "World",
]
