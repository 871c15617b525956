"""Immutable description of a world: obstacles, person, start pose, bounds, lighting.

Frames and units everywhere in this module:

* World frame is NED: x north, y east, z down, metres. The ground plane is z = 0; obstacles
  stand on it and extend towards negative z (up).
* Angles are radians unless a field name says ``_deg``.
* Colours are linear-ish RGB triples in [0, 1].

Obstacle ids follow ``docs/mavlink.md``: 0 is the ground, 1…N the obstacles in file order
(fence walls generated from ``bounds`` come after the file's own obstacles) and
:data:`PERSON_ID` (1000) the person.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

GROUND_ID = 0
"""Obstacle id of the ground plane."""

PERSON_ID = 1000
"""Obstacle id of the walking person."""

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]
Rgb = tuple[float, float, float]


class ObstacleKind(str, enum.Enum):
    """Kind of a collidable thing (also what :class:`~sim_bridge.world.world.Collision` reports)."""

    GROUND = "ground"
    BOX = "box"
    CYLINDER = "cylinder"
    SPHERE = "sphere"
    PERSON = "person"


class PersonBehaviour(str, enum.Enum):
    """How the person moves."""

    AHEAD = "ahead"
    """Walks back and forth across the vehicle's path, kept in a distance window ahead of it
    (re-placed ahead when the vehicle gets past it or too far away) — the paper's person."""
    PATH = "path"
    """Walks a closed polyline of waypoints at constant speed (ping-pong if not closed)."""
    NONE = "none"
    """No person in the world."""


@dataclass(frozen=True)
class BoxSpec:
    """A box standing upright, optionally yawed about the vertical axis."""

    id: int
    """Obstacle id (1…N in file order)."""
    name: str
    """Human-readable name, used in collision reports."""
    center_ned_m: Vec3
    """Centre of the box, NED metres (z negative for a box above ground)."""
    size_m: Vec3
    """Full edge lengths along the box's own x (yaw-rotated north), y and z axes, metres."""
    yaw_rad: float = 0.0
    """Rotation about world down (z) axis, radians, positive north → east."""
    color_rgb: Rgb = (0.6, 0.6, 0.6)
    """Surface colour, RGB in [0, 1]."""

    kind = ObstacleKind.BOX


@dataclass(frozen=True)
class CylinderSpec:
    """A vertical cylinder (tree trunk, pole, pillar) from ``bottom_m`` to ``bottom_m + height_m``
    above the ground."""

    id: int
    """Obstacle id (1…N in file order)."""
    name: str
    """Human-readable name, used in collision reports."""
    center_ne_m: Vec2
    """Axis position (north, east), metres."""
    radius_m: float
    """Radius, metres."""
    height_m: float
    """Height above its bottom, metres."""
    bottom_m: float = 0.0
    """Elevation of the bottom face above ground, metres (0 = standing on the ground)."""
    color_rgb: Rgb = (0.45, 0.33, 0.2)
    """Surface colour, RGB in [0, 1]."""

    kind = ObstacleKind.CYLINDER


@dataclass(frozen=True)
class SphereSpec:
    """A sphere (tree crown, boulder, balloon)."""

    id: int
    """Obstacle id (1…N in file order)."""
    name: str
    """Human-readable name, used in collision reports."""
    center_ned_m: Vec3
    """Centre, NED metres."""
    radius_m: float
    """Radius, metres."""
    color_rgb: Rgb = (0.2, 0.5, 0.2)
    """Surface colour, RGB in [0, 1]."""

    kind = ObstacleKind.SPHERE


ObstacleSpec = BoxSpec | CylinderSpec | SphereSpec


@dataclass(frozen=True)
class PersonSpec:
    """The walking person (a moving obstacle, id 1000)."""

    behaviour: PersonBehaviour = PersonBehaviour.AHEAD
    """How the person moves."""
    speed_mps: float = 1.2
    """Walking speed, m/s (1–1.5 is a normal gait)."""
    height_m: float | None = None
    """Body height, metres; ``None`` draws it per episode from [1.6, 1.9]."""
    ahead_min_m: float = 5.0
    """AHEAD: nearest allowed distance ahead of the vehicle along its heading, metres."""
    ahead_max_m: float = 14.0
    """AHEAD: farthest allowed distance ahead, metres; beyond it the person is re-placed."""
    cross_half_width_m: float = 4.0
    """AHEAD: the person walks across the vehicle's path between ±this lateral offset, metres."""
    waypoints_ne_m: tuple[Vec2, ...] = ()
    """PATH: waypoints (north, east), metres; at least two."""
    loop: bool = False
    """PATH: True walks waypoints as a closed loop, False goes back and forth."""
    collision_radius_m: float = 0.3
    """Radius of the vertical cylinder used as the person's collision bound, metres."""


