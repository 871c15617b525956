"""The bridge: one simulated PX4 vehicle behind MAVLink endpoints.

It owns the vehicle (JSBSim + controller), the commander (modes and rules), the world, the
camera and the endpoints, and runs one of two loops:

- real time: simulated time follows wall time × speed; telemetry streams at its intervals;
- lockstep: each SET_POSITION_TARGET_LOCAL_NED advances ``KS_STEP_S`` and is answered by a step
  reply ending with SYSTEM_TIME (docs/mavlink.md, "Clocks and lockstep").
"""

from __future__ import annotations

import math
import select
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot.commander import (
    FORCE_MAGIC,
    CommandOutcome,
    CommandResult,
    Commander,
    Severity,
    StartState,
    VehicleView,
)
from sim_bridge.autopilot.params import ParamError, ParamStore, decode_value, encode_value
from sim_bridge.autopilot.setpoints import SetpointRejected, decode_setpoint
from sim_bridge.camera import Camera, encode_depth_png, encode_rgb_jpeg
from sim_bridge.controller import Controller
from sim_bridge.config import BridgeConfig, ClockMode
from sim_bridge.mavlink_io import telemetry as tm
from sim_bridge.mavlink_io.codec import AUTOPILOT_COMPID, Codec, load_signing_key
from sim_bridge.mavlink_io.endpoint import Admission, EndpointUrl, UdpEndpoint
from sim_bridge.mavlink_io.frames import CapturePose, FrameEncoding, FrameStream, pack_frame
from sim_bridge.fdm import CG_HEIGHT_ON_GEAR_M
from sim_bridge.vehicle import Vehicle
from sim_bridge.world import World, load_world

MAV_CMD_KESTREL_SIM_RESET = mavlink.MAV_CMD_USER_1
SIM_EPOCH_US = 1_767_225_600_000_000  # 2026-01-01T00:00:00Z: simulated UTC starts here
GROUND_CRASH_DESCENT_M_S = 1.0
GROUND_CRASH_HORIZONTAL_M_S = 0.5
PERSON_ID = 1000

