"""The paced endpoint runs its quiet control periods in one ``Simulator.advance`` (a span) and
looks from Python only where it must; a scripted session over real UDP sockets sends the same
datagrams, byte for byte, as the reference loop that steps every tick and runs every period.

Sim time is the truth and nothing may depend on the machine's speed, so the wall clock is a
virtual one that moves only while the loop sleeps: the peer's packets arrive at given wall (and
so sim) times, and the endpoint reads them at the same moments in both loops.
"""

from __future__ import annotations

import dataclasses
import math
import select
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

from companion.mavlink.dialect import mavftc as C
from sitl.commands import MAV_CMD_ROTOR_LOSS_LAND
from sitl.endpoint import Endpoint, EndpointConfig
from sitl.links import Link
from sitl.modes import Mode, ModeMachine
from sitl.pacing import LOCKSTEP_STALL_S, Pacer
from sitl.params import autopilot_params
from sitl.scenario import load_scenario
from sitl.serve import TruthPublisher, build_scenario
from sitl.sim import Simulator

GCS = (255, 190)
COMPANION = (1, C.MAV_COMP_ID_ONBOARD_COMPUTER)
#: how long a datagram sent on loopback may take to be readable at the other socket [s]
DELIVERY_TIMEOUT_S = 2.0
#: a sleep takes at least this long, even one whose wake-up time has passed (as a select does) [s]
SLEEP_QUANTUM_S = 1e-6
#: the peer's receive buffer: it drains at every sleep of the loop, far more often than this fills
PEER_RCVBUF_BYTES = 4 << 20


class VirtualClock:
    """Wall time that moves only when the pacer sleeps: the loop's work takes no time."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


Packet = Callable[["Peer"], bytes | None]


@dataclass(order=True)
class Item:
    wall_s: float
    seq: int
    make: Packet = field(compare=False)


class Peer:
    """A ground station and a companion on one UDP socket: sends the script's packets when the
    virtual clock reaches their times, keeps every datagram the SITL sends (and the newest
    ATTITUDE time_boot_ms, for a companion that reports its progress)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, PEER_RCVBUF_BYTES)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = int(self.sock.getsockname()[1])
        self.gcs = C.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
        self.companion = C.MAVLink(None, srcSystem=COMPANION[0], srcComponent=COMPANION[1])
        self._parser = C.MAVLink(None)
        self.received: list[bytes] = []
        self.latest_ms = 0
        self.script: list[Item] = []
        self.sitl: Link | None = None

    def at(self, wall_s: float, make: Packet) -> None:
        self.script.append(Item(wall_s, len(self.script), make))
        self.script.sort()

    def every(self, start_s: float, stop_s: float, period_s: float, make: Packet) -> None:
        n = int(round((stop_s - start_s) / period_s))
        for i in range(n + 1):
            self.at(start_s + i * period_s, make)

    def next_s(self) -> float | None:
        return self.script[0].wall_s if self.script else None

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            self.received.append(data)
            for m in self._parser.parse_buffer(data) or []:
                if m.get_type() == "ATTITUDE":
                    self.latest_ms = max(self.latest_ms, int(m.time_boot_ms))

    def send_due(self, wall_s: float) -> bool:
        assert self.sitl is not None
        sitl_addr = self.sitl.conn.port.getsockname()
        sent = False
        while self.script and self.script[0].wall_s <= wall_s:
            buf = self.script.pop(0).make(self)
            if buf is not None:
                self.sock.sendto(buf, sitl_addr)
                sent = True
        if sent:  # loopback delivers at once; wait for it all the same, the test must not race
            ready = select.select([self.sitl.fileno()], [], [], DELIVERY_TIMEOUT_S)[0]
            assert ready, "a datagram on loopback did not arrive"
        return sent

    def close(self) -> None:
        self.sock.close()


class VirtualPacer(Pacer):
    """Sleeps by moving the virtual clock to the wake-up time, or to the peer's next packet if
    that comes first (then the sockets are readable, as a ``select`` would have woken)."""

    def __init__(self, clock: VirtualClock, speedup: float, peer: Peer) -> None:
        super().__init__(clock, speedup)
        self.vclock = clock
        self.peer = peer

    def sleep(self, wake_s: float, fds: list[int]) -> bool:
        now = self.vclock.t_s
        self.peer.drain()
        nxt = self.peer.next_s()
        if nxt is not None and nxt <= wake_s:
            self.vclock.t_s = max(now + SLEEP_QUANTUM_S, nxt)
            self.peer.send_due(self.vclock.t_s)
        else:
            self.vclock.t_s = max(now + SLEEP_QUANTUM_S, wake_s)
        self.slept_s += self.vclock.t_s - now
        return bool(select.select(fds, [], [], 0.0)[0])


