"""The companion-loss failsafe at endpoint level: a compensating companion stops mid-fault.

A stand-in companion (the fault's exact compensation, as a perfect estimator would send it, and
a 1 Hz HEARTBEAT, both on sim time) feeds the real Endpoint around the real Simulator through
its message dispatch; then it falls silent. The vehicle must land at no more than
TOUCHDOWN_LIMIT_M_S and disarm, for the paper's time-varying serious fault killed at each of
SWEEP_KILLS moments over one period of it (the kill's phase decides what the held offsets meet)
and for a constant partial loss of one rotor.
"""

from __future__ import annotations

import copy
import re
from types import SimpleNamespace
from typing import Any

import pytest

from companion.mavlink.connection import new_parser
from companion.mavlink.dialect import mavftc as C
from sitl.endpoint import Endpoint, EndpointConfig
from sitl.failsafe import COMPENSATION_HOLD_SAMPLES, CompensationHold
from sitl.faults import Fault
from sitl.links import LinkStats
from sitl.scenario import load_scenario
from sitl.sim import Simulator

TOUCHDOWN_LIMIT_M_S = 0.6
#: the companion's compensation period [s sim] (its telemetry rate is 50-100 Hz)
COMP_PERIOD_S = 0.02
HEARTBEAT_PERIOD_S = 1.0
#: after the kill: the failsafe timeout, plus the descent from 10 m at LAND_SPEED, plus margin
LANDING_BUDGET_S = 60.0
ROTOR_COUNT_FIELD = 8


class Companion:
    """Frames as the companion sends them, decoded again as the endpoint would receive them."""

    def __init__(self, ep: Endpoint) -> None:
        self.ep = ep
        self.enc = C.MAVLink(None, srcSystem=1, srcComponent=C.MAV_COMP_ID_ONBOARD_COMPUTER)
        self.parser = new_parser()
        self.link: Any = SimpleNamespace(stats=LinkStats(), seen=set(), send=lambda m: None,
                                         streams=ep._new_streams(), fileno=lambda: -1,
                                         receive=lambda deadline_s, clock: [], param_queue=[],
                                         begin_batch=lambda: None, end_batch=lambda: None,
                                         signing=None, send_frame_run=lambda frame, run: False)

    def __deepcopy__(self, memo: dict[int, Any]) -> Companion:
        # pymavlink's encoder and parser hold struct.Struct objects, which do not copy: the copy
        # gets fresh ones (a parser between frames holds nothing worth keeping)
        return Companion(copy.deepcopy(self.ep, memo))

    def deliver(self, msg: Any) -> None:
        for m in self.parser.parse_buffer(msg.pack(self.enc)) or []:
            self.ep._on_message(self.link, m, 0.0)

    def heartbeat(self) -> None:
        self.deliver(C.MAVLink_heartbeat_message(C.MAV_TYPE_ONBOARD_CONTROLLER, C.MAV_AUTOPILOT_INVALID,
                                                 0, 0, C.MAV_STATE_ACTIVE, 3))

    def compensation(self, t_ms: int, strategy: int, u: list[float], eff: list[float]) -> None:
        self.deliver(C.MAVLink_ftc_compensation_message(
            t_ms, 1, 1, strategy, u, len(eff), eff + [0.0] * (ROTOR_COUNT_FIELD - len(eff))))


class Flight:
    """The real Endpoint around the real Simulator, fed by the stand-in :class:`Companion`.

    Records the simulator's events and the endpoint's STATUSTEXTs through bound methods, so that
    a :func:`copy.deepcopy` of a flight is a whole independent flight (simulator, endpoint,
    companion and records): one flight up to each kill moment of a sweep, a copy landed from each.
    """

    def __init__(self, sc: Any, fault_start_s: float, by_effectiveness: bool) -> None:
        self.sim = Simulator(sc)
        self.ep = Endpoint(self.sim, [], EndpointConfig(speedup=0.0))
        self.comp = Companion(self.ep)
        self.fault_start_s = fault_start_s
        self.by_effectiveness = by_effectiveness
        self.events: list[str] = []
        self.texts: list[str] = []
        self._pop = self.sim.pop_events
        self._say = self.ep.statustext
        self.sim.pop_events = self._pop_and_keep  # type: ignore[method-assign]
        self.ep.statustext = self._say_and_keep  # type: ignore[method-assign]
        self._next_hb_s = 0.0

    def _pop_and_keep(self) -> list[Any]:
        ev = self._pop()
        self.events.extend(f"{getattr(e.kind, 'value', e.kind)}: {e.detail}" for e in ev)
        return ev

    def _say_and_keep(self, sev: int, text: str) -> None:
        self.texts.append(text)
        self._say(sev, text)

    def compensate_until(self, until_s: float) -> None:
        """The companion alive: heartbeat at 1 Hz, the fault's exact compensation every period."""
        sim, comp = self.sim, self.comp
        while sim.time_s < until_s:
            self.ep.run(COMP_PERIOD_S)
            if sim.time_s >= self._next_hb_s:
                comp.heartbeat()
                self._next_hb_s = sim.time_s + HEARTBEAT_PERIOD_S
            if sim.time_s >= self.fault_start_s:
                tr = sim.truth()
                if self.by_effectiveness:
                    comp.compensation(sim.time_boot_ms, C.MAVFTC_STRATEGY_AFTC, [0.0] * 4,
                                      list(tr.rotor_effectiveness))
                else:
                    comp.compensation(sim.time_boot_ms, C.MAVFTC_STRATEGY_AFTC, [-x for x in tr.u_offset], [])

    def silent_until_landed(self) -> None:
        """The companion gone: fly on until disarmed, crashed, or LANDING_BUDGET_S is spent."""
        end_s = self.sim.time_s + LANDING_BUDGET_S
        while self.sim.armed and not self.sim.crashed and self.sim.time_s < end_s:
            self.ep.run(0.1)


