"""The agent's link knows ArduPilot's and PX4's messages: a synthetic ArduPilot stream
(HEARTBEAT, AHRS, MEMINFO, … over real UDP) is all parsed and counted, 0 lost; signatures are
compared in constant time."""
from __future__ import annotations

import inspect
import time

from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common, development

from agent.link import LinkConfig
from agent.link import parser as link_parser
from agent.link.dialect import CRC_EXTRA, mavlink
from agent.link.mavlink_link import MavlinkLink
from tests.mavlink_sender import UdpPeer


def test_the_dialect_holds_common_ardupilot_and_px4_messages_unchanged():
    for d in (common, apm, development):
        assert set(d.mavlink_map) <= set(CRC_EXTRA), d.__name__
        for mid, cls in d.mavlink_map.items():
            assert CRC_EXTRA[mid] == cls.crc_extra, (d.__name__, cls.msgname)
    for mid, cls in common.mavlink_map.items():
        assert mavlink.mavlink_map[mid].fieldnames == cls.fieldnames, cls.msgname


def _ardupilot_stream(n_rounds: int) -> list[bytes]:
    """What an ArduCopter sends a companion, in miniature: per round a HEARTBEAT (autopilot
    ARDUPILOTMEGA), ATTITUDE, and ArduPilot-only AHRS, MEMINFO, HWSTATUS and EKF_STATUS_REPORT
    — one sequence-numbered stream from (1, 1)."""
    mav = apm.MAVLink(None, 1, 1)
    out = []
    for r in range(n_rounds):
        msgs = [
            apm.MAVLink_heartbeat_message(apm.MAV_TYPE_QUADROTOR, apm.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                          apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5,
                                          apm.MAV_STATE_STANDBY, 3),
            apm.MAVLink_attitude_message(100 * r, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0),
            apm.MAVLink_ahrs_message(0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.2),
            apm.MAVLink_meminfo_message(4000, 65000),
            apm.MAVLink_hwstatus_message(5000, 0),
            apm.MAVLink_ekf_status_report_message(0x1FF, 0.1, 0.1, 0.1, 0.1, 0.0),
        ]
        for m in msgs:
            mav.seq = len(out) & 0xFF  # pack() alone does not advance it
            out.append(bytes(m.pack(mav)))
    return out


def test_an_ardupilot_stream_has_no_lost_packets():
    link = MavlinkLink(LinkConfig(url="udpin:127.0.0.1:0", heartbeat_timeout_s=5.0))
    link.open()
    try:
        packets = _ardupilot_stream(15)  # 90 packets, 60 of them outside common
        assert sum(apm.MAVLink_meminfo_message.id == p[7] for p in packets) == 15
        peer = UdpPeer(link.local_address)
        for p in packets:
            peer.send(p)
            time.sleep(0.0005)
        peer.close()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and link.health().parser.packets_ok < len(packets):
            time.sleep(0.01)
        h = link.health()
        assert h.parser.packets_ok == len(packets)
        assert h.parser.unparsed_bytes == 0 and h.parser.bad_crc == 0
        st = h.sequence[(1, 1)]
        assert (st.received, st.lost, st.duplicates, st.reordered) == (len(packets), 0, 0, 0)
        assert h.sequence_total.lost == 0
        assert link.is_ardupilot  # the HEARTBEAT decoded and was taken as the autopilot's
    finally:
        link.close()


def test_signatures_are_compared_in_constant_time():
    src = inspect.getsource(link_parser.SignatureVerifier.check)
    assert "hmac.compare_digest(" in src and "!=" not in src
