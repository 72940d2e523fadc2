"""The companion's MAVLink link: transport, stream check, frame assembly into typed samples.

Owns: opening a pymavlink connection (``udpin:``, ``udpout:``, ``tcp:``, a serial port
``/dev/ttyUSB0,57600``) or replaying a ``.tlog``; announcing the companion (HEARTBEAT 1 Hz,
MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, component 191); finding the autopilot by its
HEARTBEAT; requesting the telemetry it needs (MAV_CMD_SET_MESSAGE_INTERVAL) and checking it
arrives; assembling ATTITUDE + LOCAL_POSITION_NED + actuator outputs into typed samples on the
autopilot's clock, converted to the model's frames (via :mod:`companion.model.frames`, the only place
that converts) and with the commanded ω² and U reconstructed through the profile's PWM map and
the mixer; the link-lost state; the drop/gap counters. Sockets and clocks live here (and in the
CLI) only. Must not touch: observers, severity, decisions, or anything in ``sitl``.

Dialect: every connection is bound on its own to :mod:`companion.mavlink.dialect.mavftc`
(common.xml plus the project's messages) by :mod:`companion.mavlink.connection`; nothing of
pymavlink's module globals or the process environment is changed.

Clocks (deliberately two):
- Samples, gaps, drops and every event carry the autopilot's time (``time_boot_ms`` /
  ``time_usec``), never arrival time.
- The link-lost timer cannot run on the autopilot's clock: an autopilot that went silent sends
  no timestamps. On a live link it is the companion's monotonic wall clock; on a replayed tlog
  it is the tlog's own record timestamps (the 8-byte header, the wall time at recording), so a
  replay sees the link losses the recording companion would have seen, at any replay speed.
"""

from __future__ import annotations

import enum
import math
import socket
import struct
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.adapters.base import AutopilotIdentity, CommandChannel, CommandConfig, CommandOutcome
from companion.adapters.px4 import FlippedOnGround, StoppedOutputHold
from companion.contact import ContactConfig, GroundContactRule
from companion.mavlink import connection as mavconn
from companion.mavlink.dialect import mavftc
from companion.model import frames
from companion.model.vehicle import PwmMap, VehicleProfile
from companion.samples import Sample

#: The companion's own identity on the link (DESIGN.md "Protocol").
COMPANION_COMPONENT_ID = mavftc.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
HEARTBEAT_PERIOD_S = 1.0
UDP_RCVBUF_BYTES = 4 << 20
DEFAULT_HEARTBEAT_TIMEOUT_S = 3.0

MSG_ATTITUDE = mavftc.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_SERVO_OUTPUT_RAW = mavftc.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
MSG_ACTUATOR_OUTPUT_STATUS = mavftc.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
MSG_EXTENDED_SYS_STATE = mavftc.MAVLINK_MSG_ID_EXTENDED_SYS_STATE

_TELEMETRY = (MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_SERVO_OUTPUT_RAW, MSG_ACTUATOR_OUTPUT_STATUS)

#: Messages the link decodes on a UDP link (everything else is logged but not decoded).
_USED_MESSAGES = frozenset(_TELEMETRY) | {
    mavftc.MAVLINK_MSG_ID_HEARTBEAT, mavftc.MAVLINK_MSG_ID_COMMAND_ACK, mavftc.MAVLINK_MSG_ID_STATUSTEXT,
    MSG_EXTENDED_SYS_STATE, mavftc.MAVLINK_MSG_ID_SYS_STATUS, mavftc.MAVLINK_MSG_ID_PARAM_VALUE,
    mavftc.MAVLINK_MSG_ID_MESSAGE_INTERVAL, mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    mavftc.MAVLINK_MSG_ID_HOME_POSITION,
}


_mcrf4xx = getattr(mavftc, "mcrf4xx", None)  # fastcrc's CRC-16/MCRF4XX, as the dialect uses


def _fast_decoder(cls: Any, unpacker: struct.Struct | None = None) -> tuple[Any, int, int, bytes]:
    """(struct unpacker, the bytes it reads, the full payload size, CRC_EXTRA byte) of one hot
    telemetry message; ``unpacker`` reads only a leading part of the payload (the motors' outputs
    of ACTUATOR_OUTPUT_STATUS, not all 32).

    pymavlink's decode builds a message object field by field (~9–13 µs per message here); the
    link needs only the values, so :meth:`Link._split_datagram` checks and unpacks these itself.
    Same checks: length, CRC with the message's CRC_EXTRA; MAVLink 2 trailing-zero truncation is
    undone by padding. Signed packets take the full decoder. tests/unit/test_link_frames.py
    checks the values equal pymavlink's.
    """
    u = unpacker or cls.unpacker
    return u, u.size, cls.unpacker.size, bytes((cls.crc_extra,))


def _actuator_head(n_rotors: int) -> struct.Struct:
    """ACTUATOR_OUTPUT_STATUS up to the motors' outputs: time_usec, active, actuator[:n]."""
    full = mavftc.MAVLink_actuator_output_status_message.unpacker.format
    if not str(full).startswith("<QI"):  # wire order (sorted by size) as the dialect packs it
        raise LinkError(f"unexpected ACTUATOR_OUTPUT_STATUS layout {full!r}")
    return struct.Struct(f"<QI{n_rotors}f")