def fly(sc: Any, fault_start_s: float, kill_s: float, by_effectiveness: bool) -> Flight:
    f = Flight(sc, fault_start_s, by_effectiveness)
    f.compensate_until(kill_s)
    f.silent_until_landed()
    return f


def touchdown_speed_m_s(events: list[str]) -> float:
    td = [e for e in events if e.startswith("touchdown")]
    assert td, events
    m = re.search(r"vertical speed (-?[0-9.]+) m/s", td[-1])
    assert m is not None
    return float(m.group(1))


def constant_partial_loss() -> Any:
    """A hover with rotor 1 at 60 % effectiveness from 20 s on (a constant partial loss)."""
    sc = load_scenario("scenario2_rotor2")
    return sc.replace(name="hover_rotor1_loe40", duration_s=120.0,
                      faults=(Fault(target="rotor", kind="loe", rotor=1, amplitude=0.4,
                                    start_s=PARTIAL_LOSS_START_S),))


#: rectangle_serious: a 0.1 Hz sine of 8 N on U_T from 115 s (sitl/scenarios/rectangle_serious.toml)
SERIOUS_FAULT_START_S = 115.0
SERIOUS_FAULT_PERIOD_S = 10.0
#: the kill moments of a sweep: evenly over one period of the fault, a quarter step in (so that
#: none sits on the sine's zero crossings only)
SWEEP_KILLS = 10
PARTIAL_LOSS_START_S = 20.0
#: the constant loss: killed just after the compensation, and long after it (converged)
PARTIAL_LOSS_KILLS_S = (20.5, 25.0, 30.0)


def sweep_kills(start_s: float, period_s: float, n: int) -> list[float]:
    return [start_s + period_s * (i + 0.25) / n for i in range(n)]


def killed_at_each(flight: Flight, kills_s: list[float]) -> list[tuple[float, Flight]]:
    """One flight compensated up to each kill moment in turn; a copy of it landed from each."""
    out = []
    for kill_s in kills_s:
        flight.compensate_until(kill_s)
        landed = copy.deepcopy(flight)
        landed.silent_until_landed()
        out.append((kill_s, landed))
    return out


def check_landed_softly(kill_s: float, f: Flight) -> float:
    assert not f.sim.crashed, (kill_s, f.events)
    assert not f.sim.armed, (kill_s, "landed and disarmed")
    speed = touchdown_speed_m_s(f.events)
    assert speed <= TOUCHDOWN_LIMIT_M_S, (kill_s, speed)
    # the held offsets lapsed once, after the hold; the LAND came later, on the heartbeat rule
    assert f.ep.comp_hold.lapses == 1, (kill_s, f.texts)
    assert any(t.startswith("Compensation stale after") for t in f.texts), f.texts
    assert any(t.startswith("Failsafe: companion heartbeat lost") for t in f.texts), f.texts
    assert any(t.startswith("Failsafe: own thrust estimate") for t in f.texts), f.texts
    assert f.ep.comp.failsafe
    return speed


def test_companion_killed_at_any_moment_of_the_serious_fault_lands_softly() -> None:
    kills = sweep_kills(SERIOUS_FAULT_START_S, SERIOUS_FAULT_PERIOD_S, SWEEP_KILLS)
    flight = Flight(load_scenario("rectangle_serious"), SERIOUS_FAULT_START_S, False)
    speeds = {k: check_landed_softly(k, f) for k, f in killed_at_each(flight, kills)}
    print("rectangle_serious, killed at (sim s): touchdown (m/s)",
          {f"{k:.2f}": round(v, 3) for k, v in speeds.items()})


