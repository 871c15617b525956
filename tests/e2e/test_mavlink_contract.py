"""Kestrel's own MAVLink conventions are defined once (``mavlink_contract``) and both sides use
that definition: the bridge answers what the contract encodes, the agent's link sends it, and
what crosses a real UDP link between them (seen by a tap on a proxy, parsed by plain pymavlink)
is what the contract says."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import threading

import pytest
from pymavlink.dialects.v20 import common as mavlink

import agent.link as agent_link
import mavlink_contract as mc
import sim_bridge.autopilot.commander as bridge_commander
import sim_bridge.config as bridge_config
import sim_bridge.mavlink_io.codec as bridge_codec
import sim_bridge.mavlink_io.frames as bridge_frames
from agent.link import (ClockMode, FlightMode, LandedState, LinkConfig, StartState, Stream,
                        VelocitySetpoint)
from agent.link.mavlink_link import MavlinkLink
from mavlink_contract.frames import FrameEncoding, FrameStream, FrameUrl
from mission.udp_proxy import Impairment, UdpProxy
from sim_bridge.autopilot.params import PARAM_SPECS, ParamType
from sim_bridge.mavlink_io.commands import execute
from sim_bridge.simulation import Simulation, SimulationConfig
from tests.gcs import ROOT, BridgeProcess

NAN = float("nan")


def _same_params(a, b) -> bool:
    return len(a) == len(b) and all((x != x and y != y) or x == y for x, y in zip(a, b))


# --------------------------------------------------------------------------- one definition
def test_both_sides_use_the_contracts_definitions():
    assert agent_link.StartState is mc.StartState is bridge_commander.StartState
    assert agent_link.ClockMode is mc.ClockMode is bridge_config.ClockMode
    assert agent_link.CommandResult is mc.CommandResult is bridge_commander.CommandResult
    assert agent_link.LandedState is mc.LandedState
    assert bridge_frames.FrameStream is FrameStream and bridge_frames.FrameEncoding is FrameEncoding
    assert bridge_frames.CHUNK_BYTES == mc.CHUNK_BYTES == 253
    assert bridge_codec.load_signing_key is mc.load_signing_key
    assert ParamType is mc.ParamType
    assert [s.wire for s in Stream] == list(FrameStream)
    assert [s.camera_id for s in Stream] == [1, 2]
    assert mc.SIM_RESET_COMMAND == mavlink.MAV_CMD_USER_1 == 31010
    assert [(s.name, int(s)) for s in StartState] == [
        ("GROUND", 0), ("HOVER_HOLD", 1), ("HOVER_OFFBOARD", 2)]


@pytest.mark.parametrize("cls, mav_enum", [
    (mc.CommandResult, "MAV_RESULT"), (mc.Severity, "MAV_SEVERITY"),
    (mc.LandedState, "MAV_LANDED_STATE"), (mc.SystemStatus, "MAV_STATE"),
    (mc.AutopilotType, "MAV_AUTOPILOT"), (mc.ParamType, "MAV_PARAM_TYPE")])
def test_typed_mavlink_enums_are_the_dialects_tables(cls, mav_enum):
    table = {e.name[len(mav_enum) + 1:]: v for v, e in mavlink.enums[mav_enum].items()
             if not e.name.endswith("_ENUM_END")}
    assert table and {k: int(cls[k]) for k in table} == table
    extra = {m.name for m in cls} - set(table)
    assert extra <= {"CANCELLED", "COMMAND_UNSUPPORTED_MAV_FRAME", "UNKNOWN"}


def test_the_contracts_dialect_numbers_are_pymavlinks():
    assert mc.SIM_RESET_COMMAND == mavlink.MAV_CMD_USER_1
    assert mc.STEP_END_MSG_ID == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
    assert mc.STEP_REQUEST_MSG_ID == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
    assert mc.CHUNK_BYTES == mavlink.MAVLink_encapsulated_data_message.lengths[1]
    assert FrameEncoding.PNG16.handshake_type == mavlink.MAVLINK_DATA_STREAM_IMG_PNG
    assert FrameEncoding.JPEG.handshake_type == mavlink.MAVLINK_DATA_STREAM_IMG_JPEG


def test_the_contract_imports_no_side_and_no_pymavlink():
    """Imported alone (a fresh interpreter) the package brings in neither side nor pymavlink's
    generated dialect, so the bridge's MAVLink-free simulation can use it."""
    code = ("import json, sys; import mavlink_contract; print(json.dumps(sorted(m for m in "
            "sys.modules if m.startswith(('pymavlink', 'agent', 'sim_bridge', 'mission')))))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1]) == []


def test_the_bridge_publishes_exactly_the_contracts_ks_params_with_their_units():
    bridge_ks = {s.name: s for s in PARAM_SPECS if s.name.startswith("KS_")}
    assert set(bridge_ks) == {p.name for p in mc.KS_PARAMS}
    for p in mc.KS_PARAMS:
        assert bridge_ks[p.name].unit == p.unit, p.name
        assert len(p.name) <= 16


# --------------------------------------------------------------------------- sim reset params
@pytest.mark.parametrize("seed, start, episode", [
    (None, StartState.GROUND, None), (0, StartState.HOVER_HOLD, 3),
    (mc.MAX_SEED, StartState.HOVER_OFFBOARD, 0), (12345, 1, None)])
def test_sim_reset_params_decode_to_what_was_encoded(seed, start, episode):
    p = mc.encode_sim_reset(seed, start, episode)
    assert len(p) == 7 and all(math.isnan(v) for v in p[3:])
    got = mc.decode_sim_reset(p)
    assert got == (seed, StartState(start), episode, None) and got.start is StartState(start)


def test_sim_reset_defaults_and_refusals_are_the_documented_ones():
    assert mc.decode_sim_reset([NAN] * 7) == (None, mc.DEFAULT_START_STATE, None, None)
    assert mc.DEFAULT_START_STATE is StartState.HOVER_HOLD
    assert mc.decode_sim_reset([-1.0, 0.0, NAN, NAN, NAN, NAN, NAN]).seed is None
    for p, text in (([1.5, 1, NAN], "seed must be an integer"),
                    ([2.0 ** 31, 1, NAN], "seed must be an integer"),
                    ([math.inf, 1, NAN], "seed must be an integer"),
                    ([1, 3, NAN], "unknown start state 3"),
                    ([1, -math.inf, NAN], "unknown start state"),
                    ([1, 1, math.inf], "episode must be finite")):
        with pytest.raises(mc.SimResetParamError, match=text):
            mc.decode_sim_reset(p + [NAN] * 4)
    for kw in (dict(seed=-1), dict(seed=mc.MAX_SEED + 1), dict(seed=2.0), dict(seed="3"),
               dict(start=7), dict(episode=-2)):
        with pytest.raises(ValueError):
            mc.encode_sim_reset(**kw)


def test_the_bridges_command_handler_answers_the_contracts_reset_command():
    sim = Simulation(SimulationConfig(world="empty", seed=0))
    reply = execute(sim, None, mc.SIM_RESET_COMMAND,
                    list(mc.encode_sim_reset(9, StartState.HOVER_OFFBOARD)))
    assert reply.was_reset and reply.outcome.result is mc.CommandResult.ACCEPTED
    assert reply.outcome.result_param2 == 9
    assert sim.commander.mode.name == "OFFBOARD" and sim.commander.armed
    denied = execute(sim, None, mc.SIM_RESET_COMMAND, [1.0, 5.0] + [NAN] * 5)
    assert denied.outcome.result is mc.CommandResult.DENIED and not denied.was_reset
    assert denied.outcome.text == "Sim reset: unknown start state 5"


# --------------------------------------------------------------------------- frame URLs
@pytest.mark.parametrize("stream, scale", [(FrameStream.DEPTH, 0.005), (FrameStream.DEPTH, None),
                                           (FrameStream.RGB, None)])
def test_a_frame_url_built_by_the_contract_parses_back(stream, scale):
    data = bytes(range(256)) * 5
    u = FrameUrl.of(stream, 41, 84, 60, data, scale)
    url = mc.build_frame_url(u)
    assert url.startswith(mc.FRAME_URL_PREFIX) and len(url) <= 205 and url.isascii()
    back = mc.parse_frame_url(url)
    assert back == u and back.size_bytes == len(data) and back.packets == 6
    assert back.encoding is stream.encoding
    expected_m = scale if scale is not None else (mc.DEPTH_SCALE_M if stream is FrameStream.DEPTH
                                                  else 1.0)
    assert back.metres_per_unit == expected_m
    assert bridge_frames.frame_url(stream, 41, stream.encoding, 84, 60, data, scale) == url


@pytest.mark.parametrize("url", [
    "kestrel:frame?stream=depth&index=1&enc=jpeg&w=8&h=8&size=9&crc=00000001",  # wrong enc
    "kestrel:frame?stream=ir&index=1&enc=png16&w=8&h=8&size=9&crc=00000001",
    "kestrel:frame?stream=rgb&index=-1&enc=jpeg&w=8&h=8&size=9&crc=00000001",
    "kestrel:frame?stream=rgb&index=1&enc=jpeg&w=8&h=8&size=9&crc=1",
    "kestrel:frame?stream=rgb&index=1&enc=jpeg&w=8&h=8&size=0&crc=00000001",
    "kestrel:frame?stream=rgb&index=1&enc=jpeg&w=8&h=8&crc=00000001",
    "kestrel:frame?stream=rgb&index=1&enc=jpeg&w=8&h=8&size=9&crc=00000001&scale=0",
    "kestrel:frame?stream=rgb&index&enc=jpeg&w=8&h=8&size=9&crc=00000001",
    "other:frame?stream=rgb&index=1&enc=jpeg&w=8&h=8&size=9&crc=00000001",
])
def test_malformed_frame_urls_are_refused(url):
    assert mc.parse_frame_url(url) is None


# --------------------------------------------------------------------------- signing keys
def test_one_signing_key_reader_for_both_sides(tmp_path):
    key = bytes(range(32))
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "hex").write_text(key.hex() + "\n")
    (tmp_path / "short").write_bytes(key[:31])
    assert mc.load_signing_key(tmp_path / "raw") == key
    assert LinkConfig(signing_key_path=str(tmp_path / "hex")).load_signing_key() == key
    for bad in ("short", "missing"):
        with pytest.raises(mc.SigningKeyError, match=bad):
            LinkConfig(signing_key_path=str(tmp_path / bad)).load_signing_key()