_FAST = {
    MSG_ATTITUDE: _fast_decoder(mavftc.MAVLink_attitude_message),
    MSG_LOCAL_POSITION_NED: _fast_decoder(mavftc.MAVLink_local_position_ned_message),
    MSG_ACTUATOR_OUTPUT_STATUS: _fast_decoder(mavftc.MAVLink_actuator_output_status_message),
    MSG_SERVO_OUTPUT_RAW: _fast_decoder(mavftc.MAVLink_servo_output_raw_message),
}

#: A message decoded by the link's own UDP path is the plain tuple ``(msg_id, src_system,
#: src_component, values)`` (values in wire order); pymavlink's are message objects. A tuple,
#: not a class: one is made per message, 2,000 a second.
_Fast = tuple


class _Raw(enum.Enum):
    NONE = 0  # mavutil recv_msg (serial, tlog)
    DATAGRAM = 1  # UDP: whole packets per read
    STREAM = 2  # TCP: parse_buffer


#: Heartbeats from these vehicle types are never taken for the autopilot.
_NOT_AUTOPILOT_TYPES = {
    mavftc.MAV_TYPE_GCS, mavftc.MAV_TYPE_ONBOARD_CONTROLLER, mavftc.MAV_TYPE_GIMBAL,
    mavftc.MAV_TYPE_ADSB, mavftc.MAV_TYPE_CAMERA, mavftc.MAV_TYPE_ANTENNA_TRACKER,
}


class LinkError(ConnectionError):
    """The connection could not be opened or used."""


class LinkTimeout(TimeoutError):
    """Waited for the autopilot (or a message) longer than allowed."""


class LinkState(enum.Enum):
    WAITING = "waiting"  # no autopilot heartbeat seen yet
    CONNECTED = "connected"
    LOST = "lost"  # autopilot heartbeat missing for heartbeat_timeout_s


@dataclass(frozen=True)
class LinkEvent:
    """Something the link noticed, stamped with the newest autopilot time known.

    kind: ``link`` (detail ``state``: connected / lost / reconnected), ``gap`` (``gap_ms``,
    ``expected_ms``), ``reboot`` (autopilot time went backwards), ``stream`` (``message``,
    ``status``: ok / requested / missing / slow, ``rate_hz``).
    """

    kind: str
    t_boot_ms: int
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass
class LinkStats:
    """Counters; every dropped message is counted under exactly one reason."""

    messages_in: int = 0
    messages_out: int = 0
    samples: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    late: int = 0
    non_finite: int = 0
    incomplete: int = 0  # a frame with no position or actuator data recent enough
    not_autopilot: int = 0  # telemetry from another system/component, or before the autopilot was found
    while_lost: int = 0
    not_decoded: int = 0  # UDP messages the link does not use (logged to the tlog, not decoded)
    unknown: int = 0  # unparseable or not in the mavftc dialect (e.g. ardupilotmega-only ids)
    gaps: int = 0
    gap_ms_total: int = 0
    reboots: int = 0
    reconnects: int = 0

    @property
    def dropped_samples(self) -> int:
        return self.duplicate + self.out_of_order + self.non_finite + self.incomplete


class PollResult:
    """What one :meth:`Link.poll` gave. A plain slots class: one is made per poll (a dataclass
    with three ``default_factory`` lists costs ~3× as much to build)."""

    __slots__ = ("samples", "events", "messages")

    def __init__(self) -> None:
        self.samples: list[Sample] = []
        self.events: list[LinkEvent] = []
        #: Non-telemetry messages from the autopilot the caller may want (COMMAND_ACK,
        #: STATUSTEXT, EXTENDED_SYS_STATE, HEARTBEAT ...), in arrival order.
        self.messages: list[Any] = []


@dataclass(frozen=True)
class LinkConfig:
    source_system: int = 1
    source_component: int = COMPANION_COMPONENT_ID
    heartbeat_timeout_s: float = DEFAULT_HEARTBEAT_TIMEOUT_S
    dry_run: bool = False
    #: Rate asked for each telemetry stream (SET_MESSAGE_INTERVAL) when it arrives slower.
    stream_rate_hz: float = 100.0
    #: A stream arriving at less than this fraction of stream_rate_hz is requested (and, after
    #: the check window, reported as slow).
    stream_ok_fraction: float = 0.8
    stream_check_window_s: float = 2.0
    #: Position / actuator data older than this (autopilot time) does not make a sample.
    max_hold_ms: int = 100
    #: A step in sample time beyond this many nominal periods is a gap.
    gap_factor: float = 3.0
    #: Autopilot time jumping back by more than this is a reboot, not an out-of-order sample.
    reboot_backstep_ms: int = 5000
    target_system: int | None = None  # lock onto this system id only (None: first autopilot)
    baud: int = 57600
    #: The contact rule's thresholds (the bounds file's ``[observer.contact]``, as the observers').
    contact: ContactConfig = field(default_factory=ContactConfig)


def is_tlog(master: str) -> bool:
    return master.lower().endswith((".tlog", ".mavlink")) and ":" not in master.split("/")[-1]


def open_connection(master: str, config: LinkConfig) -> Any:
    """Open a pymavlink connection with the mavftc dialect; raise :class:`LinkError` if it fails."""
    device, baud = master, config.baud
    if "," in master and not master.startswith(("udp", "tcp")):
        device, _, baud_s = master.partition(",")
        try:
            baud = int(baud_s)
        except ValueError:
            raise LinkError(f"--master {master!r}: baud rate {baud_s!r} is not an integer") from None
    if is_tlog(device) and not Path(device).is_file():
        raise LinkError(f"--master {master!r}: no such tlog file")
    try:
        conn = mavconn.open_connection(device, config.source_system, config.source_component, baud=baud)
    except (OSError, ValueError) as exc:
        raise LinkError(f"--master {master!r}: {exc}") from exc
    port = getattr(conn, "port", None)
    if type(conn).__name__ == "mavudp" and port is not None:
        # A burst (the autopilot catching up, a scheduler hiccup here) must queue in the kernel,
        # not be dropped: 4 MB holds ~60k messages, many seconds of 2,000 messages/s.
        try:
            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
        except OSError:
            pass
    if not mavconn.is_bound(conn):  # a pymavlink change would silently lose our messages
        raise LinkError(f"--master {master!r}: the connection does not parse the mavftc dialect")
    return conn


