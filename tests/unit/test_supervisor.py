"""Supervisor: severity → actions, compensation sign, parking state machine, acks; FtcCore."""

from __future__ import annotations

import dataclasses

import pytest
from _ftc_plant import Plant, PlantRun, thrust_sine

from companion.bounds import load_bounds
from companion.model.mixer import Mixer
from companion.model.vehicle import load_profile
from companion.observers import Estimate, Isolation, NoFaultObserver
from companion.samples import AckResult, CommandAck, Sample
from companion.severity import Channel, FixedSeverity, Severity, SeverityState
from companion.supervisor import (
    Compensate,
    Decision,
    Disarm,
    FtcCore,
    Hold,
    Land,
    ParkingPhase,
    SetStrategy,
    Strategy,
    Supervisor,
    SupervisorConfig,
)

PROFILE = load_profile("pelican")
SETTINGS = load_bounds("pelican", PROFILE)
MIXER = Mixer(PROFILE)
H = PROFILE.hover_omega_sq_rad2_s2


def _sample(t_ms: int, vel: tuple[float, float, float] = (0.0, 0.0, 0.0), on_ground: bool | None = False,
            armed: bool | None = True, z: float = 10.0, landing: bool | None = None) -> Sample:
    s = Sample.from_outputs(t_ms, (1.0, 2.0, z), vel, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (H,) * 4, MIXER,
                            on_ground=on_ground, armed=armed)
    return s._replace(landing_reported=landing)


def _est(t_ms: int, f: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
         iso: Isolation | None = None, eff: tuple[float, ...] = (1.0,) * 4,
         w: tuple[float, ...] = (H,) * 4) -> Estimate:
    off = MIXER.inverse_unclipped(f)
    return Estimate(t_ms, f, off, eff, (0.0,) * 4, (0.0,) * 4, (False,) * 4, (), iso, False, False,
                    MIXER.forward(w), w)


def _sev(level: Severity) -> SeverityState:
    return SeverityState(level, Channel.THRUST, 0, False, (level,) * 8)


def _commands(d: Decision) -> list[object]:
    return [a for a in d.actions if not isinstance(a, Compensate)]


def test_na_does_nothing_pfta_switches_profile() -> None:
    sup = Supervisor(SupervisorConfig(), MIXER)
    assert sup.step(_sample(0), _est(0), _sev(Severity.NA)).actions == ()
    d = sup.step(_sample(10), _est(10, (4.0, 0, 0, 0)), _sev(Severity.PFTA))
    assert [type(a) for a in d.actions] == [SetStrategy]
    assert d.actions[0].strategy is Strategy.PFTC  # type: ignore[union-attr]
    assert sup.step(_sample(20), _est(20), _sev(Severity.PFTA)).actions == ()


def test_aftc_streams_minus_f_hat_and_clears_on_the_way_back() -> None:
    sup = Supervisor(SupervisorConfig(), MIXER)
    f = (-7.0, 0.01, -0.02, 0.003)
    for k in range(3):
        d = sup.step(_sample(k * 10), _est(k * 10, f), _sev(Severity.AFTA))
        comp = [a for a in d.actions if isinstance(a, Compensate)]
        assert len(comp) == 1
        assert comp[0].u_offset == pytest.approx(tuple(-x for x in f))
        assert comp[0].effectiveness == (1.0,) * 4
    d = sup.step(_sample(40), _est(40), _sev(Severity.NA))
    comp = [a for a in d.actions if isinstance(a, Compensate)]
    assert comp and comp[0].u_offset == (0.0, 0.0, 0.0, 0.0) and comp[0].effectiveness == (1.0,) * 4
    assert sup.step(_sample(50), _est(50), _sev(Severity.NA)).actions == ()