# --------------------------------------------------------------------------- over real UDP
class _Tap:
    """Every datagram through the proxy, parsed by plain pymavlink (independent of agent.link):
    (direction, [messages]) in arrival order."""

    def __init__(self) -> None:
        self.parsers = {d: mavlink.MAVLink(None) for d in ("up", "down")}
        for p in self.parsers.values():
            p.robust_parsing = True
        self.datagrams: list[tuple[str, list]] = []
        self.lock = threading.Lock()

    def __call__(self, direction: str, data: bytes) -> None:
        msgs = self.parsers[direction].parse_buffer(data) or []
        with self.lock:
            self.datagrams.append((direction, msgs))

    def mark(self) -> int:
        with self.lock:
            return len(self.datagrams)

    def since(self, n: int, direction: str) -> list[list]:
        with self.lock:
            return [m for d, m in self.datagrams[n:] if d == direction]


@pytest.fixture(scope="module")
def tapped_link():
    """A lockstep bridge (empty world), a tapping proxy in front of it and the agent's link."""
    bridge = BridgeProcess("--world", "empty", "--clock", "lockstep", "--seed", "4")
    tap = _Tap()
    proxy = UdpProxy(("127.0.0.1", 0), ("127.0.0.1", bridge.port), Impairment(), Impairment(),
                     tap=tap).start()
    link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{proxy.listen_port}",
                                    clock=ClockMode.LOCKSTEP, step_timeout_s=5.0))
    try:
        try:
            link.connect(timeout_s=60.0)
        except Exception as exc:
            raise bridge.start_error(f"was not heard through the proxy ({exc})") from exc
        yield link, tap
    finally:
        link.close()
        proxy.close()
        bridge.stop()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("start, mode, armed, landed", [
    (StartState.HOVER_OFFBOARD, FlightMode.OFFBOARD, True, LandedState.IN_AIR),
    (StartState.GROUND, FlightMode.HOLD, False, LandedState.ON_GROUND),
    (StartState.HOVER_HOLD, FlightMode.HOLD, True, LandedState.IN_AIR),
])
def test_a_start_state_sent_by_the_agent_lands_as_that_state_on_the_bridge(
        tapped_link, start, mode, armed, landed):
    link, tap = tapped_link
    n = tap.mark()
    obs = link.sim_reset(seed=21 + int(start), start_state=start)
    up = [m for msgs in tap.since(n, "up") for m in msgs if m.get_type() == "COMMAND_LONG"]
    assert up and all(m.command == mc.SIM_RESET_COMMAND for m in up)
    sent = (up[0].param1, up[0].param2, up[0].param3, up[0].param4, up[0].param5,
            up[0].param6, up[0].param7)
    assert _same_params(sent, mc.encode_sim_reset(21 + int(start), start))
    down = [m for msgs in tap.since(n, "down") for m in msgs]
    acks = [m for m in down if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(mc.SIM_RESET_COMMAND,
                                                      mavlink.MAV_RESULT_ACCEPTED)]
    assert getattr(acks[0], mc.ACK_SEED_FIELD) == obs.seed == 21 + int(start)
    if start is not StartState.GROUND:
        obs = link.step(VelocitySetpoint())  # one step: the mode and landed state as flown
    t = obs.telemetry
    assert (t.flight_mode, t.armed, t.landed_state) == (mode, armed, landed)