#: ``all(map(_isfinite, values))``: the finiteness check of every telemetry message, its loop in C.
_isfinite = math.isfinite


class _StreamMonitor:
    """Counts telemetry per message id in autopilot time, to check requested rates."""

    def __init__(self) -> None:
        self.first_ms: dict[int, int] = {}
        self.last_ms: dict[int, int] = {}
        self.count: dict[int, int] = {}

    def note(self, msg_id: int, t_ms: int) -> None:
        if msg_id not in self.first_ms:
            self.first_ms[msg_id] = t_ms
            self.count[msg_id] = 0
        self.count[msg_id] += 1
        self.last_ms[msg_id] = t_ms

    def rate_hz(self, msg_id: int) -> float:
        n = self.count.get(msg_id, 0)
        if n < 2:
            return 0.0
        span_ms = self.last_ms[msg_id] - self.first_ms[msg_id]
        return 1000.0 * (n - 1) / span_ms if span_ms > 0 else 0.0

    def reset(self) -> None:
        self.first_ms.clear()
        self.last_ms.clear()
        self.count.clear()


@dataclass(slots=True)  # not frozen, as _Fast: one per sample; nothing mutates it
class _Attitude:
    t_ms: int
    euler: frames.Vec3
    rates: frames.Vec3


class Link:
    """A MAVLink connection to one autopilot, yielding :class:`~companion.samples.Sample`.

    Call :meth:`poll` repeatedly; each call handles at most ``max_messages`` messages and waits
    at most ``timeout_s`` for them (a replay never waits), so a caller's loop stays responsive.
    """

    def __init__(
        self,
        master: str,
        profile: VehicleProfile,
        config: LinkConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        on_message: Callable[[bytes, float], None] | None = None,
        connection: Any = None,
    ) -> None:
        self.master = master
        self.config = config or LinkConfig()
        self.profile = profile
        self.replay = is_tlog(master)
        self._clock = clock
        self._wall_clock = wall_clock
        #: Called with (raw bytes, wall time s) for every message received and sent (the tlog).
        self._on_message = on_message
        self._conn = connection if connection is not None else open_connection(master, self.config)
        kind = type(self._conn).__name__
        # ``datagrams = True`` lets a test/benchmark connection take the UDP path
        if kind == "mavudp" or getattr(self._conn, "datagrams", False):
            self._raw = _Raw.DATAGRAM
        elif kind in ("mavtcp", "mavtcpin"):
            self._raw = _Raw.STREAM
        else:
            self._raw = _Raw.NONE
        self._skip_ids = frozenset(mavftc.mavlink_map) - _USED_MESSAGES
        self._fast = dict(_FAST)
        self._fast[MSG_ACTUATOR_OUTPUT_STATUS] = _fast_decoder(mavftc.MAVLink_actuator_output_status_message,
                                                               _actuator_head(profile.n_rotors))
        self._rx: deque[Any] = deque()
        self._mixer = profile.mixer()
        #: The PWM map in use (the profile's until :meth:`set_pwm_map`) and the thrust scale
        #: (1 until :meth:`set_thrust_scale`): together the commanded ω² of every sample.
        self.pwm_map: PwmMap = profile.pwm
        self.thrust_scale = 1.0
        self._pwm_lo = 0.0
        self._pwm_inv_span = 1.0
        self._expo = 0.0
        self._w2_max = 0.0
        self.set_pwm_map(profile.pwm)
        self._n_rotors = profile.n_rotors
        self.state = LinkState.WAITING
        self.autopilot: AutopilotIdentity | None = None
        self.armed = False
        self.custom_mode = 0
        self.base_mode = 0
        self.landed_state = mavftc.MAV_LANDED_STATE_UNDEFINED
        self.stats = LinkStats()
        self.eof = False
        self.commands = CommandChannel(self.send, CommandConfig())
        #: False once an adapter has asked for its own stream rates (:meth:`request_stream_rates`,
        #: the ArduPilot/PX4 adapters): the link then only checks what arrives, against them.
        self.request_streams = True
        #: Expected rate per message id (Hz) where an adapter asked for one; the others are
        #: judged against ``config.stream_rate_hz``. One stream check, here, for every adapter.
        self.expected_rates_hz: dict[int, float] = {}
        self._stream_outcomes: dict[int, CommandOutcome] = {}
        # Real autopilots (docs/real_autopilots.md): PX4 stops a failed motor's output in flight
        # (hold its last command), and land detectors lag lift-off and touchdown (the contact rule).
        self._stopped_hold = StoppedOutputHold(profile.n_rotors)
        self._ground = GroundContactRule(self.config.contact)
        self._flipped = FlippedOnGround()
        #: Tilted beyond 60° and still for 2 s (autopilot time): on the ground whatever it reports.
        self.flipped_on_ground = False
        self._events: list[LinkEvent] = []
        self._last_hb_s: float | None = None  # link-lost clock (see module docstring)
        self._next_hb_out_s = -math.inf
        self._replay_now_s = 0.0
        #: A replay's first record stamp (where its clock starts); None live or before one.
        self.first_record_s: float | None = None
        self._t_latest_ms = 0  # newest autopilot time seen in any accepted telemetry
        self._streams = _StreamMonitor()
        self._stream_check_at_s: float | None = None
        self._stream_phase = 0  # 0 = first look, 1 = requested, re-check, 2 = done
        # frame assembly state (see _reset_assembly)
        self._pending: _Attitude | None = None
        self._pos_t_ms = -1
        self._act_t_ms = -1
        self._pos: frames.Vec3 = (0.0, 0.0, 0.0)
        self._vel: frames.Vec3 = (0.0, 0.0, 0.0)
        self._omega_sq: tuple[float, ...] = ()
        self._have_actuator_status = False
        self._last_sample_ms = -1
        self._period_ms = 0.0
        self._reset_assembly()

    # -- public -------------------------------------------------------------------------
    @property
    def now_s(self) -> float:
        """The link's clock: monotonic wall time live, tlog record time in a replay."""
        return self._replay_now_s if self.replay else self._clock()

    @property
    def t_boot_ms(self) -> int:
        """Newest autopilot time seen (ATTITUDE), for stamping things that are not samples."""
        return self._t_latest_ms

    @property
    def can_send(self) -> bool:
        return not self.replay and not self.config.dry_run

    def set_pwm_map(self, pwm: PwmMap) -> None:
        """Use ``pwm`` (e.g. the autopilot's own MOT_* parameters) for the commanded ω² from now on.

        Samples already emitted keep the map they were made with; the actuator values held for
        the frame being assembled are not re-converted (one frame at most, ~10 ms).
        """
        self.pwm_map = pwm
        self._pwm_lo = pwm.pwm_low_us
        self._pwm_inv_span = 1.0 / (pwm.pwm_high_us - pwm.pwm_low_us)
        self._expo = pwm.thrust_expo
        self.set_thrust_scale(self.thrust_scale)

    def set_thrust_scale(self, scale: float) -> None:
        """Multiply the thrust per command by ``scale`` (a hover calibration, companion.calibration).

        Same effect as :func:`companion.calibration.apply_thrust_scale` on the profile: ω²_max
        (and so U_T and the yaw torque d·ω²) scales; the mixer's b and d stay.
        """
        if not (scale > 0.0 and math.isfinite(scale)):
            raise ValueError(f"thrust scale must be finite and > 0, got {scale}")
        self.thrust_scale = float(scale)
        self._w2_max = self.profile.omega_sq_max_rad2_s2 * self.thrust_scale

    def send(self, msg: Any) -> bool:
        """Send a dialect message object; False (and nothing sent) in replay or dry run."""
        if not self.can_send:
            return False
        try:
            self._conn.mav.send(msg)
        except OSError:
            # udpout to a closed port etc.: the link-lost logic reports the consequences
            return False
        self.stats.messages_out += 1
        if self._on_message is not None:
            self._on_message(msg.get_msgbuf(), self._wall_clock())
        return True

    def poll(self, max_messages: int = 500, timeout_s: float = 0.02) -> PollResult:
        """Receive and process up to ``max_messages``; wait up to ``timeout_s`` for the first."""
        out = PollResult()
        conn = self._conn
        # The wait is about the socket, not the link's logic: always real monotonic time (an
        # injected test clock may stand still).
        deadline = time.monotonic() + timeout_s
        handled = 0
        rx = self._rx
        handle = self._handle
        while handled < max_messages:
            if rx:
                handled += 1
                handle(rx.popleft(), out)
                continue
            try:
                msgs = self._recv(conn)
            except OSError as exc:
                if self.replay:
                    raise LinkError(f"reading {self.master}: {exc}") from exc
                msgs = None  # udpout before the peer exists (ECONNREFUSED): treat as silence
            if not msgs:
                if self.replay:
                    if not self.eof and self._pending is not None:
                        self._emit(self._pending, out, exact=False)  # the file's last frame
                    self.eof = True
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or handled:
                    break
                conn.select(min(remaining, 0.01))
                continue
            room = max_messages - handled
            if len(msgs) > room:
                rx.extend(msgs[room:])  # the next poll's
                del msgs[room:]
            handled += len(msgs)
            for msg in msgs:
                handle(msg, out)
        self._housekeeping()
        out.events.extend(self._events)
        self._events.clear()
        return out

    def _recv(self, conn: Any) -> list[Any] | None:
        """The messages of the next read, or None / [] when nothing is waiting.

        Live links read whole buffers: mavutil's ``recv_msg`` costs ~3× the parse itself per
        message in bookkeeping the link does not use (per-system caches, sequence statistics),
        which matters at 2,000 messages/s. UDP datagrams hold whole packets, so they are split
        here and only the messages the link uses are decoded (CRC-checked by ``decode``); a
        datagram that is not clean MAVLink 2 goes to pymavlink's parser. TCP streams go through
        ``parse_buffer`` (packets may straddle reads). Serial ports and tlogs (whose record
        timestamps mavutil reads) use ``recv_msg``.
        """
        log = self._on_message
        if self._raw is _Raw.NONE:
            msg = conn.recv_msg()
            if msg is None:
                return None
            if log is not None and not self.replay and msg.get_type() != "BAD_DATA":
                log(msg.get_msgbuf(), self._wall_clock())
            return [msg]
        data = conn.recv(65536)
        if not data:
            return None
        if self._raw is _Raw.DATAGRAM and not conn.mav.buf_len():
            msgs = self._split_datagram(conn.mav, data)
        else:
            msgs = conn.mav.parse_buffer(data) or []
            if log is not None:
                wall = self._wall_clock()
                for m in msgs:
                    if m.get_type() != "BAD_DATA":
                        log(m.get_msgbuf(), wall)
        return msgs

    def _split_datagram(self, mav: Any, data: bytes) -> list[Any]:
        out: list[Any] = []
        i, n = 0, len(data)
        log = self._on_message
        wall = self._wall_clock() if log is not None else 0.0
        skip = self._skip_ids
        fast_ids, crc16, append = self._fast, _mcrf4xx, out.append  # locals: this runs per message
        servo_skipped = self._have_actuator_status  # SERVO_OUTPUT_RAW is not needed then
        # Offsets into ``data`` rather than a slice per packet: only the tlog and pymavlink's
        # decoder get a copy of one.
        while i < n:
            if data[i] != 0xFD or n - i < 12:
                out.extend(mav.parse_buffer(data[i:]) or [])  # MAVLink 1, garbage: the full parser
                break
            mlen = data[i + 1]
            signed = data[i + 2] & 0x01
            end = i + 12 + mlen + (13 if signed else 0)
            if end > n:
                out.extend(mav.parse_buffer(data[i:]) or [])
                break
            start, i = i, end
            msg_id = data[start + 7] | (data[start + 8] << 8) | (data[start + 9] << 16)
            if log is not None:
                log(data[start:end], wall)
            if msg_id in skip or (servo_skipped and msg_id == MSG_SERVO_OUTPUT_RAW):
                self.stats.not_decoded += 1
                continue
            fast = fast_ids.get(msg_id)
            if fast is not None and crc16 is not None and not signed:
                unpacker, need, size, crc_extra = fast
                p = start + 10  # payload
                # one CRC call over header, payload and CRC_EXTRA (a call costs more than the bytes)
                if mlen > size or crc16(data[start + 1:p + mlen] + crc_extra, 0xFFFF) != (
                        data[p + mlen] | (data[p + mlen + 1] << 8)):
                    self.stats.unknown += 1  # bad CRC or length
                    continue
                if mlen >= need:
                    values = unpacker.unpack_from(data, p)
                else:  # MAVLink 2 trailing-zero truncation: pad back
                    values = unpacker.unpack(data[p:p + mlen] + bytes(need - mlen))
                append((msg_id, data[start + 5], data[start + 6], values))
                continue
            try:
                out.append(mav.decode(bytearray(data[start:end])))
            except mavftc.MAVError:
                self.stats.unknown += 1  # bad CRC or length
        return out

    def wait_for_autopilot(self, timeout_s: float) -> AutopilotIdentity:
        """Poll until an autopilot heartbeat is seen; :class:`LinkTimeout` otherwise."""
        end = time.monotonic() + timeout_s
        while self.autopilot is None:
            if time.monotonic() > end or self.eof:
                raise LinkTimeout(f"no autopilot HEARTBEAT on {self.master} within {timeout_s:g} s")
            self.poll(timeout_s=0.05)
        return self.autopilot

    def close(self) -> None:
        try:
            self._conn.close()
        except OSError:
            pass

    def request_stream_rates(self, rates_hz: Mapping[int, float], now_s: float) -> None:
        """An adapter's stream table: ask the autopilot for each message at its rate
        (MAV_CMD_SET_MESSAGE_INTERVAL, one queued command each, sent even when nothing can be sent
        so the log shows them) and judge each stream against its own rate from now on."""
        ap = self.autopilot
        if ap is None:
            raise LinkError("request_stream_rates before the autopilot is known")
        self.request_streams = False
        self.expected_rates_hz = dict(rates_hz)
        for msg_id, rate_hz in rates_hz.items():
            def done(result: CommandOutcome, msg_id: int = msg_id) -> None:
                self._stream_outcomes[msg_id] = result

            self.commands.submit(mavftc.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, 1e6 / rate_hz), ap.system_id,
                                 ap.component_id, now_s, on_done=done)

    def stream_rates_hz(self) -> dict[str, float]:
        return {mavftc.mavlink_map[k].msgname: round(self._streams.rate_hz(k), 2)
                for k in _TELEMETRY if k in self._streams.count}

    # -- receive path -------------------------------------------------------------------
    def _handle(self, msg: Any, out: PollResult) -> None:
        self.stats.messages_in += 1
        if type(msg) is tuple:  # the link's own decode (_Fast): floats already
            mid, src_system, src_component, v = msg
            ap = self.autopilot
            if ap is None or src_system != ap.system_id or src_component != ap.component_id:
                self.stats.not_autopilot += 1
                return
            if mid == MSG_ATTITUDE:
                self._attitude(v, out)
            elif mid == MSG_LOCAL_POSITION_NED:
                self._position(v, out)
            elif mid == MSG_ACTUATOR_OUTPUT_STATUS:
                # wire order: time_usec, active, actuator[32]; only the motors' are used
                self._actuator_status(v[0], v[2:2 + self._n_rotors], out)
            else:  # SERVO_OUTPUT_RAW, wire order: time_usec, servo1..8, port, servo9..16
                self._servo_raw(v[0], v[9], v[1:9], out)
            return
        if self.replay:
            ts = getattr(msg, "_timestamp", None)
            if ts is not None:
                self._replay_now_s = float(ts)
                if self.first_record_s is None:
                    self.first_record_s = self._replay_now_s
        if self.replay:
            self._check_lost()
        mid = msg.get_msgId()
        if mid < 0:
            self.stats.unknown += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mid == mavftc.MAVLINK_MSG_ID_HEARTBEAT:
            self._on_heartbeat(msg, src)
            out.messages.append(msg)
            return
        ap = self.autopilot
        if ap is None or src != (ap.system_id, ap.component_id):
            # COMMAND_ACKs may come from another component of the autopilot's system
            if ap is not None and src[0] == ap.system_id and mid == mavftc.MAVLINK_MSG_ID_COMMAND_ACK:
                self._on_ack(msg)
                out.messages.append(msg)
            elif mid in _TELEMETRY:
                self.stats.not_autopilot += 1
            return
        if mid == MSG_ATTITUDE:
            self._on_attitude(msg, out)
        elif mid == MSG_LOCAL_POSITION_NED:
            self._on_position(msg, out)
        elif mid == MSG_ACTUATOR_OUTPUT_STATUS:
            self._on_actuator_status(msg, out)
        elif mid == MSG_SERVO_OUTPUT_RAW:
            self._on_servo_raw(msg, out)
        else:
            if mid == mavftc.MAVLINK_MSG_ID_COMMAND_ACK:
                self._on_ack(msg)
            elif mid == MSG_EXTENDED_SYS_STATE:
                self.landed_state = int(msg.landed_state)
                # no time field: counted at the newest autopilot time, for the stream check
                self._streams.note(mid, self._t_latest_ms)
            out.messages.append(msg)

    def _on_ack(self, msg: Any) -> None:
        if msg.target_system in (0, self.config.source_system) and msg.target_component in (
            0, self.config.source_component
        ):
            self.commands.on_ack(int(msg.command), int(msg.result))

    def _on_heartbeat(self, msg: Any, src: tuple[int, int]) -> None:
        if msg.type in _NOT_AUTOPILOT_TYPES or msg.autopilot == mavftc.MAV_AUTOPILOT_INVALID:
            return
        if self.autopilot is None:
            if self.config.target_system is not None and src[0] != self.config.target_system:
                return
            self.autopilot = AutopilotIdentity(src[0], src[1], int(msg.autopilot), int(msg.type))
        elif src != (self.autopilot.system_id, self.autopilot.component_id):
            return
        self.armed = bool(msg.base_mode & mavftc.MAV_MODE_FLAG_SAFETY_ARMED)
        self.base_mode = int(msg.base_mode)
        self.custom_mode = int(msg.custom_mode)
        self._last_hb_s = self.now_s
        if self.state is not LinkState.CONNECTED:
            reconnect = self.state is LinkState.LOST
            self.state = LinkState.CONNECTED
            if reconnect:
                self.stats.reconnects += 1
            # Held position/actuator data is from before the silence: never reuse it.
            self._reset_assembly()
            self._streams.reset()
            self._stream_phase = 0
            self._stream_check_at_s = self.now_s + self.config.stream_check_window_s
            self._events.append(LinkEvent("link", self._t_latest_ms, {
                "state": "reconnected" if reconnect else "connected",
                "system_id": src[0], "component_id": src[1],
                "autopilot": int(msg.autopilot), "vehicle_type": int(msg.type),
            }))

    def _on_position(self, msg: Any, out: PollResult) -> None:
        self._position((int(msg.time_boot_ms), float(msg.x), float(msg.y), float(msg.z), float(msg.vx),
                        float(msg.vy), float(msg.vz)), out)

    def _position(self, v: tuple[Any, ...], out: PollResult) -> None:
        """LOCAL_POSITION_NED in wire order (time_boot_ms, x, y, z, vx, vy, vz), floats."""
        if not all(map(_isfinite, v)):
            self.stats.non_finite += 1
            return
        t = v[0]
        if not self._accept_part(t, self._pos_t_ms):
            return
        self._streams.note(MSG_LOCAL_POSITION_NED, t)
        self._pos_t_ms = t
        self._pos = frames.ned_to_nwu((v[1], v[2], v[3]))
        self._vel = frames.ned_to_nwu((v[4], v[5], v[6]))
        p = self._pending
        if p is not None and t >= p.t_ms and self._act_t_ms >= p.t_ms:
            self._emit(p, out, exact=True)  # complete: see _attitude

    def _on_servo_raw(self, msg: Any, out: PollResult) -> None:
        raw = (msg.servo1_raw, msg.servo2_raw, msg.servo3_raw, msg.servo4_raw, msg.servo5_raw,
               msg.servo6_raw, msg.servo7_raw, msg.servo8_raw)
        self._servo_raw(int(msg.time_usec), int(msg.port), raw, out)

    def _servo_raw(self, time_usec: int, port: int, raw: tuple[int, ...], out: PollResult) -> None:
        if self._have_actuator_status:
            return  # ACTUATOR_OUTPUT_STATUS carries the same outputs as floats: prefer it
        if port != 0:
            return  # servo 9-16 bank: not motors on the frames we support
        t = self._unwrap_usec32_to_ms(time_usec)
        self._set_actuator(t, [float(v) for v in raw[: self._n_rotors]], MSG_SERVO_OUTPUT_RAW, out)

    def _on_actuator_status(self, msg: Any, out: PollResult) -> None:
        self._actuator_status(int(msg.time_usec), [float(v) for v in msg.actuator[: self._n_rotors]], out)

    def _actuator_status(self, time_usec: int, vals: Sequence[float], out: PollResult) -> None:
        """The motors' outputs (the first n_rotors of ACTUATOR_OUTPUT_STATUS.actuator), floats."""
        if not self._have_actuator_status:
            # Switching source: a SERVO_OUTPUT_RAW of the same stamp is not a duplicate of this.
            self._have_actuator_status = True
            self._act_t_ms = -1
        if not all(map(_isfinite, vals)):
            self.stats.non_finite += 1
            return
        self._set_actuator(time_usec // 1000, vals, MSG_ACTUATOR_OUTPUT_STATUS, out)

    def _set_actuator(self, t: int, pwm_us: Sequence[float], mid: int, out: PollResult) -> None:
        if not self._accept_part(t, self._act_t_ms):
            return
        ap = self.autopilot
        if ap is not None and ap.autopilot == mavftc.MAV_AUTOPILOT_PX4:
            pwm_us = self._stopped_hold(pwm_us, self.armed)
        self._streams.note(mid, t)
        self._act_t_ms = t
        self._omega_sq = self._pwm_to_omega_sq(pwm_us)
        p = self._pending
        if p is not None and t >= p.t_ms and self._pos_t_ms >= p.t_ms:
            self._emit(p, out, exact=True)  # complete: see _attitude

    def _pwm_to_omega_sq(self, pwm_us: Sequence[float]) -> tuple[float, ...]:
        # VehicleProfile.pwm_to_omega_sq per rotor with its constants hoisted into locals (it runs
        # for every rotor of every sample); tests check the two agree.
        lo, inv_span, w2_max, expo = self._pwm_lo, self._pwm_inv_span, self._w2_max, self._expo
        out = []
        for v in pwm_us:
            c = (v - lo) * inv_span
            c = 0.0 if c < 0.0 else 1.0 if c > 1.0 else c
            out.append(w2_max * ((1.0 - expo) * c + expo * c * c))
        return tuple(out)

    def _accept_part(self, t: int, last_t: int) -> bool:
        """Position/actuator parts: duplicates and out-of-order parts are dropped and counted."""
        if t == last_t:
            self.stats.duplicate += 1
            return False
        if t < last_t:
            if last_t - t > self.config.reboot_backstep_ms:
                return True  # the ATTITUDE path declares the reboot; accept the new timeline
            self.stats.out_of_order += 1
            return False
        if t <= self._last_sample_ms and self._pending is None:
            self.stats.late += 1  # its frame has been emitted with held data; still the newest part
        return True

    def _on_attitude(self, msg: Any, out: PollResult) -> None:
        self._attitude((int(msg.time_boot_ms), float(msg.roll), float(msg.pitch), float(msg.yaw),
                        float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)), out)

    def _attitude(self, vals: tuple[Any, ...], out: PollResult) -> None:
        """ATTITUDE in wire order (time_boot_ms, roll, pitch, yaw, three rates), floats."""
        if not all(map(_isfinite, vals)):
            self.stats.non_finite += 1
            return
        t = vals[0]
        newest = self._pending.t_ms if self._pending is not None else self._last_sample_ms
        if self._last_sample_ms >= 0 and newest - t > self.config.reboot_backstep_ms:
            self.stats.reboots += 1
            self._events.append(LinkEvent("reboot", t, {"from_ms": newest}))
            self._reset_assembly()
            newest = -1
        if t == newest:
            self.stats.duplicate += 1
            return
        if t < newest:
            self.stats.out_of_order += 1
            return
        self._streams.note(MSG_ATTITUDE, t)
        self._t_latest_ms = max(self._t_latest_ms, t)
        if self._pending is not None:
            self._emit(self._pending, out, exact=False)
        euler = frames.euler_mavlink_to_model(vals[1], vals[2], vals[3])
        rates = frames.frd_to_flu((vals[4], vals[5], vals[6]))
        self._pending = p = _Attitude(t, euler, rates)
        # A frame is complete once both parts are at least as new as its attitude: nothing newer
        # for this stamp can come (the project's SITL stamps a whole frame alike, so this is
        # exact). The same test ends _position and _set_actuator (inline: it runs per message).
        if self._pos_t_ms >= t and self._act_t_ms >= t:
            self._emit(p, out, exact=True)

    def _emit(self, p: _Attitude, out: PollResult, exact: bool) -> None:
        self._pending = None
        t = p.t_ms
        if (self._pos_t_ms < 0 or self._act_t_ms < 0
                or abs(t - self._pos_t_ms) > self.config.max_hold_ms
                or abs(t - self._act_t_ms) > self.config.max_hold_ms):
            self.stats.incomplete += 1
            return
        if self.state is not LinkState.CONNECTED:
            self.stats.while_lost += 1
            return
        last = self._last_sample_ms
        if last >= 0:
            dt = t - last
            nominal = self._period_ms
            if nominal > 0.0 and dt > self.config.gap_factor * nominal:
                self.stats.gaps += 1
                self.stats.gap_ms_total += dt
                self._events.append(LinkEvent("gap", t, {"gap_ms": dt, "expected_ms": round(nominal, 2)}))
            else:
                # the nominal period follows the normal spacing (gaps excluded), slowly
                self._period_ms = float(dt) if nominal <= 0.0 else nominal + 0.05 * (dt - nominal)
        self._last_sample_ms = t
        self._t_latest_ms = max(self._t_latest_ms, t)
        omega_sq = self._omega_sq
        u = self._mixer.forward(omega_sq)
        self.stats.samples += 1
        ls = self.landed_state
        on_ground = None if ls == mavftc.MAV_LANDED_STATE_UNDEFINED else (
            ls == mavftc.MAV_LANDED_STATE_ON_GROUND)
        ap = self.autopilot
        if ap is not None and ap.autopilot != mavftc.MAV_AUTOPILOT_GENERIC:
            # ArduPilot/PX4 flag lift-off early and touchdown seconds late; the project's SITL
            # reports ground contact as it happens, so it keeps its own flag.
            if self._ground.update(t / 1000.0, self._pos[2], self._vel[2], on_ground,
                                   ls == mavftc.MAV_LANDED_STATE_LANDING):
                on_ground = True
            self.flipped_on_ground = self._flipped.update(t / 1000.0, p.euler, self._vel)
        out.samples.append(Sample(t, self._pos, self._vel, p.euler, p.rates, omega_sq, u,
                                  on_ground=on_ground, armed=self.armed))

    def _unwrap_usec32_to_ms(self, time_usec: int) -> int:
        """SERVO_OUTPUT_RAW.time_usec is uint32 (wraps every 71.6 min): unwrap near the newest time."""
        ref_us = max(self._t_latest_ms, self._pending.t_ms if self._pending else 0) * 1000
        wraps = (ref_us - time_usec + (1 << 31)) >> 32
        return (time_usec + (max(wraps, 0) << 32)) // 1000

    def _reset_assembly(self) -> None:
        self._pending = None
        self._pos_t_ms = -1
        self._act_t_ms = -1
        self._pos = (0.0, 0.0, 0.0)
        self._vel = (0.0, 0.0, 0.0)
        self._omega_sq = (0.0,) * self._n_rotors
        self._have_actuator_status = False
        self._last_sample_ms = -1
        self._period_ms = 0.0

    # -- periodic -----------------------------------------------------------------------
    def _housekeeping(self) -> None:
        now = self.now_s
        if self.can_send and now >= self._next_hb_out_s:
            self._next_hb_out_s = now + HEARTBEAT_PERIOD_S
            self.send(mavftc.MAVLink_heartbeat_message(
                mavftc.MAV_TYPE_ONBOARD_CONTROLLER, mavftc.MAV_AUTOPILOT_INVALID, 0, 0,
                mavftc.MAV_STATE_ACTIVE, 3,
            ))
        self._check_lost()
        if self.state is LinkState.CONNECTED and self._stream_phase < 2:
            self._check_streams(now)
        self.commands.service(now)

    def _check_lost(self) -> None:
        # In a replay this runs per message, so the loss is declared at the exact record; live it
        # runs once per poll (bounded by poll's timeout), which is well inside the 3 s.
        if self.state is not LinkState.CONNECTED or self._last_hb_s is None:
            return
        now = self.now_s
        if now - self._last_hb_s <= self.config.heartbeat_timeout_s:
            return
        self.state = LinkState.LOST
        # A pending frame would be stale by the time anything could act on it.
        self._pending = None
        self.commands.cancel_all()
        self._events.append(LinkEvent("link", self._t_latest_ms, {
            "state": "lost", "silent_s": round(now - self._last_hb_s, 3),
        }))

    def _check_streams(self, now: float) -> None:
        if self._stream_check_at_s is None or now < self._stream_check_at_s or self._stream_phase >= 2:
            return
        ap = self.autopilot
        assert ap is not None
        default_hz = self.config.stream_rate_hz
        table = self.expected_rates_hz
        actuator, other = MSG_ACTUATOR_OUTPUT_STATUS, MSG_SERVO_OUTPUT_RAW
        if actuator not in self._streams.count:
            actuator, other = other, actuator
        # The actuator outputs are one stream in either message (PX4 answers a SERVO_OUTPUT_RAW
        # request with ACTUATOR_OUTPUT_STATUS): the one arriving is judged, at either's rate.
        expected = {MSG_ATTITUDE: table.get(MSG_ATTITUDE, default_hz),
                    MSG_LOCAL_POSITION_NED: table.get(MSG_LOCAL_POSITION_NED, default_hz),
                    actuator: table.get(actuator, table.get(other, default_hz))}
        for mid, hz in table.items():
            if mid not in expected and mid != other:
                expected[mid] = hz
        ok_fraction = self.config.stream_ok_fraction
        if self._stream_phase == 0:
            want = default_hz
            for mid in expected:
                if self._streams.rate_hz(mid) < want * ok_fraction and self.can_send and self.request_streams:
                    interval_us = 1e6 / want
                    self.commands.submit(mavftc.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, interval_us),
                                         ap.system_id, ap.component_id, now)
                    self._events.append(LinkEvent("stream", self._t_latest_ms, {
                        "message": mavftc.mavlink_map[mid].msgname, "status": "requested",
                        "rate_hz": round(self._streams.rate_hz(mid), 2), "requested_hz": want,
                    }))
            self._streams.reset()
            self._stream_phase = 1
            self._stream_check_at_s = now + self.config.stream_check_window_s
            return
        refused = (CommandOutcome.DENIED, CommandOutcome.UNSUPPORTED, CommandOutcome.FAILED)
        for mid, want in expected.items():
            r = self._streams.rate_hz(mid)
            if r >= want * ok_fraction:
                status = "ok"
            elif self._stream_outcomes.get(mid) in refused:
                status = "refused"
            else:
                status = "missing" if r == 0.0 else "slow"
            self._events.append(LinkEvent("stream", self._t_latest_ms, {
                "message": mavftc.mavlink_map[mid].msgname, "status": status, "rate_hz": round(r, 2),
                "expected_hz": want,
            }))
        self._stream_phase = 2
