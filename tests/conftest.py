"""Shared fixtures: real bridge processes on free loopback ports and pymavlink ground stations."""

from __future__ import annotations

import pytest

from tests.gcs import BridgeProcess, Gcs


def _hello(bridge: BridgeProcess, gcs: Gcs) -> None:
    try:
        gcs.hello()
    except TimeoutError:
        raise TimeoutError(f"no heartbeat from the bridge; its output:\n{bridge.stop()}") from None


@pytest.fixture
def lockstep_bridge():
    """A lockstep bridge on the empty world, started on the ground; yields (process, gcs)."""
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--seed", "3")
    gcs = Gcs(bridge.port)
    try:
        _hello(bridge, gcs)
        yield bridge, gcs
    finally:
        gcs.close()
        bridge.stop()


@pytest.fixture
def realtime_bridge():
    """A real-time bridge (×4 speed) on the empty world; yields (process, gcs)."""
    bridge = BridgeProcess("--world", "empty", "--clock", "realtime", "--speed", "4")
    gcs = Gcs(bridge.port)
    try:
        _hello(bridge, gcs)
        yield bridge, gcs
    finally:
        gcs.close()
        bridge.stop()
