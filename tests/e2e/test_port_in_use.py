"""A ``udpin`` port that is already taken is an error, through the real CLI: a second
``kestrel bridge`` on the port of a running one exits 2 naming the URL and the port (it used to
start, with SO_REUSEADDR, and silently take the traffic), and the first keeps its client."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.runner import free_udp_port, wait_for_heartbeat
from tests.gcs import BridgeProcess, Gcs

ROOT = Path(__file__).resolve().parents[2]


def _kestrel_bridge(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "mission.cli", "bridge", *args], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.timeout(120)
def test_second_bridge_on_a_port_in_use_exits_2_and_the_first_keeps_its_client():
    first = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera")
    gcs = Gcs(first.port)
    try:
        gcs.hello()
        url = f"udpin:127.0.0.1:{first.port}"
        t0 = time.monotonic()
        p = _kestrel_bridge("--world", "empty", "--no-camera", "--mavlink", url)
        took = time.monotonic() - t0
        text = p.stdout + p.stderr
        assert p.returncode == 2, text
        assert "Traceback" not in text
        assert url in p.stderr and str(first.port) in p.stderr and "in use" in p.stderr
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert took < 30  # refused before the world, camera and numba warm-up
        # the first bridge still answers its ground station, and nobody took its traffic
        assert gcs.command(31337).result == 3
        assert first.proc.poll() is None
    finally:
        gcs.close()
        first.stop()


def test_a_port_held_by_another_program_is_named_too():
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # even one that allows reuse
    holder.bind(("0.0.0.0", 0))
    port = holder.getsockname()[1]
    try:
        p = _kestrel_bridge("--world", "empty", "--no-camera",
                            "--mavlink", f"udpin://127.0.0.1:{port}")
    finally:
        holder.close()
    assert p.returncode == 2, p.stdout + p.stderr
    assert f"udpin:127.0.0.1:{port}" in p.stderr and "already in use" in p.stderr
    assert "Traceback" not in p.stdout + p.stderr


def test_a_freed_port_can_be_used_again_at_once():
    """Without SO_REUSEADDR a bridge restarted on its port still starts (UDP has no TIME_WAIT):
    what mission.runner's restart on the same port relies on."""
    port = free_udp_port()
    for _ in range(2):
        b = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera", port=port)
        try:
            assert wait_for_heartbeat(port, 60.0, b.proc)
        finally:
            out = b.stop()
        assert "kestrel bridge: stopped" in out, out
