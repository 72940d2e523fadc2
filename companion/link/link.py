"""The link to one autopilot: its state machine, the poll loop and what goes out.

Owns: announcing the companion (HEARTBEAT every second of the autopilot's time, and at least
every second of wall time; MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
component 191); MAVLink 2 signing of everything sent and verification of everything received
(with a key, :mod:`companion.mavlink.signing`); binding the autopilot to the source address of
its first HEARTBEAT (``bind_source``); finding the autopilot by its HEARTBEAT; having its plugin
chosen once (by HEARTBEAT, else by the AUTOPILOT_VERSION it is asked for) and applying what the
plugin gives (an actuator filter, the link's own contact judgement); the link-lost state; the
command channel and the stream check's schedule; the poll loop that hands each message to frame
assembly (:mod:`companion.link.assembly`) or to the caller. Sockets and clocks live here, in
:mod:`companion.link.transport` and in the CLI only. Must not touch: observers, severity,
decisions, which autopilot this is (the plugin knows), or anything in ``sitl``.

Clocks (deliberately two):
- Samples, gaps, drops and every event carry the autopilot's time (``time_boot_ms`` /
  ``time_usec``), never arrival time.
- The link-lost timer cannot run on the autopilot's clock: an autopilot that went silent sends
  no timestamps. On a live link it is the companion's monotonic wall clock; on a replayed tlog
  it is the tlog's own record timestamps (the 8-byte header, the wall time at recording), so a
  replay sees the link losses the recording companion would have seen, at any replay speed.
  Two rules: no HEARTBEAT for ``heartbeat_timeout_s``, or neither a HEARTBEAT nor newer
  telemetry from the autopilot for ``silence_timeout_s`` (a killed autopilot is noticed within
  2 s); only a HEARTBEAT re-acquires a lost link.
- The companion's own HEARTBEAT is paced on the autopilot's clock (the newest telemetry stamp),
  so the autopilot's sim-time companion-loss rule sees the same rate at any ``--speedup``; a
  wall-clock leg sends one at least every second as well (a silent autopilot, or one whose
  stamps stall, still sees it).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from companion.adapters.base import AutopilotIdentity, CommandChannel, CommandConfig
from companion.adapters.plugin import AutopilotPlugin
from companion.link.assembly import FrameAssembler
from companion.link.ground import GroundJudge
from companion.link.omega import PwmToOmegaSq
from companion.link.records import (
    LinkConfig,
    LinkError,
    LinkEvent,
    LinkState,
    LinkStats,
    PollResult,
)
from companion.link.steady import RecordLog, steady_path
from companion.link.streams import StreamCheck, StreamMonitor
from companion.link.transport import (
    MAX_READ_BYTES,
    MSG_ACTUATOR_OUTPUT_STATUS,
    MSG_ATTITUDE,
    MSG_EXTENDED_SYS_STATE,
    MSG_LOCAL_POSITION_NED,
    MSG_SERVO_OUTPUT_RAW,
    REC_BAD,
    REC_DECODED,
    REC_HOT,
    TELEMETRY,
    DatagramSplitter,
    InputWait,
    ReadPath,
    TlogReader,
    datagram_reader,
    is_tlog,
    open_connection,
    read_path,
)
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import MAX_PACKET_LEN, STX_V1, STX_V2, iter_packets
from companion.mavlink.signing import Signer, Verifier
from companion.model.vehicle import PwmMap, VehicleProfile

HEARTBEAT_PERIOD_S = 1.0
HEARTBEAT_PERIOD_MS = int(HEARTBEAT_PERIOD_S * 1000)
#: The signing link id of the companion's one link (contract: link ids 0.. in command-line order)
SIGNING_LINK_ID = 0
#: MAVLink protocol version the companion's HEARTBEAT declares (mavlink_version field)
MAVLINK_VERSION = 3
#: The most input work one poll does before the link's schedule runs (its HEARTBEAT, the
#: link-loss check, command retries), however much waits [s]: a fiftieth of the HEARTBEAT's
#: period (20 ms), so a flood delays it by a few percent at most.
INPUT_BUDGET_S = HEARTBEAT_PERIOD_S / 50

#: The steady path (companion/link/steady.py) refused this many datagrams in a row: the autopilot
#: does not send whole frames in one datagram (ArduPilot and PX4 send a message per datagram),
#: so it is asked only for every STEADY_RETRY_EVERY-th datagram from then on (its refusal costs a
#: compiled call, ~2 µs); one it takes makes it the first choice again
STEADY_REFUSALS_BEFORE_BACKOFF = 8
STEADY_RETRY_EVERY = 64
#: The most a signed stream keeps of a packet cut by a read: one whole packet less a byte
MAX_STREAM_TAIL = MAX_PACKET_LEN - 1
_START_BYTES = (STX_V2, STX_V1)
#: Source ids no packet carries (ids are bytes): before the autopilot is found no hot telemetry is used
_NO_SOURCE = (-1, -1)


def _next_start(data: bytes, i: int) -> int:
    """The offset of the first MAVLink start byte at or after ``i`` (``len(data)``: none)."""
    found = [j for j in (data.find(bytes((b,)), i) for b in _START_BYTES) if j >= 0]
    return min(found) if found else len(data)


def _each(log: Callable[[bytes, float], None]) -> Callable[[list[bytes], float], None]:
    """A per-packet ``on_message`` as the per-datagram hook: each packet in turn."""

    def log_each(packets: list[bytes], wall_s: float) -> None:
        for p in packets:
            log(p, wall_s)

    return log_each


#: Heartbeats from these vehicle types are never taken for the autopilot.
_NOT_AUTOPILOT_TYPES = {
    mavftc.MAV_TYPE_GCS, mavftc.MAV_TYPE_ONBOARD_CONTROLLER, mavftc.MAV_TYPE_GIMBAL,
    mavftc.MAV_TYPE_ADSB, mavftc.MAV_TYPE_CAMERA, mavftc.MAV_TYPE_ANTENNA_TRACKER,
}
#: COMMAND_ACK target ids that mean "any system / component"
_BROADCAST = 0
#: The values an autopilot's HEARTBEAT may carry (the dialect's enums, without their _ENUM_END)
_MAV_TYPES = frozenset(k for k, v in mavftc.enums["MAV_TYPE"].items() if not v.name.endswith("_ENUM_END"))
_MAV_RESULTS = frozenset(k for k, v in mavftc.enums["MAV_RESULT"].items() if not v.name.endswith("_ENUM_END"))
_LANDED_STATES = frozenset(k for k, v in mavftc.enums["MAV_LANDED_STATE"].items()
                           if not v.name.endswith("_ENUM_END"))
_MAV_AUTOPILOTS = frozenset(k for k, v in mavftc.enums["MAV_AUTOPILOT"].items()
                            if not v.name.endswith("_ENUM_END"))


class PluginChoice(Protocol):
    """How the link has its autopilot's plugin chosen (:class:`companion.adapters.registry.PluginChooser`)."""

    def by_heartbeat(self, autopilot: AutopilotIdentity) -> AutopilotPlugin | None: ...

    def by_version(self, autopilot: AutopilotIdentity, version: Any) -> AutopilotPlugin: ...

    def unidentified(self, autopilot: AutopilotIdentity) -> AutopilotPlugin: ...


