"""Each fault kind changes the right quantity, and only it (sim.truth() and what acts)."""

from __future__ import annotations

import math

import pytest

from companion.model.vehicle import load_profile
from sitl.faults import Fault, FaultSet
from sitl.scenario import Scenario, load_scenario
from sitl.sim import EventKind, Simulator

PROFILE = load_profile("pelican")
W2 = PROFILE.hover_omega_sq_rad2_s2


def one_tick(fault: Fault) -> Simulator:
    sim = Simulator(Scenario(vehicle=PROFILE, duration_s=1.0, faults=(fault,)))
    sim.step()
    return sim


@pytest.mark.parametrize("target,idx,amp", [("thrust", 0, 1.5), ("roll", 1, 0.05), ("pitch", 2, -0.05),
                                            ("yaw", 3, 0.01)])
def test_channel_offset(target: str, idx: int, amp: float) -> None:
    tr = one_tick(Fault(target=target, kind="offset", amplitude=amp)).truth()  # type: ignore[arg-type]
    expect = [0.0] * 4
    expect[idx] = amp
    assert tr.u_offset == pytest.approx(expect, abs=1e-12)
    assert tr.rotor_omega_sq_offset == pytest.approx([0.0] * 4, abs=1e-9)


def test_rotor_omega_sq_offset_eq46() -> None:
    sim = one_tick(Fault(target="rotor", rotor=2, kind="omega_sq_offset", amplitude=2000.0))
    tr = sim.truth()
    assert tr.rotor_omega_sq_offset == pytest.approx([0.0, 2000.0, 0.0, 0.0], abs=1e-6)
    assert tr.u_offset == pytest.approx(PROFILE.mixer().forward([0.0, 2000.0, 0.0, 0.0]))
    # the motor state itself stays healthy
    assert sim.state.rotor_omega_rad_s[1] == pytest.approx(W2**0.5, rel=1e-9)


def test_rotor_loe_eq40() -> None:
    tr = one_tick(Fault(target="rotor", rotor=3, kind="loe", amplitude=0.2)).truth()
    assert tr.rotor_effectiveness == pytest.approx([1.0, 1.0, 0.8, 1.0])
    assert tr.rotor_omega_sq_offset == pytest.approx([0.0, 0.0, -0.2 * W2, 0.0])


def test_rotor_offset_in_newtons() -> None:
    tr = one_tick(Fault(target="rotor", rotor=1, kind="offset", amplitude=-0.5)).truth()
    assert tr.u_offset[0] == pytest.approx(-0.5)
    assert tr.rotor_omega_sq_offset[1:] == pytest.approx([0.0, 0.0, 0.0])


def test_total_loss() -> None:
    sim = one_tick(Fault(target="rotor", rotor=4, kind="total_loss"))
    assert sim.rotor_omega_sq_effective[3] == 0.0
    assert sim.truth().rotor_effectiveness == pytest.approx([1.0, 1.0, 1.0, 0.0])


def test_channel_loe() -> None:
    tr = one_tick(Fault(target="thrust", kind="loe", amplitude=0.1)).truth()
    assert tr.u_offset == pytest.approx([-0.1 * PROFILE.weight_n, 0.0, 0.0, 0.0], rel=1e-6, abs=1e-12)


def test_stuck_rotor_holds_its_output() -> None:
    sim = Simulator(Scenario(vehicle=PROFILE, duration_s=5.0,
                             faults=(Fault(target="rotor", rotor=1, kind="stuck", start_s=0.5),)))
    while sim.time_s < 0.5:
        sim.step()
    sim.step()
    stuck = sim.rotor_omega_sq_effective[0]
    sim.disarm()  # the healthy motor spins down; the stuck one does not
    for _ in range(200):
        sim.step()
    assert sim.rotor_omega_sq_effective[0] == stuck
    assert sim.rotor_omega_sq_effective[1] < 0.1 * W2


def test_sine_waveform_and_window_events() -> None:
    f = Fault(target="thrust", kind="offset", waveform="sine", amplitude=2.0, frequency_hz=0.2,
              start_s=0.1, end_s=0.3)
    assert f.value(0.05) == 0.0
    assert f.value(0.2) == pytest.approx(2.0 * math.sin(2 * math.pi * 0.2 * 0.2))
    sim = Simulator(Scenario(vehicle=PROFILE, duration_s=1.0, faults=(f,)))
    for _ in range(400):
        sim.step()
    kinds = [e.kind for e in sim.pop_events()]
    assert kinds == [EventKind.FAULT_START, EventKind.FAULT_END]
    assert sim.truth().u_offset == pytest.approx([0.0] * 4, abs=1e-12)


def test_engine_mul_scales_pwm() -> None:
    sim = Simulator(Scenario(vehicle=PROFILE, duration_s=1.0))
    sim.engine_mul[0] = 0.5
    for _ in range(300):
        sim.step()
    # pwm' = (pwm - 1000)·0.5 + 1000 on a linear map halves ω² of rotor 1 (before lag, so healthy)
    cmd = sim.rotor_cmd_omega_sq[0]
    assert sim.state.rotor_omega_rad_s[0] ** 2 == pytest.approx(0.5 * cmd, rel=0.05)


