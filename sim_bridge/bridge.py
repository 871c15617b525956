"""The bridge: the MAVLink adapter of one :class:`~sim_bridge.simulation.Simulation`.

The simulation (vehicle, autopilot logic, world, camera, the one clock) knows nothing of
MAVLink. This adapter puts it behind MAVLink endpoints, PX4-flavoured: it receives and admits
datagrams (partner latching, signing), dispatches messages (commands via
:mod:`sim_bridge.mavlink_io.commands`, setpoints, the parameter protocol, TIMESYNC), and sends
what the simulation says — events, heartbeats, telemetry (:mod:`sim_bridge.mavlink_io.streams`),
camera frames (:mod:`sim_bridge.mavlink_io.frames`), step replies. One of two loops
(:mod:`sim_bridge.loops`) runs on top:

- real time: simulated time follows wall time × speed; telemetry streams at its intervals;
- lockstep: each SET_POSITION_TARGET_LOCAL_NED advances ``KS_STEP_S`` and is answered by a step
  reply ending with SYSTEM_TIME (docs/mavlink.md, "Clocks and lockstep").

Unexpected exceptions in a handler are logged (logger ``sim_bridge.bridge``) with their
traceback and counted; the bridge goes on answering.
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.params import KS_CAM_RATE, KS_STEP_S
from sim_bridge import loops
from sim_bridge.autopilot.commander import CommandOutcome, CommandResult, Severity, StartState
from sim_bridge.autopilot.navigator import MissionEvent
from sim_bridge.autopilot.params import ParamError, decode_value, encode_value
from sim_bridge.autopilot.setpoints import SetpointRejected, decode_setpoint
from sim_bridge.camera import encode_depth_png, encode_rgb_jpeg
from sim_bridge.config import BridgeConfig, ClockMode
from sim_bridge.mavlink_io import telemetry as tm
from sim_bridge.mavlink_io.codec import AUTOPILOT_COMPID, Codec, load_signing_key
from sim_bridge.mavlink_io.commands import MAV_CMD_KESTREL_SIM_RESET, CommandReply, execute
from sim_bridge.mavlink_io.endpoint import Admission, EndpointUrl, UdpEndpoint
from sim_bridge.mavlink_io.frames import CapturePose, FrameEncoding, FrameStream, pack_frame
from sim_bridge.mavlink_io.mission_protocol import HANDLED as MISSION_MESSAGES
from sim_bridge.mavlink_io.mission_protocol import MissionProtocol, mission_current
from sim_bridge.mavlink_io.streams import (
    DEFAULT_INTERVALS_S,
    REQUESTABLE_ONCE,
    SIM_EPOCH_US,
    STEP_REPLY_IDS,
    MessageStreams,
    build,
)
from sim_bridge.simulation import Crash, Simulation, SimulationConfig, episode_seed

__all__ = [
    "DEFAULT_INTERVALS_S",
    "MAV_CMD_KESTREL_SIM_RESET",
    "REQUESTABLE_ONCE",
    "SIM_EPOCH_US",
    "STEP_REPLY_IDS",
    "Bridge",
    "BridgeStats",
    "episode_seed",
    "reply_datagrams",
    "simulation_config",
]

log = logging.getLogger(__name__)

NAN = float("nan")
MISSION_PLANNER_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER
"""Mission-protocol messages may also address this component (190), as PX4 allows."""
STRANGER_NOTICE_WALL_S = 10.0
"""At most one STATUSTEXT (and one log line) per this many wall seconds says that a
stranger's MAVLink (not the endpoint's partner) was ignored."""
STATUSTEXT_THROTTLE_S = 1.0
"""Throttled STATUSTEXTs (setpoint rejected, unknown parameter, frame too large): at most one
per this many *simulated* seconds, so that in lockstep what a reply holds does not depend on
the client's pace."""
ERRORS_LOGGED_IN_FULL = 100
"""Handler and command exceptions logged with their traceback; past this many (a flood of
one bug), only every 1000th is logged, with the count."""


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
    commands_failed: int = 0
    """Commands whose execution raised (a bug): answered FAILED, logged with the traceback."""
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
    """Messages whose handler raised (a bug, logged with the traceback; the message is
    dropped, the bridge goes on)."""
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


def simulation_config(config: BridgeConfig) -> SimulationConfig:
    """The simulation part of a bridge's configuration."""
    return SimulationConfig(
        world=config.world,
        seed=config.seed,
        camera=config.camera,
        camera_enabled=config.camera_enabled,
        params=dict(config.params),
        start=StartState.HOVER_HOLD if config.start_airborne else StartState.GROUND,
        control_rate_hz=config.control_rate_hz,
    )


