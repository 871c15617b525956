"""The checker's MAVLink link to a vehicle: plain pymavlink, as a ground station would talk.

:class:`VehicleLink` owns one ``mavutil`` connection, sends the ground station's 1 Hz
HEARTBEAT and (while a check asks for it) a 20 Hz setpoint stream, keeps what it learned of the
vehicle (its ids, mode, landed state, the vehicle clock from its own timestamps) and answers
"wait for X" questions. Every wait is bounded by the running check's deadline: past it,
:class:`CheckTimeout` is raised and the check fails with what was seen.

Wall time is used only for transport waits (an ACK, a reply); durations *on the vehicle* are
measured on its own timestamps (``time_boot_ms``), see :attr:`VehicleLink.vehicle_time_s`.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from mavlink_contract.urls import LinkUrlError, Scheme, parse_link_url

DEFAULT_URL = "udpin:0.0.0.0:14540"
"""Where PX4 SITL's offboard link (and ``kestrel bridge`` by default) sends to."""
GCS_SYSID = 255
"""Our MAVLink system id (a ground station's conventional id)."""
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER
"""Our component id (190, a ground station)."""
GCS_HEARTBEAT_PERIOD_S = 1.0
"""Wall seconds between our HEARTBEATs (MAVLink heartbeat protocol: 1 Hz)."""
SETPOINT_PERIOD_S = 0.05
"""Wall seconds between streamed setpoints (20 Hz, as MAVSDK; PX4 needs > 2 Hz)."""
STATUSTEXT_KEPT = 20
"""How many recent STATUSTEXTs the link keeps for reports."""

class UrlError(ValueError):
    """A ``--connect`` URL this tool cannot use (the message says which forms it takes)."""


class NoVehicle(RuntimeError):
    """No autopilot HEARTBEAT arrived: nothing to check."""


class CheckTimeout(RuntimeError):
    """The running check's time limit passed while it waited."""


def _scheme(url: str) -> Scheme | None:
    try:
        return parse_link_url(url).scheme
    except LinkUrlError:
        return None


def normalize_url(url: str) -> str:
    """A pymavlink connection string for ``url``: pymavlink's own forms (``udpin:HOST:PORT``,
    ``udpout:HOST:PORT``, ``tcp:HOST:PORT``) or MAVSDK's (``udpin://HOST:PORT``,
    ``udp://:PORT`` = listen, ``udpout://HOST:PORT``, ``tcp://HOST:PORT``), read by
    :func:`mavlink_contract.urls.parse_link_url`; an empty HOST is 0.0.0.0 to listen on,
    127.0.0.1 to send to. UrlError for any other (tcpin and serial included)."""
    try:
        link = parse_link_url(url, schemes=(Scheme.UDPIN, Scheme.UDPOUT, Scheme.TCP))
    except LinkUrlError as exc:
        if _scheme(url) is Scheme.TCPIN:
            raise UrlError(f"--connect {url!r}: tcpin is not supported; the vehicle must be "
                           "the server (tcp:HOST:PORT)") from None
        raise UrlError(f"--connect {exc}") from None
    if link.port == 0:
        raise UrlError(f"--connect {url!r}: port 0 is not in 1..65535")
    host = link.host or ("0.0.0.0" if link.scheme.binds else "127.0.0.1")
    return f"{link.scheme.value}:{host}:{link.port}"


