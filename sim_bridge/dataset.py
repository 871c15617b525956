"""Dataset-export mode of the bridge: labelled person-detection frames.

Renders RGB frames of the built-in worlds from varied vehicle poses, round-trips each frame
through the bridge's JPEG encoder (exactly the bytes a companion computer would receive) and
writes::

    OUT/images/NNNNNN.jpg     the JPEG the bridge would send (quality = CameraConfig.jpeg_quality)
    OUT/labels.jsonl          one JSON object per frame (see :func:`export_person_dataset`)

Poses: random collision-free positions inside the arena bounds, altitude 0.8–3 m, small
roll/pitch like a flying multirotor. ~70 % of frames look towards a person placed 2–15 m away
(yaw within ±0.6 rad of the bearing, so partly off-centre and sometimes occluded), ~25 % look
away from the person (negatives), ~5 % use a fully random yaw. Lighting, person appearance and
the arena layout vary with the seeds (``World.reset(seed)`` and the world spec seed).

Ground-truth rule (``status`` field of each label):

* ``"person"`` — a person box that counts: visible box height ≥ ``min_box_height_frac`` of the
  frame height (10 px of 256, 6.25 px of 160), visible fraction ≥ ``min_visible_fraction`` (0.4) and distance in
  [``min_distance_m``, ``max_distance_m``] = [2, 15] m.
* ``"ignore"`` — a person is visible but fails that rule (tiny, mostly occluded, or outside the
  2–15 m range). Evaluation neither rewards nor penalises detections of it.
* ``"none"`` — no person pixels in the frame (a negative).

Each layout is a :class:`~sim_bridge.simulation.Simulation` (its world and camera; the
vehicle is not flown: poses are drawn, not simulated). Run:
``python -m sim_bridge.dataset --out DIR --frames N --seed S``. This module imports nothing
from ``agent``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from dataclasses import dataclass, replace

import numpy as np

from .camera import CameraConfig, CameraFrame, decode_rgb_jpeg, encode_rgb_jpeg, euler_to_quaternion
from .simulation import Simulation, SimulationConfig
from .world import World


@dataclass(frozen=True)
class LabelRule:
    """When a visible person counts as a ground-truth box (else it is 'ignore')."""

    min_box_height_frac: float = 10.0 / 256.0
    """Smallest visible box height as a fraction of the frame height (10 px of a 256-px frame,
    where a person at 15 m is ~15 px), so that the rule means the same at every resolution."""
    min_visible_fraction: float = 0.4
    """Smallest visible / unoccluded person pixel ratio."""
    min_distance_m: float = 2.0
    """Nearest counted camera → person distance, metres."""
    max_distance_m: float = 15.0
    """Farthest counted camera → person distance, metres."""

    def status(self, box, distance_m: float | None, visible_fraction: float,
               frame_height_px: int) -> str:
        """'person', 'ignore' or 'none' for a frame's ground truth (see module docstring);
        ``box`` in pixels of a frame ``frame_height_px`` tall."""
        if box is None:
            return "none"
        h = box[3] - box[1]
        ok = (h >= self.min_box_height_frac * frame_height_px - 1e-9 and visible_fraction >= self.min_visible_fraction
              and distance_m is not None
              and self.min_distance_m <= distance_m <= self.max_distance_m)
        return "person" if ok else "ignore"


@dataclass(frozen=True)
class PoseSampling:
    """How vehicle poses and person placements are drawn."""

    toward_fraction: float = 0.70
    """Share of frames looking towards a person placed at 2–15 m."""
    away_fraction: float = 0.25
    """Share of frames looking away from the person (negatives); the rest use a random yaw."""
    distance_m: tuple[float, float] = (2.0, 15.0)
    """Range of the placed person's horizontal distance, metres."""
    yaw_offset_rad: float = 0.6
    """Largest |yaw − bearing to person| for 'toward' frames, radians (half HFOV is 0.785)."""
    altitude_m: tuple[float, float] = (0.8, 3.0)
    """Range of the vehicle's height above ground, metres."""
    roll_rad: float = 0.10
    """Largest |roll|, radians."""
    pitch_rad: tuple[float, float] = (-0.15, 0.10)
    """Pitch range, radians (negative = nose down in this convention's sense of the bench)."""
    frames_per_layout: int = 25
    """Frames rendered per world spec seed before the next layout is generated."""


