"""Built-in procedural worlds: ``empty``, ``simple`` and ``complex`` (seeded: same seed → the
same world; different seeds → different layouts).

* ``empty``: ground plane only, no person, unbounded; start at the origin, 1.5 m up, north.
* ``simple`` (the paper's simple environment): a fenced 60 × 60 m area with a few large
  obstacles — big boxes and long walls — and the walking person.
* ``complex``: the same fenced area densely cluttered — boxes of many sizes, trees (trunk +
  crown), poles, interior walls of varied heights (some low enough to fly over), narrower
  passages — and the walking person.

Both bounded worlds randomise the start pose per episode (collision-free, clear ahead).
Units: NED metres, radians.
"""

from __future__ import annotations

import math

import numpy as np

from .spec import (
    BoxSpec,
    CylinderSpec,
    LightingSpec,
    ObstacleSpec,
    PersonBehaviour,
    PersonSpec,
    SphereSpec,
    StartPose,
    WorldSpec,
    fence_walls,
)

BUILTIN_WORLDS = ("empty", "simple", "complex")
"""Names accepted by :func:`builtin_world`."""

_ARENA_HALF_M = 30.0
_CLEAR_START_M = 5.0

_BOX_COLOURS = (
    (0.62, 0.60, 0.57),  # concrete
    (0.60, 0.30, 0.22),  # brick
    (0.55, 0.42, 0.28),  # wood
    (0.20, 0.38, 0.55),  # container blue
    (0.70, 0.55, 0.20),  # ochre
    (0.35, 0.45, 0.35),  # green-grey
    (0.75, 0.74, 0.70),  # light stone
    (0.45, 0.18, 0.16),  # dark red
)


def builtin_world(name: str, seed: int) -> WorldSpec:
    """The built-in world ``name`` ('empty' | 'simple' | 'complex') generated from ``seed``."""
    if name == "empty":
        return WorldSpec(name="empty", seed=seed, start=StartPose((0.0, 0.0, -1.5), 0.0))
    if name == "simple":
        return _simple(seed)
    if name == "complex":
        return _complex(seed)
    raise ValueError(f"unknown built-in world {name!r}; choose one of {', '.join(BUILTIN_WORLDS)}")


class _Layout:
    """Rejection sampler for obstacle footprints (circles) on the ground."""

    def __init__(self, rng: np.random.Generator, half: float, gap: float):
        self.rng = rng
        self.half = half
        self.gap = gap
        self.taken: list[tuple[float, float, float]] = []

    def spot(self, radius: float, tries: int = 200) -> tuple[float, float] | None:
        lim = self.half - radius - 0.5
        for _ in range(tries):
            x, y = self.rng.uniform(-lim, lim, size=2)
            if math.hypot(x, y) < _CLEAR_START_M + radius:
                continue
            if all(math.hypot(x - a, y - b) >= radius + r + self.gap for a, b, r in self.taken):
                self.taken.append((float(x), float(y), radius))
                return float(x), float(y)
        return None


def _colour(rng: np.random.Generator, palette=_BOX_COLOURS) -> tuple[float, float, float]:
    base = np.array(palette[int(rng.integers(len(palette)))])
    c = np.clip(base * rng.uniform(0.85, 1.15) + rng.uniform(-0.04, 0.04, 3), 0.03, 0.97)
    return tuple(float(v) for v in c)


def _box(oid, name, x, y, length, width, height, yaw, colour, base=0.0) -> BoxSpec:
    return BoxSpec(oid, name, (x, y, -(base + height / 2.0)), (length, width, height), yaw, colour)


def _finish(name: str, seed: int, obs: list[ObstacleSpec], person: PersonSpec,
            fence_h: float) -> WorldSpec:
    obs = list(obs) + list(fence_walls(_ARENA_HALF_M, len(obs) + 1, height_m=fence_h))
    return WorldSpec(
        name=name,
        seed=seed,
        obstacles=tuple(obs),
        start=StartPose((0.0, 0.0, -1.5), 0.0, randomize=True, clear_ahead_m=6.0),
        bounds_half_extent_m=_ARENA_HALF_M,
        person=person,
        lighting=LightingSpec(vary=True),
    )


