"""Env throughput: steps/s of the avoidance env as ``make_avoid_env`` builds it (one
``KestrelAvoidEnv`` inside the frame-stack wrapper) with random actions, the full perception
pipeline and the bridge in its own process (lockstep), with the median time of each stage.

Stages per step (medians, ms): link (send setpoint → end-of-step marker, includes the
bridge's physics, render and encoding and the link's reassembly/decoding), detector
(PersonDetector.detect_best on the RGB frame; the default needs its trained weights, else
DetectorUnavailable: pass --no-detector or --untrained-detector), shaping (box → depth
shaping, normalisation), reward/other (status, reward, info). Frame stacking is the wrapper's
and counts in the whole step only.

    python -m bench.env [--steps 1000] [--world simple] [--no-detector | --untrained-detector]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from agent.env import DetectorUnavailable, EnvConfig, NoDetector, make_avoid_env  # noqa: E402
from agent.policies import RandomPolicy  # noqa: E402
from mission.runner import BridgeRunner  # noqa: E402

STAGES = ("link_s", "detect_s", "shape_s", "other_s")
LABELS = {"link_s": "link step wait (incl. bridge)", "detect_s": "detector",
          "shape_s": "shaping", "other_s": "reward / status / info"}


def untrained_detector(tmpdir: Path):
    """PersonDetector with *untrained* weights: same network cost as the real one, for timing
    only when the trained weights are absent (its boxes are noise)."""
    import torch
    from agent.perception.detector import DetectorConfig, PersonDetector, PersonNet
    path = tmpdir / "untrained_person_detector.pt"
    torch.manual_seed(0)
    torch.save({"meta": {"width": 16, "input_size": 128, "score_threshold": 0.3},
                "state_dict": PersonNet(16).state_dict()}, path)
    return PersonDetector(DetectorConfig(weights_path=str(path), num_threads=1))


def bench(steps: int, world: str, detector, seed: int = 0) -> dict:
    """Run ``steps`` random-action steps; returns steps/s and per-stage medians (s)."""
    samples = {k: [] for k in STAGES}
    totals = []
    with BridgeRunner(world, seed=seed) as br:
        env = make_avoid_env(br.url, config=EnvConfig(), detector=detector)
        det_name = type(env.unwrapped.detector).__name__
        try:
            pol = RandomPolicy(seed=seed)
            obs, info = env.reset(seed=seed)
            env.step(0)  # warm-up
            n, episodes, wall = 0, 1, 0.0
            while n < steps:
                t0 = time.perf_counter()
                obs, r, term, trunc, info = env.step(pol.act(obs, info))
                dt = time.perf_counter() - t0
                wall += dt
                totals.append(dt)
                for k in STAGES:
                    samples[k].append(info["timing_s"].get(k, 0.0))
                n += 1
                if term or trunc:
                    obs, info = env.reset(seed=seed + episodes)
                    episodes += 1
        finally:
            env.close()
    return {"steps": n, "episodes": episodes, "steps_per_s": n / wall, "detector": det_name,
            "median_step_s": statistics.median(totals),
            "median_s": {k: statistics.median(v) for k, v in samples.items()}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--world", default="simple")
    p.add_argument("--no-detector", action="store_true")
    p.add_argument("--untrained-detector", action="store_true",
                   help="time the detector network with untrained weights (no trained weights yet)")
    a = p.parse_args(argv)
    if a.no_detector:
        det = NoDetector()
    elif a.untrained_detector:
        import tempfile
        det = untrained_detector(Path(tempfile.mkdtemp()))
    else:
        det = "auto"
    try:
        res = bench(a.steps, a.world, det)
    except DetectorUnavailable as exc:
        print(f"bench.env: {exc}", file=sys.stderr)
        return 2
    med = res["median_s"]
    total = sum(med.values()) or 1.0
    t = Table(title=f"make_avoid_env, {a.world}, random actions, lockstep, "
                    f"detector={res['detector']}: {res['steps_per_s']:.1f} steps/s "
                    f"({res['steps']} steps, {res['episodes']} episodes)")
    t.add_column("stage")
    t.add_column("median ms", justify="right")
    t.add_column("share", justify="right")
    for k in STAGES:
        t.add_row(LABELS[k], f"{med[k] * 1e3:.3f}", f"{100 * med[k] / total:.1f} %")
    t.add_row("whole step (median)", f"{res['median_step_s'] * 1e3:.3f}", "")
    Console().print(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
