"""Mistakes on the command line give exit 2 and one line on stderr saying what is wrong,
never a traceback: ``kestrel fly`` (--out, --connect, --max-steps, --world) and ``kestrel
bridge`` (--param, --rgb, a world file that cannot be flown). Every subcommand:
tests/e2e/test_cli_conventions.py."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from mission import fly

ROOT = Path(__file__).resolve().parents[2]


def _kestrel(*args: str, timeout: float = 60.0):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "mission.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, check=False, timeout=timeout)


def _fly_error(capsys, *args: str) -> str:
    """Run ``kestrel fly ARGS`` in-process; assert exit 2 and one traceback-free line."""
    code = fly.main(["--quiet", "--no-detector", "--episodes", "1", *args])
    out = capsys.readouterr()
    text = (out.out + out.err).strip()
    assert code == 2, text
    assert "Traceback" not in text
    assert len(text.splitlines()) == 1, text
    assert text.startswith("kestrel fly: ")
    return text


def _closed_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_fly_out_on_a_file_or_unwritable(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert "--out" in _fly_error(capsys, "--out", str(f))
    assert "Not a directory" in _fly_error(capsys, "--out", str(f / "sub"))
    assert "--out" in _fly_error(capsys, "--out", "/proc/kestrel-no-such/out")


@pytest.mark.parametrize("url,needle", [
    ("nonsense", "not a connection URL"),
    ("udpin:127.0.0.1:99999", "port 99999 is not in 1..65535"),
    ("udpout:127.0.0.1:0", "port 0"),
    ("udpin:127.0.0.1:abc", "expected udpin:HOST:PORT"),
    ("tcp:localhost", "expected tcp:HOST:PORT"),
    ("udpout::14540", "needs a HOST"),
    ("/dev/ttyKESTREL-NOPE", "no such serial device"),
])
def test_fly_connect_urls_that_cannot_work(tmp_path, capsys, url, needle):
    text = _fly_error(capsys, "--connect", url, "--out", str(tmp_path / "o"))
    assert needle in text and "--connect" in text


def test_fly_connect_tcp_refused_is_one_line(tmp_path, capsys):
    url = f"tcp:127.0.0.1:{_closed_tcp_port()}"
    text = _fly_error(capsys, "--connect", url, "--out", str(tmp_path / "o"))
    assert f"cannot connect to {url}" in text and "refused" in text.lower()


def test_fly_step_and_episode_counts(tmp_path, capsys):
    assert "--max-steps must be >= 1" in _fly_error(capsys, "--max-steps", "0",
                                                    "--out", str(tmp_path / "o"))
    assert "--max-steps must be >= 1" in _fly_error(capsys, "--max-steps", "-3",
                                                    "--out", str(tmp_path / "o"))


def test_fly_unknown_world_says_so_at_once(tmp_path):
    """An unknown world is an argument error: refused before the output folder or a bridge
    exists (a world file that exists but cannot be flown is the bridge's to refuse, below)."""
    p = _kestrel("fly", "--quiet", "--no-detector", "--world", "nope", "--out",
                 str(tmp_path / "o"))
    assert p.returncode == 2, p.stdout + p.stderr
    assert p.stdout == "" and "Traceback" not in p.stderr
    assert "no such world file" in p.stderr and "nope" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    # "at once": before the output folder, so before any bridge (its log goes in there)
    assert not (tmp_path / "o").exists()


def test_fly_a_world_file_the_bridge_refuses_says_so(tmp_path):
    w = tmp_path / "bad.toml"
    w.write_text("bounds_half_extent_m = -1.0\n")
    p = _kestrel("fly", "--quiet", "--no-detector", "--world", str(w), "--out",
                 str(tmp_path / "o"))
    text = (p.stdout + p.stderr).strip()
    assert p.returncode == 2, text
    assert "Traceback" not in text and "did not answer" not in text and "exited" in text
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_bridge_param_and_rgb_errors_exit_2():
    p = _kestrel("bridge", "--param", "X=abc")
    assert p.returncode == 2 and "--param 'X=abc'" in p.stderr and "Traceback" not in p.stderr
    p = _kestrel("bridge", "--rgb", "0x0")
    error = p.stderr.strip().splitlines()[-1]  # argparse: usage, then the error line
    assert p.returncode == 2 and "--rgb '0x0'" in error and "--camera" not in error


def test_bridge_refuses_a_world_that_starts_in_a_collision(tmp_path):
    w = tmp_path / "bad.toml"
    w.write_text('bounds_half_extent_m = 10.0\n[start]\nposition_ned_m = [0.0, 0.0, -1.5]\n'
                 '[[obstacles]]\nkind = "box"\nname = "crate"\nposition_ne_m = [0.5, 0.0]\n'
                 'size_m = [2.0, 2.0, 3.0]\n')
    p = _kestrel("bridge", "--world", str(w), "--clock", "lockstep", "--mavlink",
                 "udpin:127.0.0.1:0")
    assert p.returncode == 2, p.stdout + p.stderr
    assert "obstacles[0] (box 'crate')" in p.stderr and "start.position_ned_m" in p.stderr
    assert "Traceback" not in p.stderr
