"""The companion-loss failsafe at endpoint level: a compensating companion stops mid-fault.

A stand-in companion (the fault's exact compensation, as a perfect estimator would send it, and
a 1 Hz HEARTBEAT, both on sim time) feeds the real Endpoint around the real Simulator through
its message dispatch; then it falls silent. The vehicle must land at no more than
TOUCHDOWN_LIMIT_M_S and disarm, for the paper's time-varying serious fault and for a constant
partial loss of one rotor.
"""

from __future__ import annotations

import re
from types import SimpleNamespace
from typing import Any

import pytest

from companion.mavlink.connection import new_parser
from companion.mavlink.dialect import mavftc as C
from sitl.endpoint import Endpoint, EndpointConfig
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
                                         receive=lambda deadline_s, clock: [], param_queue=[])

    def deliver(self, msg: Any) -> None:
        for m in self.parser.parse_buffer(msg.pack(self.enc)) or []:
            self.ep._on_message(self.link, m, 0.0)

    def heartbeat(self) -> None:
        self.deliver(C.MAVLink_heartbeat_message(C.MAV_TYPE_ONBOARD_CONTROLLER, C.MAV_AUTOPILOT_INVALID,
                                                 0, 0, C.MAV_STATE_ACTIVE, 3))

    def compensation(self, t_ms: int, strategy: int, u: list[float], eff: list[float]) -> None:
        self.deliver(C.MAVLink_ftc_compensation_message(
            t_ms, 1, 1, strategy, u, len(eff), eff + [0.0] * (ROTOR_COUNT_FIELD - len(eff))))


def fly(sc: Any, fault_start_s: float, kill_s: float, by_effectiveness: bool) -> tuple[Simulator, Endpoint,
                                                                                      list[str], list[str]]:
    sim = Simulator(sc)
    ep = Endpoint(sim, [], EndpointConfig(speedup=0.0))
    events: list[str] = []
    texts: list[str] = []
    pop = sim.pop_events

    def pop_and_keep() -> list[Any]:
        ev = pop()
        events.extend(f"{getattr(e.kind, 'value', e.kind)}: {e.detail}" for e in ev)
        return ev

    sim.pop_events = pop_and_keep  # type: ignore[method-assign]
    say = ep.statustext
    ep.statustext = lambda sev, text: (texts.append(text), say(sev, text))[1]  # type: ignore[method-assign]
    comp = Companion(ep)
    next_hb_s = 0.0
    while sim.time_s < kill_s:
        ep.run(COMP_PERIOD_S)
        if sim.time_s >= next_hb_s:
            comp.heartbeat()
            next_hb_s = sim.time_s + HEARTBEAT_PERIOD_S
        if sim.time_s >= fault_start_s:
            tr = sim.truth()
            if by_effectiveness:
                comp.compensation(sim.time_boot_ms, C.MAVFTC_STRATEGY_AFTC, [0.0] * 4,
                                  list(tr.rotor_effectiveness))
            else:
                comp.compensation(sim.time_boot_ms, C.MAVFTC_STRATEGY_AFTC, [-x for x in tr.u_offset], [])
    end_s = kill_s + LANDING_BUDGET_S
    while sim.armed and not sim.crashed and sim.time_s < end_s:
        ep.run(0.1)
    return sim, ep, events, texts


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
                      faults=(Fault(target="rotor", kind="loe", rotor=1, amplitude=0.4, start_s=20.0),))


@pytest.mark.parametrize("case", ["rectangle_serious", "constant_partial_loss"])
def test_companion_killed_while_compensating_lands_softly(case: str) -> None:
    if case == "rectangle_serious":
        # killed right after "Compensation: AFTC", as the issue found it (116.66 s)
        sim, ep, events, texts = fly(load_scenario("rectangle_serious"), 115.0, 116.66, False)
    else:
        sim, ep, events, texts = fly(constant_partial_loss(), 20.0, 30.0, True)
    assert not sim.crashed, events
    assert not sim.armed, "landed and disarmed"
    speed = touchdown_speed_m_s(events)
    print(f"{case}: touchdown {speed:.3f} m/s")
    assert speed <= TOUCHDOWN_LIMIT_M_S
    assert any(t.startswith("Failsafe: companion heartbeat lost") for t in texts), texts
    assert any(t.startswith("Failsafe: own thrust estimate") for t in texts), texts
    assert ep.comp.failsafe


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
    sim, ep, _, _ = fly(constant_partial_loss(), 20.0, 30.0, True)
    assert not sim.armed and ep.comp.failsafe
    assert ep.modes.arm(sim.time_s).ok
    ep.run(0.01)
    assert not ep.comp.failsafe and ep.comp.strategy == C.MAVFTC_STRATEGY_NONE
    assert sim.compensation.u_offset == (0.0, 0.0, 0.0, 0.0) and sim.compensation.effectiveness is None
    assert sim.controller_name == "normal" and not ep.modes.compensation_active