def _free_position(world: World, rng: np.random.Generator, alt: float) -> np.ndarray:
    b = world.spec.bounds_half_extent_m or 25.0
    for _ in range(500):
        n, e = rng.uniform(-(b - 1.5), b - 1.5, size=2)
        p = np.array([n, e, -alt])
        if world.is_free(p, 0.6, include_person=False):
            return p
    return np.array(world.start.position_ned_m, float)


def place_person(world: World, rng: np.random.Generator, p: np.ndarray, bearing: float,
                  dist: float) -> bool:
    """Stand the person at ``dist`` m along ``bearing`` from ``p`` (NED); False if not free."""
    per = world.person
    pos = p[:2] + dist * np.array([math.cos(bearing), math.sin(bearing)])
    b = world.spec.bounds_half_extent_m
    if b is not None and (abs(pos[0]) > b - 0.8 or abs(pos[1]) > b - 0.8):
        return False
    if not world.is_free(np.array([pos[0], pos[1], -0.9]), per.collision_radius_m + 0.1,
                         include_person=False):
        return False
    hd = rng.uniform(-math.pi, math.pi)
    per.place_on_line(pos, np.array([math.cos(hd), math.sin(hd)]), 0.0, 1.0)
    per.phase_rad = float(rng.uniform(0.0, 2.0 * math.pi))
    return True


def sample_pose(world: World, rng: np.random.Generator, mode: str,
                sampling: PoseSampling = PoseSampling()):
    """Place the person and draw a vehicle pose; returns (position NED m (3,), quaternion wxyz).

    ``mode``: 'toward' (person 2–15 m roughly ahead), 'away' (person behind) or 'random'.
    """
    s = sampling
    alt = rng.uniform(*s.altitude_m)
    for _ in range(60):
        p = _free_position(world, rng, alt)
        bearing = rng.uniform(-math.pi, math.pi)
        dist = rng.uniform(*s.distance_m)
        if world.person is None or place_person(world, rng, p, bearing, dist):
            break
    if mode == "toward":
        yaw = bearing + rng.uniform(-s.yaw_offset_rad, s.yaw_offset_rad)
    elif mode == "away":
        yaw = bearing + math.pi + rng.uniform(-0.8, 0.8)
    else:
        yaw = rng.uniform(-math.pi, math.pi)
    q = euler_to_quaternion(rng.uniform(-s.roll_rad, s.roll_rad), rng.uniform(*s.pitch_rad),
                            yaw)
    return p, q


def jpeg_round_trip(rgb: np.ndarray, quality: int) -> tuple[bytes, np.ndarray]:
    """The bridge's JPEG bytes for ``rgb`` (H, W, 3 uint8) and their decoded RGB."""
    data = encode_rgb_jpeg(rgb, quality)
    return data, decode_rgb_jpeg(data)


def render_labelled(sim: Simulation, rng: np.random.Generator, mode: str,
                    sampling: PoseSampling = PoseSampling()) -> tuple[bytes, CameraFrame]:
    """Sample a pose in ``sim``'s world, render it with ``sim``'s camera, JPEG-encode;
    returns (jpeg bytes, the camera frame)."""
    p, q = sample_pose(sim.world, rng, mode, sampling)
    frame = sim.render(p, q)
    data = encode_rgb_jpeg(frame.rgb, sim.camera.config.jpeg_quality)
    return data, frame