def test_isolated_rotor_uses_effectiveness_without_double_compensation() -> None:
    sup = Supervisor(SupervisorConfig(), MIXER)
    w = (H, 1.25 * H, H, H)  # rotor 2 commanded harder; 20 % of its command lost
    loss = -0.2 * w[1]
    f = MIXER.forward((0.0, loss, 0.0, 0.0))
    est = _est(0, f, Isolation(2, abs(loss)), (1.0, 0.8, 1.0, 1.0), w)
    d = sup.step(_sample(0), est, _sev(Severity.AFTA))
    comp = [a for a in d.actions if isinstance(a, Compensate)][0]
    assert comp.effectiveness == (1.0, 0.8, 1.0, 1.0)
    assert max(abs(x) for x in comp.u_offset) < 1e-9


def _park_to_land(sup: Supervisor) -> tuple[int, int]:
    d = sup.step(_sample(0, vel=(1.0, 0.0, 0.0)), _est(0, (-11.0, 0, 0, 0)), _sev(Severity.PARKING))
    cmds = _commands(d)
    assert [type(c) for c in cmds] == [SetStrategy, Hold]
    assert cmds[1].position_m == (1.0, 2.0, 10.0)  # type: ignore[union-attr]
    assert any(isinstance(a, Compensate) for a in d.actions)
    return cmds[0].command_id, cmds[1].command_id  # type: ignore[union-attr]


def test_parking_hold_stable_land_touchdown_disarm() -> None:
    sup = Supervisor(SupervisorConfig(), MIXER)
    sid, hid = _park_to_land(sup)
    sup.on_ack(CommandAck(sid, AckResult.ACCEPTED))
    sup.on_ack(CommandAck(hid, AckResult.ACCEPTED))
    land = None
    for k in range(1, 300):
        # Severity falls back to NA (compensated): parking continues anyway.
        d = sup.step(_sample(k * 10), _est(k * 10, (-11.0, 0, 0, 0)), _sev(Severity.NA))
        assert any(isinstance(a, Compensate) for a in d.actions), "compensation kept on"
        cmds = _commands(d)
        if cmds:
            land = cmds[0]
            break
    assert isinstance(land, Land) and land.speed_m_s == 0.5
    assert k * 10 == pytest.approx(1000, abs=20)  # stable for stable_hold_s = 1 s
    assert sup.phase is ParkingPhase.LAND
    sup.on_ack(CommandAck(land.command_id, AckResult.ACCEPTED))
    d = sup.step(_sample(5000, vel=(0, 0, -0.5)), _est(5000), _sev(Severity.PARKING))
    assert _commands(d) == []
    # reported on the ground at 10 m above the take-off level: no touchdown
    for t in range(6000, 7000, 10):
        assert _commands(sup.step(_sample(t, on_ground=True), _est(t), _sev(Severity.PARKING))) == []
    # on the ground at the take-off level: touchdown after the dwell
    dis = []
    for t in range(9000, 9500, 10):
        dis = _commands(sup.step(_sample(t, on_ground=True, z=0.0), _est(t), _sev(Severity.PARKING)))
        if dis:
            break
    assert len(dis) == 1 and isinstance(dis[0], Disarm) and sup.phase is ParkingPhase.DISARM
    assert t - 9000 == pytest.approx(SupervisorConfig().touchdown_dwell_s * 1000, abs=10)
    d = sup.step(_sample(9600, on_ground=True, armed=False, z=0.0), _est(9600), _sev(Severity.PARKING))
    assert sup.phase is ParkingPhase.DONE
    # Motors off: the compensation is cleared once, then nothing more is sent.
    d = sup.step(_sample(9700, on_ground=True, armed=False, z=0.0), _est(9700), _sev(Severity.PARKING))
    assert [type(a) for a in d.actions] == [Compensate]
    d = sup.step(_sample(9800, on_ground=True, armed=False, z=0.0), _est(9800), _sev(Severity.PARKING))
    assert d.actions == ()