def test_companion_killed_during_a_constant_partial_loss_lands_softly() -> None:
    flight = Flight(constant_partial_loss(), PARTIAL_LOSS_START_S, True)
    speeds = {k: check_landed_softly(k, f) for k, f in killed_at_each(flight, list(PARTIAL_LOSS_KILLS_S))}
    print("constant partial loss, killed at (sim s): touchdown (m/s)", speeds)


def test_held_offsets_lapse_after_the_hold_and_a_fresh_compensation_takes_over_again() -> None:
    """A companion that misses samples but lives: its offsets lapse, then are flown again."""
    sc = load_scenario("rectangle_serious")
    f = Flight(sc, SERIOUS_FAULT_START_S, False)
    f.compensate_until(SERIOUS_FAULT_START_S + 2.0)
    ep, sim = f.ep, f.sim
    hold_s = ep.comp_hold.hold_s
    assert hold_s == pytest.approx(COMPENSATION_HOLD_SAMPLES / sc.rates.output_hz)
    sent = ep.comp.u_offset
    ep.run(hold_s - COMP_PERIOD_S)
    assert ep.comp.u_offset == sent and not ep.comp_hold.lapses  # still fresh: held as sent
    ep.run(2 * COMP_PERIOD_S)
    assert ep.comp_hold.lapses == 1 and ep.comp.strategy == C.MAVFTC_STRATEGY_AFTC
    own = -ep.thrust_observer.estimate_n
    assert ep.comp.u_offset == pytest.approx((own, 0.0, 0.0, 0.0)) and own != sent[0]
    assert sim.compensation.u_offset == ep.comp.u_offset and sim.controller_name == "normal"
    assert not ep.modes.failsafe_active  # no LAND for a short silence: that is FS_COMP_TMO's
    f.compensate_until(sim.time_s + COMP_PERIOD_S)
    assert ep.comp.u_offset == pytest.approx(tuple(-x for x in sim.truth().u_offset), abs=0.5)
    assert not ep.comp_hold.expired(sim.time_s) and not ep.comp.failsafe


def test_compensation_hold_rule() -> None:
    hold = CompensationHold.for_rate(100.0)
    assert hold.hold_s == pytest.approx(COMPENSATION_HOLD_SAMPLES / 100.0)
    assert not hold.expired(1e9)  # nothing held, nothing to lapse
    hold.refreshed(10.0)
    assert not hold.expired(10.0 + hold.hold_s) and hold.expired(10.0 + hold.hold_s + 1e-6)
    assert hold.lapse(11.0) and not hold.lapse(11.1) and hold.lapses == 1  # said once per refresh
    hold.refreshed(12.0)
    assert not hold.expired(12.1) and hold.lapse(13.0) and hold.lapses == 2
    hold.cleared()
    assert not hold.expired(1e9) and not hold.lapse(1e9)
    with pytest.raises(ValueError):
        CompensationHold(0.0)


def test_failsafe_is_a_sim_time_rule() -> None:
    """The same sim-time gap fires at once whatever the wall clock says (no wall-clock leg)."""
    sc = constant_partial_loss()
    sim = Simulator(sc)
    ep = Endpoint(sim, [], EndpointConfig(speedup=0.0), clock=lambda: 0.0)  # the wall clock stands still
    comp = Companion(ep)
    ep.run(20.0)
    comp.heartbeat()
    comp.compensation(sim.time_boot_ms, C.MAVFTC_STRATEGY_AFTC, [0.0] * 4, [0.6, 1.0, 1.0, 1.0])
    timeout_s = ep.params.get("FS_COMP_TMO")
    ep.run(timeout_s - 0.1)
    assert not ep.modes.failsafe_active
    ep.run(0.2)
    assert ep.modes.failsafe_active and ep.comp.failsafe
    assert ep.comp.effectiveness == pytest.approx((0.6, 1.0, 1.0, 1.0), abs=1e-6)


def hovering_endpoint() -> tuple[Simulator, Endpoint, Companion, list[Any]]:
    """An endpoint around a hover, with a link that records what it sends."""
    sim = Simulator(load_scenario("scenario2_rotor2"))
    sent: list[Any] = []
    ep = Endpoint(sim, [], EndpointConfig(speedup=0.0))
    comp = Companion(ep)
    ep.links.append(comp.link)
    comp.link.streams = ep._new_streams()
    comp.link.send = sent.append
    return sim, ep, comp, sent