class TruthRecorder:
    """Stands in for the zenoh publisher: keeps what the truth hook publishes."""

    def __init__(self) -> None:
        self.samples: list[tuple[Any, ...]] = []

    def publish_truth(self, *args: Any) -> bool:
        self.samples.append(args)
        return True


@dataclass
class Session:
    received: list[bytes]
    truth: list[tuple[Any, ...]]
    stats: dict[str, float]
    final_state: tuple[float, ...]
    texts: list[str]
    advance_calls: int
    #: periods the paced loop ran as planned frame-only wakes (Endpoint._frame_plan)
    fast_periods: int


def fly(sc: Any, script: Callable[[Peer], None], duration_s: float, per_tick: bool,
        lockstep_ms: int | None = None, truth_period_ms: int = 20) -> Session:
    peer = Peer()
    script(peer)
    link = Link(f"udpout:127.0.0.1:{peer.port}", 1, 1)
    peer.sitl = link
    clock = VirtualClock()
    sim = Simulator(sc)
    truth = TruthRecorder()
    ep = Endpoint(sim, [link], EndpointConfig(speedup=1.0, truth=True, per_tick=per_tick,
                                              lockstep_companion_ms=lockstep_ms),
                  clock=clock, on_frame=TruthPublisher(sim, truth, truth_period_ms))
    ep.pacer = VirtualPacer(clock, 1.0, peer)
    calls = 0
    advance = sim.advance

    def counted(*a: Any, **kw: Any) -> int:
        nonlocal calls
        calls += 1
        return advance(*a, **kw)

    sim.advance = counted  # type: ignore[method-assign]
    try:
        st = ep.run(duration_s)
        peer.drain()
    finally:
        ep.close()
        peer.close()
    stats = {k: v for k, v in st.summary().items() if k not in ("wall_s", "cpu_s", "busy_s", "cpu_fraction",
                                                                   "realtime_factor", "msgs_out_per_s")}
    stats.update(ep.link_summary())
    stats.update(ep.lockstep.summary())
    texts = []
    parser = C.MAVLink(None)
    for d in peer.received:
        for m in parser.parse_buffer(d) or []:
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
    return Session(peer.received, truth.samples, stats, sim.state_vector, texts, calls, ep.fast_periods)


# -- the scripted sessions --------------------------------------------------------------------
def _cmd(p: Peer, command: int, *params: float) -> bytes:
    args = (list(params) + [0.0] * 7)[:7]
    return bytes(C.MAVLink_command_long_message(1, 1, command, 0, *args).pack(p.gcs))


def _companion_heartbeat(p: Peer) -> bytes:
    return bytes(C.MAVLink_heartbeat_message(C.MAV_TYPE_ONBOARD_CONTROLLER, C.MAV_AUTOPILOT_INVALID,
                                             0, 0, C.MAV_STATE_ACTIVE, 3).pack(p.companion))


def _compensation(strategy: int, thrust_n: float) -> Packet:
    def make(p: Peer) -> bytes | None:
        if not p.latest_ms:
            return None
        return bytes(C.MAVLink_ftc_compensation_message(
            p.latest_ms, 1, 1, strategy, [thrust_n, 0.0, 0.01, 0.0], 0, [1.0] * 8).pack(p.companion))
    return make


def _ftc_status(p: Peer) -> bytes | None:
    if not p.latest_ms:
        return None
    return bytes(C.MAVLink_ftc_status_message(p.latest_ms, C.MAV_SEVERITY_INFO, C.MAVFTC_STRATEGY_NONE, 0, 0,
                                              0, 0, 0, [0.0] * 4, 0.0, 0, [0.0] * 8).pack(p.companion))