# message id → default interval (simulated seconds) in real time
DEFAULT_INTERVALS_S: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.05,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.05,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.05,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 0.1,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 0.5,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
STEP_REPLY_IDS = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_ALTITUDE,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
)
SPARE_LOAD_WALL_S = 0.006
"""Real time: the JSBSim instance for the next reset is loaded (≈ 2.7 ms) only when at least
this much wall time is left before the next control update."""
REQUESTABLE_ONCE = (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
STRANGER_NOTICE_WALL_S = 10.0
"""At most one STATUSTEXT per this many wall seconds says that a stranger's MAVLink (not the
endpoint's partner) was ignored."""
STATUSTEXT_THROTTLE_S = 1.0
"""Throttled STATUSTEXTs (setpoint rejected, unknown parameter, frame too large): at most one
per this many *simulated* seconds, so that in lockstep what a reply holds does not depend on
the client's pace."""


@dataclass
class BridgeStats:
    """Counters of what the bridge received and did (printed on exit)."""

    packets_in: int = 0
    bad_data: int = 0
    signing_rejected: int = 0
    setpoints: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    ignored: int = 0
    steps: int = 0
    step_busy_s: float = 0.0
    """Lockstep: wall time from a setpoint to its step reply being ready to send (physics,
    render, encoding, packing), s; step_busy_s / steps is the bridge's own share of a step."""
    frames_sent: int = 0
    frames_too_large: int = 0
    """Frames not sent because their datagram would exceed 65,507 bytes (a smaller camera
    resolution or JPEG quality fixes it)."""
    collisions: int = 0
    resets: int = 0
    partners: int = 0
    """Clients that became an endpoint's partner (udpin: the first sender of valid MAVLink,
    or the next one after the partner's silence or closed port)."""
    partners_closed: int = 0
    """Partners given up because their (loopback) port was found closed."""
    stranger_datagrams: int = 0
    """Datagrams from senders other than the endpoint's partner: dropped unread."""
    handler_errors: int = 0
    """Messages whose handler raised (a bug; the message is dropped, the bridge goes on)."""
    rejections_by_reason: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


def _discard_partial(parser) -> bool:
    """Drop bytes a datagram left in ``parser`` (the start of a packet that never ended), so
    that they cannot swallow the next datagram's packets. True if anything was dropped."""
    leftover = len(parser.buf) - parser.buf_index
    if leftover <= 0:
        return False
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False
    return True


def _valid(msg, signing: bool) -> bool:
    """A message that may make its sender a partner: a known id, CRC checked, and (signing
    on) correctly signed."""
    mtype = msg.get_type()
    if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
        return False
    return not signing or bool(msg.get_signed())


def reply_datagrams(parts: list[bytes]) -> list[bytes]:
    """The UDP datagrams of a step reply whose parts (events and telemetry, each frame's
    datagram, SYSTEM_TIME) are ``parts``: all in one when they fit 65,507 bytes, else each
    part on its own (a frame never spans datagrams; each part fits by construction)."""
    if sum(len(p) for p in parts) <= UdpEndpoint.MAX_DATAGRAM:
        return [b"".join(parts)]
    return list(parts)


def episode_seed(base_seed: int, episode: int) -> int:
    """World seed of episode ``episode`` in the sequence that starts at ``base_seed``."""
    return (base_seed * 1_000_003 + episode * 7_919 + 1) & 0x7FFFFFFF


class Bridge:
    """One simulated vehicle behind MAVLink. Use :meth:`run` (blocking) or :meth:`start`."""

    def __init__(self, config: BridgeConfig) -> None:
        self.config = config
        key = load_signing_key(config.signing_key_path) if config.signing_key_path else None
        self.codec = Codec(config.sysid, key)
        urls = [EndpointUrl.parse(u) for u in config.mavlink_urls]
        # real-time traffic goes in datagrams of at most max_datagram_bytes (per endpoint);
        # only the lockstep step reply is sent whole (see _send_step_reply)
        self.endpoints = [UdpEndpoint(u, config.max_datagram_bytes, config.partner_timeout_s)
                          for u in urls]
        self.parsers = [self.codec.parser() for _ in self.endpoints]
        self.params = ParamStore(config.params)
        self.commander = Commander(self.params)
        self.stats = BridgeStats()
        self.battery = tm.Battery()
        self.camera = Camera(config.camera)
        self.vehicle = Vehicle()
        self.world = World(load_world(config.world, config.seed), config.seed)
        self.episode = 0
        self.time_s = 0.0
        """The simulated clock, s since the bridge started: every timestamp on the wire comes
        from it; advanced only by control updates, never reset (a sim reset takes no time)."""
        self.intervals_s = dict(DEFAULT_INTERVALS_S)
        self._last_sent_s: dict[int, float] = {}
        self._frame_index = {FrameStream.DEPTH: 0, FrameStream.RGB: 0}
        self._last_frame_s = -math.inf
        self._last_heartbeat_wall = -math.inf
        self._last_statustext_s = -math.inf  # simulated time of the last throttled STATUSTEXT
        self._last_stranger_notice_wall = -math.inf
        self._collision_id: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._steps_requested = 0
        self._after_ack = None  # sent right after the COMMAND_ACK (requested messages, step reply)
        self._reply_ready_t = 0.0  # perf_counter() when the last step reply was built
        self.params.set("KS_CAM_MAX_M", config.camera.max_depth_m, force=True)
        # PX4's geofence is a circle around home: the circle around the world's square bounds,
        # so that nothing inside the square (or its fence) counts as a breach.
        half = self.world.spec.bounds_half_extent_m or 0.0
        self.params.set("GF_MAX_HOR_DIST", min(half * math.sqrt(2.0), 10000.0), force=True)
        self._apply_params()
        start = StartState.HOVER_HOLD if config.start_airborne else StartState.GROUND
        self._reset_vehicle(start)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile every numba kernel of a step now (seconds on a cold cache), before the
        first heartbeat: a compile inside the loop would stall heartbeats and the first step
        (measured on a fresh clone: 1.1 s for the first step without this). Side-effect free:
        queries only, a throwaway controller, frames rendered but not sent."""
        Controller().update(self.vehicle.kinematics())
        s = self.vehicle.state
        self.world.warm_up()
        if self.config.camera_enabled:
            frame = self.camera.render(self.world, s.position_ned_m, s.quaternion_wxyz)
            encode_depth_png(frame.depth_m, self.config.camera.max_depth_m,
                             self.config.camera.depth_unit_m)

    # ------------------------------------------------------------------ setup
    def _apply_params(self) -> None:
        """Map PX4 parameters onto the controller configuration."""
        p = self.params
        self.vehicle.set_config(self.vehicle.config.replace(
            xy_vel_max_m_s=p["MPC_XY_VEL_MAX"],
            z_vel_max_up_m_s=p["MPC_Z_VEL_MAX_UP"],
            z_vel_max_dn_m_s=p["MPC_Z_VEL_MAX_DN"],
            tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]),
            yaw_rate_max_rad_s=math.radians(p["MPC_YAWRAUTO_MAX"]),
        ))

    def _reset_vehicle(self, start: StartState) -> None:
        start_pose = self.world.start
        pos = tuple(float(v) for v in start_pose.position_ned_m)
        yaw = float(start_pose.yaw_rad)
        airborne = start is not StartState.GROUND
        if not airborne:
            pos = (pos[0], pos[1], 0.0)
        self.vehicle.reset(pos, yaw, airborne=airborne)
        self._collision_id = None
        self.commander.reset(start, self._view())

    # ------------------------------------------------------------------- view
    def _view(self) -> VehicleView:
        k = self.vehicle.kinematics()
        return VehicleView(
            time_s=self.time_s,
            position_ned_m=(k[0], k[1], k[2]),
            velocity_ned_m_s=(k[3], k[4], k[5]),
            yaw_rad=k[8],
            landed=bool(self.vehicle.landed),
        )

    # -------------------------------------------------------------------- I/O
    def _send(self, data: bytes) -> None:
        """Send whole MAVLink packets to every endpoint, packed into datagrams within each
        endpoint's ``max_datagram_bytes`` (a frame may span datagrams, a packet never)."""
        for ep in self.endpoints:
            ep.send(data)

    def _send_msgs(self, msgs, encoder=None) -> None:
        if msgs:
            self._send(b"".join(self.codec.pack(m, encoder) for m in msgs))

    def _statustext(self, severity: int, text: str, *, throttle: bool = False) -> None:
        """Send a STATUSTEXT; ``throttle``: at most one per STATUSTEXT_THROTTLE_S of simulated
        time (never wall time: a lockstep reply must not depend on the client's pace)."""
        if throttle:
            if self.time_s - self._last_statustext_s < STATUSTEXT_THROTTLE_S:
                return
            self._last_statustext_s = self.time_s
        self._send_msgs([tm.statustext(severity, text)])

    def _heartbeats(self) -> bytes:
        airborne = not self.vehicle.landed
        return self.codec.pack(tm.heartbeat(self.commander, airborne)) + self.codec.pack(
            tm.camera_heartbeat(), self.codec.camera
        )

    def _flush_events(self) -> None:
        """STATUSTEXTs the commander produced, and a heartbeat right after any state change."""
        cmd = self.commander
        if cmd.events:
            self._send_msgs([tm.statustext(int(sev), text) for sev, text in cmd.events])
            cmd.events.clear()
        if cmd.changed:
            cmd.changed = False
            self._send(self.codec.pack(tm.heartbeat(cmd, not self.vehicle.landed)))

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input and handle everything that arrived."""
        socks = [ep.sock for ep in self.endpoints]
        try:
            ready, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return
        signing = self.codec.signing_key is not None
        for i, ep in enumerate(self.endpoints):
            if ep.sock not in ready:
                continue
            now_wall = time.monotonic()
            for n, (datagram, sender) in enumerate(ep.receive()):
                if n & 63 == 63:
                    self._wall_heartbeat()  # a long backlog (a flood) does not stop heartbeats
                role = ep.sender_role(sender, now_wall)
                if role is Admission.STRANGER:  # dropped unread: a flood costs no parsing
                    self._stranger(sender, now_wall)
                    continue
                parser = self.parsers[i]
                try:
                    msgs = parser.parse_buffer(datagram) or []
                except Exception:  # noqa: BLE001 - a parser error must never stop the bridge
                    msgs = []
                    self.stats.bad_data += 1
                    self.parsers[i] = parser = self.codec.parser()
                if _discard_partial(parser):
                    self.stats.bad_data += 1  # a packet never spans UDP datagrams
                # pymavlink cannot check the CRC of unknown message ids (no CRC_EXTRA), so only
                # known, CRC-checked (with signing: correctly signed) messages count as valid
                if any(_valid(m, signing) for m in msgs):
                    if role is Admission.CANDIDATE:
                        ep.latch(sender, now_wall)
                        self.stats.partners += 1
                        self.stats.partners_closed = sum(e.partners_closed for e in self.endpoints)
                        self._last_heartbeat_wall = -math.inf  # a heartbeat for it at once
                    else:
                        ep.heard(now_wall)
                elif role is Admission.CANDIDATE:  # garbage makes no partner: counted only
                    msgs = [m for m in msgs if m.get_type() == "BAD_DATA"]
                for msg in msgs:
                    self._handle(msg)

    def _stranger(self, sender, now_wall: float) -> None:
        """A datagram from someone who is not the endpoint's partner, dropped unread: counted,
        and a STATUSTEXT (at most every STRANGER_NOTICE_WALL_S) tells the partners."""
        self.stats.stranger_datagrams += 1
        if now_wall - self._last_stranger_notice_wall >= STRANGER_NOTICE_WALL_S:
            self._last_stranger_notice_wall = now_wall
            self._send_msgs([tm.statustext(int(Severity.WARNING),
                                           f"Ignored datagrams from {sender[0]}:{sender[1]}")])

    # ---------------------------------------------------------------- dispatch
    def _handle(self, msg) -> None:
        self.stats.packets_in += 1
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "ignat" in reason.lower() or "unsigned" in reason.lower():
                self.stats.signing_rejected += 1
            else:
                self.stats.bad_data += 1
            return
        if self.codec.signing_key is not None and msg.get_signed() is False:
            self.stats.signing_rejected += 1
            return
        handler = self._handlers.get(mtype)
        if handler is None:
            self.stats.ignored += 1
            return
        try:
            handler(self, msg)
        except Exception:  # noqa: BLE001 - nothing a client sends may stop the bridge
            self.stats.handler_errors += 1

    def _for_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.config.sysid) and tc in (0, AUTOPILOT_COMPID)

    def _on_command_long(self, msg) -> None:
        if not self._for_me(msg):
            self.stats.ignored += 1
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(msg, msg.command, params)

    def _on_command_int(self, msg) -> None:
        if not self._for_me(msg):
            self.stats.ignored += 1
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        self._command(msg, msg.command, params)

    def _command(self, msg, command: int, p: list[float]) -> None:
        self.stats.commands += 1
        try:
            outcome = self._execute(command, p)
        except Exception as exc:  # noqa: BLE001 - a failing command must be answered, not crash
            outcome = CommandOutcome(CommandResult.FAILED, f"Command {command} failed: {exc}"[:50])
        if outcome.result is CommandResult.UNSUPPORTED:
            self.stats.commands_unsupported += 1
        ack = mavlink.MAVLink_command_ack_message(
            command, int(outcome.result), 0, outcome.result_param2,
            msg.get_srcSystem(), msg.get_srcComponent(),
        )
        out = [self.codec.pack(ack)]
        if outcome.text:
            sev = Severity.INFO if outcome.result is CommandResult.ACCEPTED else Severity.WARNING
            out.append(self.codec.pack(tm.statustext(int(sev), outcome.text)))
        self._send(b"".join(out))
        self._flush_events()
        after, self._after_ack = self._after_ack, None
        if after is not None:
            after()

    def _execute(self, command: int, p: list[float]) -> CommandOutcome:
        view = self._view()
        cmd = self.commander
        finite = [v == v for v in p]
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if not finite[0] or p[0] not in (0.0, 1.0):
                return CommandOutcome(CommandResult.DENIED, "Arm/disarm: param1 must be 0 or 1")
            force = finite[1] and int(p[1]) == FORCE_MAGIC
            return cmd.arm(p[0] == 1.0, force, view)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt = p[6] - tm.HOME_ALT_AMSL_M if finite[6] else math.nan
            return cmd.takeoff(alt, view)
        if command == mavlink.MAV_CMD_NAV_LAND:
            return cmd.land(view)
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return cmd.return_to_launch(view)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return cmd.set_mode(p[0], p[1], p[2], view)
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(p[0])
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._after_ack = lambda: self._send_msgs([tm.autopilot_version(self.config.sysid)])
            return CommandOutcome(CommandResult.ACCEPTED)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(p[0], p[1])
        if command == MAV_CMD_KESTREL_SIM_RESET:
            return self._sim_reset(p)
        return CommandOutcome(CommandResult.UNSUPPORTED)

    def _request_message(self, msg_id: float) -> CommandOutcome:
        if msg_id != msg_id or msg_id < 0:
            return CommandOutcome(CommandResult.DENIED, "Request message: invalid id")
        mid = int(msg_id)
        if mid in REQUESTABLE_ONCE or mid in DEFAULT_INTERVALS_S:
            self._after_ack = lambda: self._send_msgs([self._build(mid)])
            return CommandOutcome(CommandResult.ACCEPTED)
        return CommandOutcome(CommandResult.UNSUPPORTED)

    def _set_interval(self, msg_id: float, interval_us: float) -> CommandOutcome:
        if msg_id != msg_id or interval_us != interval_us or not math.isfinite(interval_us):
            return CommandOutcome(CommandResult.DENIED, "Message interval: invalid params")
        mid = int(msg_id)
        if mid not in DEFAULT_INTERVALS_S:
            return CommandOutcome(CommandResult.UNSUPPORTED)
        if interval_us == -1:
            self.intervals_s[mid] = math.inf
        elif interval_us == 0:
            self.intervals_s[mid] = DEFAULT_INTERVALS_S[mid]
        elif interval_us < 0:
            return CommandOutcome(CommandResult.DENIED, "Message interval: negative")
        else:
            self.intervals_s[mid] = max(interval_us * 1e-6, 0.005)
        return CommandOutcome(CommandResult.ACCEPTED)

    def _sim_reset(self, p: list[float]) -> CommandOutcome:
        seed_p, start_p, episode_p = p[0], p[1], p[2]
        if seed_p == seed_p and seed_p >= 0:
            if seed_p != int(seed_p) or seed_p > 0x7FFFFFFF:
                return CommandOutcome(CommandResult.DENIED, "Sim reset: seed must be an integer")
            seed = int(seed_p)
        else:
            seed = episode_seed(self.config.seed, self.episode + 1)
        start_code = 1 if start_p != start_p else int(start_p)
        try:
            start = StartState(start_code)
        except ValueError:
            return CommandOutcome(CommandResult.DENIED, f"Sim reset: unknown start state {start_code}")
        self.episode = int(episode_p) if episode_p == episode_p else self.episode + 1
        self.reset_episode(seed, start)
        self._after_ack = self._send_step_reply
        return CommandOutcome(CommandResult.ACCEPTED, None, seed)

    def reset_episode(self, seed: int, start: StartState = StartState.HOVER_HOLD) -> None:
        """Rebuild the world for ``seed`` and put the vehicle in ``start``."""
        self.world.reset(seed)
        self._reset_vehicle(start)
        self.stats.resets += 1

    def _on_setpoint(self, msg) -> None:
        if not self._for_me(msg):
            self.stats.ignored += 1
            return
        self.stats.setpoints += 1
        view = self._view()
        try:
            sp = decode_setpoint(msg, self.commander.limits(), view.position_ned_m, view.yaw_rad)
        except SetpointRejected as exc:
            self.stats.setpoints_rejected += 1
            key = exc.reason.name
            self.stats.rejections_by_reason[key] = self.stats.rejections_by_reason.get(key, 0) + 1
            self._statustext(int(Severity.WARNING), f"Setpoint rejected: {exc.reason.value}", throttle=True)
        else:
            self.commander.on_setpoint(sp, self.time_s)
        if self.config.clock is ClockMode.LOCKSTEP:
            self._steps_requested += 1

    def _on_param_request_list(self, msg) -> None:
        if not self._for_me(msg):
            return
        self._send_msgs([self._param_value(name) for name in self.params.names()])

    def _on_param_request_read(self, msg) -> None:
        if not self._for_me(msg):
            return
        name = msg.param_id if msg.param_index < 0 else self.params.name_at(msg.param_index)
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = (name or "").rstrip("\0")
        if name not in self.params.names():
            self._statustext(int(Severity.WARNING), f"Unknown parameter {name[:30]}", throttle=True)
            return
        self._send_msgs([self._param_value(name)])

    def _on_param_set(self, msg) -> None:
        if not self._for_me(msg):
            return
        name = msg.param_id.rstrip("\0") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\0")
        if name not in self.params.names():
            self._statustext(int(Severity.WARNING), f"Param set: unknown {name[:30]}")
            return
        spec = self.params.spec(name)
        try:
            if int(msg.param_type) != int(spec.type):
                raise ParamError(f"{name}: wrong type {msg.param_type}")
            self.params.set(name, decode_value(spec, msg.param_value))
        except ParamError as exc:
            self._statustext(int(Severity.WARNING), f"Param set: {exc}"[:50])
        else:
            self._apply_params()
        self._send_msgs([self._param_value(name)])

    def _param_value(self, name: str):
        spec = self.params.spec(name)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), encode_value(spec, self.params[name]), int(spec.type),
            len(self.params), self.params.index_of(name),
        )

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with the simulated clock in ns, in both clocks
            now_ns = max(1, int(round(self.time_s * 1e9)))  # (tc1 0 would be a request)
            self._send_msgs([mavlink.MAVLink_timesync_message(now_ns, msg.ts1)])

    def _on_mission_request_list(self, msg) -> None:
        if self._for_me(msg):
            self._send_msgs([mavlink.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0))])

    def _on_quiet(self, msg) -> None:
        """Messages that need no answer (heartbeats of peers, legacy stream requests)."""

    _handlers = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "TIMESYNC": _on_timesync,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "HEARTBEAT": _on_quiet,
        "REQUEST_DATA_STREAM": _on_quiet,
        "SYSTEM_TIME": _on_quiet,
    }

    # ------------------------------------------------------------- simulation
    def advance(self, duration_s: float) -> None:
        """Advance the simulation by ``duration_s`` in control updates of 1/control_rate_hz."""
        dt = 1.0 / self.config.control_rate_hz
        n = max(1, int(round(duration_s / dt)))
        for _ in range(n):
            self._control_update(dt)

    def _control_update(self, dt: float) -> None:
        cmd = self.commander
        before = self._view()
        target = cmd.update(before)
        vehicle = self.vehicle
        vehicle.armed = cmd.armed and not cmd.crashed
        vehicle.advance(target, dt)
        self.time_s += dt
        self.battery.update(dt, cmd.armed)
        k = vehicle.kinematics()
        # the world's step and the vehicle's contact (at the CG, NED m) in one call
        crashed = cmd.crashed
        hit = self.world.update(dt, (k[0], k[1], k[2]), k[8],
                                None if crashed else (k[0], k[1], k[2] - CG_HEIGHT_ON_GEAR_M),
                                self.params["KS_COLL_RADIUS"])
        if not crashed:
            self._check_collision(hit, before.velocity_ned_m_s)

    def _check_collision(self, hit, velocity_before_m_s: tuple[float, float, float]) -> None:
        """Obstacles and the person (``hit``: the world's contact at the CG, or None); the
        ground by the speed just before contact."""
        what = None
        if hit is not None:
            self._collision_id = int(hit.id)
            what = hit.name
        elif self.vehicle.on_ground:
            vx, vy, vz = velocity_before_m_s
            if vz > GROUND_CRASH_DESCENT_M_S or math.hypot(vx, vy) > GROUND_CRASH_HORIZONTAL_M_S:
                self._collision_id = 0
                what = f"ground at {vz:.1f} m/s down, {math.hypot(vx, vy):.1f} m/s across"
        if what is not None:
            self.stats.collisions += 1
            self.commander.crash(what)
            self.vehicle.kill()
            self._send_msgs([tm.collision(self._collision_id)])

    # ----------------------------------------------------------------- output
    def _build(self, mid: int):
        """Message ``mid`` now, stamped with the bridge's simulated clock (``time_s``: since
        boot, never reset), not the vehicle's (which restarts at every sim reset)."""
        s = self.vehicle.state
        t = self.time_s
        cmd = self.commander
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return tm.attitude(s, t)
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return tm.attitude_quaternion(s, t)
        if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return tm.local_position_ned(s, t)
        if mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return tm.global_position_int(s, t)
        if mid == mavlink.MAVLINK_MSG_ID_ALTITUDE:
            return tm.altitude(s, t)
        if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return tm.extended_sys_state(cmd)
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return tm.sys_status(cmd, self.battery, cmd.prearm_ok(self._view()) is None)
        if mid == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            return tm.gps_raw_int(s, t)
        if mid == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            return tm.battery_status(self.battery, cmd.armed)
        if mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return tm.home_position(t)
        if mid == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            return tm.system_time(t, SIM_EPOCH_US)
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return tm.autopilot_version(self.config.sysid)
        raise KeyError(mid)

    def _capture_pose(self) -> CapturePose:
        s = self.vehicle.state
        return CapturePose(
            time_boot_ms=int(round(self.time_s * 1000)),
            time_utc_us=SIM_EPOCH_US + int(round(self.time_s * 1e6)),
            lat_e7=int(round(s.lat_deg * 1e7)),
            lon_e7=int(round(s.lon_deg * 1e7)),
            alt_mm=int(round(s.alt_amsl_m * 1000)),
            relative_alt_mm=int(round(-float(s.position_ned_m[2]) * 1000)),
            quaternion_wxyz=tuple(s.quaternion_wxyz.tolist()),
        )

    def frames(self) -> list[bytes]:
        """Render and pack the depth and the RGB frame at the current pose: each frame's
        packets back to back (a lockstep step-reply part; real time packs them into datagrams
        within the endpoint's limit)."""
        s = self.vehicle.state
        pos, q = s.position_ned_m, s.quaternion_wxyz
        pose = self._capture_pose()
        cfg = self.config.camera
        frame = self.camera.render(self.world, pos, q)  # both streams from one pose and scene
        out = [
            self._pack_frame(FrameStream.DEPTH, FrameEncoding.PNG16,
                             encode_depth_png(frame.depth_m, cfg.max_depth_m, cfg.depth_unit_m),
                             cfg.depth_width_px, cfg.depth_height_px, pose, cfg.depth_unit_m, 0),
            self._pack_frame(FrameStream.RGB, FrameEncoding.JPEG,
                             encode_rgb_jpeg(frame.rgb, cfg.jpeg_quality), cfg.rgb_width_px,
                             cfg.rgb_height_px, pose, None, cfg.jpeg_quality),
        ]
        return [d for d in out if d is not None]

    def _pack_frame(self, stream: FrameStream, encoding: FrameEncoding, data: bytes, w: int,
                    h: int, pose: CapturePose, scale_m: float | None,
                    quality: int) -> bytes | None:
        """One frame's packets, or None (counted, and said in a STATUSTEXT) when they cannot
        fit one UDP datagram: a lockstep step reply never splits a frame (docs/mavlink.md)."""
        idx = self._frame_index[stream]
        self._frame_index[stream] = idx + 1
        datagram = pack_frame(self.codec, stream, idx, encoding, w, h, data, pose, scale_m, quality)
        if len(datagram) > UdpEndpoint.MAX_DATAGRAM:
            self.stats.frames_too_large += 1
            self._statustext(int(Severity.WARNING),
                             f"{stream.name} frame {len(datagram) // 1024} KiB > UDP: dropped",
                             throttle=True)
            return None
        self.stats.frames_sent += 1
        return datagram

    def _send_step_reply(self) -> None:
        """The step reply (lockstep, and a sim reset's in either clock): events, telemetry,
        frames, then SYSTEM_TIME (end of step)."""
        self._flush_events()
        # a stream turned off (SET_MESSAGE_INTERVAL −1) is off in the step reply too
        intervals = self.intervals_s
        msgs = [self._build(mid) for mid in STEP_REPLY_IDS if intervals[mid] != math.inf]
        if self.commander.crashed and self._collision_id is not None:
            msgs.insert(0, tm.collision(self._collision_id))
        out = [b"".join(self.codec.pack(m) for m in msgs)]
        if self.config.camera_enabled:
            out.extend(self.frames())
        out.append(self.codec.pack(tm.system_time(self.time_s, SIM_EPOCH_US)))
        self._reply_ready_t = time.perf_counter()
        # Sent once the whole reply is built (a datagram sent earlier wakes the client, which
        # then competes for the cores with the rest of this step: 72.6× incremental vs 74.8×
        # batched), and as one datagram when it fits: each datagram is a wake-up of the client
        # and two context switches (18 interleaved pairs: one datagram faster in 12, median
        # step 1.91 vs 1.96 ms). Frames never span datagrams in a lockstep reply either way.
        # In real time (a sim reset's reply) the endpoints' datagram limit applies, as for all
        # real-time traffic.
        if self.config.clock is not ClockMode.LOCKSTEP:
            self._send(b"".join(out))
            return
        for datagram in reply_datagrams(out):
            for ep in self.endpoints:
                ep.send_whole(datagram)

    def _stream_telemetry(self) -> None:
        due = []
        for mid, interval in self.intervals_s.items():
            if interval == math.inf:
                continue
            last = self._last_sent_s.get(mid, -math.inf)
            if self.time_s - last >= interval - 1e-9:
                self._last_sent_s[mid] = self.time_s
                due.append(self._build(mid))
        if self.commander.crashed and self._collision_id is not None:
            last = self._last_sent_s.get(-1, -math.inf)
            if self.time_s - last >= 1.0:
                self._last_sent_s[-1] = self.time_s
                due.append(tm.collision(self._collision_id))
        self._send_msgs(due)  # before the render: telemetry does not wait for the camera
        rate = self.params["KS_CAM_RATE"]
        if self.config.camera_enabled and rate > 0 and self.time_s - self._last_frame_s >= 1.0 / rate - 1e-9:
            self._last_frame_s = self.time_s
            frames = self.frames()
            if frames:  # both frames packed into datagrams within each endpoint's limit
                self._send(b"".join(frames))

    def _wall_heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_heartbeat_wall >= 1.0:
            self._last_heartbeat_wall = now
            self._send(self._heartbeats())

    # ------------------------------------------------------------------ loops
    def run(self) -> None:
        """Run until :meth:`stop` (or Ctrl-C in the caller)."""
        if self.config.clock is ClockMode.LOCKSTEP:
            self._run_lockstep()
        else:
            self._run_realtime()

    def _run_lockstep(self) -> None:
        self._wall_heartbeat()
        while not self._stop.is_set():
            self.poll(0.0 if self._steps_requested else 0.1)
            self._flush_events()
            while self._steps_requested > 0:
                t0 = time.perf_counter()
                self._steps_requested -= 1
                self.advance(self.params["KS_STEP_S"])  # a parameter: may change at run time
                self.stats.steps += 1
                self._send_step_reply()
                self.stats.step_busy_s += self._reply_ready_t - t0
            self._wall_heartbeat()
            if not self.vehicle.reset_prepared:
                # The client is busy with a reply: load what the next reset needs (≈ 2.7 ms
                # out of every reset), unless input is already waiting.
                self.poll(0.0)
                if self._steps_requested == 0:
                    self.vehicle.prepare_reset()

    def _run_realtime(self) -> None:
        dt = 1.0 / self.config.control_rate_hz
        speed = max(self.config.speed, 1e-3)
        t0_wall = time.monotonic()
        t0_sim = self.time_s
        self._wall_heartbeat()
        while not self._stop.is_set():
            target_sim = t0_sim + (time.monotonic() - t0_wall) * speed
            behind = 0
            while self.time_s + dt <= target_sim + 1e-9:
                self._control_update(dt)
                self._flush_events()
                behind += 1
                if behind > 20 * speed + 20:  # far behind (debugger, suspend): skip, don't spiral
                    t0_sim, t0_wall = self.time_s, time.monotonic()
                    break
            if behind:
                self._stream_telemetry()
            self._wall_heartbeat()
            next_sim = self.time_s + dt
            wait = (next_sim - t0_sim) / speed - (time.monotonic() - t0_wall)
            if wait > SPARE_LOAD_WALL_S and self.vehicle.prepare_reset():
                continue  # idle time went to the next reset's JSBSim load
            self.poll(min(max(wait, 0.0), 0.05))
            self._flush_events()

    def start(self) -> "Bridge":
        """Run in a background thread (for embedding and tests)."""
        self._thread = threading.Thread(target=self.run, name="kestrel-bridge", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    def close(self) -> None:
        self.stop()
        for ep in self.endpoints:
            ep.close()