def test_window_edges_and_activity_follow_added_and_removed_faults() -> None:
    fs = FaultSet([Fault(target="thrust", kind="offset", amplitude=1.0, start_s=2.0, end_s=3.0)], 3e-5,
                  load_profile("pelican").mixer().matrix)
    assert fs.edges(0.0, 1.999) == [] and not fs.any_active(1.999)
    assert fs.edges(1.999, 2.0) == [("fault_start", 0)] and fs.any_active(2.0)
    assert fs.edges(2.999, 3.0) == [("fault_end", 0)] and not fs.any_active(3.0)
    fs.add(Fault(target="rotor", kind="loe", rotor=1, amplitude=0.5, start_s=2.5))  # open-ended
    assert fs.edges(2.4, 2.5) == [("fault_start", 1)]
    assert fs.any_active(100.0) and fs.edges(3.0, 100.0) == []
    fs.remove(lambda f: f.target == "rotor")
    assert fs.edges(2.4, 2.5) == [] and not fs.any_active(100.0)


def test_simulator_events_at_fault_windows_and_healthy_outside() -> None:
    """Outside every window the Simulator takes the healthy path: the truth is exactly healthy,
    and the window edges still raise fault_start / fault_end."""
    f = Fault(target="rotor", kind="loe", rotor=3, amplitude=0.2, start_s=0.5, end_s=0.8)
    sim = Simulator(load_scenario("rectangle_fault_free").replace(faults=(f,)))
    seen = []
    for _ in range(1000):
        sim.step()
        seen += [(e.kind.value, round(e.time_s, 3)) for e in sim.pop_events()]
        if 0.5 < sim.time_s <= 0.8:
            assert sim.truth().rotor_effectiveness[2] == pytest.approx(0.8)
        elif sim.time_s > 0.81:
            assert sim.truth().rotor_effectiveness == (1.0,) * 4
    assert seen == [("fault_start", 0.5), ("fault_end", 0.8)]


@pytest.mark.parametrize("faults", [
    (Fault(target="rotor", rotor=2, kind="omega_sq_offset", waveform="sine", amplitude=3000.0,
           frequency_hz=2.0, start_s=0.2),),
    (Fault(target="rotor", rotor=1, kind="offset", waveform="ramp", amplitude=-0.8, ramp_s=0.5, start_s=0.1),
     Fault(target="roll", kind="offset", amplitude=0.02, start_s=0.3, end_s=0.9)),
    (Fault(target="rotor", rotor=3, kind="stuck", start_s=0.4, end_s=1.2),
     Fault(target="thrust", kind="loe", amplitude=0.2, start_s=0.0)),
    # a crash, then the faults still acting on the crashed vehicle (the truth goes on)
    (Fault(target="rotor", rotor=1, kind="total_loss", start_s=0.2),
     Fault(target="pitch", kind="loe", amplitude=0.3, start_s=0.1)),
])
def test_faults_act_the_same_in_the_compiled_ticks(faults: tuple[Fault, ...]) -> None:
    """sim.advance() (compiled) and sim.step() give the same truth, effective ω², state and events."""
    sc = Scenario(vehicle=PROFILE, duration_s=6.0, faults=faults)
    sims = [Simulator(sc), Simulator(sc)]
    sims[1].use_kernel = False
    crashed = False
    for _ in range(30):
        for sim in sims:
            sim.advance(200)
        a, b = sims
        assert a.truth() == b.truth() and a.rotor_omega_sq_effective == b.rotor_omega_sq_effective
        assert a.state_vector == b.state_vector and a.pop_events() == b.pop_events()
        crashed = crashed or a.crashed
    assert crashed == (faults[0].kind == "total_loss")


@pytest.mark.parametrize("compiled", [False, True], ids=["step", "advance"])
def test_each_window_edge_raises_one_event(compiled: bool) -> None:
    """Edges on ticks where ``t - dt`` rounds below the previous tick's time (0.014 s, 0.025 s
    at 1 kHz: 0.015 - 0.001 < 0.014) are raised once: consecutive ticks' windows meet exactly."""
    f = Fault(target="rotor", kind="loe", rotor=3, amplitude=0.2, start_s=0.014, end_s=0.025)
    sim = Simulator(load_scenario("rectangle_fault_free").replace(faults=(f,)))
    assert sim.dt_s == 0.001 and 0.015 - sim.dt_s < 0.014 and 0.026 - sim.dt_s < 0.025
    if compiled:
        sim.advance(40)
    else:
        for _ in range(40):
            sim.step()
    seen = [(e.kind.value, e.tick) for e in sim.pop_events() if e.kind.value.startswith("fault")]
    assert seen == [("fault_start", 14), ("fault_end", 25)]
