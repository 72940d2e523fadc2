"""The MAVLink autopilot around a Simulator: the loop, dispatch of what arrives, telemetry frames.

Owns: the loop that advances the simulator and, on control ticks, sends the frame that is due
and runs the mode machine, and reads the links when they have input; dispatch of received messages
that are ours to :mod:`sitl.commands`, :mod:`sitl.modes`, the parameter protocol and the
compensation and setpoint handlers; the bad-input accounting and link health (SYS_STATUS). It
composes the parts that own one job each: the links (:mod:`sitl.links`), routing
(:mod:`sitl.routing`), the parameter protocol (:mod:`sitl.param_protocol`), the simulator's
tunables (:mod:`sitl.sim_params`) and pacing (:mod:`sitl.pacing`). It wraps a
:class:`sitl.sim.Simulator` and never subclasses it.
Must not touch: physics, control, fault models (the simulator owns those); the meaning of
modes, commands and parameters (their modules own those).

The loop: every physics tick, never skipped; on control ticks the frame that is due (every message
of that tick with the same sim stamp, one datagram per link), the mode machine and the failsafe.
A control period with nothing due and nothing acting per period (:meth:`Endpoint._look_tick`:
no frame, compensation state or hook sample; no parameter burst, input to account, mode timer or
ramp, thrust observer or failsafe) would only count itself: the simulator runs through such
periods to the next one that needs Python in one ``sim.advance`` (compiled where the simulator
supports it), stopping early at a tick that raises an event, whose control period is then run.
What is sent, and when in sim time, is the reference loop's (``EndpointConfig.per_tick``: one
``sim.step()`` per tick, every period run; tests/unit/test_sitl_endpoint_spans.py).
Paced (``--speedup`` > 0) it sleeps in one ``select`` on the sockets until the period of the next
frame (or compensation state, or parameter burst, or at most MAX_QUIET_S of sim time) is due or
input arrives; on waking, every period whose wall time has come runs back to back, then the input
is read until the next period is due and beyond that for ``rx_budget_s`` (a share of the control
period's wall time) per period run: a flood costs at most that much per period, however cheap or
dear its frames, so physics cannot stall, and the companion's input is read as fast per sim
second at any speedup. Unpaced, the links are polled within ``rx_budget_s`` at most
every POLL_PERIOD_S of wall time, at the control periods that are run (at least every
MAX_QUIET_S of sim time). On a single link nothing is routed, so packets of ids no handler takes are
dropped by the framer unread.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from companion.mavlink.dialect import mavftc
from companion.mavlink.signing import TIMESTAMP_LIMIT_10US
from companion.model.config import ConfigError
from companion.model.frames import ned_to_nwu, yaw_mavlink_to_model
from companion.model.jit import JIT_ACTIVE, fast_callable
from sitl.commands import (
    REPOSITION_MAX_M,
    REPOSITION_UP_MAX_M,
    REPOSITION_UP_MIN_M,
    CommandDispatcher,
    CommandIn,
    Home,
)
from sitl.control import Compensation
from sitl.failsafe import CompensationHold, ThrustFaultObserver
from sitl.frame_kernel import FM_TRUTH, FRAME_IDS, FRAME_INDEX, NOT_PACKED, FramePacker
from sitl.links import EndpointError, Link, LinkSigning
from sitl.modes import SEV_INFO, SEV_WARNING, Mode, ModeMachine
from sitl.pacing import DEADLINE_SLACK_S, Lockstep, LoopStats, Pacer
from sitl.param_protocol import ParamProtocol
from sitl.params import STREAM_PARAMS, ParamError, autopilot_params
from sitl.routing import Router
from sitl.serve_kernel import advance_frame
from sitl.sim import SimError
from sitl.sim_params import SimParams
from sitl.telemetry import (
    DEFAULT_RATES_HZ,
    DROP_RATE_FULL_CPCT,
    LOAD_FULL_PERMILLE,
    NEVER_US,
    STATUSTEXT_LEN,
    LinkHealth,
    StreamScheduler,
    TelemetryBuilder,
)
from sitl.units import NS_PER_US, US_PER_MS, US_PER_S

C = mavftc

#: the highest MAVLink system id
MAX_SYSID = 255
#: share of a control period's wall time (control_dt / speedup) the input may take in the loop
RX_SHARE_OF_PERIOD = 0.25
#: the input's time budget per poll when unpaced (--speedup 0) [s]
RX_BUDGET_UNPACED_S = 0.0005
#: unpaced, the links are polled at most this often in wall time (each poll is a syscall per
#: link); the paced loop reads them only when select() says there is something
POLL_PERIOD_S = 0.001
#: the paced loop wakes at least this often in sim time, frames due or not: what the mode
#: machine and the simulator say between frames (STATUSTEXT) goes out at most this late [s]
MAX_QUIET_S = 0.02
#: window of SYS_STATUS drop_rate_comm [sim s]
DROP_WINDOW_S = 2.0
#: MAV_COMP_ID_ONBOARD_COMPUTER .. MAV_COMP_ID_ONBOARD_COMPUTER4: a heartbeat from one is the companion's
COMPANION_COMPIDS = range(C.MAV_COMP_ID_ONBOARD_COMPUTER, C.MAV_COMP_ID_ONBOARD_COMPUTER4 + 1)
#: SET_POSITION_TARGET_LOCAL_NED envelope: the reposition command's box around home (sitl.commands),
#: a speed no quadrotor of the profiles flies, and a yaw of at most one turn either way
SETPOINT_MAX_SPEED_M_S = 20.0
SETPOINT_MAX_YAW_RAD = 2.0 * math.pi
#: MAVLink system id 0 addresses everyone; no sender has it
BROADCAST_SYSID = 0
#: senders remembered as companions (a bound: a storm of forged heartbeats must not grow memory)
MAX_COMPANIONS = 16
#: SET_POSITION_TARGET_LOCAL_NED type_mask bits that ignore position, velocity, yaw
IGNORE_POSITION = 0b111
IGNORE_VELOCITY = 0b111000
IGNORE_YAW = 1 << 10


#: FTC_COMPENSATION_STATE is sent at least this often [µs sim time] (and at every change)
COMP_STATE_PERIOD_US = US_PER_S
#: what the companion-loss failsafe flies with: the passive FTC controller, the autopilot's own
#: thrust-fault estimate (sitl.failsafe) in place of the companion's offsets, the last rotor
#: effectiveness
FAILSAFE_CONTROLLER = "pftc"
ZERO_OFFSETS = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class CompensationInForce:
    """The compensation the simulator flies with, as FTC_COMPENSATION_STATE reports it."""

    strategy: int = C.MAVFTC_STRATEGY_NONE
    u_offset: tuple[float, float, float, float] = ZERO_OFFSETS
    effectiveness: tuple[float, ...] | None = None
    #: (system, component) of the sender of the compensation in force; (0, 0): none
    source: tuple[int, int] = (0, 0)
    #: time_boot_ms of the FTC_COMPENSATION in force (0: none applied since boot)
    estimate_ms: int = 0
    failsafe: bool = False


@dataclass
class CompensationStats:
    applied: int = 0
    #: time_boot_ms not newer than the one in force (reordered or replayed): dropped
    stale: int = 0
    #: a field outside its rule (docs/sitl_mavlink.md): dropped
    invalid: int = 0
    #: frames from a sender that is not a companion (neither MAV_COMP_ID_ONBOARD_COMPUTER* nor
    #: announced by a MAV_TYPE_ONBOARD_CONTROLLER HEARTBEAT)
    foreign: int = 0


@dataclass
class EndpointConfig:
    sysid: int = 1
    compid: int = C.MAV_COMP_ID_AUTOPILOT1
    speedup: float = 1.0  # 0 = as fast as possible
    truth: bool = False
    home: Home = field(default_factory=Home)
    #: wall time the input may take per control period [s] (None: RX_SHARE_OF_PERIOD of the
    #: period at this speedup, or RX_BUDGET_UNPACED_S unpaced)
    rx_budget_s: float | None = None
    #: lockstep with the companion: the simulation runs at most this far [ms sim time] ahead of
    #: the newest autopilot time the companion has shown it processed (None: off; paced only)
    lockstep_companion_ms: int | None = None
    #: the reference loop: one ``sim.step()`` per tick, every control period run and every frame
    #: built in Python (what the spans and the compiled frame are tested against); False: quiet
    #: periods in one ``sim.advance``, a frame's hot messages packed in one compiled call
    per_tick: bool = False


def _control_tick_at(due_us: int, hz: int, ce: int) -> int:
    """The first control tick (a multiple of ``ce``) whose stamp (``tick * US_PER_S // hz``)
    reaches ``due_us``: the first tick that does, then its control tick."""
    due_tick = -(-due_us * hz // US_PER_S)
    return -(-due_tick // ce) * ce


@dataclass(slots=True)
class _FramePlan:
    """A wake whose only work is a frame of frame messages (:meth:`Endpoint._frame_plan`)."""

    #: the wall time the loop sleeps until: its period's start (what _wake_tick gives)
    wake_s: float
    #: the wall time of the sim instant after the frame's control tick: woken at or after it,
    #: the loop runs more than this period (the general loop does that)
    after_s: float
    #: the frame's control tick, its stamp [µs], the FM_* indices sent
    k: int
    stamp_us: int
    run: list[int]
    #: whether the per-frame hook acts at this frame
    hook: bool


class Endpoint:
    """The autopilot: a Simulator, its modes/commands/params/telemetry, and the links."""

    def __init__(self, sim: Any, links: list[Link], cfg: EndpointConfig | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_frame: Callable[[int], None] | None = None) -> None:
        self.sim = sim
        #: called at control periods with their frame stamp [µs sim time], after the MAVLink frame
        #: (e.g. the zenoh truth publisher of ``sitl serve``); must be quick and never block. A
        #: hook with ``next_due_us`` is called from that stamp on only (the periods before it are
        #: left out); without, at every period
        self.on_frame = on_frame
        self.links = links
        self.cfg = cfg = cfg or EndpointConfig()
        if not 1 <= cfg.sysid <= MAX_SYSID:
            raise EndpointError(f"sysid must be 1..{MAX_SYSID}, got {cfg.sysid}")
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
        #: the frame messages packed in one compiled call (interpreted, the kernel is slower than
        #: the Python builders: None then, and in the reference loop)
        self.frame_packer = FramePacker(sim, cfg.home) if JIT_ACTIVE and not cfg.per_tick else None
        # Stream rates are per link, as ArduPilot and PX4 keep them: a ground station asking for
        # 4 Hz ATTITUDE must not starve the companion on the other link.
        for link in links:
            link.streams = self._new_streams()
        self.commands = CommandDispatcher(sim, self.modes, self.params, cfg.home)
        self.router = Router(links, cfg.sysid, cfg.compid)
        self.param_protocol = ParamProtocol(self.params, links, self._count_error, self.statustext)
        if cfg.rx_budget_s is not None:
            self.rx_budget_s = cfg.rx_budget_s
        elif cfg.speedup > 0.0:
            self.rx_budget_s = RX_SHARE_OF_PERIOD * self.control_dt_s / cfg.speedup
        else:
            self.rx_budget_s = RX_BUDGET_UNPACED_S
        if len(links) == 1:
            wanted = frozenset(getattr(C, f"MAVLINK_MSG_ID_{name}") for name in self._handlers)
            links[0].wanted = wanted
        if cfg.lockstep_companion_ms is not None and (cfg.speedup == 0.0 or cfg.lockstep_companion_ms <= 0):
            raise EndpointError("lockstep with the companion needs a paced loop (--speedup > 0) and MS > 0")
        self._next_due_us = 0
        self._wire_params()
        self.stats = LoopStats()
        self.pacer = Pacer(clock, cfg.speedup)
        self._window: deque[tuple[float, int, int]] = deque()  # (sim_s, good, dropped) per period
        self._good = 0
        self._dropped = 0
        self._errors = 0
        self.comp = CompensationInForce()
        # REQUEST_MESSAGE(FTC_COMPENSATION_STATE) is answered on the asking link like any one-shot
        self.telemetry.builders[C.MAVLINK_MSG_ID_FTC_COMPENSATION_STATE] = (
            lambda: self.telemetry.compensation_state(self.telemetry.time_boot_ms, self.comp))
        # FTC_COMPENSATION's envelope: no offset beyond what all rotors together can produce
        # (thrust) or produce at the arm (moments); larger ones are no estimate of a real fault
        thrust_max_n = float(sc.vehicle.max_total_thrust_n)
        moment_max_nm = thrust_max_n * float(sc.vehicle.arm_length_m)
        self.offset_limits = (thrust_max_n, moment_max_nm, moment_max_nm, moment_max_nm)
        self.thrust_observer = ThrustFaultObserver(sc.vehicle)
        # the companion refreshes its compensation once per telemetry sample (sitl.failsafe)
        self.comp_hold = CompensationHold.for_rate(output_hz)
        self.comp_stats = CompensationStats()
        #: senders that announced themselves MAV_TYPE_ONBOARD_CONTROLLER by HEARTBEAT
        self._companions: set[tuple[int, int]] = set()
        self._next_comp_state_us = 0
        self.lockstep = Lockstep(cfg.lockstep_companion_ms)
        self._stop = False
        self._last_poll_s = -1.0
        self.max_quiet_ticks = max(self.control_every, int(round(MAX_QUIET_S * self.physics_hz)))
        #: max_quiet_ticks rounded up to whole control periods [ticks]
        self._quiet_control_ticks = -(-self.max_quiet_ticks // self.control_every) * self.control_every
        self._load_mark = (clock(), 0.0)
        #: the paced loop's frame-only wakes (:meth:`_frame_plan`): FM_* runs by stream mask,
        #: whether _steady() held at the last general wake, and how many periods went that way
        self._fast_runs: dict[int, list[int]] = {}
        self._plan_steady = False
        #: the ticks and the frame in one compiled call (sitl.serve_kernel), bound as a hot call site
        self._advance_frame = fast_callable(advance_frame) if self.frame_packer is not None else None
        self.fast_periods = 0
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
        return StreamScheduler(self.default_rates_hz, US_PER_S // self.control_hz,
                               one_shot_ok=self.telemetry.can_build)

    def _wire_params(self) -> None:
        p = self.params
        for name, msg_id in STREAM_PARAMS.items():
            if msg_id in self.default_rates_hz:
                p.on_set(name, self._stream_rate_hook(msg_id))
            else:
                p.on_set(name, self._refuse_truth_stream)
        SimParams(self.sim, p).bind()

    def _stream_rate_hook(self, msg_id: int) -> Callable[[str, float], None]:
        def hook(_name: str, hz: float) -> None:
            # SR_* set the rate on every link (SET_MESSAGE_INTERVAL changes only its own link)
            for link in self.links:
                link.streams.set_rate_hz(msg_id, hz, self.sim.time_usec)
            self._next_due_us = 0
        return hook

    def _refuse_truth_stream(self, name: str, hz: float) -> None:
        raise ParamError(f"{name}: the truth stream needs --truth")

    # -- health -----------------------------------------------------------------------------
    def health(self) -> LinkHealth:
        good = sum(w[1] for w in self._window)
        dropped = sum(w[2] for w in self._window)
        rate = int(round(DROP_RATE_FULL_CPCT * dropped / (good + dropped))) if good + dropped else 0
        # load: the fraction of wall time not spent sleeping since the previous report
        now = self.clock()
        d_wall = now - self._load_mark[0]
        slept_s = self.pacer.slept_s
        d_slept = slept_s - self._load_mark[1]
        self._load_mark = (now, slept_s)
        load = int(LOAD_FULL_PERMILLE * (1.0 - d_slept / d_wall)) if d_wall > 0 else 0
        return LinkHealth(self._errors, rate, max(0, min(LOAD_FULL_PERMILLE, load)))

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
        """Send what is due on each link at this stamp; a message is built once per frame, the
        frame messages of an unsigned link packed in one compiled call per run of them."""
        self.telemetry.begin_frame(stamp_us)
        built: dict[int, Any] = {}
        sent = False
        nxt = NEVER_US
        frame = self.frame_packer
        sampled = False
        for link in self.links:
            run: list[int] = []
            compiled = frame is not None and link.signing is None
            for msg_id, p2 in link.streams.due(stamp_us):
                if compiled:
                    fm = FRAME_INDEX.get(msg_id)
                    if fm is not None:
                        run.append(fm)
                        continue
                    if run:
                        sampled = self._send_frame_run(link, run, sampled, stamp_us, built)
                        run = []
                sent = self._send_built(link, msg_id, p2, built) or sent
            if run:
                sampled = self._send_frame_run(link, run, sampled, stamp_us, built)
                sent = True
            nxt = min(nxt, link.streams.next_due_us)
        self._next_due_us = nxt
        if sent:
            self.stats.frames += 1

    def _send_frame_run(self, link: Link, run: list[int], sampled: bool, stamp_us: int,
                        built: dict[int, Any]) -> bool:
        """Frame messages ``run`` (FM_* indices, in the order due) on ``link``, packed in one
        compiled call; any the kernel leaves to pymavlink go as :meth:`_send_built` sends them.
        Returns True: the frame is sampled."""
        frame = self.frame_packer
        assert frame is not None
        if not sampled:
            frame.sample(self.sim, stamp_us)
        if FM_TRUTH in run and not frame.truth_sampled:
            frame.sample_truth(self.sim)
        if link.send_frame_run(frame, run):
            self.stats.msgs_out += len(run)
        else:
            for fm in run:
                self._send_built(link, FRAME_IDS[fm], 0.0, built)
        return True

    def _send_built(self, link: Link, msg_id: int, p2: float, built: dict[int, Any]) -> bool:
        """``msg_id`` on ``link``, built once per frame (MESSAGE_INTERVAL per link); False: there
        is no such message to build."""
        msg: Any
        if msg_id == C.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            iv = link.streams.interval_us.get(int(p2), 0)
            msg = C.MAVLink_message_interval_message(int(p2), iv if iv > 0 else -1)
        else:
            msg = built.get(msg_id)
            if msg is None:
                msg = built[msg_id] = self.telemetry.build_for_wire(msg_id)
        if msg is None:
            return False
        link.send(msg)
        self.stats.msgs_out += 1
        return True

    def _send_comp_state(self, stamp_us: int) -> None:
        self._next_comp_state_us = stamp_us + COMP_STATE_PERIOD_US
        self.broadcast(self.telemetry.compensation_state(stamp_us // US_PER_MS, self.comp))

    # -- receiving --------------------------------------------------------------------------
    def poll_links(self, wall_s: float, deadline_s: float) -> None:
        """Read and handle each link's input until ``deadline_s`` (wall), the time shared fairly."""
        n = len(self.links)
        for i, link in enumerate(self.links):
            truncated = link.stats.truncated
            share_deadline_s = wall_s + (deadline_s - wall_s) / (n - i)
            for msg in link.receive(share_deadline_s, self.clock):
                self._on_message(link, msg, wall_s)
            wall_s = self.clock()
            if link.stats.truncated > truncated:
                # a truncated frame yields no BAD_DATA from the parser: count it here
                self._count_error(link.stats.truncated - truncated)
            self.param_protocol.send_burst(link)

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
        if src[0] == BROADCAST_SYSID:
            st.invalid += 1
            self._count_error()  # not a sender's id: nobody to answer, nothing to route back to
            return
        link.seen.add(src)
        tsys = getattr(msg, "target_system", 0)
        tcomp = getattr(msg, "target_component", 0)
        router = self.router
        router.route(link, msg, tsys, tcomp)
        if not router.for_us(tsys, tcomp):
            st.for_others += 1
            if not router.routable(link, tsys, tcomp):
                self._dropped += 1
            return
        self._good += 1
        handler = self._handlers.get(t)
        if handler is not None:
            handler(self, link, msg, wall_s)

    # -- handlers ---------------------------------------------------------------------------
    def _on_heartbeat(self, link: Link, msg: Any, wall_s: float) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.type == C.MAV_TYPE_ONBOARD_CONTROLLER and len(self._companions) < MAX_COMPANIONS:
            self._companions.add(src)
        if self._is_companion(src) or src == self.comp.source:
            self.modes.companion_heartbeat(self.sim.time_s)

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

    def _on_param_request_list(self, link: Link, msg: Any, wall_s: float) -> None:
        self.param_protocol.on_request_list(link, msg)

    def _on_param_request_read(self, link: Link, msg: Any, wall_s: float) -> None:
        self.param_protocol.on_request_read(link, msg)

    def _on_param_set(self, link: Link, msg: Any, wall_s: float) -> None:
        self.stats.msgs_out += self.param_protocol.on_set(link, msg)

    def _on_set_mode(self, link: Link, msg: Any, wall_s: float) -> None:
        mode = Mode.from_custom_mode(msg.custom_mode)
        if (mode is None or msg.target_system != self.cfg.sysid
                or not msg.base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            self._count_error()  # SET_MODE has no answer: a counted drop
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
        use_pos = not mask & IGNORE_POSITION
        use_vel = not mask & IGNORE_VELOCITY
        use_yaw = not mask & IGNORE_YAW
        fields = ([msg.x, msg.y, msg.z] if use_pos else []) + ([msg.vx, msg.vy, msg.vz] if use_vel else [])
        if use_yaw:
            fields.append(msg.yaw)
        if not use_pos or not all(math.isfinite(f) for f in fields):
            self._count_error()  # position setpoints only; NaN/inf are refused
            return
        pos = ned_to_nwu((msg.x, msg.y, msg.z))
        vel = ned_to_nwu((msg.vx, msg.vy, msg.vz)) if use_vel else (0.0, 0.0, 0.0)
        if (math.hypot(pos[0], pos[1]) > REPOSITION_MAX_M
                or not REPOSITION_UP_MIN_M < pos[2] < REPOSITION_UP_MAX_M
                or math.hypot(*vel) > SETPOINT_MAX_SPEED_M_S
                or (use_yaw and abs(msg.yaw) > SETPOINT_MAX_YAW_RAD)):
            self._count_error()  # outside the setpoint envelope (docs/sitl_mavlink.md)
            return
        self.modes.guided_setpoint(pos, vel, yaw_mavlink_to_model(msg.yaw) if use_yaw else None)

    def _on_compensation(self, link: Link, msg: Any, wall_s: float) -> None:
        cs = self.comp_stats
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if not self._is_companion(src):
            cs.foreign += 1
            self._count_error()
            return
        self._companion_progress(msg, wall_s)
        stamp_ms = int(msg.time_boot_ms)
        if self.comp.estimate_ms and stamp_ms <= self.comp.estimate_ms:
            # reordered or replayed: applying it would step the strategy backwards
            cs.stale += 1
            self._dropped += 1
            return
        strategy = msg.strategy
        n = self.sim.n_rotors
        u = tuple(float(x) for x in msg.u_offset)
        eff_all = [float(x) for x in msg.rotor_effectiveness]
        ok = all(math.isfinite(x) and abs(x) <= lim for x, lim in zip(u, self.offset_limits, strict=True))
        ok = ok and strategy <= C.MAVFTC_STRATEGY_PARKING
        eff: tuple[float, ...] | None = None
        if msg.rotor_count:
            if msg.rotor_count != n:
                ok = False
            else:
                eff = tuple(eff_all[:n])
                ok = ok and all(math.isfinite(e) and 0.0 < e <= 1.0 for e in eff)
        if not ok:
            cs.invalid += 1
            self._count_error()
            return
        if strategy == C.MAVFTC_STRATEGY_NONE:
            new = CompensationInForce(strategy, ZERO_OFFSETS, None, src, stamp_ms)
        else:
            new = CompensationInForce(strategy, (u[0], u[1], u[2], u[3]), eff, src, stamp_ms)
        if not self._apply_compensation(new, "pftc" if strategy == C.MAVFTC_STRATEGY_PFTC else "normal"):
            cs.invalid += 1
            self._count_error()
            return
        cs.applied += 1
        if strategy == C.MAVFTC_STRATEGY_NONE:
            self.comp_hold.cleared()
        else:
            self.comp_hold.refreshed(self.sim.time_s)
        self.modes.set_compensation_active(strategy != C.MAVFTC_STRATEGY_NONE, self.sim.time_s)

    def _apply_compensation(self, new: CompensationInForce, controller: str) -> bool:
        """Put ``new`` in force on the simulator; False (nothing changed) if the simulator refuses it."""
        try:
            self.sim.set_controller(controller)
            self.sim.set_compensation(Compensation(u_offset=new.u_offset, effectiveness=new.effectiveness))
        except (SimError, ConfigError):
            return False
        old, self.comp = self.comp, new
        if new.strategy != old.strategy:
            name = C.enums["MAVFTC_STRATEGY"][new.strategy].name.replace("MAVFTC_STRATEGY_", "")
            self.statustext(SEV_INFO, f"Compensation: {name}")
        if (new.strategy, new.u_offset, new.effectiveness, new.source, new.failsafe) != (
                old.strategy, old.u_offset, old.effectiveness, old.source, old.failsafe):
            self._next_comp_state_us = 0  # every change is reported at the next control period
        return True

    def _companion_failsafe(self) -> None:
        """The companion is gone: fly on without the offsets nobody updates any more.

        The offsets were right for the fault at the moment of their estimate; a time-varying
        fault moves on (in rectangle_serious it swings from +8 N to -8 N within 5 s), so offsets
        held past their sender turn into a fault of their own. The per-rotor effectiveness
        describes the rotor (a partial loss stays as it is), so it is kept; the passive FTC
        controller takes what is left. docs/sitl_mavlink.md has the reasoning and the figures.
        """
        old = self.comp
        new = CompensationInForce(C.MAVFTC_STRATEGY_PFTC, self._observed_offsets(), old.effectiveness,
                                  old.source, old.estimate_ms, failsafe=True)
        if self._apply_compensation(new, FAILSAFE_CONTROLLER):
            kept = "effectiveness kept" if old.effectiveness is not None else "no effectiveness"
            self.statustext(C.MAV_SEVERITY_CRITICAL, f"Failsafe: own thrust estimate, PFTC, {kept}")

    def _observed_offsets(self) -> tuple[float, float, float, float]:
        lim = self.offset_limits[0]
        return (max(-lim, min(lim, -self.thrust_observer.estimate_n)), 0.0, 0.0, 0.0)

    def _end_failsafe(self) -> None:
        """Armed again after the failsafe: the dead companion's compensation is gone for good."""
        if self._apply_compensation(CompensationInForce(estimate_ms=self.comp.estimate_ms), "normal"):
            self.modes.set_compensation_active(False, self.sim.time_s)
            self.comp_hold.cleared()

    def _failsafe_period(self) -> None:
        """Each control period of the failsafe or of a stale hold: the offsets follow the own estimate.

        Not a change of the compensation in the FTC_COMPENSATION_STATE sense (it would be one
        every period): the report carries the newest offsets at its 1 Hz.
        """
        comp = replace(self.comp, u_offset=self._observed_offsets())
        try:
            self.sim.set_compensation(Compensation(u_offset=comp.u_offset, effectiveness=comp.effectiveness))
        except (SimError, ConfigError):
            return
        self.comp = comp

    def _on_setup_signing(self, link: Link, msg: Any, wall_s: float) -> None:
        """A new key for every link, on a link marked secure only (ArduPilot's USB-only rule).

        MAVLink has no answer to SETUP_SIGNING: a refusal is a STATUSTEXT on that link. An
        all-zero key turns signing off. The key is never shown.
        """
        if not link.secure:
            self.stats.setup_signing_refused += 1
            link.send(self.telemetry.statustext(C.MAV_SEVERITY_WARNING,
                                                "SETUP_SIGNING refused: link not marked secure"))
            return
        key = bytes(msg.secret_key)
        if any(key) and not all(lk.is_udp for lk in self.links):
            self.stats.setup_signing_refused += 1
            link.send(self.telemetry.statustext(C.MAV_SEVERITY_WARNING,
                                                "SETUP_SIGNING refused: signing needs UDP links"))
            return
        for i, lk in enumerate(self.links):
            if not any(key):
                lk.signing = None
                continue
            old = lk.signing
            lk.signing = LinkSigning.with_key(key, old.signer.link_id if old else i, lk.secure)
            if old is not None:
                lk.signing.signer.advance_to(old.signer.last_timestamp_10us)
            if 0 < msg.initial_timestamp < TIMESTAMP_LIMIT_10US:
                lk.signing.signer.advance_to(int(msg.initial_timestamp))
        self.statustext(C.MAV_SEVERITY_NOTICE, "Signing: key set" if any(key) else "Signing: off")

    def _is_companion(self, src: tuple[int, int]) -> bool:
        return src[1] in COMPANION_COMPIDS or src in self._companions

    def _companion_progress(self, msg: Any, wall_s: float) -> None:
        """A companion's message stamped with the autopilot time of the newest sample it used:
        how far it has got (for the lockstep and its lag figure). A stamp ahead of our own clock
        is no sample of ours: counted, not believed."""
        if not self._is_companion((msg.get_srcSystem(), msg.get_srcComponent())):
            return
        stamp_ms = int(msg.time_boot_ms)
        if not self.lockstep.seen(stamp_ms, self.sim.time_boot_ms, wall_s):
            self._count_error()

    def _on_ftc_status(self, link: Link, msg: Any, wall_s: float) -> None:
        self._companion_progress(msg, wall_s)

    def _on_timesync(self, link: Link, msg: Any, wall_s: float) -> None:
        if msg.tc1 == 0:  # a request: answer with our (sim) clock in ns
            link.send(C.MAVLink_timesync_message(self.sim.time_usec * NS_PER_US, msg.ts1))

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
        "FTC_STATUS": _on_ftc_status,
        "SETUP_SIGNING": _on_setup_signing,
    }

    # -- events -----------------------------------------------------------------------------
    def _flush_texts(self) -> None:
        for sev, text in self.modes.pop_texts():
            self.statustext(sev, text)

    def _sim_events(self) -> None:
        for ev in self.sim.pop_events():
            kind = getattr(ev.kind, "value", str(ev.kind))
            if kind == "crash":
                self.statustext(C.MAV_SEVERITY_EMERGENCY, f"Crash: {ev.detail}"[:STATUSTEXT_LEN])
            elif kind in ("fault_start", "fault_end"):
                text = f"{kind.replace('_', ' ')}: {ev.detail}"
                self.statustext(C.MAV_SEVERITY_WARNING, text[:STATUSTEXT_LEN])
            elif kind == "liftoff":
                self.statustext(C.MAV_SEVERITY_INFO, "Liftoff")

    # -- the loop ---------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop = True

    def run(self, duration_s: float | None = None) -> LoopStats:
        """Run until ``duration_s`` of sim time has passed (None: until :meth:`stop`)."""
        sim = self.sim
        st = self.stats
        pacer = self.pacer
        end_tick = None if duration_s is None else sim.tick + int(round(duration_s * self.physics_hz))
        wall0 = self.clock()
        cpu0 = time.process_time()
        pacer.anchor(wall0, sim.time_s)
        slept0 = pacer.slept_s
        try:
            if self.cfg.speedup > 0.0:
                self._run_paced(end_tick)
            else:
                while not self._stop and self._period(end_tick, poll=True):
                    pass
        finally:
            st.wall_s = self.clock() - wall0
            st.cpu_s = time.process_time() - cpu0
            st.busy_s = max(0.0, st.wall_s - (pacer.slept_s - slept0))
            st.sim_s = sim.time_s
        return st

    def _run_paced(self, end_tick: int | None) -> None:
        """The paced loop: it sleeps until the next thing it has to do, one ``select`` at a time.

        A period's work is due at the wall time of the sim instant it starts from. On waking
        (the timer of the next frame, or input) every period whose time has come runs back to
        back, then the input is read: it acts from the next control tick, as it would had every
        period been waited for one by one, and nothing else needs the loop in between.

        The input's time: until the next period is due (time the loop would sleep anyway), and
        beyond that the budget of every period run since the last read (``rx_budget_s`` each,
        saved up over at most MAX_QUIET_S of sim time). A loop that runs many periods per wake
        (behind, or at a high speedup) reads as much input per sim second as one that waits for
        each period: the companion's messages do not queue up in the socket and act late.
        """
        sim = self.sim
        pacer = self.pacer
        st = self.stats
        fds = [link.fileno() for link in self.links]
        credit_max_s = self.rx_budget_s * max(1, self.max_quiet_ticks // self.control_every)
        credit_s = 0.0
        input_ready = False
        lockstep = self.lockstep
        # off, the lockstep never holds: not asked, twice a wake
        lockstep_on = lockstep.ahead_ms is not None
        fast_on = self._fast_possible()
        plan: _FramePlan | None = None
        # the planned wakes' names, bound once: a hundred wakes a second, each from cold caches
        clock = self.clock
        fast_period = self._fast_period
        frame_plan = self._frame_plan
        sleep = pacer.sleep
        rx_budget_s = self.rx_budget_s
        while not self._stop and (end_tick is None or sim.tick < end_tick):
            now = clock()
            if plan is not None:
                fast, plan = plan, None
                if not input_ready and fast.wake_s <= now < fast.after_s:
                    # woke as planned: the burst's first period is the planned one
                    periods = fast_period(fast, end_tick)
                    after_tick = fast.k + 1
                    if sim.tick != after_tick:
                        # an event cut the period short: the burst goes on as the general one
                        more = self._burst(now, end_tick, self._last_due_start(now), False)
                        if more is None:
                            return
                        periods += more
                    credit_s = min(credit_max_s, credit_s + periods * rx_budget_s)
                    now = clock()
                    # the planned period ends at after_s's sim instant: ahead of it and of the
                    # largest lag so far, the account would change nothing
                    lag_s = now - fast.after_s
                    if sim.tick != after_tick or lag_s > st.max_lag_s or lag_s > DEADLINE_SLACK_S:
                        pacer.account(now, sim.time_s, st)
                    plan = frame_plan(end_tick)
                    wake_s = plan.wake_s if plan is not None else pacer.target(
                        self._wake_tick(end_tick) / self.physics_hz)
                    input_ready = sleep(wake_s, fds)
                    continue
            self._plan_steady = False
            if lockstep_on and lockstep.hold(sim.time_boot_ms, now):
                # waiting for the companion: no sim time passes, nothing is due but its input
                if pacer.sleep(lockstep.release_at_s(), fds):
                    self._on_input_while_waiting(self.clock() + credit_max_s)
                now = self.clock()
                if not lockstep.hold(sim.time_boot_ms, now):
                    pacer.anchor(now, sim.time_s)  # on from here, no burst to catch up
                continue
            if pacer.target(sim.time_s) <= now:
                pacer.resync_if_far_behind(now, sim.time_s, st)
                burst = self._burst(now, end_tick, None if self.cfg.per_tick else self._last_due_start(now),
                                    lockstep_on)
                if burst is None:
                    return
                periods = burst
                credit_s = min(credit_max_s, credit_s + periods * self.rx_budget_s)
                # the periods before the last ran late on purpose (nothing needed them sooner):
                # the loop is late when the last one ends after the next one's start
                now = self.clock()
                pacer.account(now, sim.time_s, st)
            if input_ready:
                due = pacer.target(sim.time_s)
                self._on_input_while_waiting(max(due, now + credit_s))
                credit_s = max(0.0, credit_s - (self.clock() - max(now, due)))
                input_ready = False
                continue
            plan = self._frame_plan(end_tick) if fast_on else None
            wake_s = plan.wake_s if plan is not None else pacer.target(
                self._wake_tick(end_tick) / self.physics_hz)
            input_ready = pacer.sleep(wake_s, fds)

    def _burst(self, now: float, end_tick: int | None, last_start: int | None,
               lockstep_on: bool) -> int | None:
        """Every period whose wall time has come by ``now`` (none starting after ``last_start``),
        back to back, unless the lockstep holds; the control periods run (None: ``end_tick``
        came first)."""
        sim = self.sim
        pacer = self.pacer
        lockstep = self.lockstep
        periods = 0
        while pacer.target(sim.time_s) <= now and not (lockstep_on and lockstep.hold(sim.time_boot_ms, now)):
            n = self._period(end_tick, poll=False, last_start=last_start)
            if not n:
                return None
            periods += n
        return periods

    # -- the paced loop's frame-only wakes -----------------------------------------------------
    def _fast_possible(self) -> bool:
        """Whether this loop may ever take :meth:`_fast_period`: spans and the compiled frame on
        one unsigned link, no lockstep (a signed link, or a second one, wakes as every wake does)."""
        return (not self.cfg.per_tick and self.frame_packer is not None and len(self.links) == 1
                and self.lockstep.ahead_ms is None)

    def _frame_plan(self, end_tick: int | None) -> _FramePlan | None:
        """The next wake, if all it has to do is what :meth:`_period` would do there for a frame
        of frame messages only: advance to the frame's control tick, send the frame, call the
        per-frame hook if it is due, and nothing else (no input to account, no parameter burst,
        no compensation state, nothing acting per period: :meth:`_steady`). None: the next wake
        is a general one. The plan holds what the general loop decides at that wake (its wake
        time, the look tick, the messages), so :meth:`_fast_period` does the same to the byte."""
        link = self.links[0]
        streams = link.streams
        due_us = self._next_due_us
        if (link.signing is not None or self._good or self._dropped or due_us != streams.next_due_us
                or due_us >= self._next_comp_state_us):
            return None
        run = self._fast_runs.get(streams.next_due_mask)
        if run is None:
            run = self._fast_run(streams)
            if run is None:
                return None
        if not self._plan_steady:
            if not self._steady():
                return None
            self._plan_steady = True
        tick = self.sim.tick
        ce = self.control_every
        hz = self.physics_hz
        # _look_tick's and _wake_tick's arithmetic, for the frame (the hook no earlier than it)
        k0 = -(-tick // ce) * ce
        k = max(k0, _control_tick_at(due_us, hz, ce))
        stamp_us = k * US_PER_S // hz
        if stamp_us != due_us:
            return None  # streams off the frames' grid are due by then too: the mask is not the frame
        hook = self.on_frame
        hook_us = NEVER_US if hook is None else int(getattr(hook, "next_due_us", 0))
        if hook_us < due_us and max(k0, _control_tick_at(hook_us, hz, ce)) < k:
            return None
        mq = self.max_quiet_ticks
        if (k > k0 + self._quiet_control_ticks or k - ce + 1 > tick + mq
                or (end_tick is not None and k + 1 > end_tick)):
            return None
        pacer = self.pacer
        return _FramePlan(pacer.target(max(tick, k - ce + 1) / hz), pacer.target((k + 1) / hz), k, stamp_us,
                          run, stamp_us >= hook_us)

    def _fast_run(self, streams: StreamScheduler) -> list[int] | None:
        """The FM_* indices, in the order ``due`` lists them, of the streams of
        ``streams.next_due_mask``; None unless they are all frame messages (remembered per mask)."""
        mask = streams.next_due_mask
        run: list[int] = []
        for m, b in streams.bit.items():
            if mask & b:
                fm = FRAME_INDEX.get(m)
                if fm is None:
                    return None
                run.append(fm)
        if not run:
            return None
        self._fast_runs[mask] = run
        return run

    def _fast_period(self, plan: _FramePlan, end_tick: int | None) -> int:
        """The period :meth:`_frame_plan` planned, as :meth:`_period` runs it there (the loop woke
        on time, not a period late), without deciding it again. Returns the control periods run."""
        sim = self.sim
        tick = sim.tick
        k = plan.k
        n = k + 1 - tick
        stamp_us = plan.stamp_us
        link = self.links[0]
        frame = self.frame_packer
        assert frame is not None
        run = plan.run
        enc = link.encoder
        if frame.head_run is not run:
            frame.set_run(run, enc.srcSystem, enc.srcComponent)
        # the ticks, the sample and the packets in one compiled call, where the simulator runs
        # its ticks compiled (packed: no event, every tick run)
        out, io, inp = frame.vectors
        streams = link.streams
        done = sim.advance_then(n, self._advance_frame, (out, io, inp, enc.seq, stamp_us, streams.vector))
        if done < 0:
            frame.unpack()  # nor is the schedule advanced
            done = sim.advance(n, stop_on_event=True)
        if done < n:
            self._plan_steady = False
            return self._after_event(tick, done, end_tick, k, True, False, False)
        if sim.has_events:
            # raised in the frame's own tick: the period is the general one (what they say, what
            # the mode machine makes of them), which advances the schedule itself
            if frame.packed_bytes() != NOT_PACKED:
                streams.untake()
            self._plan_steady = False
            return self._period_end(tick, k, True, False, n, False)
        st = self.stats
        ce = self.control_every
        st.ticks += n
        periods = k // ce - (tick - 1) // ce
        st.control_periods += periods
        self.telemetry.begin_frame(stamp_us)
        # the plan's messages: the compiled call advanced their streams (advance_due otherwise)
        if frame.packed_bytes() != NOT_PACKED:
            streams.took(stamp_us)
        else:
            streams.advance_due(stamp_us)
        self._next_due_us = streams.next_due_us
        st.frames += 1
        self.fast_periods += 1
        packets = frame.packed()
        window = self._window
        if packets is not None and not plan.hook and not window:
            # nothing but the frame in this period: its datagram without a batch
            link.send_datagram(packets, len(run), frame)
            st.msgs_out += len(run)
            return periods
        link.begin_batch()
        if window:
            self._forget_before((k - ce + 1) / self.physics_hz)
        if packets is not None:
            link.send_packed(packets, len(run), frame)
            st.msgs_out += len(run)
        else:
            self._send_frame_run(link, run, False, stamp_us, {})
        if plan.hook:
            self.on_frame(stamp_us)  # type: ignore[misc]
        if window:
            self._forget_before(sim.time_s)
        link.end_batch()
        return periods

    def _wake_tick(self, end_tick: int | None) -> int:
        """The tick whose period is the next one with something to send: a frame, the compensation
        state, a parameter burst, or at the latest MAX_QUIET_S of sim time after this one (what
        the mode machine and the simulator say between frames: STATUSTEXT, the per-period hook)."""
        sim = self.sim
        ce = self.control_every
        due_us = min(self._next_due_us, self._next_comp_state_us)
        if self._param_bursts():
            due_us = 0
        control_tick = _control_tick_at(due_us, self.physics_hz, ce)
        # the period of a control tick starts right after the previous control tick
        wake = max(sim.tick, min(control_tick - ce + 1, sim.tick + self.max_quiet_ticks))
        return wake if end_tick is None else min(wake, end_tick)

    def _last_due_start(self, now: float) -> int:
        """The last tick at which a period may start in this burst: its wall time has come
        (``pacer.target`` of its sim instant at or before ``now``, decided as the loop decides it
        period by period) and the lockstep does not hold it."""
        hz = self.physics_hz
        last = self.pacer.last_due_tick(now, self.sim.tick, hz)
        if self.lockstep.ahead_ms is None:
            return last
        bound_ms = self.lockstep.hold_from_ms(now)
        if bound_ms is not None:
            # time_boot_ms = tick * 1000 // hz reaches bound_ms from tick ceil(bound_ms * hz / 1000) on
            last = min(last, -(-bound_ms * hz // US_PER_MS) - 1)
        return last

    def _look_tick(self, first_control_tick: int) -> int:
        """The first control tick from ``first_control_tick`` on whose period needs Python: a frame,
        the compensation state or the per-frame hook due, or anything that acts per period
        (a parameter burst, the mode machine's timers and ramps, the thrust observer, the
        failsafe); at the latest ``max_quiet_ticks`` on. (The input read before a span is put
        in the drop window as of its first period, :meth:`_period`.) Every period before it
        would change nothing and send nothing: the simulator runs through them in one call."""
        k0 = first_control_tick
        if self.cfg.per_tick or not self._steady():
            return k0
        ce = self.control_every
        due_us = min(self._next_due_us, self._next_comp_state_us, self._hook_due_us())
        k = max(k0, _control_tick_at(due_us, self.physics_hz, ce))
        return min(k, k0 + self._quiet_control_ticks)

    def _hook_due_us(self) -> int:
        """The stamp of the next frame the per-frame hook acts at (its ``next_due_us``; 0: every one)."""
        if self.on_frame is None:
            return NEVER_US
        return int(getattr(self.on_frame, "next_due_us", 0))

    def _steady(self) -> bool:
        """Whether a control period would do nothing but count itself (given no frame is due)."""
        modes = self.modes
        if self._param_bursts():
            return False
        if modes.armed and (modes.compensation_active or modes.failsafe_active):
            return False  # the thrust observer, the hold's expiry and the failsafe act per period
        if self.comp.failsafe and not modes.failsafe_active:
            return False
        return modes.steady()

    def _param_bursts(self) -> bool:
        """Whether a link has a parameter burst to send (a loop: no generator made at every wake)."""
        for link in self.links:
            if link.param_queue:
                return True
        return False

    def _period(self, end_tick: int | None, poll: bool, last_start: int | None = None) -> int:
        """Step the simulator through the control periods up to the next one that needs Python
        (:meth:`_look_tick`; each tick of the reference loop one ``sim.step()``), then that tick's
        frame and control period; ``poll``: read the links too (the unpaced loop). ``last_start``:
        no period starting after this tick is run (the paced loop's burst). Returns the control
        periods run; 0: ``end_tick`` came first."""
        sim = self.sim
        ce = self.control_every
        tick = sim.tick
        k0 = -(-tick // ce) * ce
        k = self._look_tick(k0)
        look = True
        if last_start is not None:
            # the period of control tick c runs ticks c - ce + 1 .. c: the one holding last_start
            k_last = -(-last_start // ce) * ce
            if k_last < k:
                k, look = k_last, False
        stop = end_tick is not None and end_tick <= k
        n = (end_tick if stop else k + 1) - tick
        if self.cfg.per_tick:
            for _ in range(n):
                sim.step()
        else:
            done = sim.advance(n, stop_on_event=True)
            if done < n:
                return self._after_event(tick, done, end_tick, k, look, stop, poll)
            n = done
        return self._period_end(tick, k, look, stop, n, poll)

    def _after_event(self, tick: int, done: int, end_tick: int | None, k: int, look: bool, stop: bool,
                     poll: bool) -> int:
        """A span from ``tick`` to look at control tick ``k`` (or to stop at ``end_tick``)
        stopped after ``done`` ticks by an event in its last tick: that tick's control period is
        looked at instead (what it says, what the mode machine makes of it) unless ``end_tick``
        comes first; the period ends as :meth:`_period` ends it."""
        sim = self.sim
        ce = self.control_every
        k_ev = -(-(tick + done - 1) // ce) * ce
        if not stop or k_ev < end_tick:  # type: ignore[operator]
            k, look, stop = k_ev, True, False
        n_rest = (end_tick if stop else k + 1) - sim.tick  # type: ignore[operator]
        sim.advance(n_rest)
        return self._period_end(tick, k, look, stop, done + n_rest, poll)

    def _period_end(self, tick: int, k: int, look: bool, stop: bool, n: int, poll: bool) -> int:
        """:meth:`_period` after the simulator ran ``n`` ticks from ``tick``: the counts, the
        input's place in the drop window and, looking at control tick ``k``, its frame and
        control period."""
        sim = self.sim
        st = self.stats
        ce = self.control_every
        k0 = -(-tick // ce) * ce
        st.ticks += n
        periods = (sim.tick - 1) // ce - (tick - 1) // ce  # control ticks in tick .. sim.tick - 1
        spans = not self.cfg.per_tick
        if spans and periods and not (look and k == k0):
            # the first period, left out, would have put the input read before it in the drop
            # window (the sim time at a control period is that of the tick after its control tick)
            self._account_input((k0 + 1) / self.physics_hz)
        if stop:
            st.control_periods += periods
            return 0
        if not look:
            st.control_periods += periods
            return periods
        st.control_periods += periods - 1  # the last one counts itself
        # Tick k was a control tick: the controller sampled and commanded at t_k, so the
        # frame is stamped t_k; commands received now act from the next control tick.
        stamp_us = k * US_PER_S // self.physics_hz
        links = self.links
        for link in links:
            link.begin_batch()  # what this period sends: one datagram per link
        if spans:
            # the frame's SYS_STATUS sees the drop window the previous period left
            self._forget_before((k - ce + 1) / self.physics_hz)
        if stamp_us >= self._next_due_us:
            self._send_frame(stamp_us)
        if stamp_us >= self._next_comp_state_us:
            self._send_comp_state(stamp_us)
        if self.on_frame is not None and (self.cfg.per_tick or stamp_us >= self._hook_due_us()):
            self.on_frame(stamp_us)
        # the wall time is the input's budget, read only when polling
        self._control_period(self.clock() if poll else 0.0, poll)
        for link in links:
            link.end_batch()
        return periods

    def _control_period(self, wall_s: float, poll: bool = True) -> None:
        sim = self.sim
        self.stats.control_periods += 1
        if not poll:
            for link in self.links:
                if link.param_queue:
                    self.param_protocol.send_burst(link)
        elif wall_s - self._last_poll_s >= POLL_PERIOD_S:
            self._last_poll_s = wall_s
            self.poll_links(wall_s, wall_s + self.rx_budget_s)
        modes = self.modes
        if modes.compensation_active and modes.armed:
            self.thrust_observer.update(sim.measurement(), sim.rotor_omega_sq_healthy)
        modes.update(sim.time_s, self.control_dt_s)
        if modes.failsafe_active and modes.armed:
            if not self.comp.failsafe:
                self._companion_failsafe()
            else:
                self._failsafe_period()
        elif self.comp.failsafe and not modes.failsafe_active:
            self._end_failsafe()
        elif modes.armed and modes.compensation_active and self.comp_hold.expired(sim.time_s):
            if self.comp_hold.lapse(sim.time_s):
                self.statustext(SEV_WARNING,
                                f"Compensation stale after {self.comp_hold.hold_s:g} s: own thrust estimate")
            self._failsafe_period()
        self._sim_events()
        self._flush_texts()
        self._account_input(sim.time_s)
        self._forget_before(sim.time_s)

    def _account_input(self, period_s: float) -> None:
        """The input read since the last control period into the drop window, as of the period
        at sim time ``period_s``; a period with nothing in it adds nothing to the sums."""
        if self._good or self._dropped:
            self._window.append((period_s, self._good, self._dropped))
            self._good = self._dropped = 0

    def _forget_before(self, period_s: float) -> None:
        """The drop window as the control period at sim time ``period_s`` leaves it."""
        window = self._window
        if window:
            horizon = period_s - DROP_WINDOW_S
            while window and window[0][0] < horizon:
                window.popleft()

    def _on_input_while_waiting(self, deadline_s: float) -> None:
        self.poll_links(self.clock(), deadline_s)
        self._flush_texts()

    def link_summary(self) -> dict[str, int]:
        """The input counters of every link (summed) and of the compensation handler."""
        out: dict[str, int] = {}
        for link in self.links:
            for k, v in dataclasses.asdict(link.stats).items():
                name = k if k.startswith(("rx_", "tx_")) else f"rx_{k}"
                out[name] = out.get(name, 0) + int(v)
            if link.signing is not None:
                for k, v in link.signing.verifier.stats.as_dict().items():
                    out[f"signing_{k}"] = out.get(f"signing_{k}", 0) + int(v)
        for k, v in dataclasses.asdict(self.comp_stats).items():
            out[f"compensation_{k}"] = int(v)
        return out

    def close(self) -> None:
        for link in self.links:
            link.close()


__all__ = ["Endpoint", "EndpointConfig", "EndpointError", "Link", "LoopStats"]
