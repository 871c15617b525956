"""A ``udpin`` port that is already taken is an error, through the real CLI: a second
``kestrel bridge`` on the port of a running one exits 2 naming the URL and the port (it used to
start, with SO_REUSEADDR, and silently take the traffic), and the first keeps its client."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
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
def test_second_bridge_on_a_port_in_use_exits_2_and_the_first_keeps_its_client(tmp_path):
    """The port is refused before anything is built: the second bridge is given a world file
    that does not exist, and the error it exits with is the port's, not the world's (the world
    is loaded before the camera and the numba warm-up, so none of them ran)."""
    first = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera")
    gcs = Gcs(first.port)
    no_world = tmp_path / "no_such_world.toml"
    try:
        gcs.hello()
        url = f"udpin:127.0.0.1:{first.port}"
        p = _kestrel_bridge("--world", str(no_world), "--no-camera", "--mavlink", url)
        text = p.stdout + p.stderr
        assert p.returncode == 2, text
        assert "Traceback" not in text
        assert url in p.stderr and str(first.port) in p.stderr and "in use" in p.stderr
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
        # refused before the world (then the camera and numba's warm-up) was even looked at
        assert "world" not in p.stderr and str(no_world) not in p.stderr, p.stderr
        assert "kestrel bridge: world" not in p.stdout  # it never listened
        # the first bridge still answers its ground station, and nobody took its traffic
        assert gcs.command(31337).result == 3
        assert first.proc.poll() is None
    finally:
        gcs.close()
        first.stop()


def test_the_missing_world_is_what_a_free_port_reports():
    """The control of the test above: with its port free, the same command line fails on the
    world file (so the port's refusal there did come first)."""
    port = free_udp_port()
    p = _kestrel_bridge("--world", "/nonexistent/no_such_world.toml", "--no-camera",
                        "--mavlink", f"udpin:127.0.0.1:{port}")
    assert p.returncode == 2, p.stdout + p.stderr
    assert "no_such_world.toml: no such world file" in p.stderr and "in use" not in p.stderr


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
