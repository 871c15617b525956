"""A serial link (``/dev/ttyX,BAUD``, pyserial: the ``serial`` extra) through a pty pair: an
autopilot's HEARTBEATs written to one side are read by the agent's link on the other, and the
link's own HEARTBEAT comes back the other way."""
from __future__ import annotations

import os
import select
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from agent.link import LinkConfig
from agent.link.mavlink_link import MavlinkLink

pytest.importorskip("serial", reason="pyserial (the `serial` extra) is not installed")


class PtyAutopilot:
    """The master side of a pty pair, speaking as an ArduCopter (sysid 1, compid 1): a
    HEARTBEAT every ``period_s`` and an ArduPilot-only MEMINFO after each."""

    def __init__(self, period_s: float = 0.1) -> None:
        self.master, self.slave = os.openpty()
        self.device = os.ttyname(self.slave)
        self.period_s = period_s
        self.sent = 0
        self.received = bytearray()
        self._stop = threading.Event()
        self._mav = apm.MAVLink(None, 1, 1)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _pack(self, msg) -> bytes:
        self._mav.seq = self.sent & 0xFF
        self.sent += 1
        return bytes(msg.pack(self._mav))

    def _run(self) -> None:
        while not self._stop.is_set():
            hb = apm.MAVLink_heartbeat_message(
                apm.MAV_TYPE_QUADROTOR, apm.MAV_AUTOPILOT_ARDUPILOTMEGA,
                apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5, apm.MAV_STATE_STANDBY, 3)
            os.write(self.master, self._pack(hb) + self._pack(
                apm.MAVLink_meminfo_message(4000, 65000)))
            r, _, _ = select.select([self.master], [], [], self.period_s)
            if r:
                try:
                    self.received += os.read(self.master, 4096)
                except OSError:
                    return

    def companion_heartbeats(self) -> list:
        parser = apm.MAVLink(None)
        msgs = parser.parse_buffer(bytes(self.received)) or []
        return [m for m in msgs if m.get_type() == "HEARTBEAT"]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


@pytest.mark.timeout(60)
def test_a_serial_link_through_a_pty_pair():
    ap = PtyAutopilot()
    link = MavlinkLink(LinkConfig(url=f"{ap.device},57600", heartbeat_timeout_s=3.0))
    try:
        link.open()
        ap.start()
        link.connect(timeout_s=10.0)
        assert link.is_ardupilot and link.target_system == 1
        time.sleep(1.5)  # the link's own 1 Hz HEARTBEAT goes out meanwhile
        h = link.health()
        st = h.sequence[(1, 1)]
        assert st.received >= 10 and st.lost == 0 and not h.link_lost
        assert h.parser.bad_crc == 0
    finally:
        link.close()
        ap.close()
    hbs = ap.companion_heartbeats()
    assert hbs, "no HEARTBEAT from the link came out of the serial port"
    assert hbs[0].get_srcSystem() == 1 and hbs[0].get_srcComponent() == 191
