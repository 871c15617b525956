"""The shipped person detector on fresh rendered, JPEG round-tripped frames (simple and
complex worlds, persons straight ahead at known distances, person-free frames), and its
error on a corrupt weights file."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.perception import DetectorConfig, DetectorWeightsError, PersonDetector
from sim_bridge.camera import euler_to_quaternion
from sim_bridge.dataset import LabelRule, jpeg_round_trip, place_person
from sim_bridge.simulation import Simulation, SimulationConfig
from tools.detector.evaluate import iou

DISTANCES_M = (3.0, 6.0, 9.0, 12.0, 14.0)


@pytest.fixture(scope="module")
def detector():
    return PersonDetector()


def _sim(world_name: str, seed: int) -> Simulation:
    """The world and the bridge's default camera, as one simulation (the vehicle unflown:
    frames are rendered at drawn poses)."""
    return Simulation(SimulationConfig(world=world_name, seed=seed))


def _frame_ahead(sim, rng, dist):
    """A frame with the person unoccluded ``dist`` m straight ahead (None if none found)."""
    rule = LabelRule()
    world = sim.world
    for _ in range(80):
        b = world.spec.bounds_half_extent_m - 2.0
        p = np.array([*rng.uniform(-b, b, 2), -1.5])
        if not world.is_free(p, 0.6, include_person=False):
            continue
        yaw = rng.uniform(-math.pi, math.pi)
        if not place_person(world, rng, p, yaw, dist):
            continue
        fr = sim.render(p, euler_to_quaternion(0.0, 0.0, yaw + rng.uniform(-.3, .3)))
        box = fr.person_box_rgb_px
        if (rule.status(box, fr.person_distance_m, fr.person_visible_fraction,
                        fr.rgb.shape[0]) == "person"
                and fr.person_visible_fraction > 0.9):
            return jpeg_round_trip(fr.rgb, sim.camera.config.jpeg_quality)[1], box
    return None


@pytest.mark.parametrize("world_name", ["simple", "complex"])
def test_detects_person_ahead(detector, world_name):
    sim = _sim(world_name, 4242)
    world = sim.world
    rng = np.random.default_rng(7)
    hits, total = 0, 0
    for k, dist in enumerate(DISTANCES_M):
        world.reset(9000 + k)
        got = _frame_ahead(sim, rng, dist)
        if got is None:
            continue
        rgb, box = got
        best = detector.detect_best(rgb)
        total += 1
        hits += int(best is not None and iou(best.box_px, box) >= 0.5)
    assert total >= 4
    assert hits >= total - 1, f"{hits}/{total} persons found at IoU >= 0.5 in {world_name}"


# The complex world has thin, person-sized clutter: on the held-out set ~2 % of its
# person-free frames get a (small) false detection, 0 % in the simple world (docs/perception.md).
@pytest.mark.parametrize("world_name,max_false", [("simple", 0), ("complex", 1)])
def test_no_detection_without_person(detector, world_name, max_false):
    sim = _sim(world_name, 4343)
    world = sim.world
    rng = np.random.default_rng(11)
    checked = false = 0
    for k in range(6):
        world.reset(9100 + k)
        b = world.spec.bounds_half_extent_m - 2.0
        p = np.array([*rng.uniform(-b, b, 2), -1.5])
        if not world.is_free(p, 0.6, include_person=False):
            continue
        yaw = rng.uniform(-math.pi, math.pi)
        place_person(world, rng, p, yaw + math.pi, 5.0)  # behind the camera
        fr = sim.render(p, euler_to_quaternion(0.0, 0.0, yaw))
        if fr.person_box_rgb_px is not None:
            continue
        rgb = jpeg_round_trip(fr.rgb, sim.camera.config.jpeg_quality)[1]
        false += int(detector.detect(rgb) != [])
        checked += 1
    assert checked >= 4
    assert false <= max_false, f"{false}/{checked} person-free {world_name} frames had detections"


def test_corrupt_or_missing_weights(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file at all")
    with pytest.raises(DetectorWeightsError):
        PersonDetector(DetectorConfig(weights_path=bad))
    with pytest.raises(DetectorWeightsError):
        PersonDetector(DetectorConfig(weights_path=tmp_path / "missing.pt"))


def test_detect_rejects_bad_input(detector):
    with pytest.raises(ValueError):
        detector.detect(np.zeros((64, 64), np.uint8))


def test_label_rule_means_the_same_at_every_resolution():
    rule = LabelRule()
    # 10 px of a 256-px frame is 6.25 px of a 160-px one: 7 px counts there, 6 px does not
    assert rule.status((0, 0, 4, 10), 8.0, 1.0, 256) == "person"
    assert rule.status((0, 0, 4, 9), 8.0, 1.0, 256) == "ignore"
    assert rule.status((0, 0, 3, 7), 8.0, 1.0, 160) == "person"
    assert rule.status((0, 0, 3, 6), 8.0, 1.0, 160) == "ignore"
    assert rule.status(None, None, 0.0, 160) == "none"
    assert rule.status((0, 0, 3, 40), 16.0, 1.0, 160) == "ignore"  # beyond 15 m
    assert rule.status((0, 0, 3, 40), 8.0, 0.3, 160) == "ignore"  # mostly occluded


def test_compiled_network_matches_eager(detector):
    """The traced, frozen, channels-last network ``detect`` runs gives the eager network's
    heads on real rendered frames (within float rounding)."""
    import torch

    from agent.perception.detector import preprocess

    sim = _sim("simple", 4242)
    world = sim.world
    rng = np.random.default_rng(3)
    frames = []
    for k in range(6):
        world.reset(500 + k)
        got = _frame_ahead(sim, rng, 4.0 + k)
        if got is not None:
            frames.append(got[0])
    assert len(frames) >= 3
    assert detector._run is not detector.net, "tracing fell back to eager mode"
    for rgb in frames:
        x = preprocess(rgb, detector.input_size)
        with torch.inference_mode():
            eager = detector.net(x)
            fast = detector._run(x.contiguous(memory_format=torch.channels_last))
        for a, b in zip(eager, fast):
            assert a.shape == b.shape
            assert float((a - b).abs().max()) < 1e-4