@dataclass
class VehicleState:
    """What the link last heard from the vehicle's autopilot component."""

    heartbeat: object | None = None
    """The last autopilot HEARTBEAT message."""
    landed_state: int | None = None
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE), None until one arrived."""
    position: object | None = None
    """The last LOCAL_POSITION_NED (m, m/s, NED)."""
    attitude: object | None = None
    """The last ATTITUDE (rad, rad/s; yaw from north)."""

    @property
    def armed(self) -> bool:
        hb = self.heartbeat
        return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        return None if self.heartbeat is None else int(self.heartbeat.custom_mode)


@dataclass
class Seen:
    """What arrived during one check (for a failure's "seen" column)."""

    types: Counter = field(default_factory=Counter)
    """Message type → count (from the target system)."""
    statustexts: list[str] = field(default_factory=list)
    """STATUSTEXTs, in order."""

    def summary(self, limit: int = 6) -> str:
        if not self.types:
            return "nothing from the vehicle"
        most = ", ".join(f"{t}×{n}" for t, n in self.types.most_common(limit))
        text = f"received {most}"
        if self.statustexts:
            text += f"; last STATUSTEXT {self.statustexts[-1]!r}"
        return text


class VehicleLink:
    """One MAVLink connection to one vehicle. Use :meth:`connect` first.

    ``signing_key``: 32 bytes: outgoing packets are signed with it and incoming signatures
    verified (every message keeps ``get_signed()``); unsigned packets are still read, so that a
    vehicle which does not sign can be told apart from one that cannot be heard. ``clock``:
    the wall clock of every wait and period (``time.monotonic``; a test's fake one).
    """

    def __init__(self, url: str, *, signing_key: bytes | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.url = normalize_url(url)
        self.clock = clock
        """The link's wall clock, s (monotonic): transport waits, the check's deadline, the
        1 Hz HEARTBEAT and the 20 Hz setpoint stream all read it (injectable for tests)."""
        # MAVLink 2 from the first packet: a signing vehicle refuses MAVLink 1, and pymavlink
        # otherwise starts in MAVLink 1 until it has heard a MAVLink 2 packet
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(self.url, source_system=GCS_SYSID,
                                               source_component=GCS_COMPID, dialect="common",
                                               autoreconnect=False)
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        self.signing_key = signing_key
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda *_: True)
        self.target_system = 0
        self.target_component = 0
        self.first_heartbeat = None
        self.state = VehicleState()
        self.vehicle_time_s: float | None = None
        """The vehicle's clock: the newest ``time_boot_ms`` (s) of its autopilot's messages."""
        self.statustexts: list[str] = []
        self.seen = Seen()
        self.deadline = math.inf
        """The :attr:`clock` time when the running check's limit passes (CheckTimeout)."""
        self.setpoint: Callable[[], None] | None = None
        """Called every SETPOINT_PERIOD_S while set: sends one setpoint (offboard stream)."""
        self.last_setpoint_vehicle_s: float | None = None
        """Vehicle time when the last streamed setpoint was sent (the newest timestamp then)."""
        self._next_heartbeat = 0.0
        self._next_setpoint = 0.0
        self._pending: list = []
        self._listeners: list[Callable[[object], None]] = []

    # ------------------------------------------------------------ connection
    def connect(self, wait_s: float) -> object:
        """Send HEARTBEATs until an autopilot's HEARTBEAT arrives; it becomes the target.
        NoVehicle after ``wait_s`` wall seconds."""
        end = self.clock() + wait_s
        while self.clock() < end:
            msg = self._next(min(0.2, max(0.0, end - self.clock())), bounded=False)
            if msg is None or msg.get_type() != "HEARTBEAT":
                continue
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.type == mavlink.MAV_TYPE_GCS:
                continue
            self.target_system = msg.get_srcSystem()
            self.target_component = msg.get_srcComponent()
            self.first_heartbeat = msg
            self.state.heartbeat = msg
            return msg
        raise NoVehicle(f"no autopilot HEARTBEAT on {self.url} within {wait_s:g} s")

    def close(self) -> None:
        self.setpoint = None
        with contextlib.suppress(OSError):
            self.conn.close()

    # --------------------------------------------------------------- receive
    def _tick(self) -> None:
        now = self.clock()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + GCS_HEARTBEAT_PERIOD_S
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                    mavlink.MAV_STATE_ACTIVE)
        if self.setpoint is not None and now >= self._next_setpoint:
            self._next_setpoint = now + SETPOINT_PERIOD_S
            self.setpoint()
            self.last_setpoint_vehicle_s = self.vehicle_time_s

    def _read(self, wait_s: float) -> None:
        """Wait up to ``wait_s`` for input; parse one read's worth into the pending queue."""
        with contextlib.suppress(OSError, ValueError):
            ready, _, _ = select.select([self.conn.fd], [], [], max(0.0, wait_s))
            if not ready:
                return
        try:
            data = self.conn.recv(65536)
        except OSError:
            return
        if data:
            self._pending.extend(self.mav.parse_buffer(data) or [])

    def _next(self, timeout_s: float, *, bounded: bool = True):
        """The next message (any source), or None after ``timeout_s``. ``bounded``: raise
        CheckTimeout when the check's deadline passes first."""
        end = self.clock() + timeout_s
        while True:
            self._tick()
            if self._pending:
                msg = self._pending.pop(0)
                if msg.get_type() == "BAD_DATA":
                    continue
                self._note(msg)
                return msg
            now = self.clock()
            if bounded and now >= self.deadline:
                raise CheckTimeout("time limit passed")
            if now >= end:
                return None
            limit = min(end, self.deadline) if bounded else end
            wait = min(limit - now, max(0.0, self._next_heartbeat - now))
            if self.setpoint is not None:
                wait = min(wait, max(0.0, self._next_setpoint - now))
            self._read(max(wait, 0.0))

    def _note(self, msg) -> None:
        """Book-keeping for every message from the target system."""
        if self.target_system and msg.get_srcSystem() != self.target_system:
            return
        mtype = msg.get_type()
        self.seen.types[mtype] += 1
        if mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.statustexts = (self.statustexts + [text])[-STATUSTEXT_KEPT:]
            self.seen.statustexts.append(text)
        if msg.get_srcComponent() != self.target_component:
            return
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None:
            t = t_ms / 1000.0
            if self.vehicle_time_s is None or t > self.vehicle_time_s:
                self.vehicle_time_s = t
        if mtype == "HEARTBEAT":
            self.state.heartbeat = msg
        elif mtype == "EXTENDED_SYS_STATE":
            self.state.landed_state = int(msg.landed_state)
        elif mtype == "LOCAL_POSITION_NED":
            self.state.position = msg
        elif mtype == "ATTITUDE":
            self.state.attitude = msg
        for listener in self._listeners:
            listener(msg)

    def messages(self, timeout_s: float) -> Iterator:
        """Every message that arrives within ``timeout_s`` wall seconds (bounded by the check)."""
        end = self.clock() + timeout_s
        while True:
            left = end - self.clock()
            if left <= 0:
                return
            msg = self._next(left)
            if msg is None:
                return
            yield msg

    def from_autopilot(self, msg) -> bool:
        return (msg.get_srcSystem() == self.target_system
                and msg.get_srcComponent() == self.target_component)

    def wait_for(self, mtype: str | tuple[str, ...], timeout_s: float,
                 condition: Callable[[object], bool] | None = None, *, any_component: bool = False):
        """The first message of ``mtype`` from the autopilot (or, ``any_component``, from any
        component of the vehicle) that meets ``condition``; None after ``timeout_s``."""
        types = (mtype,) if isinstance(mtype, str) else mtype
        for msg in self.messages(timeout_s):
            if msg.get_type() not in types or msg.get_srcSystem() != self.target_system:
                continue
            if not any_component and msg.get_srcComponent() != self.target_component:
                continue
            if condition is None or condition(msg):
                return msg
        return None

    def wait_state(self, predicate: Callable[[VehicleState], bool], *, vehicle_s: float,
                   wall_s: float) -> bool:
        """Until ``predicate(state)`` holds: True; False once ``vehicle_s`` seconds of the
        vehicle's clock (or ``wall_s`` wall seconds, whichever first) passed."""
        if predicate(self.state):
            return True
        t0 = self.vehicle_time_s
        for _ in self.messages(wall_s):
            if predicate(self.state):
                return True
            if t0 is None:
                t0 = self.vehicle_time_s
            elif self.vehicle_time_s is not None and self.vehicle_time_s - t0 >= vehicle_s:
                return False
        return False

    def wait_vehicle_time(self, seconds: float, wall_s: float) -> float:
        """Let ``seconds`` of the vehicle's clock pass (streaming the setpoint meanwhile, if
        one is set), or ``wall_s`` wall seconds if the clock stalls first; returns the vehicle
        time reached (NaN if it never said), for the caller to judge."""
        t0 = self.vehicle_time_s
        for _ in self.messages(wall_s):
            if t0 is None:
                t0 = self.vehicle_time_s
            elif self.vehicle_time_s is not None and self.vehicle_time_s - t0 >= seconds:
                break
        return self.vehicle_time_s if self.vehicle_time_s is not None else math.nan

    @contextlib.contextmanager
    def listening(self, listener: Callable[[object], None]):
        """Call ``listener(msg)`` for every autopilot message while inside."""
        self._listeners.append(listener)
        try:
            yield
        finally:
            self._listeners.remove(listener)

    @contextlib.contextmanager
    def extra_time(self, seconds: float):
        """Move the deadline ``seconds`` past now while inside (cleanup after a timeout)."""
        saved = self.deadline
        self.deadline = self.clock() + seconds
        try:
            yield
        finally:
            self.deadline = saved

    # -------------------------------------------------------------- commands
    def send_command(self, command: int, params: list[float], *, use_int: bool = False,
                     confirmation: int = 0, frame: int = mavlink.MAV_FRAME_GLOBAL) -> None:
        """COMMAND_LONG (or COMMAND_INT: params 5 and 6 as integers, 7 as z) to the autopilot.
        Unused params are NaN, as MAVSDK sends them."""
        p = list(params) + [math.nan] * (7 - len(params))
        if use_int:
            x = int(p[4]) if p[4] == p[4] else 0
            y = int(p[5]) if p[5] == p[5] else 0
            self.mav.command_int_send(self.target_system, self.target_component, frame, command,
                                      0, 0, p[0], p[1], p[2], p[3], x, y, p[6])
        else:
            self.mav.command_long_send(self.target_system, self.target_component, command,
                                       confirmation, *p)

    def command(self, command: int, params: list[float] | tuple = (), *, timeout_s: float = 3.0,
                use_int: bool = False, resend_s: float | None = 1.0):
        """Send a command and wait for its final COMMAND_ACK (IN_PROGRESS is waited through);
        resent every ``resend_s`` wall seconds without an answer (COMMAND_LONG's confirmation
        counts up, as the command protocol says); None when no ACK came within ``timeout_s``."""
        end = self.clock() + timeout_s
        confirmation = 0
        while True:
            self.send_command(command, list(params), use_int=use_int, confirmation=confirmation)
            left = end - self.clock()
            wait = left if resend_s is None else min(left, resend_s)
            ack = self.wait_for("COMMAND_ACK", wait,
                                lambda m: m.command == command
                                and m.result != mavlink.MAV_RESULT_IN_PROGRESS)
            if ack is not None:
                return ack
            if self.clock() >= end:
                return None
            confirmation = min(confirmation + 1, 255)

    # ------------------------------------------------------------ parameters
    def param_read(self, name: str | None = None, index: int = -1, *, timeout_s: float = 2.0,
                   resend_s: float = 0.7):
        """PARAM_REQUEST_READ by name (``index`` −1) or by index; the matching PARAM_VALUE, or
        None within ``timeout_s`` (resent every ``resend_s`` s, as QGroundControl does)."""
        end = self.clock() + timeout_s

        def match(m) -> bool:
            return param_name(m) == name if index < 0 else m.param_index == index

        while self.clock() < end:
            self.mav.param_request_read_send(self.target_system, self.target_component,
                                             (name or "").encode("ascii"), index)
            msg = self.wait_for("PARAM_VALUE", min(resend_s, end - self.clock()), match)
            if msg is not None:
                return msg
        return None

    def param_set(self, name: str, wire_value: float, param_type: int, *, timeout_s: float = 2.0):
        """PARAM_SET; the PARAM_VALUE echoed for ``name``, or None within ``timeout_s``."""
        self.mav.param_set_send(self.target_system, self.target_component, name.encode("ascii"),
                                wire_value, param_type)
        return self.wait_for("PARAM_VALUE", timeout_s, lambda m: param_name(m) == name)

    # ------------------------------------------------------------- setpoints
    def send_setpoint(self, frame: int, type_mask: int, *, position=(math.nan,) * 3,
                      velocity=(0.0, 0.0, 0.0), yaw: float = math.nan,
                      yaw_rate: float = math.nan) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED to the autopilot (m, m/s, rad, rad/s; ``frame`` a
        MAV_FRAME; ``type_mask`` bits set = ignore)."""
        t_ms = int((self.vehicle_time_s or 0.0) * 1000) & 0xFFFFFFFF
        self.mav.set_position_target_local_ned_send(
            t_ms, self.target_system, self.target_component, frame, type_mask,
            *position, *velocity, math.nan, math.nan, math.nan, yaw, yaw_rate)


def param_name(msg) -> str:
    """PARAM_VALUE.param_id as text, without trailing NULs."""
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.rstrip("\0")