def _simple(seed: int) -> WorldSpec:
    rng = np.random.default_rng([seed & 0xFFFFFFFF, 1])
    lay = _Layout(rng, _ARENA_HALF_M, gap=6.0)
    obs: list[ObstacleSpec] = []
    for _ in range(int(rng.integers(4, 7))):
        length, width = rng.uniform(4.0, 10.0), rng.uniform(2.0, 7.0)
        p = lay.spot(0.5 * math.hypot(length, width))
        if p is None:
            continue
        obs.append(_box(len(obs) + 1, f"block {len(obs) + 1}", *p, length, width,
                        rng.uniform(3.0, 7.0), rng.uniform(-math.pi, math.pi), _colour(rng)))
    for _ in range(int(rng.integers(1, 3))):
        length = rng.uniform(10.0, 16.0)
        p = lay.spot(0.5 * length)
        if p is None:
            continue
        obs.append(_box(len(obs) + 1, f"wall {len(obs) + 1}", *p, length, 0.5,
                        rng.uniform(2.5, 4.0), rng.uniform(-math.pi, math.pi),
                        _colour(rng, _BOX_COLOURS[:2])))
    return _finish("simple", seed, obs, PersonSpec(behaviour=PersonBehaviour.AHEAD,
                                                  speed_mps=1.2), fence_h=5.0)


def _complex(seed: int) -> WorldSpec:
    rng = np.random.default_rng([seed & 0xFFFFFFFF, 2])
    lay = _Layout(rng, _ARENA_HALF_M, gap=2.2)
    obs: list[ObstacleSpec] = []

    def nid() -> int:
        return len(obs) + 1

    # interior walls of varied heights (some low: 1 m, can be flown over)
    for _ in range(int(rng.integers(5, 8))):
        length = rng.uniform(6.0, 14.0)
        p = lay.spot(0.5 * length)
        if p is None:
            continue
        h = float(rng.choice([1.0, 2.0, 3.0, 4.0]))
        obs.append(_box(nid(), f"wall {nid()}", *p, length, 0.4, h,
                        rng.uniform(-math.pi, math.pi), _colour(rng, _BOX_COLOURS[:2])))
    # boxes of many sizes
    for _ in range(int(rng.integers(22, 30))):
        length, width = rng.uniform(0.8, 4.5), rng.uniform(0.8, 4.5)
        p = lay.spot(0.5 * math.hypot(length, width))
        if p is None:
            continue
        obs.append(_box(nid(), f"box {nid()}", *p, length, width, rng.uniform(0.8, 6.0),
                        rng.uniform(-math.pi, math.pi), _colour(rng)))
    # trees: trunk + crown
    for _ in range(int(rng.integers(14, 22))):
        crown = rng.uniform(0.9, 1.6)
        p = lay.spot(crown)
        if p is None:
            continue
        trunk_h = rng.uniform(2.5, 4.5)
        k = nid()
        obs.append(CylinderSpec(k, f"tree {k} trunk", p, rng.uniform(0.12, 0.3), trunk_h, 0.0,
                                _colour(rng, ((0.40, 0.28, 0.17), (0.33, 0.25, 0.18)))))
        obs.append(SphereSpec(nid(), f"tree {k} crown", (p[0], p[1], -(trunk_h + 0.5 * crown)),
                              crown, _colour(rng, ((0.18, 0.42, 0.16), (0.25, 0.48, 0.20),
                                                   (0.30, 0.40, 0.12)))))
    # poles
    for _ in range(int(rng.integers(10, 16))):
        p = lay.spot(0.2)
        if p is None:
            continue
        obs.append(CylinderSpec(nid(), f"pole {nid()}", p, rng.uniform(0.07, 0.15),
                                rng.uniform(3.0, 6.0), 0.0,
                                _colour(rng, ((0.55, 0.55, 0.58), (0.25, 0.25, 0.27),
                                              (0.75, 0.60, 0.10)))))
    return _finish("complex", seed, obs, PersonSpec(behaviour=PersonBehaviour.AHEAD,
                                                   speed_mps=1.2, ahead_min_m=4.0,
                                                   ahead_max_m=12.0, cross_half_width_m=3.0),
                   fence_h=5.0)