class Bridge:
    """One simulated vehicle behind MAVLink. Use :meth:`run` (blocking) or :meth:`start`.

    ``sim`` is its :class:`~sim_bridge.simulation.Simulation`; everything else here is MAVLink.
    """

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
        self.stats = BridgeStats()
        self.sim = Simulation(simulation_config(config))
        self.streams = MessageStreams()
        self.missions = MissionProtocol(self.sim)
        """The mission microservice (uploads, downloads, current item) of the vehicle."""
        self._frame_index = {FrameStream.DEPTH: 0, FrameStream.RGB: 0}
        self._last_frame_s = -math.inf
        self._last_heartbeat_wall = -math.inf
        self._last_statustext_s = -math.inf  # simulated time of the last throttled STATUSTEXT
        self._last_stranger_notice_wall = -math.inf
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._steps_requested = 0
        self._reply_ready_t = 0.0  # perf_counter() when the last step reply was built
        self._lockstep = config.clock is ClockMode.LOCKSTEP
        self.sim.warm_up()  # before the first heartbeat: no compile inside the loop
        log.debug("world %s seed %d, clock %s; endpoints %s", config.world, config.seed,
                 config.clock.value, ", ".join(str(ep.url) for ep in self.endpoints))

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
            now = self.sim.time_s
            if now - self._last_statustext_s < STATUSTEXT_THROTTLE_S:
                return
            self._last_statustext_s = now
        self._send_msgs([tm.statustext(severity, text)])

    def _heartbeats(self) -> bytes:
        airborne = not self.sim.vehicle.landed
        return self.codec.pack(tm.heartbeat(self.sim.commander, airborne)) + self.codec.pack(
            tm.camera_heartbeat(), self.codec.camera
        )

    def flush_events(self) -> None:
        """STATUSTEXTs the commander produced, the mission's progress (MISSION_ITEM_REACHED,
        MISSION_CURRENT), and a heartbeat right after any state change."""
        cmd = self.sim.commander
        if cmd.events:
            self._send_msgs([tm.statustext(int(sev), text) for sev, text in cmd.events])
            cmd.events.clear()
        nav = cmd.navigator
        if nav is not None and nav.events:
            self._send_msgs(self._mission_progress(nav.events))
            nav.events.clear()
        if cmd.changed:
            cmd.changed = False
            self._send(self.codec.pack(tm.heartbeat(cmd, not self.sim.vehicle.landed)))

    def _mission_progress(self, events) -> list:
        """The messages for the navigator's reports, in order: MISSION_ITEM_REACHED for an
        item done, MISSION_CURRENT (the state now) after each change of the current item."""
        out = []
        for kind, seq in events:
            if kind is MissionEvent.REACHED:
                out.append(mavlink.MAVLink_mission_item_reached_message(seq))
            else:
                out.append(mission_current(self.sim))
        return out

    def _log_error(self, count: int, what: str, *args) -> None:
        """Log the exception being handled with its traceback (``count``: how many of its
        kind so far; see :data:`ERRORS_LOGGED_IN_FULL`). Call from an ``except`` block."""
        if count <= ERRORS_LOGGED_IN_FULL or count % 1000 == 0:
            log.exception(what + " (%d so far%s)", *args, count,
                          "; from now on every 1000th is logged"
                          if count == ERRORS_LOGGED_IN_FULL else "")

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
            for datagram, sender in ep.receive():
                # per datagram (one clock read): a flood of costly garbage cannot hold the
                # 1 Hz heartbeats back by more than one datagram's parse
                self.wall_heartbeat()
                role = ep.sender_role(sender, now_wall)
                if role is Admission.STRANGER:  # dropped unread: a flood costs no parsing
                    self._stranger(sender, now_wall)
                    continue
                parser = self.parsers[i]
                try:
                    msgs = parser.parse_buffer(datagram) or []
                except Exception:  # noqa: BLE001 - a parser error must never stop the bridge
                    log.debug("parser error on a datagram from %s:%d", *sender, exc_info=True)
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
                        log.info("%s: partner %s:%d", ep.url, *sender)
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
            log.warning("ignored datagrams from %s:%d, not the partner (%d so far)",
                        sender[0], sender[1], self.stats.stranger_datagrams)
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
            self._log_error(self.stats.handler_errors, "%s handler failed on %s", mtype,
                            _describe(msg))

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
        # As PX4: x and y are degrees × 10⁷ whatever the frame (INT32_MAX: not given), and z
        # goes to param 7 as it is (the frame is not used).
        x, y = (NAN if v == 0x7FFFFFFF else v * 1e-7 for v in (msg.x, msg.y))
        params = [msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z]
        self._command(msg, msg.command, params)

    def _command(self, msg, command: int, p: list[float]) -> None:
        """Execute, then answer: COMMAND_ACK (+ STATUSTEXT), the commander's events, what the
        command asked for, a reset's step reply."""
        self.stats.commands += 1
        try:
            reply = execute(self.sim, self.streams, command, p)
        except Exception as exc:  # noqa: BLE001 - a failing command must be answered, not crash
            self.stats.commands_failed += 1
            self._log_error(self.stats.commands_failed, "command %d failed (params %s)",
                            command, p)
            reply = CommandReply(CommandOutcome(CommandResult.FAILED,
                                                f"Command {command} failed: {exc}"[:50]))
        outcome = reply.outcome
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
        self.flush_events()
        if reply.then:
            self._send_msgs([build(mid, self.sim, self.config.sysid) for mid in reply.then])
        if reply.was_reset:
            self.stats.resets += 1
            log.debug("sim reset: episode %d, seed %d", self.sim.episode, outcome.result_param2)
            self._send_step_reply()

    def _on_setpoint(self, msg) -> None:
        if not self._for_me(msg):
            self.stats.ignored += 1
            return
        self.stats.setpoints += 1
        sim = self.sim
        view = sim.view()
        try:
            sp = decode_setpoint(msg, sim.commander.limits(), view.position_ned_m, view.yaw_rad)
        except SetpointRejected as exc:
            self.stats.setpoints_rejected += 1
            key = exc.reason.name
            self.stats.rejections_by_reason[key] = self.stats.rejections_by_reason.get(key, 0) + 1
            self._statustext(int(Severity.WARNING), f"Setpoint rejected: {exc.reason.value}", throttle=True)
        else:
            sim.on_setpoint(sp)
        if self._lockstep:
            self._steps_requested += 1

    def _on_param_request_list(self, msg) -> None:
        if not self._for_me(msg):
            return
        self._send_msgs([self._param_value(name) for name in self.sim.params.names()])

    def _on_param_request_read(self, msg) -> None:
        if not self._for_me(msg):
            return
        params = self.sim.params
        name = msg.param_id if msg.param_index < 0 else params.name_at(msg.param_index)
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = (name or "").rstrip("\0")
        if name not in params.names():
            self._statustext(int(Severity.WARNING), f"Unknown parameter {name[:30]}", throttle=True)
            return
        self._send_msgs([self._param_value(name)])

    def _on_param_set(self, msg) -> None:
        if not self._for_me(msg):
            return
        params = self.sim.params
        name = msg.param_id.rstrip("\0") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\0")
        if name not in params.names():
            self._statustext(int(Severity.WARNING), f"Param set: unknown {name[:30]}")
            return
        spec = params.spec(name)
        try:
            if int(msg.param_type) != int(spec.type):
                raise ParamError(f"{name}: wrong type {msg.param_type}")
            self.sim.set_param(name, decode_value(spec, msg.param_value))
        except ParamError as exc:
            self._statustext(int(Severity.WARNING), f"Param set: {exc}"[:50])
        self._send_msgs([self._param_value(name)])

    def _param_value(self, name: str):
        params = self.sim.params
        spec = params.spec(name)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), encode_value(spec, params[name]), int(spec.type),
            len(params), params.index_of(name),
        )

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with the simulated clock in ns, in both clocks
            now_ns = max(1, int(round(self.sim.time_s * 1e9)))  # (tc1 0 would be a request)
            self._send_msgs([mavlink.MAVLink_timesync_message(now_ns, msg.ts1)])

    def _on_mission(self, msg) -> None:
        """The mission microservice (:mod:`sim_bridge.mavlink_io.mission_protocol`); also for
        component 190 (MAV_COMP_ID_MISSIONPLANNER), as PX4."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.config.sysid) or tc not in (0, AUTOPILOT_COMPID, MISSION_PLANNER_COMPID):
            self.stats.ignored += 1
            return
        self._send_msgs(self.missions.handle(msg))
        self.flush_events()

    def tick_protocols(self) -> None:
        """The mission protocol's timeouts (wall clock: a request repeated, a transfer
        given up); the loops call this between their other work."""
        out = self.missions.tick()
        if out:
            self._send_msgs(out)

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
        **dict.fromkeys(MISSION_MESSAGES, _on_mission),
        "HEARTBEAT": _on_quiet,
        "REQUEST_DATA_STREAM": _on_quiet,
        "SYSTEM_TIME": _on_quiet,
    }

    # ------------------------------------------------- simulation, for the loops
    @property
    def steps_requested(self) -> int:
        """Lockstep: setpoints received whose step has not run yet."""
        return self._steps_requested

    def step(self) -> None:
        """Lockstep: run one requested step (``KS_STEP_S`` of simulated time; a parameter, it
        may change at run time) and send its reply."""
        t0 = time.perf_counter()
        self._steps_requested -= 1
        for crash in self.sim.advance(self.sim.params[KS_STEP_S]):
            self._on_crash(crash)
        self.stats.steps += 1
        self._send_step_reply()
        self.stats.step_busy_s += self._reply_ready_t - t0

    def update(self) -> None:
        """Real time: one control update of the simulation, and what it said."""
        crash = self.sim.control_update()
        if crash is not None:
            self._on_crash(crash)
        self.flush_events()

    def _on_crash(self, crash: Crash) -> None:
        self.stats.collisions += 1
        log.debug("crash: %s (id %d) at %.2f s", crash.what, crash.collision_id, self.sim.time_s)
        self._send_msgs([tm.collision(crash.collision_id)])

    # ----------------------------------------------------------------- output
    def _capture_pose(self) -> CapturePose:
        s = self.sim.vehicle.state
        t = self.sim.time_s
        return CapturePose(
            time_boot_ms=int(round(t * 1000)),
            time_utc_us=SIM_EPOCH_US + int(round(t * 1e6)),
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
        pose = self._capture_pose()
        cfg = self.config.camera
        frame = self.sim.render()  # both streams from one pose and scene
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
            if self.stats.frames_too_large == 1:
                log.warning("%s frame of %d bytes does not fit a UDP datagram: dropped (a "
                            "smaller camera or JPEG quality fixes it)", stream.name, len(datagram))
            self._statustext(int(Severity.WARNING),
                             f"{stream.name} frame {len(datagram) // 1024} KiB > UDP: dropped",
                             throttle=True)
            return None
        self.stats.frames_sent += 1
        return datagram

    def _send_step_reply(self) -> None:
        """The step reply (lockstep, and a sim reset's in either clock): events, telemetry,
        frames, then SYSTEM_TIME (end of step)."""
        self.flush_events()
        sim = self.sim
        sysid = self.config.sysid
        # a stream turned off (SET_MESSAGE_INTERVAL −1) is off in the step reply too
        msgs = [build(mid, sim, sysid) for mid in self.streams.step_reply_ids(sim)]
        if sim.crashed and sim.collision_id is not None:
            msgs.insert(0, tm.collision(sim.collision_id))
        out = [b"".join(self.codec.pack(m) for m in msgs)]
        if self.config.camera_enabled:
            out.extend(self.frames())
        out.append(self.codec.pack(tm.system_time(sim.time_s, SIM_EPOCH_US)))
        self._reply_ready_t = time.perf_counter()
        # Sent once the whole reply is built (a datagram sent earlier wakes the client, which
        # then competes for the cores with the rest of this step), and as one datagram when it
        # fits (each datagram is a wake-up of the client): BENCHMARKS.md, "The bridge's
        # lockstep loop". Frames never span datagrams in a lockstep reply either way.
        # In real time (a sim reset's reply) the endpoints' datagram limit applies, as for all
        # real-time traffic.
        if not self._lockstep:
            self._send(b"".join(out))
            return
        for datagram in reply_datagrams(out):
            for ep in self.endpoints:
                ep.send_whole(datagram)

    def stream_telemetry(self) -> None:
        """Real time: the telemetry due now, then the frames when the camera is due."""
        sim = self.sim
        now = sim.time_s
        sysid = self.config.sysid
        due = [build(mid, sim, sysid) for mid in self.streams.due(now)]
        if sim.crashed and sim.collision_id is not None and self.streams.collision_due(now):
            due.append(tm.collision(sim.collision_id))
        self._send_msgs(due)  # before the render: telemetry does not wait for the camera
        rate = sim.params[KS_CAM_RATE]
        if self.config.camera_enabled and rate > 0 and now - self._last_frame_s >= 1.0 / rate - 1e-9:
            self._last_frame_s = now
            frames = self.frames()
            if frames:  # both frames packed into datagrams within each endpoint's limit
                self._send(b"".join(frames))

    def wall_heartbeat(self) -> None:
        """The 1 Hz heartbeats (autopilot and camera) on the wall clock, in either clock."""
        now = time.monotonic()
        if now - self._last_heartbeat_wall >= 1.0:
            self._last_heartbeat_wall = now
            self._send(self._heartbeats())

    # ------------------------------------------------------------------ loops
    @property
    def stopping(self) -> bool:
        """:meth:`stop` was called: the loop ends."""
        return self._stop.is_set()

    def run(self) -> None:
        """Run until :meth:`stop` (or Ctrl-C in the caller)."""
        if self._lockstep:
            loops.run_lockstep(self)
        else:
            loops.run_realtime(self, self.config.speed)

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


def _describe(msg) -> str:
    """A message for a log line: its type and fields, cut to 300 characters."""
    try:
        text = str(msg)
    except Exception:  # noqa: BLE001 - a message too broken to print
        text = msg.get_type()
    return text if len(text) <= 300 else text[:297] + "..."