class Link:
    """A MAVLink connection to one autopilot, yielding :class:`~companion.samples.Sample`.

    Call :meth:`poll` repeatedly; each call handles at most ``max_messages`` messages (on UDP,
    whole datagrams: the last may take it beyond) and waits at most ``timeout_s`` for them (a
    replay never waits), so a caller's loop stays responsive.
    Without :meth:`use_plugins` no plugin is ever chosen and the outputs are taken as they are.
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
        on_packets: Callable[[list[bytes], float], None] | None = None,
        on_records: RecordLog | None = None,
        connection: Any = None,
    ) -> None:
        self.master = master
        self.config = config or LinkConfig()
        self.profile = profile
        self.replay = is_tlog(master)
        #: False in a replay or a dry run: nothing is sent (a plain attribute: read per poll and send)
        self.can_send = not self.replay and not self.config.dry_run
        self._clock = clock
        self._wall_clock = wall_clock
        #: Called with (raw bytes, wall time s) for every message received and sent (the tlog).
        self._on_message = on_message
        #: Called with (the packets of one datagram, their wall time s) where ``on_message`` would
        #: be called per packet, when given (the tlog's one write per datagram)
        self._on_packets = on_packets if on_packets is not None or on_message is None else _each(on_message)
        if connection is not None:
            self._conn = connection
        elif self.replay:
            if not Path(master).is_file():
                raise LinkError(f"--master {master!r}: no such tlog file")
            self._conn = TlogReader(master, profile.n_rotors)
        else:
            self._conn = open_connection(master, self.config)
        self._path = read_path(self._conn)
        self._wait = InputWait(self._conn)
        self._read_datagram = datagram_reader(self._conn)
        #: How waiting input is read: a datagram at a time, each handled whole; or in messages
        if self._path is ReadPath.DATAGRAM:
            self._read_input = self._read_datagrams
        else:
            self._read_input = self._read
            self._recv = {ReadPath.STREAM: self._recv_stream, ReadPath.MESSAGES: self._recv_message,
                          ReadPath.TLOG: self._recv_records}[self._path]
        self._handle_one = self._handle_record if self._path is ReadPath.TLOG else self._handle
        self._n_rotors = profile.n_rotors
        self.stats = LinkStats()
        self._events: list[LinkEvent] = []
        self._splitter = DatagramSplitter(profile.n_rotors, self.stats)
        self._rx: deque[Any] = deque()
        self._omega = PwmToOmegaSq(profile)
        self._streams = StreamMonitor()
        self._stream_check = StreamCheck(self._streams, self.config.stream_rate_hz,
                                         self.config.stream_ok_fraction, self.config.stream_check_window_s)
        judge = GroundJudge(self.config.contact)
        #: The contact rule the link judges with when its plugin asks (one config with the observers').
        self._ground = judge.rule
        self._asm = FrameAssembler(self.config, profile.n_rotors, profile.mixer(), self._omega, self.stats,
                                   self._events, self._streams, judge)
        asm = self._asm
        #: The hot telemetry's handlers (the splitter's and the replay's own decode), by message
        #: id, each given the values in wire order
        self._hot: dict[int, Callable[[tuple[Any, ...], PollResult], None]] = {
            MSG_ATTITUDE: asm.attitude,
            MSG_LOCAL_POSITION_NED: asm.position,
            MSG_ACTUATOR_OUTPUT_STATUS: asm.actuator_status_wire,
            mavftc.MAVLINK_MSG_ID_ESC_STATUS: asm.esc_status_wire,
            MSG_SERVO_OUTPUT_RAW: asm.servo_raw_wire,
        }
        #: Where the steady path's tlog records go (the tlog itself, when ``on_packets`` is its)
        self._on_records = on_records
        #: A whole telemetry frame in one datagram in one compiled call (where compiled, on UDP,
        #: and with the tlog's records where there is a tlog)
        logged = self._on_packets is None or on_records is not None
        self._steady = steady_path(asm, profile.n_rotors, self.stats, self._streams) if (
            self._path is ReadPath.DATAGRAM and logged) else None
        #: datagrams the steady path refused in a row (or was not asked since it refused them)
        self._steady_refused = 0
        self.state = LinkState.WAITING
        self.autopilot: AutopilotIdentity | None = None
        self.custom_mode = 0
        self.eof = False
        self.commands = CommandChannel(self.send, CommandConfig())
        #: The autopilot's plugin once chosen (None before, or without :meth:`use_plugins`).
        self.plugin: AutopilotPlugin | None = None
        self._plugins: PluginChoice | None = None
        self._identify_by_s: float | None = None  # waiting for AUTOPILOT_VERSION until then
        self._last_hb_s: float | None = None  # link-lost clock (see module docstring)
        self._lost_at_s = math.inf  # the link clock's time after which the link is lost
        self._next_hb_out_s = -math.inf
        self._hb_out_ap_ms = -HEARTBEAT_PERIOD_MS  # autopilot time of the last HEARTBEAT sent
        #: The autopilot's newest telemetry stamp at the last poll: its advance is the live
        #: link's liveness (read once per poll, nothing per message)
        self._alive_t_ms = -1
        key = self.config.signing_key
        self._signer = Signer(key, SIGNING_LINK_ID) if key is not None else None
        #: Verifies every received packet before it is decoded; a replay is not verified (its
        #: packets were when recorded, and their timestamps are past the one-minute window).
        self.verifier = Verifier(key) if key is not None and not self.replay else None
        self._bound_addr: Any = None  # bind_source: the autopilot's address once found
        #: Received data is screened (:meth:`_screen`): with a verifier, or once bound
        self._screening = self.verifier is not None
        self._rx_addr: Any = None  # source address of the datagram being handled
        #: A signed stream's packet cut by the last read, completed by the next (:meth:`_screen`)
        self._stream_tail = b""
        self._replay_now_s = 0.0
        #: A replay's first record stamp (where its clock starts); None live or before one.
        self.first_record_s: float | None = None
        #: When the link's timed work (:meth:`_timed`) next has something to do besides the
        #: loss deadline, commands in flight and the HEARTBEAT's leg on the autopilot's clock,
        #: which are looked at on their own (:meth:`_reschedule`)
        self._timed_due_s = -math.inf
        self._reschedule()

    # -- public -------------------------------------------------------------------------
    @property
    def now_s(self) -> float:
        """The link's clock: monotonic wall time live, tlog record time in a replay."""
        return self._replay_now_s if self.replay else self._clock()

    @property
    def t_boot_ms(self) -> int:
        """Newest autopilot time seen (ATTITUDE), for stamping things that are not samples."""
        return self._asm.t_latest_ms

    @property
    def armed(self) -> bool:
        return self._asm.armed

    @property
    def landed_state(self) -> int:
        return self._asm.landed_state

    @property
    def flipped_on_ground(self) -> bool:
        """Tilted beyond 60° and still for 2 s (autopilot time): on the ground whatever it reports."""
        return self._asm.flipped_on_ground

    @property
    def pwm_map(self) -> PwmMap:
        """The PWM map in use: the profile's until :meth:`set_pwm_map`."""
        return self._omega.pwm_map

    @property
    def thrust_scale(self) -> float:
        """The thrust scale in use: 1 until :meth:`set_thrust_scale`."""
        return self._omega.thrust_scale

    @property
    def request_streams(self) -> bool:
        """False once a plugin has asked for its own stream rates (:meth:`request_stream_rates`)."""
        return self._stream_check.request_streams

    @property
    def expected_rates_hz(self) -> dict[int, float]:
        return self._stream_check.expected_rates_hz

    def use_plugins(self, plugins: PluginChoice) -> None:
        """Have the autopilot's plugin chosen by ``plugins`` once it is found."""
        if self.autopilot is not None:
            raise LinkError("use_plugins after the autopilot was found: its plugin is chosen once")
        self._plugins = plugins

    def set_pwm_map(self, pwm: PwmMap) -> None:
        """Use ``pwm`` (e.g. the autopilot's own motor model) for the commanded ω² from now on.

        Samples already emitted keep the map they were made with; the actuator values held for
        the frame being assembled are not re-converted (one frame at most, ~10 ms).
        """
        self._omega.set_pwm_map(pwm)

    def set_thrust_scale(self, scale: float) -> None:
        """Multiply the thrust per command by ``scale`` (a hover calibration, companion.calibration)."""
        self._omega.set_thrust_scale(scale)

    def send(self, msg: Any) -> bool:
        """Send a dialect message object; False (and nothing sent) in replay or dry run."""
        if not self.can_send:
            return False
        signer = self._signer
        try:
            if signer is None:
                self._conn.mav.send(msg)
                buf = msg.get_msgbuf()
            else:
                # pymavlink's own signing stays off: its packet is signed here
                mav = self._conn.mav
                buf = signer.sign(msg.pack(mav))
                mav.seq = (mav.seq + 1) % 256
                mav.total_packets_sent += 1
                mav.total_bytes_sent += len(buf)
                self._conn.write(buf)
        except OSError:
            # udpout to a closed port etc.: the link-lost logic reports the consequences
            return False
        self.stats.messages_out += 1
        if self._on_message is not None:
            self._on_message(buf, self._wall_clock())
        return True

    def poll(self, max_messages: int = 500, timeout_s: float = 0.02) -> PollResult:
        """Wait up to ``timeout_s`` for input (one select on the link's socket: nothing runs in
        between), handle what is waiting, then run the link's own schedule (HEARTBEAT, link
        loss, stream check, command retries).

        Input gets at most ``max_messages`` messages (UDP: whole datagrams) and
        :data:`INPUT_BUDGET_S` of work per poll, whatever arrives: a flood waits in the socket
        and the schedule still runs on time.
        A replay never waits. A caller that waits until :meth:`next_due_s` (as the companion's
        loop does) wakes only for input or for something the link must do.
        """
        out = PollResult()
        if self._rx or self.replay or self._wait.wait(timeout_s):
            self._read_input(max_messages, out)
        self._housekeeping()
        events = self._events
        if events:
            out.events.extend(events)
            events.clear()
        return out

    def next_due_s(self) -> float:
        """When (link clock) the link must next act unasked: its HEARTBEAT's wall-clock leg, the
        link-loss deadline, the stream check's next look, giving up on identification, a
        command's retry or time-out; ``math.inf`` when nothing is scheduled (a replay: never).
        The HEARTBEAT's leg on the autopilot's clock needs no timer: it is due on input."""
        if not self.can_send and self.replay:
            return math.inf
        due = self._timed_due_s
        commands = self.commands
        if commands.in_flight():
            due = min(due, commands.next_due_s())
        if self.state is LinkState.CONNECTED and self._lost_at_s < due:
            due = self._lost_at_s
        return due

    def _reschedule(self) -> None:
        """``_timed_due_s`` from its inputs, wherever one changes (:meth:`_timed`, a HEARTBEAT,
        the plugin chosen): the HEARTBEAT's wall-clock leg, the stream check's next look on a
        connected link, giving up on identification."""
        due = self._next_hb_out_s if self.can_send else math.inf
        if self.state is LinkState.CONNECTED:
            due = min(due, self._stream_check.due_s)
        if self._identify_by_s is not None and self._identify_by_s < due:
            due = self._identify_by_s
        self._timed_due_s = due

    def _read(self, max_messages: int, out: PollResult) -> None:
        """Handle waiting input until the socket is empty, ``max_messages`` or the time budget."""
        rx = self._rx
        handle, recv = self._handle_one, self._recv
        handled = 0
        clock = time.monotonic  # the budget is real time whatever clock the link runs on
        budget_end = clock() + INPUT_BUDGET_S
        while handled < max_messages:
            if rx:
                handled += 1
                handle(rx.popleft(), out)
                continue
            try:
                msgs = recv()
            except OSError as exc:
                if self.replay:
                    raise LinkError(f"reading {self.master}: {exc}") from exc
                return  # udpout before the peer exists (ECONNREFUSED): silence
            if msgs is None:  # nothing waiting (the end of a replay)
                if self.replay:
                    if not self.eof:
                        self._asm.flush(out)  # the file's last frame
                    self.eof = True
                return
            room = max_messages - handled
            if len(msgs) > room:
                rx.extend(msgs[room:])  # the next poll's
                del msgs[room:]
            handled += len(msgs)
            for msg in msgs:
                handle(msg, out)
            if clock() >= budget_end:
                self.stats.input_budget_hits += 1
                return

    # The read paths (one is chosen at start, :func:`~companion.link.transport.read_path`): each
    # returns the messages of the next read, [] when what was read holds none to use, None when
    # nothing is waiting. Live links read whole buffers: mavutil's ``recv_msg`` costs ~3× the
    # parse itself per message in bookkeeping the link does not use (per-system caches, sequence
    # statistics), which matters at 2,000 messages/s.
    def _read_datagrams(self, max_messages: int, out: PollResult) -> None:
        """UDP: the waiting datagrams read and their messages handled in order. A socket with a
        poller gives one datagram per poll: the next poll's wait says whether more is waiting
        (at once when a burst queued), so a frame costs one wait and one read, and a burst is
        drained by consecutive polls in arrival order. Without a poller (a test's or a
        benchmark's connection): until a read finds nothing, at least ``max_messages`` messages
        or the time budget. A datagram holds whole packets
        (:class:`~companion.link.transport.DatagramSplitter`); one that is not clean MAVLink 2
        goes to pymavlink's parser."""
        read, more = self._read_datagram, self._wait.ready
        one_per_poll = self._wait.polls
        clock = time.monotonic  # the budget is real time whatever clock the link runs on
        budget_end = 0.0 if one_per_poll else clock() + INPUT_BUDGET_S  # one datagram: no budget
        handled = 0
        while handled < max_messages:
            try:
                data, self._rx_addr = read()
            except OSError:
                return  # udpout before the peer exists (ECONNREFUSED): silence
            if not data:
                return
            handled += self._datagram(data, out)
            if one_per_poll:
                return
            if clock() >= budget_end:
                self.stats.input_budget_hits += 1
                return
            if not more():
                return

    def _datagram(self, data: bytes, out: PollResult) -> int:
        """One datagram's messages handled; how many."""
        if self._screening:
            data = self._screen(data)
            if not data:
                return 0
        mav = self._conn.mav
        handle = self._handle
        steady = self._steady
        if mav.buf_len():  # pymavlink's parser holds the start of a packet: it reads on
            if steady is not None:
                steady.hand_back()
            msgs = self._parse_buffer(data)
            for m in msgs:
                handle(m, out)
            return len(msgs)
        ap = self.autopilot
        wall_s: float | None = None  # the datagram's tlog stamp, taken once
        refused = self._steady_refused
        if steady is not None and ap is not None and self._asm.steady and (
                refused < STEADY_REFUSALS_BEFORE_BACKOFF or refused % STEADY_RETRY_EVERY == 0):
            records = self._on_records
            if records is not None:
                wall_s = self._wall_clock()
            taken = steady.take(data, ap, wall_s or 0.0, records, out)
            if taken:
                self._steady_refused = 0
                return taken
            self._steady_refused = refused + 1
        elif refused >= STEADY_REFUSALS_BEFORE_BACKOFF:
            self._steady_refused = refused + 1
        if steady is not None:
            steady.hand_back()  # the general path reads and changes the assembler's state
        splitter = self._splitter
        packets, tail = splitter.packets(data)
        log = self._on_packets
        if log is not None and packets:
            log(packets, self._wall_clock() if wall_s is None else wall_s)
        return splitter.dispatch(mav, packets, tail, self._asm.have_actuator_status, self._hot,
                                 self._autopilot_ids, handle, out)

    def _recv_stream(self) -> list[Any] | None:
        """TCP: pymavlink's ``parse_buffer`` (packets may straddle reads)."""
        data = self._conn.recv(MAX_READ_BYTES)
        if not data:
            return None
        if self._screening:
            data = self._screen(data, stream=True)
            if not data:
                return []
        return self._parse_buffer(data)

    def _parse_buffer(self, data: bytes) -> list[Any]:
        msgs: list[Any] = self._conn.mav.parse_buffer(data) or []
        log = self._on_message
        if log is not None:
            wall = self._wall_clock()
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    log(m.get_msgbuf(), wall)
        return msgs

    def _recv_records(self) -> list[Any] | None:
        """A replayed .tlog (:class:`~companion.link.transport.TlogReader`): records, sorted
        by message id before decoding, handled by :meth:`_handle_record`."""
        return self._conn.read() or None

    def _recv_message(self) -> list[Any] | None:
        """Serial ports and tlogs (whose record timestamps mavutil reads): ``recv_msg``."""
        msg = self._conn.recv_msg()
        if msg is None:
            return None
        if msg.get_type() == "BAD_DATA":
            return [msg]
        verifier = self.verifier
        if verifier is not None and not verifier.check_packet(msg.get_msgbuf()).accepted:
            self.stats.signing_dropped += 1
            return []
        log = self._on_message
        if log is not None and not self.replay:
            log(msg.get_msgbuf(), self._wall_clock())
        return [msg]

    def _screen(self, data: bytes, stream: bool = False) -> bytes:
        """The packets of ``data`` that may be used: signature verified (with a key; each refusal
        counted in :attr:`verifier`'s stats and ``signing_dropped``), and not claiming the
        autopilot's ids from another address (``bind_source``; counted as ``foreign_source``).

        A datagram holds whole packets: what does not frame is refused (with a key) or left to
        pymavlink's parser. A ``stream`` (TCP) is verified per read, and a packet the read cut is
        kept (at most one packet's bytes, :data:`MAX_STREAM_TAIL`) and joined with the next read,
        so a signed stream loses nothing; bytes that cannot start a packet are refused up to the
        next start byte."""
        verifier = self.verifier
        ap = self.autopilot
        foreign = self._bound_addr is not None and self._rx_addr != self._bound_addr and ap is not None
        joined = stream and verifier is not None
        if joined and self._stream_tail:
            data = self._stream_tail + data
            self._stream_tail = b""
        parts: list[bytes] = []
        i, n = 0, len(data)
        while i < n:
            end = i
            for p in iter_packets(data, i):
                end = p.end
                if verifier is not None and not verifier.check(data, p).accepted:
                    self.stats.signing_dropped += 1
                    continue
                if foreign and ap is not None and p.sysid == ap.system_id and p.compid == ap.component_id:
                    self.stats.foreign_source += 1
                    continue
                parts.append(data[p.start:p.end])
            if end >= n:
                break
            # framing stopped at a start byte: its packet is cut by the read (the next completes it)
            if joined and data[end] in _START_BYTES and n - end <= MAX_STREAM_TAIL:
                self._stream_tail = data[end:]
                break
            if verifier is None:
                parts.append(data[end:])  # MAVLink 1 or garbage: pymavlink's parser judges it
                break
            verifier.stats.malformed += 1
            self.stats.signing_dropped += 1
            if not joined:
                break
            i = _next_start(data, end + 1)  # a stream resynchronises at the next start byte
        return b"".join(parts)

    def close(self) -> None:
        self._wait.close()
        try:
            self._conn.close()
        except OSError:
            pass

    def request_stream_rates(self, rates_hz: Mapping[int, float], now_s: float) -> None:
        """A plugin's stream table: ask the autopilot for each message at its rate
        (MAV_CMD_SET_MESSAGE_INTERVAL) and judge each stream against its own rate from now on."""
        ap = self.autopilot
        if ap is None:
            raise LinkError("request_stream_rates before the autopilot is known")
        self._stream_check.request_rates(rates_hz, ap, self.commands, now_s)

    def stream_rates_hz(self) -> dict[str, float]:
        return {mavftc.mavlink_map[k].msgname: round(self._streams.rate_hz(k), 2)
                for k in TELEMETRY if k in self._streams.count}

    # -- receive path -------------------------------------------------------------------
    def _handle(self, msg: Any, out: PollResult) -> None:
        self.stats.messages_in += 1
        if self.replay:  # a replay through pymavlink's own tlog reader (a test's connection)
            ts = getattr(msg, "_timestamp", None)
            if ts is not None:
                self._replay_clock(float(ts))
            else:
                self._check_lost(self._replay_now_s)
        self._handle_message(msg, out)

    def _autopilot_ids(self) -> tuple[int, int]:
        """Whose hot telemetry a datagram's splitter hands over: the autopilot's ids (none
        before it is found: ids no packet carries)."""
        ap = self.autopilot
        return _NO_SOURCE if ap is None else (ap.system_id, ap.component_id)

    def _replay_clock(self, t_s: float) -> None:
        """A replay's record at ``t_s`` (its stamp): the link's clock, and the loss declared at
        the exact record."""
        self._replay_now_s = t_s
        if self.first_record_s is None:
            self.first_record_s = t_s
        self._check_lost(t_s)

    def _handle_record(self, rec: tuple[float, int, int, int, int, Any], out: PollResult) -> None:
        """One record of a replayed .tlog (:class:`~companion.link.transport.TlogReader`): what
        pymavlink's reader would have given, without decoding what nothing uses."""
        t_s, kind, mid, src_system, src_component, payload = rec
        self.stats.messages_in += 1
        # _replay_clock inline (this runs per record): _check_lost changes nothing before the deadline
        self._replay_now_s = t_s
        if self.first_record_s is None:
            self.first_record_s = t_s
        if t_s > self._lost_at_s:
            self._check_lost(t_s)
        if kind == REC_DECODED:
            self._handle_message(payload, out)
            return
        if kind == REC_BAD:
            self.stats.unknown += 1
            return
        ap = self.autopilot
        if ap is None or src_system != ap.system_id or src_component != ap.component_id:
            if kind == REC_HOT:
                self.stats.not_autopilot += 1
            return
        # _frame_seen inline, likewise
        hb = self._last_hb_s
        cfg = self.config
        silence_at = t_s + cfg.silence_timeout_s
        self._lost_at_s = silence_at if hb is None else min(hb + cfg.heartbeat_timeout_s, silence_at)
        if kind == REC_HOT:
            self._hot[mid](payload, out)

    def _handle_message(self, msg: Any, out: PollResult) -> None:
        """A decoded message object (a replay's clock already set to its record)."""
        asm = self._asm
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
            elif mid in TELEMETRY:
                self.stats.not_autopilot += 1
            return
        if self.replay:
            self._frame_seen(self._replay_now_s)  # per record (see _check_lost)
        if mid == MSG_ATTITUDE:
            asm.on_attitude(msg, out)
        elif mid == MSG_LOCAL_POSITION_NED:
            asm.on_position(msg, out)
        elif mid == MSG_ACTUATOR_OUTPUT_STATUS:
            asm.on_actuator_status(msg, out)
        elif mid == MSG_SERVO_OUTPUT_RAW:
            asm.on_servo_raw(msg, out)
        else:
            if mid == mavftc.MAVLINK_MSG_ID_COMMAND_ACK:
                self._on_ack(msg)
            elif mid == mavftc.MAVLINK_MSG_ID_ESC_STATUS:
                asm.on_esc_status(msg)
            elif mid == MSG_EXTENDED_SYS_STATE:
                if int(msg.landed_state) not in _LANDED_STATES:
                    self.stats.invalid_field += 1
                    return
                asm.landed_state = int(msg.landed_state)
                # no time field: counted at the newest autopilot time, for the stream check
                self._streams.note(mid, asm.t_latest_ms)
            elif mid == mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION and self._identify_by_s is not None:
                self._identified(self._choice().by_version(ap, msg), "version")
            out.messages.append(msg)

    def _on_ack(self, msg: Any) -> None:
        if int(msg.result) not in _MAV_RESULTS:
            self.stats.invalid_field += 1
            return
        if msg.target_system in (_BROADCAST, self.config.source_system) and msg.target_component in (
            _BROADCAST, self.config.source_component
        ):
            self.commands.on_ack(int(msg.command), int(msg.result))

    def _on_heartbeat(self, msg: Any, src: tuple[int, int]) -> None:
        if msg.type in _NOT_AUTOPILOT_TYPES or msg.autopilot == mavftc.MAV_AUTOPILOT_INVALID:
            return
        if src[0] == _BROADCAST or msg.type not in _MAV_TYPES or msg.autopilot not in _MAV_AUTOPILOTS:
            # system 0 is "everyone", and values outside the enums are no autopilot's (fuzzed frames)
            self.stats.invalid_heartbeat += 1
            return
        found = False
        if self.autopilot is None:
            if self.config.target_system is not None and src[0] != self.config.target_system:
                return
            self.autopilot = AutopilotIdentity(src[0], src[1], int(msg.autopilot), int(msg.type))
            if self.config.bind_source:
                self._bound_addr = self._rx_addr
                self._screening = True
            found = True
        elif src != (self.autopilot.system_id, self.autopilot.component_id):
            return
        asm = self._asm
        asm.armed = bool(msg.base_mode & mavftc.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode = int(msg.custom_mode)
        self._last_hb_s = self.now_s
        self._frame_seen(self._last_hb_s)
        reconnect = False
        if self.state is not LinkState.CONNECTED:
            reconnect = self.state is LinkState.LOST
            self.state = LinkState.CONNECTED
            asm.connected = True
            if reconnect:
                self.stats.reconnects += 1
            # Held position/actuator data is from before the silence: never reuse it.
            asm.reset()
            self._stream_check.restart(self.now_s)
            self._events.append(LinkEvent("link", asm.t_latest_ms, {
                "state": "reconnected" if reconnect else "connected",
                "system_id": src[0], "component_id": src[1],
                "autopilot": int(msg.autopilot), "vehicle_type": int(msg.type),
            }))
        # the loss cancelled the identification request (commands.cancel_all): ask again, and give
        # the answer a whole timeout of connected time (a stalled autopilot is not a stranger)
        identifying = reconnect and self.plugin is None and self._identify_by_s is not None
        if (found or identifying) and self._plugins is not None:
            self._choose_plugin(self.autopilot)
        self._reschedule()

    # -- the autopilot's plugin ---------------------------------------------------------
    def _choice(self) -> PluginChoice:
        assert self._plugins is not None
        return self._plugins

    def _choose_plugin(self, ap: AutopilotIdentity) -> None:
        plugin = self._choice().by_heartbeat(ap)
        if plugin is not None:
            self._identified(plugin, "heartbeat")
            return
        # Not recognisable by HEARTBEAT (MAV_AUTOPILOT_GENERIC and the like): ask what it is.
        self._identify_by_s = self.now_s + self.config.identify_timeout_s
        self.commands.submit(mavftc.MAV_CMD_REQUEST_MESSAGE, (mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION,),
                             ap.system_id, ap.component_id, self.now_s)

    def _identified(self, plugin: AutopilotPlugin, by: str) -> None:
        """Apply the chosen plugin's filters (chosen once: later answers change nothing)."""
        self._identify_by_s = None
        self.plugin = plugin
        asm = self._asm
        asm.judge_contact = plugin.judge_contact
        make_filter = plugin.actuator_filter
        asm.actuator_filter = make_filter(self._n_rotors) if make_filter is not None else None
        self._events.append(LinkEvent("plugin", asm.t_latest_ms, {"name": plugin.name, "by": by}))
        self._reschedule()

    # -- periodic -----------------------------------------------------------------------
    def _housekeeping(self) -> None:
        """Per poll: the autopilot's liveness, then the timed work only when some of it is due
        (a steady poll compares a few numbers and calls nothing)."""
        now = self.now_s
        t_ap = self._asm.t_latest_ms
        if t_ap != self._alive_t_ms:
            self._alive_t_ms = t_ap
            if not self.replay:
                self._frame_seen(now)
        if (now >= self._timed_due_s or now > self._lost_at_s or self.commands.in_flight()
                or (self.can_send and t_ap - self._hb_out_ap_ms >= HEARTBEAT_PERIOD_MS)):
            self._timed(now, t_ap)

    def _timed(self, now: float, t_ap: int) -> None:
        """The HEARTBEAT out, the loss check, giving up on identification, the stream check, the
        command retries; then the schedule they leave."""
        if self.can_send:
            # a second of the autopilot's time, or a second of wall time whatever its stamps say
            # (a silent autopilot, or one whose stamps cannot be trusted, still sees us)
            if t_ap - self._hb_out_ap_ms >= HEARTBEAT_PERIOD_MS or now >= self._next_hb_out_s:
                self._hb_out_ap_ms = t_ap
                self._next_hb_out_s = now + HEARTBEAT_PERIOD_S
                self.send(mavftc.MAVLink_heartbeat_message(
                    mavftc.MAV_TYPE_ONBOARD_CONTROLLER, mavftc.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavftc.MAV_STATE_ACTIVE, MAVLINK_VERSION,
                ))
        self._check_lost(now)
        if (self._identify_by_s is not None and now >= self._identify_by_s and self.autopilot is not None
                and self.state is LinkState.CONNECTED):
            self._identified(self._choice().unidentified(self.autopilot), "unidentified")
        if self.state is LinkState.CONNECTED and not self._stream_check.done:
            assert self.autopilot is not None
            self._stream_check.check(now, self.autopilot, self.commands, self.can_send, self._asm.t_latest_ms,
                                     self._events)
        self.commands.service(now)
        self._reschedule()

    def _frame_seen(self, now: float) -> None:
        """Something of the autopilot's arrived at ``now`` (link clock): the loss moves out to the
        nearer of the two rules' deadlines (one comparison per check)."""
        hb = self._last_hb_s
        cfg = self.config
        silence_at = now + cfg.silence_timeout_s
        self._lost_at_s = silence_at if hb is None else min(hb + cfg.heartbeat_timeout_s, silence_at)

    def _check_lost(self, now: float) -> None:
        """``now``: the link's clock (:attr:`now_s`). In a replay this runs per message, so the loss
        is declared at the exact record; live it runs once per poll (bounded by poll's timeout),
        well inside the timeouts."""
        if now <= self._lost_at_s or self.state is not LinkState.CONNECTED or self._last_hb_s is None:
            return
        cfg = self.config
        self.state = LinkState.LOST
        self._asm.connected = False
        self._asm.drop_pending()
        # what the autopilot said about the ground is as stale as its positions: never carry an
        # old "on ground" past the silence (it would freeze the observers after the reconnect)
        self._asm.landed_state = mavftc.MAV_LANDED_STATE_UNDEFINED
        self.commands.cancel_all()
        detail: dict[str, Any] = {"state": "lost", "silent_s": round(now - self._last_hb_s, 3)}
        if now - self._last_hb_s <= cfg.heartbeat_timeout_s:
            detail["rule"] = "silence"  # nothing at all from the autopilot (a killed process)
        self._events.append(LinkEvent("link", self._asm.t_latest_ms, detail))


__all__ = ["HEARTBEAT_PERIOD_MS", "HEARTBEAT_PERIOD_S", "Link", "PluginChoice"]