@pytest.mark.timeout(120)
def test_step_replies_end_with_the_contracts_marker_and_carry_contract_frames(tapped_link):
    link, tap = tapped_link
    link.sim_reset(seed=5, start_state=StartState.HOVER_OFFBOARD)
    n = tap.mark()
    results = [link.step(VelocitySetpoint.body(0.5, 0.0, 0.0)) for _ in range(3)]
    replies = [msgs for msgs in tap.since(n, "down")
               if any(m.get_type() == "CAMERA_IMAGE_CAPTURED" for m in msgs)]
    assert len(replies) == 3
    received = [f for r in results for f in r.frames]
    assert len(received) == 6
    for msgs, r in zip(replies, results):
        end = msgs[-1]
        assert end.get_msgId() == mc.STEP_END_MSG_ID and end.get_type() == mc.STEP_END_MESSAGE
        assert end.time_boot_ms / 1000.0 == r.sim_time_s
        for i, m in enumerate(msgs):
            if m.get_type() != "CAMERA_IMAGE_CAPTURED":
                continue
            url = m.file_url if isinstance(m.file_url, str) else m.file_url.decode()
            u = mc.parse_frame_url(url)
            assert u is not None and mc.build_frame_url(u) == url
            assert m.camera_id == u.stream.camera_id and m.image_index == u.index
            hs = msgs[i + 1]
            assert (hs.get_type(), hs.type, hs.size, hs.payload, hs.packets) == (
                "DATA_TRANSMISSION_HANDSHAKE", u.encoding.handshake_type, u.size_bytes,
                mc.CHUNK_BYTES, u.packets)
            f = r.frame(Stream(u.stream.url_name))
            assert f is not None
            assert (f.stream.wire, f.index, f.width, f.height, f.encoded_size_bytes, f.crc32) == (
                u.stream, u.index, u.width, u.height, u.size_bytes, u.crc32)


