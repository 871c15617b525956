"""``kestrel check`` end to end: the real CLI against real bridges (and a silent stand-in vehicle)
over real UDP; JSON, JUnit and the exit code must agree."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mission.check import cli
from mission.check.registry import all_checks
from mavlink_contract.urls import Scheme
from mission.launch import BridgeProcess, LaunchConfig, free_udp_port
from mission.runner import BridgeRunner

ROOT = Path(__file__).resolve().parents[2]
SIGNING_CHECKS = {"signing_signed_accepted", "signing_unsigned_refused",
                  "signing_bad_signature_refused"}


def _check(*args: str, timeout: float = 180.0, whole_cli: bool = False) -> subprocess.CompletedProcess:
    """``kestrel check ARGS`` in a subprocess: through the ``kestrel`` entry point's main
    (``whole_cli``: as a user runs it), else its own module (which skips importing the other
    subcommands: seconds less per run)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    entry = ["mission.cli", "check"] if whole_cli else ["mission.check.cli"]
    return subprocess.run([sys.executable, "-m", *entry, "--plain", *args],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout,
                          check=False)


def _reports(tmp_path: Path, name: str) -> tuple[Path, Path]:
    return tmp_path / f"{name}.json", tmp_path / f"{name}.xml"


def _read(json_path: Path, xml_path: Path) -> tuple[dict, ET.Element, dict[str, dict]]:
    """The JSON report, the JUnit <testsuite>, and the JSON checks by name — checked to agree."""
    report = json.loads(json_path.read_text())
    suite = ET.parse(xml_path).getroot().find("testsuite")
    by_name = {c["name"]: c for c in report["checks"]}
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert set(cases) == set(by_name)
    for name, case in cases.items():
        outcome = by_name[name]["outcome"]
        assert (case.find("failure") is not None) == (outcome == "fail"), name
        assert (case.find("skipped") is not None) == (outcome == "skipped"), name
    summary = report["summary"]
    assert int(suite.get("failures")) == summary["fail"]
    assert int(suite.get("skipped")) == summary["skipped"]
    assert int(suite.get("tests")) == len(by_name) == sum(summary.values())
    return report, suite, by_name


@pytest.fixture(scope="module")
def realtime_bridge():
    """A bridge at its defaults (real time ×1, camera on, simple world) on a free port."""
    with BridgeRunner(clock="realtime") as bridge:
        yield bridge


def test_every_check_passes_against_the_bridge(realtime_bridge, tmp_path):
    """All checks, --fly included, pass against the bridge; only signing is skipped (no key)."""
    json_path, xml_path = _reports(tmp_path, "all")
    p = _check("--connect", realtime_bridge.url, "--fly", "--json", str(json_path),
               "--junit", str(xml_path), whole_cli=True)
    assert p.returncode == 0, p.stdout + p.stderr
    report, _, by_name = _read(json_path, xml_path)
    assert report["exit_code"] == 0
    assert set(by_name) == {c.name for c in all_checks()}
    not_passed = {n: c["seen"] for n, c in by_name.items() if c["outcome"] != "pass"}
    assert set(not_passed) == SIGNING_CHECKS, not_passed
    assert all("no --signing-key" in seen for seen in not_passed.values())
    assert report["vehicle"]["autopilot"] == "MAV_AUTOPILOT_PX4"
    n = len(by_name)
    assert f"{n - 3} passed, 0 failed, 3 skipped" in p.stdout


def test_a_vehicle_that_does_not_enforce_signing_fails_the_signing_checks(realtime_bridge,
                                                                           tmp_path):
    """The same bridge runs without signing: with --signing-key the signing checks fail for
    real (unsigned and wrongly signed commands are answered), exit 1."""
    key = tmp_path / "key"
    key.write_text("ab" * 32 + "\n")
    json_path, xml_path = _reports(tmp_path, "nosign")
    p = _check("--connect", realtime_bridge.url, "--signing-key", str(key), "--only", "signing",
               "--json", str(json_path), "--junit", str(xml_path))
    assert p.returncode == 1, p.stdout + p.stderr
    report, _, by_name = _read(json_path, xml_path)
    assert report["exit_code"] == 1
    assert {n: c["outcome"] for n, c in by_name.items()} == {n: "fail" for n in SIGNING_CHECKS}
    assert "does not enforce signing" in by_name["signing_unsigned_refused"]["seen"]


def test_signing_on_both_sides_passes(tmp_path):
    """A bridge with --signing-key and the checker with the same key: the signing checks pass.
    The bridge sends to a port the checker listens on, given in MAVSDK's udpin:// form."""
    key = tmp_path / "key.bin"
    key.write_bytes(os.urandom(32))
    launch = BridgeProcess(LaunchConfig(
        args=("--clock", "realtime", "--render-threads", "1", "--signing-key", str(key)),
        endpoint=Scheme.UDPOUT))
    json_path, xml_path = _reports(tmp_path, "signed")
    with launch:
        url = launch.client_url.replace("udpin:", "udpin://", 1)
        p = _check("--connect", url, "--signing-key", str(key),
                   "--only", "signing,heartbeat_identity", "--json", str(json_path),
                   "--junit", str(xml_path))
        no_key_json, no_key_xml = _reports(tmp_path, "no_key")
        no_key = _check("--connect", url, "--timeout-s", "3", "--json", str(no_key_json),
                        "--junit", str(no_key_xml), "--only", "signing,command_unsupported_acked")
    assert p.returncode == 0, p.stdout + p.stderr + launch.output
    _, _, by_name = _read(json_path, xml_path)
    assert {n: c["outcome"] for n, c in by_name.items()} == {
        **{n: "pass" for n in SIGNING_CHECKS}, "heartbeat_identity": "pass"}
    # without the key the vehicle is heard but ignores us: the signing checks say why they
    # skip, and a command goes unanswered
    assert no_key.returncode == 1, no_key.stdout + no_key.stderr
    _, _, by_name = _read(no_key_json, no_key_xml)
    assert by_name["command_unsupported_acked"]["outcome"] == "fail"
    assert all("the vehicle signs its packets" in by_name[n]["seen"] for n in SIGNING_CHECKS)


