"""``kestrel fly`` killed (SIGKILL) or terminated (SIGTERM) leaves no bridge behind, and what
it has flown is on disk: episodes.csv's header from the start, each row as it happens."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission import child
from mission.fly import FIELDS

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(not child.supported(), reason="PR_SET_PDEATHSIG is Linux only")


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    """Running (a zombie nobody reaped yet counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return []


def _start_fly(out: Path):
    """``kestrel fly`` with its own bridge, long enough not to finish; returns (process,
    bridge pid) once the bridge answers and the flight has begun."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission.cli", "fly", "--quiet", "--no-detector", "--episodes",
         "20", "--max-steps", "500", "--out", str(out)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    deadline = time.monotonic() + 90
    bridge = None
    while time.monotonic() < deadline and proc.poll() is None:
        kids = [k for k in _children(proc.pid) if "sim_bridge" in _cmdline(k)]
        if kids and (out / "bridge.log").exists() and \
                b"kestrel bridge: world" in (out / "bridge.log").read_bytes():
            bridge = kids[0]
            break
        time.sleep(0.1)
    if bridge is None:
        proc.kill()
        raise AssertionError(f"no bridge came up:\n{proc.communicate()[0]}")
    time.sleep(1.5)  # connected and flying episode 0
    assert proc.poll() is None
    return proc, bridge


def _wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


def _header(out: Path) -> list[str]:
    with open(out / "episodes.csv", newline="") as f:
        return next(csv.reader(f))


def test_sigkill_of_fly_takes_its_bridge_down(tmp_path):
    out = tmp_path / "run"
    proc, bridge = _start_fly(out)
    try:
        proc.kill()
        proc.wait(10)
        # an orphan would run on for ever: a minute tells it from a clean SIGTERM path that a
        # busy machine slows (5 s once ran out beside a full parallel test run)
        assert _wait_gone(bridge, 60.0), "the bridge outlived its killed parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if _alive(bridge):
            os.kill(bridge, signal.SIGKILL)
    assert _header(out) == list(FIELDS)  # on disk before episode 0 ended


def test_sigterm_of_fly_stops_its_bridge_and_exits_cleanly(tmp_path):
    out = tmp_path / "run"
    proc, bridge = _start_fly(out)
    try:
        proc.send_signal(signal.SIGTERM)
        text = proc.communicate(timeout=60)[0]  # a clean exit, however busy the machine
        assert proc.returncode == 128 + signal.SIGTERM, text
        assert "terminated" in text and "Traceback" not in text, text
        assert not _alive(bridge)  # stopped by fly itself, before it exited
    finally:
        if proc.poll() is None:
            proc.kill()
        if _alive(bridge):
            os.kill(bridge, signal.SIGKILL)
    assert _header(out) == list(FIELDS)
    log = (out / "bridge.log").read_text()
    stopped = [ln for ln in log.splitlines() if ln.startswith("kestrel bridge: stopped; ")]
    assert stopped  # the bridge's clean SIGTERM path ran
    if json.loads(stopped[-1].split("stopped; ", 1)[1])["resets"] >= 1:  # it was flying
        summary = json.loads((out / "summary.json").read_text())
        assert summary["complete"] is False


def test_child_refuses_to_run_once_orphaned():
    """The parent it was started for is gone (here: never its parent): it exits at once."""
    p = subprocess.run([sys.executable, "-m", "mission.child", "1", "15", "this_module_is_not_run"],
                       cwd=ROOT, capture_output=True, text=True, check=False, timeout=30)
    assert p.returncode == 1 and "Traceback" not in p.stderr


def test_child_command_is_plain_where_unsupported(monkeypatch):
    monkeypatch.setattr(child.sys, "platform", "darwin")
    assert child.command("sim_bridge", ["--world", "empty"], signal.SIGTERM) == [
        sys.executable, "-m", "sim_bridge", "--world", "empty"]
    assert child.set_parent_death_signal(signal.SIGTERM) is False