def test_hold_timeout_lands_anyway() -> None:
    sup = Supervisor(SupervisorConfig(hold_timeout_s=3.0), MIXER)
    _, hid = _park_to_land(sup)
    sup.on_ack(CommandAck(hid, AckResult.ACCEPTED))
    t_land = None
    for k in range(1, 500):
        d = sup.step(_sample(k * 10, vel=(1.0, 0.0, 0.0)), _est(k * 10), _sev(Severity.PARKING))
        if any(isinstance(c, Land) for c in _commands(d)):
            t_land = k * 10
            break
    assert t_land == pytest.approx(3000, abs=20)
    assert any(e.type == "parking" and e.reason == "hold timeout" for e in d.events)  # type: ignore[union-attr]


def test_rejected_hold_is_retried_then_lands() -> None:
    sup = Supervisor(SupervisorConfig(max_attempts=3), MIXER)
    _, hid = _park_to_land(sup)
    for _ in range(2):
        d = sup.on_ack(CommandAck(hid, AckResult.REJECTED))
        assert len(d.actions) == 1 and isinstance(d.actions[0], Hold)
        hid = d.actions[0].command_id
    d = sup.on_ack(CommandAck(hid, AckResult.TIMEOUT))
    assert [type(a) for a in d.actions] == [Land]
    failed = [e for e in d.events if e.type == "command_failed"]
    assert failed and failed[0].name == "hold" and failed[0].attempts == 3  # type: ignore[union-attr]


def test_land_failing_for_good_is_reported_and_retried_later() -> None:
    sup = Supervisor(SupervisorConfig(max_attempts=1, failed_retry_interval_s=2.0, hold_timeout_s=1.0), MIXER)
    _park_to_land(sup)
    d = sup.step(_sample(1000, vel=(1.0, 0, 0)), _est(1000), _sev(Severity.PARKING))
    land = [c for c in _commands(d) if isinstance(c, Land)][0]
    d = sup.on_ack(CommandAck(land.command_id, AckResult.REJECTED))
    assert sup.phase is ParkingPhase.FAILED and any(e.type == "command_failed" for e in d.events)
    d = sup.step(_sample(2000), _est(2000), _sev(Severity.PARKING))
    assert not any(isinstance(c, Land) for c in _commands(d))
    d = sup.step(_sample(3100), _est(3100), _sev(Severity.PARKING))
    again = [c for c in _commands(d) if isinstance(c, Land)]
    assert again
    sup.on_ack(CommandAck(again[0].command_id, AckResult.ACCEPTED))
    assert sup.phase is ParkingPhase.LAND


def test_missing_ack_counts_as_timeout() -> None:
    sup = Supervisor(SupervisorConfig(ack_timeout_s=2.0), MIXER)
    _park_to_land(sup)
    d = sup.step(_sample(2500), _est(2500), _sev(Severity.PARKING))
    reissued = [c for c in _commands(d) if isinstance(c, Hold | SetStrategy)]
    assert {type(c) for c in reissued} == {Hold, SetStrategy}


def test_core_end_to_end_events_on_a_4n_thrust_sine() -> None:
    settings = load_bounds("pelican", PROFILE)
    core = FtcCore(PROFILE, settings)
    events = []
    strategies = set()
    for s, _ in Plant(PROFILE, thrust_sine(4.0, 50.0)).run(PlantRun(t_end_s=85.0)):
        r = core.step(s)
        events += [dataclasses.asdict(e) for e in r.events]
        strategies.add(r.decision.strategy)
    kinds = [e["type"] for e in events]
    assert kinds[:2] == ["detection", "severity"], events
    assert events[0]["channel"] == "thrust" and events[0]["t_boot_ms"] >= 75000
    sev = events[1]
    assert (sev["level"], sev["channel"]) == ("PFTA", "thrust")
    assert Strategy.PFTC in strategies and Strategy.PARKING not in strategies
    assert all("t_boot_ms" in e and "type" in e for e in events)


