"""Errors that do not vanish: an exception in a handler is logged once with its traceback
(logger ``sim_bridge.bridge``), the client still gets its answer (a FAILED COMMAND_ACK for a
command), and the bridge goes on answering. An in-process bridge behind a real UDP endpoint,
a pymavlink ground station; and ``kestrel bridge --log-level`` as a process."""

from __future__ import annotations

import logging
import math
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.sim_reset import SIM_RESET_COMMAND
from mission.runner import free_udp_port
from sim_bridge.bridge import Bridge
from sim_bridge.config import BridgeConfig, ClockMode
from tests.gcs import ROOT, BridgeProcess, Gcs

NAN = math.nan


@pytest.fixture
def embedded(monkeypatch, caplog):
    """An in-process lockstep bridge (empty world, no camera) on a udpin port, running in its
    thread, with a connected ground station; the ``sim_bridge`` logs go to ``caplog``."""
    monkeypatch.setattr(logging.getLogger("sim_bridge"), "propagate", True)  # (the CLI's set-up)
    caplog.set_level(logging.INFO, logger="sim_bridge")
    port = free_udp_port()
    bridge = Bridge(BridgeConfig(world="empty", clock=ClockMode.LOCKSTEP, camera_enabled=False,
                                 mavlink_urls=(f"udpin:127.0.0.1:{port}",)))
    bridge.start()
    gcs = Gcs(port)
    try:
        gcs.hello()
        yield bridge, gcs
    finally:
        gcs.close()
        bridge.close()


def _errors(caplog) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name.startswith("sim_bridge") and r.exc_info]


@pytest.mark.timeout(60)
def test_a_command_that_raises_is_answered_failed_logged_once_and_the_bridge_goes_on(
        embedded, caplog, monkeypatch):
    bridge, gcs = embedded

    def broken_takeoff(*_args, **_kw):
        raise RuntimeError("takeoff exploded in a test")

    monkeypatch.setattr(bridge.sim.commander, "takeoff", broken_takeoff)
    gcs.drain()
    ack = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    assert ack.result == mavlink.MAV_RESULT_FAILED
    text = gcs.recv("STATUSTEXT", timeout_s=5.0)
    assert text is not None and text.text.startswith("Command 22 failed: takeoff exploded")
    deadline = time.monotonic() + 5.0
    while not _errors(caplog) and time.monotonic() < deadline:
        time.sleep(0.01)
    errors = _errors(caplog)
    assert len(errors) == 1  # once, with its traceback
    rec = errors[0]
    assert rec.levelno == logging.ERROR and rec.name == "sim_bridge.bridge"
    assert "command 22 failed" in rec.getMessage()
    assert isinstance(rec.exc_info[1], RuntimeError)
    assert "broken_takeoff" in caplog.text and "Traceback" in caplog.text
    assert bridge.stats.commands_failed == 1 and bridge.stats.handler_errors == 0
    # ... and it goes on: heartbeats, commands, steps
    hb = gcs.recv("HEARTBEAT", timeout_s=3.0, condition="HEARTBEAT.get_srcComponent()==1")
    assert hb is not None
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("AUTOPILOT_VERSION", timeout_s=5.0) is not None
    ack, reply = gcs.reset(seed=4, start=2)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and "SYSTEM_TIME" in reply
    assert "SYSTEM_TIME" in gcs.step(0.5, 0.0, 0.0)
    assert len(_errors(caplog)) == 1


@pytest.mark.timeout(60)
def test_a_handler_that_raises_is_logged_once_and_the_message_dropped(embedded, caplog,
                                                                      monkeypatch):
    bridge, gcs = embedded
    params = bridge.sim.params
    real_name_at = params.name_at

    def broken_name_at(index):
        if index == 3:
            raise IndexError("param index 3 broke in a test")
        return real_name_at(index)

    monkeypatch.setattr(params, "name_at", broken_name_at)
    gcs.mav.param_request_read_send(1, 1, b"", 3)
    deadline = time.monotonic() + 5.0
    while not _errors(caplog) and time.monotonic() < deadline:
        time.sleep(0.01)
    errors = _errors(caplog)
    assert len(errors) == 1 and isinstance(errors[0].exc_info[1], IndexError)
    assert "PARAM_REQUEST_READ handler failed" in errors[0].getMessage()
    assert bridge.stats.handler_errors == 1
    value = gcs.param("MPC_XY_VEL_MAX")  # the next message is handled as ever
    assert value is not None and value.param_value > 0
    assert len(_errors(caplog)) == 1


@pytest.mark.timeout(60)
def test_non_finite_message_ids_are_denied_not_internal_errors(embedded, caplog):
    """REQUEST_MESSAGE / SET_MESSAGE_INTERVAL / sim reset with ±inf used to raise inside the
    handler (int(inf)) and come back FAILED; they are refused as invalid."""
    _, gcs = embedded
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, math.inf).result == \
        mavlink.MAV_RESULT_DENIED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, math.inf, 1000).result == \
        mavlink.MAV_RESULT_DENIED
    for p in ((math.inf, 1), (1, math.inf), (1, 1, -math.inf)):
        assert gcs.command(SIM_RESET_COMMAND, *p).result == mavlink.MAV_RESULT_DENIED, p
    assert _errors(caplog) == []


@pytest.mark.timeout(120)
def test_log_level_flag():
    """``--log-level debug`` shows the bridge's debug records (JSBSim's own messages among
    them, never on the console otherwise); the stdout lines the runner reads stay; a bad level
    is a usage error."""
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera",
                           "--log-level", "debug")
    gcs = Gcs(bridge.port)
    try:
        gcs.hello()
        gcs.reset(seed=1, start=2)
    finally:
        gcs.close()
        out = bridge.stop()
    assert "DEBUG sim_bridge.fdm.jsbsim: " in out and "JSBSim Flight Dynamics Model" in out
    assert "DEBUG sim_bridge.bridge: sim reset: episode 1, seed 1" in out
    assert "INFO sim_bridge.bridge: udpin:127.0.0.1:" in out  # the partner
    assert "kestrel bridge: world empty seed 0" in out and "kestrel bridge: stopped; " in out
    assert "Traceback" not in out
    p = subprocess.run([sys.executable, "-m", "sim_bridge", "--log-level", "loud"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--log-level" in p.stderr


@pytest.mark.timeout(120)
def test_default_log_level_keeps_jsbsim_and_debug_off_the_console():
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--no-camera")
    gcs = Gcs(bridge.port)
    try:
        gcs.hello()
        gcs.reset(seed=1, start=2)
    finally:
        gcs.close()
        out = bridge.stop()
    assert "JSBSim" not in out and "DEBUG" not in out and "Failed to tie" not in out
    assert "kestrel bridge: stopped; " in out
