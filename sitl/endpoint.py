"""The MAVLink autopilot around a Simulator: links, routing, the paced loop, bad-input accounting.

Owns: the sockets (pymavlink connection objects used as byte transports), the per-link MAVLink
parsers and encoders, the wall clock (``time.monotonic``) and ``--speedup`` pacing, deadline-miss
counting, message routing between links (as ArduPilot routes), dispatch of received messages to
:mod:`sitl.commands`, :mod:`sitl.params` and :mod:`sitl.modes`, and the loop that calls
``sim.step()``. It wraps a :class:`sitl.sim.Simulator` and never subclasses it.
Must not touch: physics, control, fault models (the simulator owns those); the meaning of
modes, commands and parameters (their modules own those).

The loop: one ``sim.step()`` per physics tick, never skipped. On control ticks the mode machine
runs and the links are polled with a bounded budget (a flood costs at most
``rx_budget`` datagrams per link per control period, so physics cannot stall); telemetry is
sent on the tick its stream is due, every message of that tick with the same sim stamp. When the
loop is ahead of ``t0 + sim_time / speedup`` it sleeps in ``select`` on the link sockets, so a
command arriving while it waits is handled at once. A control period finished later than its
wall deadline plus a slack is a deadline miss: counted and reported, never hidden.

Dialect: each link gets its own ``mavftc.MAVLink`` (the project dialect, which includes
common.xml) for parsing and for encoding, with its own sequence numbers, as ArduPilot keeps one
per channel. The pymavlink connection's own ``conn.mav`` is not used for parsing; for UDP each
datagram is parsed on its own, so a truncated frame never swallows the next datagram.
"""

from __future__ import annotations

import dataclasses
import math
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import companion  # noqa: F401  (sets MAVLINK20 before pymavlink is imported)
from companion.mavlink.dialect import mavftc
from companion.model.config import ConfigError
from companion.model.frames import ned_to_nwu, yaw_mavlink_to_model
from sitl.commands import CommandDispatcher, CommandIn, Home
from sitl.control import Compensation
from sitl.modes import SEV_INFO, SEV_WARNING, Mode, ModeMachine
from sitl.params import REAL32, STREAM_PARAMS, ParamError, ParamSpec, autopilot_params, decode_param_id
from sitl.sim import SimError
from sitl.telemetry import DEFAULT_RATES_HZ, LinkHealth, StreamScheduler, TelemetryBuilder

C = mavftc

#: datagrams (UDP) or 4 KiB reads (TCP) per link per control period
RX_BUDGET = 32
#: PARAM_VALUEs of a PARAM_REQUEST_LIST sent per control period (per link)
PARAM_BURST = 8
#: links are polled at most this often in wall time (each poll is a syscall per link); pacing
#: sleeps in select() on the sockets, so a paced loop still reacts to input at once
POLL_PERIOD_S = 0.001
#: a control period finished this much later than its wall deadline is a miss
DEADLINE_SLACK_S = 0.005
#: behind by more than this: count a resync and re-anchor pacing instead of bursting to catch up
RESYNC_LAG_S = 0.5
#: window of SYS_STATUS drop_rate_comm [sim s]
DROP_WINDOW_S = 2.0
COMPANION_COMPIDS = range(191, 195)  # MAV_COMP_ID_ONBOARD_COMPUTER .. 4


class EndpointError(ValueError):
    """A link or endpoint configuration that cannot work (bad connection string, bad rate)."""


