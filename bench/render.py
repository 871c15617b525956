"""Render benchmark: ms/frame (medians) for depth 84×84 and RGB at the default size in the
empty / simple / complex worlds, serial and parallel kernels, plus the numba vs vectorised-numpy
ratio for depth 84×84 measured in the same run.

Run: ``python bench/render.py [--frames N]``. Poses: the world's episode start poses with the
person ahead, a few seeds, small yaw/pitch jitter (what the lockstep loop renders). Each world
and kernel variant is a :class:`~sim_bridge.simulation.Simulation` (its world and camera).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from sim_bridge.camera import CameraConfig, euler_to_quaternion  # noqa: E402
from sim_bridge.camera import raycast as rc  # noqa: E402
from sim_bridge.simulation import Simulation, SimulationConfig  # noqa: E402
from sim_bridge.world import World  # noqa: E402


def _poses(world: World, n: int):
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        if k % 25 == 0:
            world.reset(k // 25)
        st = world.start
        yaw = st.yaw_rad + rng.uniform(-0.3, 0.3)
        q = euler_to_quaternion(rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.05), yaw)
        out.append((np.array(st.position_ned_m), q))
    return out


def _median_ms(fn, poses) -> float:
    ts = []
    for p, q in poses:
        t0 = time.perf_counter()
        fn(p, q)
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--numpy-frames", type=int, default=20)
    args = ap.parse_args()
    cfg = CameraConfig()
    print(f"cpus={os.cpu_count()}  depth {cfg.depth_width_px}x{cfg.depth_height_px}  "
          f"rgb {cfg.rgb_width_px}x{cfg.rgb_height_px}  frames={args.frames} (medians, ms)")
    hdr = (f"{'world':8} {'prims':>5} {'kernels':8} {'depth':>7} {'rgb':>7} {'both':>7} "
           f"{'numpy depth':>11} {'numpy/numba':>11}")
    print(hdr)
    print("-" * len(hdr))
    for name in ("empty", "simple", "complex"):
        poses = None
        for parallel in (False, True):
            sim = Simulation(SimulationConfig(world=name, seed=1,
                                              camera=CameraConfig(parallel=parallel)))
            world, cam = sim.world, sim.camera
            if poses is None:
                poses = _poses(world, args.frames)
            else:  # the same episodes as the serial run's (its poses end in the last one)
                world.reset((args.frames - 1) // 25)
            cam.render(world, *poses[0])  # JIT / cache load
            t_depth = _median_ms(lambda p, q: cam.render_depth(world, p, q), poses)
            t_both = _median_ms(lambda p, q: cam.render(world, p, q), poses)

            def rgb_only(p, q):
                cam.rgb(cam.shoot(world, p, q))

            t_rgb = _median_ms(rgb_only, poses)
            np_col = ratio = ""
            if not parallel:
                def numpy_depth(p, q):
                    prims, _ = cam._scene(world)
                    c, r, d, f = cam.pose(p, q)
                    rc.depth_numpy_reference(prims, c, r, d, f, cfg.focal_depth_px,
                                             cfg.depth_width_px / 2, cfg.depth_height_px / 2,
                                             cfg.depth_width_px, cfg.depth_height_px,
                                             cfg.near_m, cfg.max_depth_m)

                t_np = _median_ms(numpy_depth, poses[:args.numpy_frames])
                np_col = f"{t_np:11.2f}"
                ratio = f"{t_np / t_depth:10.0f}x"
            prims = len(cam._scene(world)[0])
            print(f"{name:8} {prims:5d} {'parallel' if parallel else 'serial':8} "
                  f"{t_depth:7.3f} {t_rgb:7.3f} {t_both:7.3f} {np_col:>11} {ratio:>11}")
    world = Simulation(SimulationConfig(world="simple", seed=1)).world
    per = world.person
    world.warm_up()  # numba kernels loaded before timing
    t0 = time.perf_counter()
    for _ in range(200):
        world.step(0.2, world.start.position_ned_m, world.start.yaw_rad)
    t_step = (time.perf_counter() - t0) / 200 * 1e3
    t0 = time.perf_counter()
    for _ in range(200):
        per.limbs()
    t_limbs = (time.perf_counter() - t0) / 200 * 1e3
    print(f"\nworld.step (simple) {t_step:.3f} ms; person.limbs() {t_limbs:.3f} ms "
          f"(once per step, cached by the camera); "
          f"collide {_collide_ms(world):.3f} ms")


def _collide_ms(world: World) -> float:
    t0 = time.perf_counter()
    for _ in range(500):
        world.collide(world.start.position_ned_m, 0.25)
    return (time.perf_counter() - t0) / 500 * 1e3


if __name__ == "__main__":
    main()