@dataclass(frozen=True)
class StartPose:
    """Where the vehicle starts an episode."""

    position_ned_m: Vec3 = (0.0, 0.0, -1.5)
    """Start position, NED metres (z ≈ -1.5 is 1.5 m above ground)."""
    yaw_rad: float = 0.0
    """Start heading, radians from north towards east."""
    randomize: bool = False
    """True: ``World.reset(seed)`` draws a collision-free start (position and yaw) per episode
    inside the bounds with clear space ahead; False: always this pose."""
    clear_ahead_m: float = 6.0
    """Free distance required straight ahead of a start pose, metres."""


@dataclass(frozen=True)
class LightingSpec:
    """Sun and sky; optionally varied per episode seed."""

    sun_azimuth_deg: float = 135.0
    """Sun azimuth, degrees from north towards east."""
    sun_elevation_deg: float = 45.0
    """Sun elevation above the horizon, degrees."""
    brightness: float = 1.0
    """Overall multiplier on lit colours (1 = nominal)."""
    ambient: float = 0.35
    """Ambient light fraction in [0, 1] added to Lambert shading."""
    vary: bool = True
    """True: ``World.reset(seed)`` varies azimuth (any), elevation (±15°, within 20–75°),
    brightness (×0.7–1.2) and ambient (±0.1) from the seed."""


@dataclass(frozen=True)
class GroundSpec:
    """Ground plane appearance (z = 0)."""

    color_a_rgb: Rgb = (0.36, 0.42, 0.25)
    """First checker colour, RGB in [0, 1]."""
    color_b_rgb: Rgb = (0.30, 0.36, 0.21)
    """Second checker colour, RGB in [0, 1]."""
    checker_m: float = 2.0
    """Checker square size, metres (texture makes motion visible)."""


@dataclass(frozen=True)
class WorldSpec:
    """A complete world description; :class:`~sim_bridge.world.world.World` runs it."""

    name: str
    """World name ('empty', 'simple', 'complex' or the file's stem / ``name`` field)."""
    seed: int
    """Seed the spec was generated with (procedural worlds vary with it)."""
    obstacles: tuple[ObstacleSpec, ...] = ()
    """Static obstacles in id order (ids 1…N)."""
    start: StartPose = field(default_factory=StartPose)
    """Vehicle start pose."""
    bounds_half_extent_m: float | None = None
    """Half side of the square flying area centred on the origin, metres (None = unbounded).
    When ``fence`` was requested the enclosing walls are already part of ``obstacles``."""
    person: PersonSpec = field(default_factory=lambda: PersonSpec(behaviour=PersonBehaviour.NONE))
    """The walking person (behaviour NONE = no person)."""
    lighting: LightingSpec = field(default_factory=LightingSpec)
    """Sun and sky."""
    ground: GroundSpec = field(default_factory=GroundSpec)
    """Ground appearance."""


def fence_walls(
    half_extent_m: float,
    first_id: int,
    height_m: float = 4.0,
    thickness_m: float = 0.4,
    color_rgb: Rgb = (0.62, 0.58, 0.52),
) -> tuple[BoxSpec, ...]:
    """Four walls enclosing the square ``|x|, |y| <= half_extent_m`` (inner faces on the bounds).

    Ids ``first_id … first_id+3`` in the order north, south, east, west.
    """
    h = half_extent_m
    t = thickness_m
    length = 2.0 * h + 2.0 * t
    zc = -height_m / 2.0
    return (
        BoxSpec(first_id, "fence north", (h + t / 2, 0.0, zc), (t, length, height_m), 0.0,
                color_rgb),
        BoxSpec(first_id + 1, "fence south", (-h - t / 2, 0.0, zc), (t, length, height_m), 0.0,
                color_rgb),
        BoxSpec(first_id + 2, "fence east", (0.0, h + t / 2, zc), (length, t, height_m), 0.0,
                color_rgb),
        BoxSpec(first_id + 3, "fence west", (0.0, -h - t / 2, zc), (length, t, height_m), 0.0,
                color_rgb),
    )