def attach_dialect(conn: Any, src_system: int, src_component: int) -> Any:
    """Make a pymavlink ``mavutil`` connection speak the project dialect (for clients and tools).

    ``mavutil.mavlink_connection(..., dialect=...)`` only finds dialects inside pymavlink, so the
    clean way is to replace the connection's ``mav`` with the project's generated MAVLink object;
    everything else of the connection (``recv_match``, ``messages``, ``target_system``) keeps
    working, and FTC_* messages are decoded. Returns ``conn``.
    """
    mav = mavftc.MAVLink(conn, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    conn.mav = mav
    conn.robust_parsing = True
    # mavutil swaps in its own dialect on the first MAVLink 2 byte if it believes it is on
    # MAVLink 1 (when pymavlink was imported before MAVLINK20 was set); this is MAVLink 2 already
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False
    return conn


def _new_parser() -> Any:
    p = mavftc.MAVLink(None, 0, 0)
    p.robust_parsing = True
    return p


def _reset_parser(p: Any) -> int:
    """Drop what a datagram left in the parser; returns the number of bytes dropped (truncation)."""
    left = len(p.buf) - p.buf_index
    p.buf = bytearray()
    p.buf_index = 0
    p.expected_length = mavftc.HEADER_LEN_V1 + 2
    p.have_prefix_error = False
    return left


@dataclass
class LinkStats:
    rx_bytes: int = 0
    rx_msgs: int = 0
    tx_msgs: int = 0
    bad_frames: int = 0
    unknown_ids: int = 0
    truncated: int = 0
    invalid: int = 0
    for_others: int = 0
    routed_out: int = 0
    budget_hits: int = 0


class Link:
    """One pymavlink connection used as a byte transport, with its own parser and encoder."""

    def __init__(self, url: str, sysid: int, compid: int) -> None:
        from pymavlink import mavutil

        self.url = url
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                                   autoreconnect=True)
        except (OSError, ValueError) as e:
            raise EndpointError(f"cannot open link {url!r}: {e}") from e
        self.is_udp = isinstance(self.conn, mavutil.mavudp)
        self._sock: Any = getattr(self.conn, "port", None)
        self._udp_dest: tuple[str, int] | None = None
        if self.is_udp and not self.conn.udp_server and not self.conn.broadcast:
            host, port = self.conn.destination_addr
            self._udp_dest = (socket.gethostbyname(host), int(port))
        self.encoder = mavftc.MAVLink(self.conn, srcSystem=sysid, srcComponent=compid)
        self.parser = _new_parser()
        self.seen: set[tuple[int, int]] = set()
        self.stats = LinkStats()
        self.param_queue: list[str] = []
        #: this link's clients encode integer parameters bytewise (PX4 style); see _on_param_set
        self.param_bytewise = False
        self.streams: StreamScheduler  # set by the Endpoint (rates are per link)

    def fileno(self) -> int:
        return int(self.conn.fd)

    def send(self, msg: Any) -> None:
        enc = self.encoder
        buf = msg.pack(enc)
        enc.seq = (enc.seq + 1) % 256
        self.stats.tx_msgs += 1
        try:
            if self._udp_dest is not None:
                # udpout: straight to the socket (mavudp.write re-checks its addressing on every
                # call, which is a visible share of the cost at 500 Hz telemetry)
                self._sock.sendto(buf, self._udp_dest)
            else:
                self.conn.write(buf)
        except OSError:
            pass  # a peer that went away must not stop the autopilot; UDP has no delivery anyway

    def write_raw(self, buf: bytes) -> None:
        try:
            self.conn.write(buf)
            self.stats.routed_out += 1
        except OSError:
            pass

    def receive(self, budget: int) -> list[Any]:
        """Up to ``budget`` datagrams / reads, parsed. Bad frames come back as BAD_DATA."""
        out: list[Any] = []
        for _ in range(budget):
            try:
                data = self.conn.recv(4096) if not self.is_udp else self.conn.recv()
            except OSError:
                return out  # nothing more to read now: not a budget hit
            if not data:
                return out
            if isinstance(data, str):
                data = data.encode("latin-1")
            self.stats.rx_bytes += len(data)
            msgs = self.parser.parse_buffer(data) or []
            out.extend(msgs)
            if self.is_udp and _reset_parser(self.parser):
                self.stats.truncated += 1
        self.stats.budget_hits += 1
        return out


@dataclass
class LoopStats:
    ticks: int = 0
    control_periods: int = 0
    deadline_misses: int = 0
    resyncs: int = 0
    max_lag_s: float = 0.0
    frames: int = 0
    msgs_out: int = 0
    msgs_in: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    cpu_s: float = 0.0
    busy_s: float = 0.0

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0

    def summary(self) -> dict[str, float]:
        d: dict[str, float] = dataclasses.asdict(self)
        d["realtime_factor"] = self.realtime_factor
        d["cpu_fraction"] = self.cpu_s / self.wall_s if self.wall_s > 0 else 0.0
        d["msgs_out_per_s"] = self.msgs_out / self.wall_s if self.wall_s > 0 else 0.0
        return d