@pytest.mark.slow
def test_lockstep_bridge_steps_its_clock_and_skips_streaming_checks(tmp_path):
    """Against a lockstep bridge the clock check steps it (KS_STEP_S per setpoint, one reply
    ending in SYSTEM_TIME); checks that need streamed telemetry are skipped, saying why."""
    json_path, xml_path = _reports(tmp_path, "lockstep")
    with BridgeRunner(clock="lockstep") as bridge:
        p = _check("--connect", bridge.url, "--fly", "--only", "kestrel,intervals,camera,takeoff",
                   "--json", str(json_path), "--junit", str(xml_path))
    assert p.returncode == 0, p.stdout + p.stderr
    _, _, by_name = _read(json_path, xml_path)
    assert by_name["kestrel_clock"]["outcome"] == "pass"
    assert "lockstep: steps of 0.200, 0.200 s" in by_name["kestrel_clock"]["seen"]
    assert by_name["kestrel_sim_reset"]["outcome"] == "pass"
    skipped = {n for n, c in by_name.items() if c["outcome"] == "skipped"}
    assert skipped == {"message_interval_rate", "message_interval_off", "camera_frames_intact",
                       "camera_capture_clock", "takeoff"}
    assert all("lockstep simulator" in by_name[n]["seen"] for n in skipped)


class SilentVehicle:
    """A stand-in autopilot that sends PX4 quadrotor HEARTBEATs at 1 Hz to ``port`` and never
    answers anything (what a firmware that ignores commands looks like)."""

    def __init__(self, port: int) -> None:
        self.port = port
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                  mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 24 | 4 << 16,
                                  mavlink.MAV_STATE_STANDBY)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not self._stop.is_set():
                s.sendto(hb.pack(mav), ("127.0.0.1", self.port))
                self._stop.wait(1.0)

    def __enter__(self) -> SilentVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def test_a_check_that_gets_no_answer_fails_with_what_was_seen(tmp_path):
    """Against a vehicle that ignores commands, the unsupported-command check runs into its
    time limit and fails with what arrived meanwhile; the identity check still passes."""
    port = free_udp_port()
    json_path, xml_path = _reports(tmp_path, "silent")
    with SilentVehicle(port):
        p = _check("--connect", f"udpin:127.0.0.1:{port}", "--timeout-s", "2",
                   "--only", "heartbeat_identity,command_unsupported_acked",
                   "--json", str(json_path), "--junit", str(xml_path), timeout=60)
    assert p.returncode == 1, p.stdout + p.stderr
    report, _, by_name = _read(json_path, xml_path)
    assert report["exit_code"] == 1
    assert by_name["heartbeat_identity"]["outcome"] == "pass"
    failed = by_name["command_unsupported_acked"]
    assert failed["outcome"] == "fail"
    assert "timed out after 2 s" in failed["seen"] and "HEARTBEAT" in failed["seen"]
    # the 2-s limit ended it, not the check's own 3-s wait for the ACK (which fails saying
    # "no COMMAND_ACK … within 3 s"), and not before the limit was reached
    assert "no COMMAND_ACK" not in failed["seen"]
    assert failed["duration_s"] >= 2.0


def test_nothing_answering_is_exit_2_with_a_clear_message(tmp_path):
    port = free_udp_port()
    json_path = tmp_path / "none.json"
    p = _check("--connect", f"udpout:127.0.0.1:{port}", "--wait-s", "1.5",
               "--json", str(json_path), timeout=60)
    assert p.returncode == 2
    # the wait that ran out is --wait-s's (a hang is the subprocess timeout's to catch)
    assert f"no autopilot HEARTBEAT on udpout:127.0.0.1:{port} within 1.5 s" in p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    assert not json_path.exists()  # no results to report


@pytest.mark.parametrize("args, message", [
    (["--only", "no_such_check"], "--only 'no_such_check': no such check or group"),
    (["--connect", "serial:/dev/ttyUSB0"],
     "--connect 'serial:/dev/ttyUSB0': scheme 'serial' is not accepted here (expected udpin:"),
    (["--connect", "udpin:0.0.0.0:99999"], "port 99999 is not in 1..65535"),
    (["--timeout-s", "0"], "--timeout-s 0: must be > 0"),
])
def test_bad_arguments_are_exit_2(args, message, capsys):
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_bad_signing_key_file_is_exit_2(tmp_path, capsys):
    bad = tmp_path / "short.key"
    bad.write_bytes(b"too short")
    assert cli.main(["--signing-key", str(bad), "--connect", "udpout:127.0.0.1:9"]) == 2
    assert "expected 32 raw bytes or 64 hex characters" in capsys.readouterr().err


def test_list_names_every_check_with_its_group(capsys):
    assert cli.main(["--list"]) == 0
    out = capsys.readouterr().out
    for c in all_checks():
        assert c.name in out
    flight = [ln for ln in out.splitlines() if ln.startswith("flight")]
    assert flight and all(ln.endswith("[--fly]") for ln in flight)