def export_person_dataset(out_dir: str | os.PathLike, n_frames: int,
                          worlds: tuple[str, ...] = ("simple", "complex"), seed: int = 0,
                          camera_config: CameraConfig | None = None,
                          rule: LabelRule = LabelRule(),
                          sampling: PoseSampling = PoseSampling(),
                          progress: bool = False) -> dict:
    """Render ``n_frames`` labelled frames into ``out_dir``; returns summary counts.

    Worlds alternate per layout; world spec seed = ``seed * 100003 + layout index`` and episode
    seed = ``seed * 1000003 + frame index``, so different ``seed`` values give disjoint
    layouts and lighting (use one seed for training, another for the held-out set).

    Each ``labels.jsonl`` line: ``file`` (relative path), ``world``, ``world_seed``, ``seed``
    (episode seed), ``mode``, ``box`` ([x0, y0, x1, y1] visible person pixels, x1/y1 exclusive,
    in the frame's pixels, or null), ``status`` ('person' | 'ignore' | 'none'),
    ``distance_m`` (or null), ``visible_fraction``, ``visible_px``, ``width``, ``height``.
    """
    out = os.fspath(out_dir)
    os.makedirs(os.path.join(out, "images"), exist_ok=True)
    cam_config = camera_config or CameraConfig()
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 77])
    counts = {"person": 0, "ignore": 0, "none": 0}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_frames, desc="render", unit="frame")
    sim = world = None
    with open(os.path.join(out, "labels.jsonl"), "w") as fh:
        for i in range(n_frames):
            layout = i // sampling.frames_per_layout
            if i % sampling.frames_per_layout == 0:
                name = worlds[layout % len(worlds)]
                wseed = int(seed) * 100003 + layout
                sim = Simulation(SimulationConfig(world=name, seed=wseed, camera=cam_config))
                world = sim.world
            ep_seed = int(seed) * 1000003 + i
            # the world's episode alone (lighting, person): the vehicle is not flown, so the
            # simulation's full reset (a fresh JSBSim instance, ≈ 3 ms) is not needed
            world.reset(ep_seed)
            u = rng.uniform()
            mode = ("toward" if u < sampling.toward_fraction else
                    "away" if u < sampling.toward_fraction + sampling.away_fraction else "random")
            data, fr = render_labelled(sim, rng, mode, sampling)
            box = None if fr.person_box_rgb_px is None else [int(v) for v in fr.person_box_rgb_px]
            status = rule.status(box, fr.person_distance_m, fr.person_visible_fraction,
                                 fr.rgb.shape[0])
            counts[status] += 1
            fname = f"images/{i:06d}.jpg"
            with open(os.path.join(out, fname), "wb") as im:
                im.write(data)
            fh.write(json.dumps({
                "file": fname, "world": world.spec.name, "world_seed": wseed, "seed": ep_seed,
                "mode": mode, "box": box, "status": status,
                "distance_m": None if fr.person_distance_m is None
                else round(float(fr.person_distance_m), 3),
                "visible_fraction": round(float(fr.person_visible_fraction), 4),
                "visible_px": int(fr.person_visible_px),
                "width": int(fr.rgb.shape[1]), "height": int(fr.rgb.shape[0]),
            }) + "\n")
            if bar is not None:
                bar.update(1)
                if i % 50 == 0:
                    bar.set_postfix(counts)
    if bar is not None:
        bar.close()
    return counts


def main(argv=None) -> None:
    """CLI: ``python -m sim_bridge.dataset --out DIR --frames N --seed S``."""
    ap = argparse.ArgumentParser(description="Export a labelled person-detection dataset "
                                 "(JPEG frames as the bridge sends them + labels.jsonl).")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--frames", type=int, default=1000, help="number of frames")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (train/test: differ)")
    ap.add_argument("--worlds", default="simple,complex", help="comma-separated world names")
    ap.add_argument("--rgb", default=None, metavar="WxH",
                    help="RGB frame size (default: the bridge's camera default)")
    args = ap.parse_args(argv)
    cam = CameraConfig()
    if args.rgb:
        try:
            w, h = (int(v) for v in args.rgb.lower().split("x"))
            if w < 16 or h < 16:
                raise ValueError
        except ValueError:
            ap.error(f"--rgb {args.rgb!r}: expected WxH, e.g. 160x160 (each ≥ 16)")
        cam = replace(cam, rgb_width_px=w, rgb_height_px=h)
    counts = export_person_dataset(args.out, args.frames, tuple(args.worlds.split(",")),
                                   args.seed, camera_config=cam, progress=True)
    print(json.dumps({"out": args.out, "frames": args.frames, **counts}))


if __name__ == "__main__":
    main()