def test_core_with_the_null_observer_never_detects() -> None:
    # the fault that the default bank detects and rates in the test above
    core = FtcCore(PROFILE, SETTINGS, observer=NoFaultObserver(PROFILE))
    results = [core.step(s) for s, _ in Plant(PROFILE, thrust_sine(4.0, 50.0)).run(PlantRun(t_end_s=85.0))]
    assert isinstance(core.observers, NoFaultObserver)
    assert not any(r.estimate.any_detected or r.events for r in results)
    assert {r.severity.level for r in results} == {Severity.NA}
    assert {r.decision.strategy for r in results} == {Strategy.NONE}


def test_core_with_a_fixed_severity_keeps_its_level() -> None:
    core = FtcCore(PROFILE, SETTINGS, classifier=FixedSeverity(PROFILE.n_rotors, Severity.PFTA))
    results = [core.step(_sample(10 * k)) for k in range(50)]
    assert {r.severity.level for r in results} == {Severity.PFTA}
    # the supervisor acts on the fixed level: the PFTC profile, requested once
    assert {r.decision.strategy for r in results} == {Strategy.PFTC}
    assert [c.strategy for r in results for c in _commands(r.decision) if isinstance(c, SetStrategy)] == [
        Strategy.PFTC]


def test_core_freezes_and_sends_nothing_while_the_link_is_lost() -> None:
    core = FtcCore(PROFILE, SETTINGS)
    core.step(_sample(0))
    core.link_lost()
    r = core.step(_sample(10))
    assert r.estimate.frozen and r.actions == ()
    core.link_restored()
    assert not core.step(_sample(20)).estimate.frozen


def test_core_streams_no_ground_reaction_as_compensation_at_touchdown() -> None:
    # The fatal run's touchdown: landing at 0.5 m/s in fault parking, the landed flag 0.34 s
    # after the contact, the rotors still at 80 % of hover thrust on the ground. Before the
    # physical contact detector, f̂_T rose to ~3.5 N and -3.5 N of compensation was streamed.
    core = FtcCore(PROFILE, SETTINGS)
    m, g = PROFILE.mass_kg, PROFILE.gravity_m_s2
    kv, b = PROFILE.linear_drag_n_s_m[2], PROFILE.thrust_coeff_n_s2
    offsets, events = [], []
    for k in range(900):
        t_ms = k * 10
        airborne = t_ms < 6000
        if k == 100:  # parking has reached its landing phase (what the supervisor does itself)
            core.supervisor.strategy, core.supervisor.phase = Strategy.PARKING, ParkingPhase.LAND
        z = 3.0 - 0.5 * t_ms / 1000.0 if airborne else 0.0
        vz = -0.5 if airborne else 0.0
        u_t = m * g + kv * vz if airborne else 0.8 * m * g
        w = u_t / (4.0 * b)
        on_ground = False if airborne else t_ms >= 6340
        s = Sample.from_outputs(t_ms, (0.0, 0.0, z), (0.0, 0.0, vz), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                (w,) * 4, MIXER, on_ground=on_ground,
                                armed=True)._replace(landing_reported=True)
        r = core.step(s)
        offsets += [a.u_offset[0] for a in r.actions if isinstance(a, Compensate)]
        events += [e for e in r.events if e.type in ("detection", "severity")]
    assert offsets and max(abs(o) for o in offsets) < 0.05
    assert not events
    assert any(isinstance(a, Disarm) for a in core.supervisor.pending_commands)


def _to_land_phase(sup: Supervisor) -> None:
    sid, hid = _park_to_land(sup)
    sup.on_ack(CommandAck(sid, AckResult.ACCEPTED))
    sup.on_ack(CommandAck(hid, AckResult.ACCEPTED))
    for k in range(1, 300):
        cmds = _commands(sup.step(_sample(k * 10), _est(k * 10, (-11.0, 0, 0, 0)), _sev(Severity.NA)))
        if cmds:
            sup.on_ack(CommandAck(cmds[0].command_id, AckResult.ACCEPTED))  # type: ignore[attr-defined]
            break
    assert sup.phase is ParkingPhase.LAND