@pytest.mark.timeout(120)
def test_the_bridge_answers_every_contract_ks_param(tapped_link):
    link, _ = tapped_link
    values = {p.name: link.get_param(p.name) for p in mc.KS_PARAMS}
    assert values[mc.KS_STEP_S] == pytest.approx(0.2)
    assert values[mc.KS_CAM_MAX_M] == pytest.approx(20.0)
    assert values[mc.KS_MISSION_MAX] == 500 and isinstance(values[mc.KS_MISSION_MAX], int)
    assert all(math.isfinite(v) for v in values.values())


# ---- parameter encoding (mavlink_contract.param_encoding): PX4 bytewise, ArduPilot C cast ----

def test_param_encoding_bytewise_carries_the_integers_bytes_and_c_cast_its_value():
    import struct

    from mavlink_contract.mav_enums import ParamType
    from mavlink_contract.param_encoding import (int32_from_wire, int32_to_wire, param_from_wire,
                                                 param_to_wire)
    # PX4: INT32 5 travels as the float whose bytes are 05 00 00 00 (a denormal, not 5.0)
    wire = param_to_wire(5, ParamType.INT32, bytewise=True)
    assert struct.pack("<f", wire) == b"\x05\x00\x00\x00" and wire != 5.0
    assert int32_to_wire(5) == wire and int32_from_wire(wire) == 5
    # ArduPilot: the value as a float
    assert param_to_wire(5, ParamType.INT32, bytewise=False) == 5.0
    for ptype, values in ((ParamType.INT8, (-128, 127)), (ParamType.UINT8, (0, 255)),
                          (ParamType.INT16, (-32768, 32767)), (ParamType.UINT16, (0, 65535)),
                          (ParamType.INT32, (-123456789, 2**31 - 1)),
                          (ParamType.UINT32, (0, 2**32 - 1))):
        for v in values:
            raw = struct.pack("<f", param_to_wire(v, ptype, True))
            assert param_from_wire(raw, ptype, True) == v, (ptype, v)
            if abs(v) < 2**24:  # exact as a float
                raw = struct.pack("<f", param_to_wire(v, ptype, False))
                assert param_from_wire(raw, ptype, False) == v, (ptype, v)
    # REAL32 is the value in both encodings
    raw = struct.pack("<f", param_to_wire(0.25, ParamType.REAL32, True))
    assert param_from_wire(raw, ParamType.REAL32, True) == 0.25