def test_out_of_order_compensation_is_dropped_and_counted() -> None:
    sim, ep, comp, _ = hovering_endpoint()
    ep.run(1.0)
    comp.heartbeat()
    comp.compensation(900, C.MAVFTC_STRATEGY_AFTC, [1.0, 0.0, 0.0, 0.0], [])
    comp.compensation(800, C.MAVFTC_STRATEGY_PFTC, [0.0] * 4, [])  # older: reordered on the way
    comp.compensation(900, C.MAVFTC_STRATEGY_NONE, [0.0] * 4, [])  # equal: a duplicate or replay
    assert ep.comp.strategy == C.MAVFTC_STRATEGY_AFTC and ep.comp.u_offset[0] == 1.0
    assert sim.compensation.u_offset[0] == 1.0 and sim.controller_name == "normal"
    assert ep.comp_stats.stale == 2 and ep.comp_stats.applied == 1
    comp.compensation(901, C.MAVFTC_STRATEGY_PARKING, [2.0, 0.0, 0.0, 0.0], [])
    assert ep.comp.strategy == C.MAVFTC_STRATEGY_PARKING and ep.comp.estimate_ms == 901


def states(sent: list[Any]) -> list[Any]:
    return [m for m in sent if m.get_type() == "FTC_COMPENSATION_STATE"]


def test_compensation_state_at_1_hz_and_on_every_change() -> None:
    sim, ep, comp, sent = hovering_endpoint()
    ep.run(3.0)
    st = states(sent)
    assert len(st) == 3  # at 0, 1 and 2 s
    assert [s.time_boot_ms for s in st] == [0, 1000, 2000]
    assert st[0].strategy == C.MAVFTC_STRATEGY_NONE and st[0].estimate_time_boot_ms == 0
    sent.clear()
    comp.heartbeat()
    comp.compensation(sim.time_boot_ms, C.MAVFTC_STRATEGY_AFTC, [1.5, 0.0, 0.0, 0.0], [0.8, 1.0, 1.0, 1.0])
    ep.run(0.01)  # a change is reported at the next control period
    st = states(sent)
    assert len(st) == 1
    s = st[0]
    assert s.strategy == C.MAVFTC_STRATEGY_AFTC and s.estimate_time_boot_ms == 3000
    assert (s.source_system, s.source_component) == (1, C.MAV_COMP_ID_ONBOARD_COMPUTER)
    assert s.u_offset[0] == pytest.approx(1.5) and s.rotor_count == 4
    assert s.rotor_effectiveness[0] == pytest.approx(0.8) and s.failsafe == 0
    sent.clear()
    ep.run(0.5)
    assert not states(sent)  # no change, and the 1 Hz report is not due yet
    ep.run(0.6)
    assert len(states(sent)) == 1


def test_compensation_state_answers_request_message_at_the_next_frame() -> None:
    """What a restarted companion asks first: the state in force, without waiting for the 1 Hz one."""
    sim, ep, comp, sent = hovering_endpoint()
    ep.run(1.2)
    comp.heartbeat()
    comp.compensation(sim.time_boot_ms, C.MAVFTC_STRATEGY_AFTC, [1.5, 0.0, 0.0, 0.0], [0.8, 1.0, 1.0, 1.0])
    ep.run(0.2)  # the change is reported; the next 1 Hz report is at 2 s
    sent.clear()
    comp.deliver(C.MAVLink_command_long_message(1, 1, C.MAV_CMD_REQUEST_MESSAGE, 0,
                                                C.MAVLINK_MSG_ID_FTC_COMPENSATION_STATE, 0, 0, 0, 0, 0, 0))
    acks = [m for m in sent if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(C.MAV_CMD_REQUEST_MESSAGE, C.MAV_RESULT_ACCEPTED)]
    t_asked_ms = sim.time_boot_ms
    ep.run(0.01)
    st = states(sent)
    assert len(st) == 1 and st[0].time_boot_ms - t_asked_ms <= 1000 // ep.control_hz * 2
    assert st[0].strategy == C.MAVFTC_STRATEGY_AFTC and st[0].u_offset[0] == pytest.approx(1.5)
    assert st[0].rotor_count == 4 and st[0].rotor_effectiveness[0] == pytest.approx(0.8)


def test_rearmed_after_the_failsafe_flies_without_the_dead_companions_compensation() -> None:
    f = fly(constant_partial_loss(), PARTIAL_LOSS_START_S, 30.0, True)
    sim, ep = f.sim, f.ep
    assert not sim.armed and ep.comp.failsafe
    assert ep.modes.arm(sim.time_s).ok
    ep.run(0.01)
    assert not ep.comp.failsafe and ep.comp.strategy == C.MAVFTC_STRATEGY_NONE
    assert sim.compensation.u_offset == (0.0, 0.0, 0.0, 0.0) and sim.compensation.effectiveness is None
    assert sim.controller_name == "normal" and not ep.modes.compensation_active