def test_wobble_at_hold_height_is_no_touchdown() -> None:
    """The false touchdown in parking: a small up-and-down wobble at 12 m hold height, with the
    companion in its LAND phase (before and after the autopilot is in LAND), even with a contact
    judged from it: never a disarm in the air."""
    import math
    sup = Supervisor(SupervisorConfig(), MIXER)
    _to_land_phase(sup)
    disarms = []
    for k in range(3000):  # 30 s of wobble: ±0.4 m/s at 0.5 Hz around 12 m
        t = 3000 + k * 10
        vz = 0.4 * math.sin(math.pi * t / 1000.0)
        landing = k > 156  # the autopilot in LAND 1.56 s after the companion's LAND phase
        for on_ground in (False, True if k % 200 > 150 else False):
            d = sup.step(_sample(t, vel=(0.0, 0.0, vz), z=12.0 + 0.05 * math.sin(t / 300.0), landing=landing,
                                 on_ground=on_ground), _est(t), _sev(Severity.PARKING))
            disarms += [c for c in _commands(d) if isinstance(c, Disarm)]
    assert disarms == [] and sup.phase is ParkingPhase.LAND


def test_touchdown_needs_the_autopilots_land() -> None:
    """Near the ground and still, but the autopilot says it is not landing: no disarm; once it
    reports LANDING: disarm after the dwell."""
    sup = Supervisor(SupervisorConfig(), MIXER)
    _to_land_phase(sup)
    for t in range(5000, 7000, 10):
        d = sup.step(_sample(t, on_ground=True, z=0.05, landing=False), _est(t), _sev(Severity.PARKING))
        assert not any(isinstance(c, Disarm) for c in _commands(d))
    got = []
    for t in range(7000, 8000, 10):
        got += [c for c in _commands(sup.step(_sample(t, on_ground=True, z=0.05, landing=True), _est(t),
                                              _sev(Severity.PARKING))) if isinstance(c, Disarm)]
    assert len(got) == 1


CONSTANT_FAULT_N = -7.0  # AFTA on pelican's thrust bounds


def _constant_thrust_fault(t: float) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
    return (CONSTANT_FAULT_N, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)


def _restarted_core_run(resume: bool) -> tuple[list[str], set[Strategy], list[float], FtcCore]:
    """A companion started while the autopilot compensates a constant fault (the plant's own
    controller has absorbed it, as the SITL's mixer does once compensated)."""
    core = FtcCore(PROFILE, SETTINGS)
    if resume:
        core.resume(70_000, Strategy.AFTC, (-CONSTANT_FAULT_N, 0.0, 0.0, 0.0), (1.0,) * 4, H)
    kinds, strategies, offsets = [], set(), []
    for s, _ in Plant(PROFILE, _constant_thrust_fault).run(PlantRun(t_start_s=70.0, t_end_s=90.0)):
        r = core.step(s)
        kinds += [e.type for e in r.events]
        strategies.add(r.decision.strategy)
        strategies |= {a.strategy for a in r.actions if isinstance(a, SetStrategy)}
        offsets += [a.u_offset[0] for a in r.actions if isinstance(a, Compensate)]
    return kinds, strategies, offsets, core


def test_resumed_compensation_raises_no_false_detection() -> None:
    kinds, strategies, offsets, core = _restarted_core_run(resume=True)
    assert "detection" not in kinds and "strategy" not in kinds
    assert strategies == {Strategy.AFTC}
    assert offsets and all(abs(o + CONSTANT_FAULT_N) < 1.0 for o in offsets)
    assert core.observers.f_hat[0] == pytest.approx(CONSTANT_FAULT_N, abs=1.0)


def test_without_resume_the_compensated_plant_is_a_new_detection() -> None:
    """What the resume prevents: a fresh start reads the fault in force as a new one and walks
    the strategy up from NONE (through PFTC: the compensation in force withdrawn)."""
    kinds, strategies, _, _ = _restarted_core_run(resume=False)
    assert "detection" in kinds
    assert Strategy.PFTC in strategies or Strategy.NONE in strategies
