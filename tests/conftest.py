"""Shared fixtures: real bridge processes on free loopback ports and pymavlink ground stations."""

from __future__ import annotations

import contextlib
import sys

import pytest

from tests.gcs import BridgeProcess, Gcs


@contextlib.contextmanager
def bridge_with_gcs(*args: str):
    """A bridge process with ``args`` and a connected ground station; yields (process, gcs)."""
    bridge = BridgeProcess(*args)
    gcs = Gcs(bridge.port)
    try:
        try:
            gcs.hello()
        except TimeoutError:
            raise bridge.start_error("sent no heartbeat to the ground station") from None
        yield bridge, gcs
    finally:
        gcs.close()
        bridge.stop()


@pytest.fixture
def lockstep_bridge():
    """A lockstep bridge on the empty world, started on the ground."""
    with bridge_with_gcs("--world", "empty", "--clock", "lockstep", "--seed", "3") as pair:
        yield pair


@pytest.fixture
def realtime_bridge():
    """A real-time bridge (×4 speed) on the empty world."""
    with bridge_with_gcs("--world", "empty", "--clock", "realtime", "--speed", "4") as pair:
        yield pair


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """One torch thread in the test process, as the agent runs (EnvConfig.detector_threads):
    on a 2-core machine with bridges beside it, torch's default threads mostly wait for each
    other (a small D3QN update: 5x slower with 2 threads under load)."""
    torch = sys.modules.get("torch")  # imported by the collected tests that need it
    if torch is not None:
        torch.set_num_threads(1)
    yield


def _warm_camera_kernels() -> None:
    """Compile (or load from numba's on-disk cache) the camera's serial and parallel kernels in
    this process: the bridge compiles only the parallel ones, test_camera runs the serial ones,
    and the pytest-xdist workers then load both from the cache instead of each compiling them
    inside some test's 300-s timeout."""
    from sim_bridge.camera import Camera, CameraConfig
    from sim_bridge.world import World, load_world

    spec = load_world("simple", seed=0)
    world = World(spec, seed=0)
    for parallel in (False, True):
        Camera(CameraConfig(parallel=parallel)).render(world, spec.start.position_ned_m,
                                                       (1.0, 0.0, 0.0, 0.0))


def pytest_sessionstart(session):
    """Start one bridge before any test so numba writes its kernels to the on-disk cache: on a
    fresh clone the first bridge compiles for tens of seconds (over two minutes on a loaded
    2-core machine) before its first heartbeat. Done here, outside every test's timeout, so
    that the compile is not charged to whichever test happens to run first. Under
    pytest-xdist only the controller does it, before the workers start; they load the cache."""
    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller warmed up
        return
    import time

    from mission.runner import BridgeRunner, BridgeStartError
    t0 = time.monotonic()
    try:
        with BridgeRunner("simple", seed=0, start_timeout_s=600.0):
            pass
        _warm_camera_kernels()
        print(f"\nbridge warm-up (numba kernel cache): {time.monotonic() - t0:.1f} s",
              file=sys.stderr)
    except BridgeStartError as exc:  # the tests that need a bridge will say why
        print(f"\nbridge warm-up failed: {exc}", file=sys.stderr)
