"""``kestrel fly`` end to end: its own bridge, episodes.csv, summary.json, clear errors."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _fly(*args: str, timeout: float = 60.0):
    return subprocess.run([sys.executable, "-m", "mission.fly", "--quiet", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_fly_one_episode_writes_results(tmp_path):
    out = tmp_path / "run"
    p = _fly("--episodes", "1", "--max-steps", "15", "--policy", "random", "--no-detector",
             "--out", str(out), "--video", str(tmp_path / "v.gif"))
    assert p.returncode == 0, p.stdout + p.stderr
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert len(rows) == 1
    assert set(rows[0]) >= {"episode", "steps", "reward", "status", "sim_s", "wall_s"}
    assert 1 <= int(rows[0]["steps"]) <= 15
    s = json.loads((out / "summary.json").read_text())
    assert s["episodes"] == 1 and s["policy"] == "random"
    assert (tmp_path / "v.gif").stat().st_size > 0


def test_fly_bad_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"not a checkpoint")
    p = _fly("--policy", str(bad), "--out", str(tmp_path / "o"))
    assert p.returncode == 2
    assert "checkpoint policies arrive with the trainer" in p.stderr and p.stdout == ""
    assert "Traceback" not in p.stdout + p.stderr


def test_fly_without_detector_weights_is_a_clear_error(tmp_path, monkeypatch, capsys):
    """The default flies the trained detector: missing weights stop the run before a bridge
    starts (exit 2, the path and --no-detector named), never a silent run without it."""
    from agent.env import detectors
    from mission import fly
    missing = tmp_path / "missing_person_detector.pt"
    monkeypatch.setattr(detectors, "WEIGHTS_PATH", missing)
    out = tmp_path / "o"
    assert fly.main(["--quiet", "--episodes", "1", "--out", str(out)]) == 2
    text = " ".join(capsys.readouterr().err.split())
    assert "person detector unavailable" in text and "--no-detector" in text
    assert str(missing) in text and "Traceback" not in text  # one line, never wrapped
    assert not (out / "bridge.log").exists()  # refused before starting a bridge


def test_fly_refuses_a_bridge_whose_step_differs(tmp_path, capsys):
    from mission import fly
    from mission.runner import BridgeRunner
    with BridgeRunner("empty", extra_args=("--param", "KS_STEP_S=0.1"),
                      log_path=tmp_path / "bridge.log") as br:
        code = fly.main(["--quiet", "--episodes", "1", "--no-detector", "--connect", br.url,
                         "--out", str(tmp_path / "o")])
    text = " ".join(capsys.readouterr().err.split())
    assert code == 2
    assert "KS_STEP_S" in text and "step_s" in text and "Traceback" not in text


def _free_port() -> int:
    from mission.runner import free_udp_port
    return free_udp_port()


def test_fly_connect_flies_a_default_bridge_in_its_own_clock(tmp_path, capsys):
    """`kestrel bridge` runs in real time and sends to the client's port, as PX4 SITL (its
    default: udpout 127.0.0.1:14540; here a free port): `kestrel fly --connect
    udpin:0.0.0.0:PORT` with no --clock hears that and flies it in real time; a --clock
    lockstep that disagrees is refused naming the flag to give, before anything is written."""
    from mission import fly
    port = _free_port()
    bridge = subprocess.Popen([sys.executable, "-m", "mission.cli", "bridge", "--world", "empty",
                               "--mavlink", f"udpout:127.0.0.1:{port}"], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        url = f"udpin:0.0.0.0:{port}"
        code = fly.main(["--quiet", "--no-detector", "--episodes", "1", "--max-steps", "5",
                         "--connect", url, "--clock", "lockstep", "--out", str(tmp_path / "no")])
        err = capsys.readouterr().err
        assert code == 2 and "pass --clock realtime" in err, err
        assert not (tmp_path / "no").exists()
        out = tmp_path / "rt"
        code = fly.main(["--quiet", "--no-detector", "--episodes", "1", "--max-steps", "5",
                         "--connect", url, "--out", str(out)])
        assert code == 0, capsys.readouterr()
    finally:
        bridge.terminate()
        bridge.wait(10)
    s = json.loads((out / "summary.json").read_text())
    assert s["clock"] == "realtime" and s["connect"] == url and s["world"] is None
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert rows[0]["status"] == "time_limit" and int(rows[0]["steps"]) == 5


def test_fly_connect_refuses_realtime_against_a_lockstep_bridge(tmp_path, capsys):
    from mission import fly
    from mission.runner import BridgeRunner
    with BridgeRunner("empty", log_path=tmp_path / "bridge.log") as br:  # lockstep
        code = fly.main(["--quiet", "--no-detector", "--episodes", "1", "--connect", br.url,
                         "--clock", "realtime", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "pass --clock lockstep" in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "o").exists()
