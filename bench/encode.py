"""Frame encoding and decoding: ms per frame (medians) for the depth PNG and the RGB JPEG at
the default camera size, Kestrel's codecs against OpenCV's measured in the same run.

Frames: rendered along the simple and complex worlds' episode starts (sky, ground,
obstacles, the person), as the bridge sends them.

Run: ``python bench/encode.py [--frames N]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from sim_bridge.camera import CameraConfig, encode_rgb_jpeg, euler_to_quaternion  # noqa: E402
from sim_bridge.camera.encode import depth_to_mm  # noqa: E402
from sim_bridge.camera.png16 import DEFLATE, encode_png16  # noqa: E402
from sim_bridge.simulation import Simulation, SimulationConfig  # noqa: E402


def _frames(n: int):
    rng = np.random.default_rng(0)
    out = []
    for name in ("simple", "complex"):
        sim = Simulation(SimulationConfig(world=name, seed=0))
        world, cam = sim.world, sim.camera
        for k in range(n // 2):
            world.reset(k)
            st = world.start
            q = euler_to_quaternion(0.0, rng.uniform(-0.1, 0.05), st.yaw_rad + rng.uniform(-0.4, 0.4))
            fr = cam.render(world, np.array(st.position_ned_m), q)
            out.append((depth_to_mm(fr.depth_m, cam.config.max_depth_m), fr.rgb))
    return out


def _ms(fn, items, repeats: int = 5) -> float:
    """Median over items of the per-call time (ms), each item timed ``repeats`` times."""
    ts = []
    for it in items:
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(it)
            ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args()
    frames = _frames(args.frames)
    depth = [d for d, _ in frames]
    rgb = [c for _, c in frames]
    png_cv = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    png_cv_sub = png_cv + [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    ours = _ms(encode_png16, depth)
    cv_default = _ms(lambda d: cv2.imencode(".png", d, png_cv), depth)
    cv_sub = _ms(lambda d: cv2.imencode(".png", d, png_cv_sub), depth)
    size_ours = statistics.mean(len(encode_png16(d)) for d in depth)
    size_cv = statistics.mean(len(cv2.imencode(".png", d, png_cv)[1]) for d in depth)
    jpegs = [encode_rgb_jpeg(c, 90) for c in rgb]
    pngs = [np.frombuffer(encode_png16(d), np.uint8) for d in depth]
    jpg_enc = _ms(lambda c: encode_rgb_jpeg(c, 90), rgb)
    jpg_dec_cv = _ms(lambda b: cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR), jpegs)
    png_dec_cv = _ms(lambda b: cv2.imdecode(b, cv2.IMREAD_UNCHANGED), pngs)
    rows = [
        (f"depth PNG16 encode, Kestrel png16 ({DEFLATE} level 1, Sub filter)", ours, ""),
        ("depth PNG16 encode, OpenCV (zlib level 1, adaptive filters)", cv_default,
         f"{cv_default / ours:.2f}x Kestrel"),
        ("depth PNG16 encode, OpenCV (zlib level 1, Sub filter)", cv_sub, f"{cv_sub / ours:.2f}x Kestrel"),
        ("  bytes per depth frame, Kestrel / OpenCV", size_ours, f"{size_cv:.0f} B OpenCV"),
        ("depth PNG16 decode, OpenCV", png_dec_cv, ""),
        ("RGB JPEG q90 encode, OpenCV", jpg_enc, f"{statistics.mean(len(j) for j in jpegs):.0f} B"),
        ("RGB JPEG decode, OpenCV imdecode + BGR->RGB", jpg_dec_cv, ""),
    ]
    try:
        import simplejpeg
        sj = _ms(lambda b: simplejpeg.decode_jpeg(b, colorspace="RGB"), jpegs)
        rows.append(("RGB JPEG decode, simplejpeg (agent.link)", sj, f"{jpg_dec_cv / sj:.2f}x faster than OpenCV"))
    except ImportError:
        rows.append(("RGB JPEG decode, simplejpeg", float("nan"), "not installed"))
    cfg = CameraConfig()
    print(f"# bench/encode.py — {platform.node()} ({os.cpu_count()} cores), {time.strftime('%Y-%m-%d')}, "
          f"{len(frames)} frames, depth {cfg.depth_width_px}x{cfg.depth_height_px}, "
          f"RGB {cfg.rgb_width_px}x{cfg.rgb_height_px}; medians, ms per frame")
    print(f"{'measure':66s} {'value':>9s}  ratio / note")
    for name, v, note in rows:
        print(f"{name:66s} {v:9.3f}  {note}")


if __name__ == "__main__":
    main()