@dataclass
class EndpointConfig:
    sysid: int = 1
    compid: int = 1
    speedup: float = 1.0  # 0 = as fast as possible
    truth: bool = False
    home: Home = field(default_factory=Home)
    rx_budget: int = RX_BUDGET


class Endpoint:
    """The autopilot: a Simulator, its modes/commands/params/telemetry, and the links."""

    def __init__(self, sim: Any, links: list[Link], cfg: EndpointConfig | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_frame: Callable[[int], None] | None = None) -> None:
        self.sim = sim
        #: called once per control period with its frame stamp [µs sim time], after the MAVLink
        #: frame (e.g. the zenoh truth publisher of ``sitl serve``); must be quick and never block
        self.on_frame = on_frame
        self.links = links
        self.cfg = cfg = cfg or EndpointConfig()
        if not 1 <= cfg.sysid <= 255:
            raise EndpointError(f"sysid must be 1..255, got {cfg.sysid}")
        if not (cfg.speedup == 0.0 or (math.isfinite(cfg.speedup) and cfg.speedup > 0.0)):
            raise EndpointError(f"speedup must be > 0 (or 0 = unpaced), got {cfg.speedup}")
        self.clock = clock
        sc = sim.scenario
        self.physics_hz = int(sc.rates.physics_hz)
        self.control_hz = int(sc.rates.control_hz)
        self.control_every = self.physics_hz // self.control_hz
        self.control_dt_s = 1.0 / self.control_hz
        output_hz = float(sc.rates.output_hz)
        rates = {m: (output_hz if hz is None else hz) for m, hz in DEFAULT_RATES_HZ.items()}
        if not cfg.truth:
            rates.pop(C.MAVLINK_MSG_ID_FTC_SIM_TRUTH)
        self.params = autopilot_params(sim.n_rotors, self.control_hz, rates)
        if not cfg.truth:
            self.params.spec("SR_TRUTH")  # stays as a parameter; its stream is off without --truth
        self.modes = ModeMachine(sim, self.params, mission=sc.trajectory.build())
        self.default_rates_hz = rates
        self.telemetry = TelemetryBuilder(sim, self.modes, cfg.home, self.health)
        # Stream rates are per link, as ArduPilot and PX4 keep them: a ground station asking for
        # 4 Hz ATTITUDE must not starve the companion on the other link.
        for link in links:
            link.streams = self._new_streams()
        self.commands = CommandDispatcher(sim, self.modes, self.params, cfg.home)
        self._next_due_us = 0
        self._wire_params()
        self.stats = LoopStats()
        self._window: deque[tuple[float, int, int]] = deque()  # (sim_s, good, dropped) per period
        self._good = 0
        self._dropped = 0
        self._errors = 0
        self._comp_source: tuple[int, int] | None = None
        self._comp_strategy = C.MAVFTC_STRATEGY_NONE
        self._stop = False
        self._last_poll_s = -1.0
        self._slept_s = 0.0
        self._load_mark = (clock(), 0.0)
        self._start_mode()

    # -- setup ------------------------------------------------------------------------------
    def _start_mode(self) -> None:
        sim = self.sim
        if sim.armed and not sim.on_ground:
            # an airborne scenario start (the paper's runs): keep flying its trajectory
            self.modes.mode = Mode.MISSION
        else:
            if sim.armed:
                sim.disarm()
            sim.set_trajectory(None)
            self.modes.mode = Mode.DISARMED

    def _new_streams(self) -> StreamScheduler:
        return StreamScheduler(self.default_rates_hz, 1_000_000 // self.control_hz,
                               one_shot_ok=self.telemetry.can_build)

    def _wire_params(self) -> None:
        p = self.params
        for name, msg_id in STREAM_PARAMS.items():
            if msg_id in self.default_rates_hz:
                p.on_set(name, self._stream_rate_hook(msg_id))
            else:
                p.on_set(name, self._refuse_truth_stream)
        p.on_set("SIM_ENGINE_FAIL", lambda n, v: self._apply_engine())
        p.on_set("SIM_ENGINE_MUL", lambda n, v: self._apply_engine())
        self._add_gain_params()
        self._add_noise_params()

    def _stream_rate_hook(self, msg_id: int) -> Callable[[str, float], None]:
        def hook(_name: str, hz: float) -> None:
            # SR_* set the rate on every link (SET_MESSAGE_INTERVAL changes only its own link)
            for link in self.links:
                link.streams.set_rate_hz(msg_id, hz, self.sim.time_usec)
            self._next_due_us = 0
        return hook

    def _refuse_truth_stream(self, name: str, hz: float) -> None:
        raise ParamError(f"{name}: the truth stream needs --truth")

    def _apply_engine(self) -> None:
        mask = self.params.get_int("SIM_ENGINE_FAIL")
        mul = self.params.get("SIM_ENGINE_MUL")
        self.sim.engine_mul = [mul if mask & (1 << i) else 1.0 for i in range(self.sim.n_rotors)]

    _GAINS: dict[str, tuple[str, float, float, str]] = {
        "ATT_WN": ("attitude_wn_rad_s", 0.5, 60.0, "rad/s"),
        "ATT_XI": ("attitude_xi", 0.1, 3.0, ""),
        "YAW_WN": ("yaw_wn_rad_s", 0.2, 30.0, "rad/s"),
        "YAW_XI": ("yaw_xi", 0.1, 3.0, ""),
        "POS_WN": ("position_wn_rad_s", 0.1, 10.0, "rad/s"),
        "POS_XI": ("position_xi", 0.1, 3.0, ""),
        "ALT_WN": ("altitude_wn_rad_s", 0.1, 20.0, "rad/s"),
        "ALT_XI": ("altitude_xi", 0.1, 3.0, ""),
        "ALT_KI": ("altitude_ki_1_s3", 0.0, 20.0, "1/s^3"),
        "TILT_MAX": ("tilt_max_rad", 0.05, 1.3, "rad"),
    }

    def _add_gain_params(self) -> None:
        cfg = self.sim.controller.cfg
        for name, (attr, lo, hi, units) in self._GAINS.items():
            v = float(getattr(cfg, attr))
            self.params.add(ParamSpec(name, v, min(lo, v), max(hi, v), doc=f"ControlConfig.{attr}",
                                      units=units), self._set_gain)

    def _set_gain(self, name: str, value: float) -> None:
        attr = self._GAINS[name][0]
        ctl = self.sim.controller
        try:
            cfg = dataclasses.replace(ctl.cfg, **{attr: value})
        except ConfigError as e:
            raise ParamError(f"{name}: {e}") from e
        self.sim.set_control_config(cfg)

    _NOISE: dict[str, str] = {
        "SIM_NOISE_POS": "pos_power",
        "SIM_NOISE_VEL": "vel_power",
        "SIM_NOISE_ATT": "euler_power",
        "SIM_NOISE_RATE": "rates_power",
        "SIM_NOISE_ACT": "actuator_power",
    }

    def _add_noise_params(self) -> None:
        nz = self.sim.scenario.noise
        for name, attr in self._NOISE.items():
            v = float(max(getattr(nz, attr)))
            self.params.add(ParamSpec(name, v, 0.0, max(v, 1.0), doc=f"NoiseConfig.{attr} (largest axis; "
                                      "set = all axes)", units="power"), self._set_noise)

    def _set_noise(self, name: str, value: float) -> None:
        attr = self._NOISE[name]
        nz = self.sim.scenario.noise
        n = len(getattr(nz, attr))
        try:
            new = dataclasses.replace(nz, **{attr: (value,) * n})
        except ConfigError as e:
            raise ParamError(f"{name}: {e}") from e
        self.sim.set_noise(new)

    # -- health -----------------------------------------------------------------------------
    def health(self) -> LinkHealth:
        good = sum(w[1] for w in self._window)
        dropped = sum(w[2] for w in self._window)
        rate = int(round(10000.0 * dropped / (good + dropped))) if good + dropped else 0
        # load: the fraction of wall time not spent sleeping since the previous report
        now = self.clock()
        d_wall = now - self._load_mark[0]
        d_slept = self._slept_s - self._load_mark[1]
        self._load_mark = (now, self._slept_s)
        load = int(1000.0 * (1.0 - d_slept / d_wall)) if d_wall > 0 else 0
        return LinkHealth(self._errors, rate, max(0, min(1000, load)))

    def _count_error(self, n: int = 1) -> None:
        self._errors += n
        self._dropped += n

    # -- sending ----------------------------------------------------------------------------
    def broadcast(self, msg: Any) -> None:
        for link in self.links:
            link.send(msg)
        self.stats.msgs_out += len(self.links)

    def statustext(self, severity: int, text: str) -> None:
        self.broadcast(self.telemetry.statustext(severity, text))

    def _send_frame(self, stamp_us: int) -> None:
        """Send what is due on each link at this stamp; a message is built once per frame."""
        self.telemetry.begin_frame(stamp_us)
        built: dict[int, Any] = {}
        sent = False
        nxt = 2**62
        for link in self.links:
            for msg_id, p2 in link.streams.due(stamp_us):
                msg: Any
                if msg_id == C.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
                    iv = link.streams.interval_us.get(int(p2), 0)
                    msg = C.MAVLink_message_interval_message(int(p2), iv if iv > 0 else -1)
                else:
                    msg = built.get(msg_id)
                    if msg is None:
                        msg = built[msg_id] = self.telemetry.build(msg_id)
                if msg is not None:
                    link.send(msg)
                    self.stats.msgs_out += 1
                    sent = True
            nxt = min(nxt, link.streams.next_due_us)
        self._next_due_us = nxt
        if sent:
            self.stats.frames += 1

    # -- receiving --------------------------------------------------------------------------
    def poll_links(self, wall_s: float) -> None:
        for link in self.links:
            truncated = link.stats.truncated
            for msg in link.receive(self.cfg.rx_budget):
                self._on_message(link, msg, wall_s)
            if link.stats.truncated > truncated:
                # a truncated frame yields no BAD_DATA from the parser: count it here
                self._count_error(link.stats.truncated - truncated)
            if link.param_queue:
                burst, link.param_queue = link.param_queue[:PARAM_BURST], link.param_queue[PARAM_BURST:]
                for name in burst:
                    link.send(self._param_value_msg(name, link))

    def _on_message(self, link: Link, msg: Any, wall_s: float) -> None:
        t = msg.get_type()
        st = link.stats
        if t == "BAD_DATA":
            reason = getattr(msg, "reason", "")
            if "unknown MAVLink message ID" in reason:
                st.unknown_ids += 1
            else:
                st.bad_frames += 1
            self._count_error()
            return
        if t.startswith("UNKNOWN_"):
            st.unknown_ids += 1
            self._count_error()
            return
        st.rx_msgs += 1
        self.stats.msgs_in += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.cfg.sysid, self.cfg.compid):
            self._dropped += 1  # our own messages looped back by a router: never act on them
            return
        link.seen.add(src)
        tsys = getattr(msg, "target_system", 0)
        tcomp = getattr(msg, "target_component", 0)
        self._route(link, msg, tsys, tcomp)
        if tsys not in (0, self.cfg.sysid) or (tsys == self.cfg.sysid and tcomp not in (0, self.cfg.compid)):
            st.for_others += 1
            if not self._routable(link, tsys, tcomp):
                self._dropped += 1
            return
        self._good += 1
        handler = self._handlers.get(t)
        if handler is not None:
            handler(self, link, msg, wall_s)

    def _routable(self, origin: Link, tsys: int, tcomp: int) -> bool:
        return any(o is not origin and _seen_target(o, tsys, tcomp) for o in self.links)

    def _route(self, origin: Link, msg: Any, tsys: int, tcomp: int) -> None:
        """Forward to every other link where the target was seen (or everywhere if broadcast)."""
        if len(self.links) < 2:
            return
        if tsys == self.cfg.sysid and tcomp in (0, self.cfg.compid):
            return  # for us alone
        buf = None
        for other in self.links:
            if other is origin:
                continue
            if tsys == 0 or _seen_target(other, tsys, tcomp):
                if buf is None:
                    buf = bytes(msg.get_msgbuf())
                other.write_raw(buf)

    # -- handlers ---------------------------------------------------------------------------
    def _on_heartbeat(self, link: Link, msg: Any, wall_s: float) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if (msg.type == C.MAV_TYPE_ONBOARD_CONTROLLER or src[1] in COMPANION_COMPIDS
                or src == self._comp_source):
            self.modes.companion_heartbeat(self.sim.time_s, wall_s)

    def _on_command(self, link: Link, msg: Any, wall_s: float) -> None:
        is_int = msg.get_type() == "COMMAND_INT"
        if is_int:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            cmd = CommandIn(msg.command, params, (msg.get_srcSystem(), msg.get_srcComponent()), 0, msg.frame)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            cmd = CommandIn(msg.command, params, (msg.get_srcSystem(), msg.get_srcComponent()),
                            msg.confirmation)
        reply = self.commands.handle(cmd, wall_s, link.streams)
        self._next_due_us = min(self._next_due_us, link.streams.next_due_us)
        link.send(C.MAVLink_command_ack_message(msg.command, reply.result, 0, 0,
                                                msg.get_srcSystem(), msg.get_srcComponent()))
        self.stats.msgs_out += 1
        if reply.text is not None:
            self.statustext(*reply.text)
        self._flush_texts()

    def _param_value_msg(self, name: str, link: Link) -> Any:
        v = self.params.value_msg(name)
        value = v.value
        if link.param_bytewise and v.param_type != REAL32:
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return C.MAVLink_param_value_message(v.param_id.encode("ascii"), value, v.param_type,
                                             v.count, v.index)

    def _on_param_request_list(self, link: Link, msg: Any, wall_s: float) -> None:
        if not link.param_queue:  # a repeated request while sending the list does not restart it
            link.param_queue = [s.name for s in self.params]

    def _on_param_request_read(self, link: Link, msg: Any, wall_s: float) -> None:
        try:
            v = self.params.read(msg.param_id, msg.param_index)
        except ParamError:
            return  # the protocol has no negative answer; the client times out
        link.send(self._param_value_msg(v.param_id, link))

    def _on_param_set(self, link: Link, msg: Any, wall_s: float) -> None:
        value = float(msg.param_value)
        name = decode_param_id(msg.param_id)
        if name in self.params and self.params.spec(name).is_int and msg.param_type != REAL32:
            spec = self.params.spec(name)
            as_int = _bytewise_int(value)
            if as_int is not None and spec.lo <= as_int <= spec.hi:
                # PX4-style (bytewise) integer encoding, as MAVSDK uses for non-ArduPilot
                # autopilots: answer this link the same way from now on
                link.param_bytewise = True
                value = float(as_int)
        try:
            v, why = self.params.handle_set(name, value)
        except ParamError as e:
            self._count_error()
            self.statustext(SEV_WARNING, str(e)[:50])
            return
        if why is not None:
            self._count_error()
            self.statustext(SEV_WARNING, why[:50])
        # the new (or unchanged) value goes to every link: all clients keep their caches right
        for other in self.links:
            other.send(self._param_value_msg(v.param_id, other))
        self.stats.msgs_out += len(self.links)

    def _on_set_mode(self, link: Link, msg: Any, wall_s: float) -> None:
        mode = Mode.from_custom_mode(msg.custom_mode)
        if mode is None or msg.target_system != self.cfg.sysid:
            return
        out = self.modes.set_mode(mode, self.sim.time_s)
        if not out.ok and out.reason:
            self.statustext(SEV_WARNING, out.reason)
        self._flush_texts()

    def _on_set_position_target(self, link: Link, msg: Any, wall_s: float) -> None:
        if msg.coordinate_frame != C.MAV_FRAME_LOCAL_NED:
            self._count_error()
            return
        mask = msg.type_mask
        use_pos = not mask & 0b111
        use_vel = not mask & 0b111000
        use_yaw = not mask & (1 << 10)
        fields = ([msg.x, msg.y, msg.z] if use_pos else []) + ([msg.vx, msg.vy, msg.vz] if use_vel else [])
        if use_yaw:
            fields.append(msg.yaw)
        if not use_pos or not all(math.isfinite(f) for f in fields):
            self._count_error()  # position setpoints only; NaN/inf are refused
            return
        pos = ned_to_nwu((msg.x, msg.y, msg.z))
        vel = ned_to_nwu((msg.vx, msg.vy, msg.vz)) if use_vel else (0.0, 0.0, 0.0)
        self.modes.guided_setpoint(pos, vel, yaw_mavlink_to_model(msg.yaw) if use_yaw else None)

    def _on_compensation(self, link: Link, msg: Any, wall_s: float) -> None:
        strategy = msg.strategy
        n = self.sim.n_rotors
        u = tuple(float(x) for x in msg.u_offset)
        eff_all = [float(x) for x in msg.rotor_effectiveness]
        ok = all(math.isfinite(x) for x in u) and strategy <= C.MAVFTC_STRATEGY_PARKING
        eff: tuple[float, ...] | None = None
        if msg.rotor_count:
            if msg.rotor_count != n:
                ok = False
            else:
                eff = tuple(eff_all[:n])
                ok = ok and all(math.isfinite(e) and 0.0 < e <= 1.0 for e in eff)
        if not ok:
            self._count_error()
            return
        try:
            if strategy == C.MAVFTC_STRATEGY_NONE:
                self.sim.set_controller("normal")
                self.sim.set_compensation(Compensation())
            else:
                self.sim.set_controller("pftc" if strategy == C.MAVFTC_STRATEGY_PFTC else "normal")
                self.sim.set_compensation(Compensation(u_offset=(u[0], u[1], u[2], u[3]), effectiveness=eff))
        except (SimError, ConfigError):
            self._count_error()
            return
        self._comp_source = (msg.get_srcSystem(), msg.get_srcComponent())
        active = strategy != C.MAVFTC_STRATEGY_NONE
        self.modes.set_compensation_active(active, self.sim.time_s, wall_s)
        if strategy != self._comp_strategy:
            self._comp_strategy = strategy
            name = C.enums["MAVFTC_STRATEGY"][strategy].name.replace("MAVFTC_STRATEGY_", "")
            self.statustext(SEV_INFO, f"Compensation: {name}")

    def _on_timesync(self, link: Link, msg: Any, wall_s: float) -> None:
        if msg.tc1 == 0:  # a request: answer with our (sim) clock in ns
            link.send(C.MAVLink_timesync_message(self.sim.time_usec * 1000, msg.ts1))

    _handlers: dict[str, Callable[[Endpoint, Link, Any, float], None]] = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "SET_MODE": _on_set_mode,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target,
        "FTC_COMPENSATION": _on_compensation,
        "TIMESYNC": _on_timesync,
    }

    # -- events -----------------------------------------------------------------------------
    def _flush_texts(self) -> None:
        for sev, text in self.modes.pop_texts():
            self.statustext(sev, text)

    def _sim_events(self) -> None:
        for ev in self.sim.pop_events():
            kind = getattr(ev.kind, "value", str(ev.kind))
            if kind == "crash":
                self.statustext(C.MAV_SEVERITY_EMERGENCY, f"Crash: {ev.detail}"[:50])
            elif kind in ("fault_start", "fault_end"):
                self.statustext(C.MAV_SEVERITY_WARNING, f"{kind.replace('_', ' ')}: {ev.detail}"[:50])
            elif kind == "liftoff":
                self.statustext(C.MAV_SEVERITY_INFO, "Liftoff")

    # -- the loop ---------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop = True

    def run(self, duration_s: float | None = None) -> LoopStats:
        """Run until ``duration_s`` of sim time has passed (None: until :meth:`stop`)."""
        sim = self.sim
        st = self.stats
        speedup = self.cfg.speedup
        end_tick = None if duration_s is None else sim.tick + int(round(duration_s * self.physics_hz))
        fds = [link.fileno() for link in self.links]
        wall0 = self.clock()
        cpu0 = time.process_time()
        anchor_wall, anchor_sim = wall0, sim.time_s
        control_every = self.control_every
        slept0 = self._slept_s
        physics_hz = self.physics_hz
        try:
            while not self._stop and (end_tick is None or sim.tick < end_tick):
                k = sim.tick
                sim.step()
                st.ticks += 1
                if k % control_every:
                    continue
                # Tick k was a control tick: the controller sampled and commanded at t_k, so the
                # frame is stamped t_k; commands received now act from the next control tick.
                stamp_us = k * 1_000_000 // physics_hz
                if stamp_us >= self._next_due_us:
                    self._send_frame(stamp_us)
                if self.on_frame is not None:
                    self.on_frame(stamp_us)
                now = self.clock()
                self._control_period(now)
                if speedup > 0.0:
                    target = anchor_wall + (sim.time_s - anchor_sim) / speedup
                    lag = now - target
                    if lag > DEADLINE_SLACK_S:
                        st.deadline_misses += 1
                    st.max_lag_s = max(st.max_lag_s, lag)
                    if lag > RESYNC_LAG_S:
                        st.resyncs += 1
                        anchor_wall, anchor_sim = now, sim.time_s
                    elif lag < 0.0:
                        self._slept_s += self._wait_until(target, fds)
        finally:
            st.wall_s = self.clock() - wall0
            st.cpu_s = time.process_time() - cpu0
            st.busy_s = max(0.0, st.wall_s - (self._slept_s - slept0))
            st.sim_s = sim.time_s
        return st

    def _control_period(self, wall_s: float) -> None:
        sim = self.sim
        self.stats.control_periods += 1
        if wall_s - self._last_poll_s >= POLL_PERIOD_S:
            self._last_poll_s = wall_s
            self.poll_links(wall_s)
        self.modes.update(sim.time_s, wall_s, self.control_dt_s)
        self._sim_events()
        self._flush_texts()
        self._window.append((sim.time_s, self._good, self._dropped))
        self._good = self._dropped = 0
        horizon = sim.time_s - DROP_WINDOW_S
        while self._window and self._window[0][0] < horizon:
            self._window.popleft()

    def _wait_until(self, target: float, fds: list[int]) -> float:
        """Sleep until the pacing target; input arriving meanwhile is handled (bounded) at once.

        Returns the time spent blocked (for the load figure). Handling input here, instead of
        returning early, keeps a flood from pulling sim time ahead of the wall clock.
        """
        blocked = 0.0
        while True:
            now = self.clock()
            left = target - now
            if left <= 0.0:
                return blocked
            if not fds:
                time.sleep(left)
                return blocked + left
            try:
                ready, _, _ = select.select(fds, [], [], left)
            except (OSError, ValueError):
                time.sleep(left)
                return blocked + left
            blocked += self.clock() - now
            if ready:
                self.poll_links(self.clock())
                self._flush_texts()

    def close(self) -> None:
        for link in self.links:
            try:
                link.conn.close()
            except OSError:
                pass


def _bytewise_int(value: float) -> int | None:
    """The int32 whose bytes this float carries, if it is plainly not a C-cast integer.

    A C cast always gives an integral float; a small int's bit pattern (|i| < 2^23) is a
    denormal float, so only denormals are read bytewise (0.5 stays a refused fraction).
    """
    if not math.isfinite(value) or value == round(value) or abs(value) >= 1.1754943508222875e-38:
        return None
    return int(struct.unpack("<i", struct.pack("<f", value))[0])


def _seen_target(link: Link, tsys: int, tcomp: int) -> bool:
    if tcomp == 0:
        return any(s == tsys for s, _ in link.seen)
    return (tsys, tcomp) in link.seen


__all__ = ["Endpoint", "EndpointConfig", "EndpointError", "Link", "LoopStats", "attach_dialect"]
