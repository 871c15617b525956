"""The main MAVLink client of the agent: one ``MavlinkLink`` talks to one autopilot
(Kestrel bridge, PX4 or ArduPilot).

The link is a façade over parts with one job each: :mod:`.transport` (UDP socket, or
pymavlink's tcp/serial connection), :mod:`.parser` (framing, CRC, signature and replay
checks), :mod:`.receiver` (routing checked packets into telemetry, frames, parameters,
command ACKs and the step log), :mod:`.params` (parameter reads and writes) and
:mod:`.steps` (what one step's reply carried). pymavlink encodes what is sent.

Threads: a reader (receives, parses, wakes waiters) and a ticker (own HEARTBEAT at 1 Hz; the
setpoint stream at ``setpoint_rate_hz`` in real time; both on :class:`.pacing.Pacer`
schedules). Lockstep over UDP has no reader: the calling thread receives while it waits.
Every wait has a timeout; a lost autopilot heartbeat raises ``LinkLost`` from waits.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable


from mavlink_contract.signing import sign_outgoing
from mavlink_contract.sim_reset import SIM_RESET_COMMAND, encode_sim_reset

from .dialect import mavlink as mavlink2
from .base import (CommandAck, CommandRejected, CommandResult, CommandTimeout, LinkError,
                   LinkLost, SetpointFrame, SimResetUnsupported, StartState,
                   StepResult, VELOCITY_YAWRATE_TYPE_MASK, VelocitySetpoint)
from .config import ClockMode, LinkConfig
from .frames import Stream
from .health import LinkHealth, ParserStats, SendJitter
from .pacing import Pacer
from .params import ParamClient, param_from_wire, param_to_wire
from .receiver import NON_VEHICLE_TYPES, REBOOT_MS, is_autopilot_heartbeat
from .receiver import Receiver
from .steps import StepMark
from .telemetry import (AutopilotType, FlightMode, TelemetrySnapshot,
                        encode_ardupilot_copter_mode, encode_px4_mode)
from .transport import PacketWriter, open_transport

__all__ = ["NON_VEHICLE_TYPES", "REBOOT_MS", "MavlinkLink", "is_autopilot_heartbeat",
           "param_from_wire", "param_to_wire"]

NAN = float("nan")
ARM_FORCE_MAGIC = 21196.0
"""COMPONENT_ARM_DISARM p2 that forces arming or disarming (MAVLink's magic number)."""


class MavlinkLink:
    """MAVLink client for one autopilot. See the module docstring; public methods below.

    Usage: ``link = MavlinkLink(cfg); link.connect(); link.arm(); ...; link.close()``
    (also a context manager). ``heartbeat_clock``: the clock (seconds) the autopilot's
    liveness is judged on against ``heartbeat_timeout_s`` (time.monotonic; a test passes one
    it advances itself).
    """

    def __init__(self, config: LinkConfig | None = None, *,
                 heartbeat_clock: Callable[[], float] = time.monotonic) -> None:
        self.config = cfg = config or LinkConfig()
        self._cv = threading.Condition()  # guards the receive side (self._rx)
        self._send_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._transport = None
        self._key = cfg.load_signing_key()
        self._rx = Receiver(cfg, self._key, heartbeat_clock=heartbeat_clock)
        self._params = ParamClient(
            self._rx.params, self._cv,
            send_read=lambda name: self._send(self._mav.param_request_read_send,
                                              self._rx.target_system or 0,
                                              self._rx.target_component or 0,
                                              name.encode("ascii"), -1),
            send_set=lambda name, wire, ptype: self._send(self._mav.param_set_send,
                                                          self._rx.target_system or 0,
                                                          self._rx.target_component or 0,
                                                          name.encode("ascii"), wire, ptype),
            wait=self._wait, bytewise=lambda: not self.is_ardupilot, last_text=self._last_text)
        self._rt_target_ms: int | None = None  # real-time step(): where the last one ended
        self._pump = False  # True: no reader thread, waits receive (lockstep over UDP)
        self._step_timed_out = False  # lockstep: the last step() timed out
        # send side
        self._mav = None
        self._setpoint = VelocitySetpoint()
        self._streaming = False
        self._setpoint_pacer = Pacer(1.0 / cfg.setpoint_rate_hz)  # the real-time stream
        self._jitter = SendJitter(cfg.jitter_window)
        self._setpoints_sent = 0
        self._commands_sent = 0
        self._command_timeouts = 0
        self._boot_s = time.monotonic()

    # ------------------------------------------------------------------ identity
    @property
    def target_system(self) -> int | None:
        """System id of the autopilot flown (None until known)."""
        return self._rx.target_system

    @property
    def target_component(self) -> int | None:
        """Component id of the autopilot (None until its first HEARTBEAT)."""
        return self._rx.target_component

    @property
    def autopilot_type(self) -> int:
        """MAV_AUTOPILOT of the autopilot's HEARTBEAT (INVALID until one came)."""
        return self._rx.autopilot_type

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot_type == AutopilotType.ARDUPILOTMEGA

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the transport and start the reader and ticker threads (no waiting)."""
        if self._transport is not None:
            return
        cfg = self.config
        self._transport = open_transport(cfg.url, cfg.udp_recv_buffer_bytes)
        self._mav = mavlink2.MAVLink(PacketWriter(self._transport), cfg.source_system_id,
                                     cfg.source_component_id)
        if self._key is not None:
            sign_outgoing(self._mav, self._key, cfg.signing_link_id)
        self._stop.clear()
        # Lockstep over UDP: the calling thread receives while it waits (see _wait): nothing
        # arrives between steps that cannot wait in the socket, and it saves a thread
        # hand-off per datagram.
        self._pump = cfg.clock is ClockMode.LOCKSTEP and self._transport.datagram
        threads = [("kestrel-link-ticker", self._ticker)]
        if not self._pump:
            threads.insert(0, ("kestrel-link-reader", self._reader))
        for name, fn in threads:
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def connect(self, timeout_s: float | None = None) -> None:
        """Open, then wait for the autopilot's HEARTBEAT (ignoring cameras, GCSs, companions)
        and learn its system/component id. Raises LinkLost on timeout."""
        self.open()
        timeout = self.config.connect_timeout_s if timeout_s is None else timeout_s
        with self._cv:
            ok = self._wait(lambda: self._rx.target_component is not None, timeout)
        if not ok:
            raise LinkLost(f"no autopilot HEARTBEAT on {self.config.url} within {timeout} s")

    def close(self) -> None:
        """Stop the threads and close the transport (idempotent)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def __enter__(self) -> "MavlinkLink":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def local_address(self):
        """(host, port) of the UDP socket (useful with ``udpin:127.0.0.1:0``)."""
        return self._transport.local_address if self._transport is not None else None

    @property
    def connected(self) -> bool:
        return self._rx.target_component is not None

    # ------------------------------------------------------------------ receiving
    def _reader(self) -> None:
        tr = self._transport
        cv = self._cv
        while not self._stop.is_set():
            got = tr.recv()
            with cv:
                self._take(got)
                cv.notify_all()

    def _take(self, got) -> None:
        """Feed one received (data, addr) (or None after a receive timeout); holds _cv."""
        rx = self._rx
        if got is not None:
            tr = self._transport
            data, addr = got
            src = rx.feed(data, tr.datagram)
            if src is not None and tr.follow_sender and addr is not None:
                tr.remote = addr
        rx.heartbeat.check()

    def _drain(self) -> None:
        """Pump mode: feed every datagram already waiting in the socket (holds _cv)."""
        if self._pump and self._transport is not None:
            recv = self._transport.recv_nowait
            while (got := recv()) is not None:
                self._take(got)

    def _raise_if_lost(self) -> None:
        hb = self._rx.heartbeat
        if hb.lost:
            raise LinkLost(f"autopilot heartbeat lost ({hb.age_s():.1f} s old)")

    def _wait(self, predicate, timeout_s: float):
        """Wait (holding self._cv) until predicate() is truthy; returns its value or None on
        timeout; raises LinkLost when the heartbeat is lost."""
        deadline = time.monotonic() + timeout_s
        pump = self._pump
        while True:
            if pump:
                self._drain()
            v = predicate()
            if v:
                return v
            self._raise_if_lost()
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            if pump:
                self._take(self._transport.recv(min(left, 0.1)))
            else:
                self._cv.wait(left)

    # ------------------------------------------------------------------ sending
    def _ticker(self) -> None:
        cfg = self.config
        beats = Pacer(cfg.heartbeat_period_s, time.monotonic())
        setpoints = self._setpoint_pacer
        while not self._stop.is_set():
            now = time.monotonic()
            if beats.due(now):
                self._send_heartbeat()
            wake = beats.next_s
            if self._streaming and cfg.clock is ClockMode.REALTIME:
                with self._send_lock:
                    if setpoints.due(now):
                        self._send_setpoint_locked(self._setpoint)
                    wake = min(wake, setpoints.next_s)
            delay = wake - time.monotonic()
            if delay > 0:
                self._stop.wait(min(delay, 0.05))

    def _send(self, send_fn, *args) -> None:
        """Call one of pymavlink's ``*_send`` methods under the send lock."""
        with self._send_lock:
            send_fn(*args)

    def _send_heartbeat(self) -> None:
        self._send(self._mav.heartbeat_send, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                   mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE)

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._boot_s) * 1000) & 0xFFFFFFFF

    def _send_setpoint_locked(self, sp: VelocitySetpoint) -> None:
        rx = self._rx
        self._mav.set_position_target_local_ned_send(
            self._boot_ms(), rx.target_system or 0, rx.target_component or 0,
            int(sp.frame), VELOCITY_YAWRATE_TYPE_MASK, 0.0, 0.0, 0.0,
            sp.vx_m_s, sp.vy_m_s, sp.vz_m_s, 0.0, 0.0, 0.0, 0.0, sp.yaw_rate_rad_s)
        self._jitter.record()
        self._setpoints_sent += 1

    def send_setpoint(self, sp: VelocitySetpoint) -> None:
        """Send one setpoint now (real time: also re-phases the stream)."""
        with self._send_lock:
            self._send_setpoint_locked(sp)
            self._setpoint_pacer.restart(time.monotonic())

    def send_message(self, msg) -> None:
        """Send any pymavlink message object (advanced use)."""
        self._send(self._mav.send, msg)

    # ------------------------------------------------------------------ commands
    def command_long(self, command: int, p1: float = NAN, p2: float = NAN, p3: float = NAN,
                     p4: float = NAN, p5: float = NAN, p6: float = NAN, p7: float = NAN,
                     timeout_s: float | None = None, retries: int | None = None) -> CommandAck:
        """Send COMMAND_LONG (NaN in unused params) and wait for its COMMAND_ACK, resending
        up to ``retries`` times. IN_PROGRESS extends the wait. Raises CommandRejected,
        CommandTimeout or LinkLost."""
        return self._command(command, (p1, p2, p3, p4, p5, p6, p7), timeout_s, retries)[0]

    def _command(self, command: int, params, timeout_s=None,
                 retries=None) -> tuple[CommandAck, StepMark]:
        """Send a command until ACCEPTED; returns the ack and where the step log stood when
        it arrived."""
        cfg = self.config
        rx = self._rx
        timeout = cfg.command_timeout_s if timeout_s is None else timeout_s
        attempts = 1 + (cfg.command_retries if retries is None else retries)
        if rx.target_component is None:
            raise LinkError("not connected: call connect() first")
        with self._cmd_lock:
            for attempt in range(attempts):
                with self._cv:
                    rx.pending_command = command
                    rx.ack = None
                self._send(self._mav.command_long_send, rx.target_system, rx.target_component,
                           command, attempt & 0xFF, *params)
                self._commands_sent += 1
                with self._cv:
                    got = self._wait_ack(timeout)
                    if got is not None:
                        rx.pending_command = None
                        m, mark = got
                        try:
                            res = CommandResult(m.result)
                        except ValueError:
                            res = CommandResult.UNKNOWN
                        if res is not CommandResult.ACCEPTED:
                            raise CommandRejected(command, res, self._last_text())
                        ack = CommandAck(command, res, getattr(m, "progress", 0),
                                         getattr(m, "result_param2", 0), attempt + 1)
                        return ack, mark
            with self._cv:
                rx.pending_command = None
            self._command_timeouts += 1
            raise CommandTimeout(command, attempts)

    def _wait_ack(self, timeout: float):
        """The awaited ACK (holding _cv); an IN_PROGRESS one restarts the wait."""
        rx = self._rx
        while True:
            got = self._wait(lambda: rx.ack, timeout)
            if got is None:
                return None
            if got[0].result == CommandResult.IN_PROGRESS:
                rx.ack = None
                continue
            return got

    def _last_text(self) -> str:
        t = self._rx.telemetry.recent_statustexts()
        return t[-1].text if t else ""

    def arm(self, force: bool = False) -> None:
        """Arm (COMPONENT_ARM_DISARM p1=1; p2=21196 when ``force``)."""
        self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0,
                          ARM_FORCE_MAGIC if force else NAN)

    def disarm(self, force: bool = False) -> None:
        """Disarm (refused in the air unless ``force``)."""
        self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0,
                          ARM_FORCE_MAGIC if force else NAN)

    def set_mode(self, mode: FlightMode) -> None:
        """DO_SET_MODE with the autopilot's custom mode (PX4 main/sub, ArduCopter number)."""
        custom = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.is_ardupilot:
            self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, custom,
                              float(encode_ardupilot_copter_mode(mode)))
        else:
            main, sub = encode_px4_mode(mode)
            self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, custom, float(main), float(sub))

    def hold(self) -> None:
        """Hold position (PX4 AUTO.LOITER, ArduPilot LOITER)."""
        self.set_mode(FlightMode.HOLD)

    def takeoff(self, relative_altitude_m: float | None = None) -> None:
        """NAV_TAKEOFF. PX4 reads p7 as AMSL: converted from home when known, else NaN
        (→ MIS_TAKEOFF_ALT). ArduPilot: GUIDED first, p7 relative (default 2.5 m)."""
        if self.is_ardupilot:
            self.set_mode(FlightMode.GUIDED)
            alt = 2.5 if relative_altitude_m is None else relative_altitude_m
            self.command_long(mavlink2.MAV_CMD_NAV_TAKEOFF, p7=float(alt))
            return
        p7 = NAN
        if relative_altitude_m is not None:
            g = self.telemetry().global_position
            home_amsl = g.alt_amsl_m - g.relative_alt_m
            if math.isfinite(home_amsl):
                p7 = home_amsl + relative_altitude_m
        self.command_long(mavlink2.MAV_CMD_NAV_TAKEOFF, p7=p7)

    def land(self) -> None:
        """NAV_LAND at the current position."""
        self.command_long(mavlink2.MAV_CMD_NAV_LAND)

    def return_to_launch(self) -> None:
        self.command_long(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def set_message_interval(self, message_id: int, interval_us: float) -> None:
        """SET_MESSAGE_INTERVAL: µs between messages; 0 = default rate, -1 = off."""
        self.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id),
                          float(interval_us))

    def request_message(self, message_id: int) -> None:
        """REQUEST_MESSAGE: ask for one message now."""
        self.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, float(message_id))

    # ------------------------------------------------------------------ offboard
    def set_velocity_body(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                          yaw_rate_rad_s: float = 0.0,
                          frame: SetpointFrame = SetpointFrame.BODY_OFFSET_NED) -> None:
        """Body-frame velocity (m/s, forward/right/down) and yaw rate (rad/s). Real time:
        sent now and streamed; lockstep: stored for the next ``step()``."""
        self._set_setpoint(VelocitySetpoint(forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s,
                                            frame))

    def set_velocity_ned(self, north_m_s: float, east_m_s: float, down_m_s: float,
                         yaw_rate_rad_s: float = 0.0) -> None:
        """Local NED velocity (m/s) and yaw rate (rad/s); see ``set_velocity_body``."""
        self._set_setpoint(VelocitySetpoint.ned(north_m_s, east_m_s, down_m_s, yaw_rate_rad_s))

    def _set_setpoint(self, sp: VelocitySetpoint) -> None:
        self._setpoint = sp
        if self.config.clock is ClockMode.REALTIME:
            if not self._streaming:
                self._jitter.reset()
            self._streaming = True
            self.send_setpoint(sp)

    def start_setpoint_stream(self, setpoint: VelocitySetpoint | None = None) -> None:
        """Begin streaming ``setpoint`` (default: the current one) at ``setpoint_rate_hz``."""
        if self.config.clock is not ClockMode.REALTIME:
            raise LinkError("setpoint streaming is real-time only; use step() in lockstep")
        self._set_setpoint(setpoint or self._setpoint)

    def stop_setpoint_stream(self) -> None:
        self._streaming = False

    @property
    def streaming(self) -> bool:
        return self._streaming

    def start_offboard(self, setpoint: VelocitySetpoint | None = None) -> None:
        """Enter OFFBOARD the PX4 way: stream setpoints first (real time: for
        ``offboard_prestream_s``; lockstep: one step), then DO_SET_MODE OFFBOARD
        (ArduPilot: GUIDED). On refusal the stream is stopped and the error re-raised."""
        sp = setpoint or VelocitySetpoint()
        if self.config.clock is ClockMode.LOCKSTEP:
            self._setpoint = sp
            self.step(sp)
        else:
            self.start_setpoint_stream(sp)
            deadline = time.monotonic() + self.config.offboard_prestream_s
            with self._cv:
                while (left := deadline - time.monotonic()) > 0:
                    self._raise_if_lost()
                    self._cv.wait(left)
        try:
            self.set_mode(FlightMode.OFFBOARD)
        except LinkError:
            self._streaming = False
            raise

    def stop_offboard(self) -> None:
        """Leave OFFBOARD into Hold, then stop the setpoint stream."""
        self.hold()
        self._streaming = False

    # ------------------------------------------------------------------ steps
    def step(self, setpoint: VelocitySetpoint | None = None,
             timeout_s: float | None = None) -> StepResult:
        """One step of the vehicle with ``setpoint`` (default: the current one).

        Lockstep: send exactly one setpoint and block until the end-of-step SYSTEM_TIME (a
        SYSTEM_TIME whose time differs from the previous marker's). A reply that never comes
        (lost, or the vehicle stopped) raises LinkLost after ``timeout_s`` (default
        ``step_timeout_s``) naming the timeout — never a hang; the next step first drops what
        is still waiting, so that a late reply is not taken for its own.

        Real time: make ``setpoint`` the streamed one (sent now, then at
        ``setpoint_rate_hz``) and wait until the vehicle's clock (the newest ``time_boot_ms``
        of its telemetry) has advanced ``step_s`` past the previous step's end — the steps
        keep a ``step_s`` grid of vehicle time, at any ``--speed``; a step that starts after
        its end re-phases the grid — then return the telemetry at that moment with the frames
        completed and the COLLISIONs / STATUSTEXTs received during the step. A vehicle clock
        that does not get there within ``timeout_s`` raises LinkLost.

        Raises LinkLost on timeout or when the autopilot has been silent for
        ``heartbeat_timeout_s``."""
        if self.config.clock is ClockMode.REALTIME:
            return self._step_realtime(setpoint, timeout_s)
        sp = setpoint or self._setpoint
        self._setpoint = sp
        timeout = self.config.step_timeout_s if timeout_s is None else timeout_s
        rx = self._rx
        log = rx.steps
        with self._cv:
            if self._step_timed_out:
                self._drain()  # a reply that came after its step timed out is not this one's
                self._step_timed_out = False
            mark = log.mark(rx.frames.completed_count)
        t0 = time.perf_counter()
        self.send_setpoint(sp)
        with self._cv:
            end = self._wait(lambda: log.step_end(mark), timeout)
            if end is None:
                self._step_timed_out = True
                raise LinkLost(f"lockstep step: no reply (end-of-step SYSTEM_TIME) within "
                               f"{timeout:g} s (step_timeout_s): the setpoint or its reply was "
                               f"lost, or the vehicle stopped stepping")
            return log.result(end, mark, rx.frames.completed_since(mark.frames_n),
                              rx.telemetry.snapshot(), time.perf_counter() - t0)

    def _step_realtime(self, setpoint: VelocitySetpoint | None,
                       timeout_s: float | None) -> StepResult:
        sp = setpoint or self._setpoint
        timeout = self.config.step_timeout_s if timeout_s is None else timeout_s
        step_ms = int(round(self.config.step_s * 1000))
        rx = self._rx
        with self._cv:
            self._raise_if_lost()
            now = rx.sim_ms
            if now is None:  # nothing timestamped from the vehicle yet: wait for it
                self._wait(lambda: rx.sim_ms is not None, timeout)
                now = rx.sim_ms
                if now is None:
                    raise LinkLost(f"real-time step: no timestamped telemetry within "
                                   f"{timeout:g} s")
            prev = self._rt_target_ms
            target = prev + step_ms if prev is not None and prev + step_ms > now else now + step_ms
            mark = rx.steps.mark(rx.frames.completed_count)
        t0 = time.perf_counter()
        self._set_setpoint(sp)
        with self._cv:
            ok = self._wait(lambda: rx.sim_ms >= target, timeout)
            if not ok:
                raise LinkLost(f"real-time step: the vehicle's clock did not reach "
                               f"{target / 1000:.3f} s within {timeout:g} s (at "
                               f"{rx.sim_ms / 1000:.3f} s): telemetry stopped")
            self._rt_target_ms = target
            frames = tuple(rx.frames.completed_since(mark.frames_n))
            cols, texts = rx.steps.events_since(mark.events_n)
            return StepResult(rx.telemetry.snapshot(), frames, cols, texts,
                              rx.sim_ms / 1000.0, time.perf_counter() - t0)

    def sim_reset(self, seed: int | None = None,
                  start_state: StartState = StartState.HOVER_HOLD,
                  episode: int | None = None, layout: int | None = None) -> StepResult:
        """Kestrel sim reset (``mavlink_contract.sim_reset``): rebuild the world for ``seed``
        (None = next of the sequence) in the obstacle layout of ``layout`` (None = keep the
        vehicle's current layout), put the vehicle in ``start_state``; returns the first
        observation (telemetry + one frame per stream, up to the SYSTEM_TIME after the ACK).
        Raises ValueError for a seed, start state, episode or layout the command cannot
        carry, and SimResetUnsupported on a real autopilot."""
        cfg = self.config
        params = encode_sim_reset(seed, start_state, episode, layout)
        start_state = StartState(start_state)
        # a resent reset is the same reset only when it names its world (seed); without one it
        # would draw the next world of the sequence again: one attempt then
        retries = cfg.sim_reset_retries if seed is not None else 0
        realtime = cfg.clock is ClockMode.REALTIME
        if realtime and start_state is StartState.HOVER_OFFBOARD:
            # the vehicle is in OFFBOARD from the reset on: the stream must not pause (PX4
            # leaves OFFBOARD after COM_OF_LOSS_T without setpoints); it holds still
            self.start_setpoint_stream(VelocitySetpoint())
        t0 = time.perf_counter()
        try:
            ack, mark = self._command(SIM_RESET_COMMAND, params,
                                      timeout_s=cfg.sim_reset_timeout_s / (1 + retries),
                                      retries=retries)
        except CommandRejected as exc:
            if exc.result in (CommandResult.UNSUPPORTED, CommandResult.UNKNOWN):
                raise SimResetUnsupported() from exc
            raise
        rx = self._rx
        with self._cv:
            rx.telemetry.clear_collision()
            end = self._wait(lambda: rx.steps.first_after(mark.markers_n),
                             self.config.step_timeout_s)
            if end is None:
                raise LinkLost("sim reset acknowledged but no SYSTEM_TIME followed")
            r = rx.steps.result(end, mark, rx.frames.completed_since(mark.frames_n),
                                rx.telemetry.snapshot(), time.perf_counter() - t0,
                                ack.result_param2)
        if start_state is StartState.HOVER_OFFBOARD:
            self._setpoint = VelocitySetpoint()
        with self._cv:
            self._rt_target_ms = None  # real time: the next step starts a new grid
        return r

    # ------------------------------------------------------------------ params
    def get_param(self, name: str, timeout_s: float | None = None):
        """Read a parameter (int for integer types, float otherwise)."""
        cfg = self.config
        return self._params.get(name, cfg.param_timeout_s if timeout_s is None else timeout_s,
                                cfg.param_retries)

    def set_param(self, name: str, value, param_type: int | None = None,
                  timeout_s: float | None = None):
        """Write a parameter and check the echoed PARAM_VALUE; returns the new value.
        ``param_type`` (MAV_PARAM_TYPE) defaults to the type learned by an earlier read."""
        cfg = self.config
        return self._params.set(name, value, param_type,
                                cfg.param_timeout_s if timeout_s is None else timeout_s,
                                cfg.param_retries)

    # ------------------------------------------------------------------ queries
    def telemetry(self) -> TelemetrySnapshot:
        """The latest telemetry snapshot."""
        with self._cv:
            self._drain()
            return self._rx.telemetry.snapshot()

    def latest_frame(self, stream: Stream):
        """The newest whole, verified frame of ``stream`` (frames.Stream), or None."""
        with self._cv:
            self._drain()
            return self._rx.frames.latest(stream)

    def wait_for_frame(self, stream: Stream, after_index: int = -1,
                       timeout_s: float = 2.0):
        """Wait for a frame of ``stream`` with index > ``after_index``; None on timeout."""
        frames = self._rx.frames
        with self._cv:
            def newer():
                f = frames.latest(stream)
                return f if f is not None and f.index > after_index else None
            return self._wait(newer, timeout_s)

    def health(self) -> LinkHealth:
        """A snapshot of link health."""
        rx = self._rx
        with self._cv:
            self._drain()
            hb = rx.heartbeat
            hb.check()
            return LinkHealth(
                connected=rx.target_component is not None, link_lost=hb.lost,
                heartbeat_age_s=hb.age_s(), heartbeat_losses=hb.losses,
                heartbeats_received=hb.received, sequence=rx.sequence.stats(),
                sequence_total=rx.sequence.totals(),
                parser=ParserStats(**rx.parser_counters()),
                frames_ok=dict(rx.frames.ok), frame_drops=dict(rx.frames.drops),
                setpoint_jitter=self._jitter.stats(), setpoints_sent=self._setpoints_sent,
                commands_sent=self._commands_sent, command_timeouts=self._command_timeouts)