def ground_session(p: Peer) -> None:
    """Arm, take off, a parameter list, GUIDED and a setpoint, off-grid stream rates, a motor
    failure injected and cleared, the companion's compensation refreshed and then not (the hold
    lapses), its heartbeat gone (the failsafe lands, touchdown, disarm)."""
    p.every(0.2, 14.2, 1.0, _companion_heartbeat)
    p.at(0.5, lambda q: _cmd(q, C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAVLINK_MSG_ID_SYSTEM_TIME, 333_333))
    p.at(0.5, lambda q: _cmd(q, C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 47_000))
    p.at(1.0, lambda q: _cmd(q, C.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    p.at(1.2031, lambda q: _cmd(q, C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0))
    p.at(2.0, lambda q: bytes(C.MAVLink_param_request_list_message(1, 1).pack(q.gcs)))
    p.at(2.5, lambda q: _cmd(q, C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    p.at(3.0, lambda q: bytes(C.MAVLink_timesync_message(0, 12345).pack(q.gcs)))
    p.at(6.0, lambda q: _cmd(q, C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(Mode.GUIDED)))
    p.at(6.5, lambda q: bytes(C.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, C.MAV_FRAME_LOCAL_NED, 0b110111111000, 1.0, 0.5, -3.5, 0, 0, 0, 0, 0, 0, 0, 0).pack(q.gcs)))
    p.at(7.0, lambda q: bytes(C.MAVLink_param_set_message(1, 1, b"SYS_FAILURE_EN", 1.0,
                                                          C.MAV_PARAM_TYPE_INT32).pack(q.gcs)))
    p.every(8.0, 11.0, 0.01, _compensation(C.MAVFTC_STRATEGY_PFTC, 0.3))
    p.at(9.0017, lambda q: _cmd(q, C.MAV_CMD_INJECT_FAILURE, 101, 2, 2))  # motor 2 stuck
    p.at(9.2, lambda q: _cmd(q, C.MAV_CMD_INJECT_FAILURE, 101, 0, 2))  # and working again
    p.every(3.0071, 7.5, 0.1137, _garbage)
    # read just before the period of a SYS_STATUS frame (2 Hz, on the half second): it counts
    # from that period on, after the frame
    p.every(4.4985, 7.4985, 0.5, _garbage)


def _garbage(p: Peer) -> bytes:
    """A packet whose CRC is wrong: a counted error, in SYS_STATUS's drop rate for 2 s."""
    hb = C.MAVLink_heartbeat_message(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    buf = bytearray(hb.pack(p.gcs))
    buf[-1] ^= 0xFF
    return bytes(buf)


def lockstep_session(p: Peer) -> None:
    """A companion that reports its progress late and then falls silent (the lockstep holds,
    then lets go), and comes back; bad packets now and then (the drop rate moves)."""
    p.every(0.1, 3.0, 0.025, _ftc_status)
    p.every(3.0 + 1.5 * LOCKSTEP_STALL_S, 5.0, 0.04, _ftc_status)
    p.every(0.3131, 5.5, 0.0973, _garbage)


def _assert_same(a: Session, b: Session) -> None:
    assert len(a.received) == len(b.received)
    for i, (x, y) in enumerate(zip(a.received, b.received, strict=True)):
        assert x == y, f"datagram {i} differs"
    assert a.truth == b.truth
    assert a.stats == b.stats
    assert a.final_state == b.final_state


#: long enough for the failsafe's landing to touch down and disarm
GROUND_S = 32


def test_a_ground_session_sends_what_the_per_tick_loop_sends() -> None:
    sc = build_scenario(_serve_args())
    spans = fly(sc, ground_session, GROUND_S, per_tick=False)
    ref = fly(sc, ground_session, GROUND_S, per_tick=True)
    _assert_same(spans, ref)
    # the session went through what it is meant to exercise
    texts = " | ".join(ref.texts)
    for said in ("Arming motors", "Takeoff complete", "Mode GUIDED", "Failure injected", "Failure cleared",
                 "Compensation: PFTC", "Compensation stale", "Failsafe: companion heartbeat lost",
                 "Landed: disarming"):
        assert said in texts, said
    assert ref.stats["compensation_applied"] > 100 and len(ref.truth) == GROUND_S * 50
    # ... and where nothing acts per period (disarmed, hovering) the spans ran many in one call
    assert ref.advance_calls == 0 and spans.advance_calls < 0.8 * spans.stats["control_periods"]
    # ... and a share of the frames (input, and GLOBAL_POSITION_INT off the 10 ms grid, make most
    # wakes general ones) went out by the frame-only wakes, the reference's by none
    assert ref.fast_periods == 0 and spans.fast_periods > 0.25 * spans.stats["frames"]


@pytest.mark.parametrize("fault_s", [None, (1.0013, 2.0071), (1.01, 2.02)])
def test_a_quiet_flight_goes_by_frame_only_wakes_and_sends_the_per_tick_loops_bytes(
        fault_s: tuple[float, float] | None) -> None:
    """The mission flown with nobody talking to the SITL, the truth hook every other frame (and
    a fault acting for a second: FTC_SIM_TRUTH's fault truth from the compiled call; its edges
    inside a span, or on a frame's own control tick): the wakes with nothing but frame messages
    due take the planned path, the bytes stay the reference's."""
    faulted = fault_s is not None
    if fault_s is not None:
        sc = load_scenario("rectangle_serious")
        sc = sc.replace(faults=(dataclasses.replace(sc.faults[0], start_s=fault_s[0], end_s=fault_s[1]),))
    else:
        sc = load_scenario("rectangle_fault_free")
    spans = fly(sc, lambda p: None, 3.0, per_tick=False)
    ref = fly(sc, lambda p: None, 3.0, per_tick=True)
    _assert_same(spans, ref)
    assert len(ref.truth) == 3 * 50
    assert sum(t.startswith(("fault start", "fault end")) for t in ref.texts) == (2 if faulted else 0)
    # SYS_STATUS, EXTENDED_SYS_STATE, HEARTBEAT, SYSTEM_TIME, HOME_POSITION: a few general wakes a second
    assert spans.fast_periods > 0.9 * spans.stats["frames"]


def _rotor_loss_land(p: Peer) -> bytes:
    return bytes(C.MAVLink_command_long_message(1, 1, MAV_CMD_ROTOR_LOSS_LAND, 0, 2.0, math.nan,
                                                0, 0, 0, 0, 0).pack(p.companion))


def test_a_frame_only_wake_without_the_compiled_ticks_sends_this_frame() -> None:
    """A rotor-loss landing's law runs per tick (the frame's combined call is not made): the
    frame-only wakes after its command advance per tick and build the frame in Python, so they
    send this period's packets, not the ones the last combined call left in the packer."""
    sc = load_scenario("rectangle_fault_free")
    spans = fly(sc, lambda p: p.at(1.5, _rotor_loss_land), 3.0, per_tick=False)
    ref = fly(sc, lambda p: p.at(1.5, _rotor_loss_land), 3.0, per_tick=True)
    _assert_same(spans, ref)
    assert "Mode ROTOR_LOSS" in ref.texts, ref.texts
    assert spans.fast_periods > 0.9 * spans.stats["frames"]


#: the lockstep's allowance: off the frames' 10 ms grid, so that a hold begins inside a span
LOCKSTEP_MS = 33


def test_the_lockstep_and_the_faults_edges_bound_a_span_as_they_bound_the_per_tick_loop() -> None:
    """In the air, nothing due between frames but a fault's start and end (what they say goes
    out in the period after them), the lockstep's hold and the truth hook's samples (at 7 ms,
    off the frames' grid)."""
    sc = load_scenario("rectangle_serious")
    fault = dataclasses.replace(sc.faults[0], start_s=2.0013, end_s=4.5071)
    sc = sc.replace(faults=(fault,))
    spans = fly(sc, lockstep_session, 6.0, per_tick=False, lockstep_ms=LOCKSTEP_MS, truth_period_ms=7)
    ref = fly(sc, lockstep_session, 6.0, per_tick=True, lockstep_ms=LOCKSTEP_MS, truth_period_ms=7)
    _assert_same(spans, ref)
    assert ref.stats["lockstep_holds"] > 10 and ref.stats["lockstep_released"] >= 1
    assert sum(t.startswith(("fault start", "fault end")) for t in ref.texts) == 2
    assert len({_drop_rate(d) for d in ref.received} - {None}) > 3  # the drop window moved
    assert spans.advance_calls < spans.stats["control_periods"] / 2


def _drop_rate(datagram: bytes) -> int | None:
    rates = [m.drop_rate_comm for m in C.MAVLink(None).parse_buffer(datagram) or []
             if m.get_type() == "SYS_STATUS"]
    return rates[0] if rates else None


def _serve_args() -> Any:
    import argparse

    return argparse.Namespace(scenario=None, vehicle=None, seed=None)


# -- the parts' rules -------------------------------------------------------------------------
def test_the_last_due_tick_is_the_per_tick_loops_decision() -> None:
    clock = VirtualClock()
    for speedup in (1.0, 3.7, 0.25):
        pacer = Pacer(clock, speedup)
        pacer.anchor(1000.123, 12.345)
        for now in (1000.123, 1000.1234567, 1000.5, 1003.0001):
            last = pacer.last_due_tick(now, 12_345, 1000)
            assert pacer.target(last / 1000) <= now < pacer.target((last + 1) / 1000)
        assert pacer.last_due_tick(1000.0, 12_345, 1000) == 12_344  # not even the first


class FlagSim:
    """What the mode machine reads of a simulator, set by hand."""

    def __init__(self) -> None:
        self.armed = True
        self.crashed = False
        self.on_ground = False
        self.targets: list[Any] = []
        self.state = type("S", (), {"pos_m": (0.0, 0.0, 5.0), "euler_rad": (0.0, 0.0, 0.0)})()

    def set_target(self, t: Any) -> None:
        self.targets.append(t)

    def set_trajectory(self, t: Any) -> None:
        self.targets.append(t)

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        self.armed = False


@pytest.fixture
def machine() -> Iterator[tuple[ModeMachine, FlagSim]]:
    sim = FlagSim()
    yield ModeMachine(sim, autopilot_params(4, 500, {}), target_factory=lambda *a: a), sim


def _quiet(m: ModeMachine, sim: FlagSim, t_s: float) -> bool:
    """update() at t_s changed nothing the machine or the simulator shows."""
    before = (m.mode, sim.armed, len(sim.targets), m.failsafe_active)
    m.update(t_s, 0.002)
    return (m.mode, sim.armed, len(sim.targets), m.failsafe_active) == before and not m.pop_texts()


def test_a_steady_mode_machine_does_nothing_at_a_period(machine: tuple[ModeMachine, FlagSim]) -> None:
    m, sim = machine
    m.mode = Mode.HOLD
    assert m.steady() and all(_quiet(m, sim, t) for t in (1.0, 50.0, 500.0))
    m.set_compensation_active(True, 0.0)  # the companion-loss timer runs: not steady
    assert not m.steady() and not _quiet(m, sim, 10.0)
    m2 = ModeMachine(FlagSim(), autopilot_params(4, 500, {}), target_factory=lambda *a: a)
    m2.mode = Mode.TAKEOFF
    assert not m2.steady()  # the ramp moves the target every period
    sim.on_ground, m.mode, m.compensation_active = True, Mode.HOLD, False
    m._armed_at_s = 0.0
    assert not m.steady() and not _quiet(m, sim, 60.0)  # the preflight disarm's timer
    sim.armed, sim.crashed = False, True
    m.mode = Mode.DISARMED
    assert not m.steady()  # the crash is not reported yet
    assert not _quiet(m, sim, 61.0)
    assert m.steady() and _quiet(m, sim, 62.0)


def test_a_batch_is_the_packets_sent_one_by_one_in_datagrams_cut_at_the_mtu() -> None:
    from sitl.links import BATCH_MAX_BYTES

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(DELIVERY_TIMEOUT_S)
    one, batched = (Link(f"udpout:127.0.0.1:{rx.getsockname()[1]}", 1, 1) for _ in range(2))
    msgs = [C.MAVLink_statustext_message(C.MAV_SEVERITY_INFO, f"text {i}".encode() * 5) for i in range(40)]
    try:
        for m in msgs:
            one.send(m)
        singles = [rx.recv(65536) for _ in msgs]
        batched.begin_batch()
        for m in msgs:
            batched.send(m)
        batched.end_batch()
        grams = []
        while sum(map(len, grams)) < sum(map(len, singles)):
            grams.append(rx.recv(65536))
    finally:
        one.close()
        batched.close()
        rx.close()
    assert b"".join(grams) == b"".join(singles)  # the same bytes (sequence numbers too), in order
    assert 1 < len(grams) < len(singles) and all(len(g) <= BATCH_MAX_BYTES for g in grams)
    # cut between packets only: each datagram holds whole packets
    assert all(g[0] == 0xFD and any(g == b"".join(singles[i:j]) for i in range(len(singles))
                                    for j in range(i + 1, len(singles) + 1)) for g in grams)
