"""Whole-vehicle behaviour: determinism, landing, crash, tracking, trace round trip.

Stated tracking error: over the first 100 s of the §5.2 rectangle (hold, first leg, first
corner) the fault-free position error stays below 0.25 m (measured max ~0.15 m, RMS ~0.02 m
over the full 300 s).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.model.vehicle import load_profile
from sitl.faults import Fault
from sitl.offline import run
from sitl.scenario import InitialState, Scenario, load_scenario
from sitl.sim import EventKind, Simulator, Target
from sitl.trace import Trace

PROFILE = load_profile("pelican")


def test_same_seed_same_trace_different_seed_different() -> None:
    sc = load_scenario("noise_altitude_sensor").replace(duration_s=2.0)
    a, b = run(sc), run(sc)
    c = run(sc.replace(seed=sc.seed + 1))
    assert np.array_equal(a.state, b.state) and np.array_equal(a.measured, b.measured)
    assert not np.array_equal(a.measured, c.measured)
    assert not np.array_equal(a.state, c.state)


def test_rectangle_tracks() -> None:
    tr = run(load_scenario("rectangle_fault_free").replace(duration_s=100.0))
    err = np.linalg.norm(tr.pos_m - tr.reference_pos_m, axis=1)
    assert err.max() < 0.25
    assert not tr.events


def test_takeoff_and_land_rests() -> None:
    tr = run(load_scenario("takeoff_land"))
    kinds = [e.kind for e in tr.events]
    assert kinds == ["liftoff", "touchdown"], kinds
    assert tr.pos_m[:, 2].max() > 4.9
    assert tr.pos_m[-1, 2] == 0.0 and tr.flags[-1, 1] == 1.0
    assert not tr.crashed


def test_landing_by_descending_target() -> None:
    sim = Simulator(Scenario(vehicle=PROFILE, duration_s=60.0, initial=InitialState(pos_m=(0.0, 0.0, 3.0))))
    sim.set_trajectory(None)
    sim.set_target(Target((0.0, 0.0, 3.0), (0.0, 0.0, -0.5)))
    for _ in range(12_000):
        sim.step()
    ev = sim.pop_events()
    assert [e.kind for e in ev] == [EventKind.TOUCHDOWN]
    assert sim.on_ground and not sim.crashed and sim.state.pos_m[2] == 0.0


def test_total_loss_of_a_rotor_crashes() -> None:
    sc = Scenario(vehicle=PROFILE, duration_s=15.0,
                  faults=(Fault(target="rotor", rotor=1, kind="total_loss", start_s=1.0),))
    tr = run(sc, stop_on_crash=True)
    assert tr.crashed


def test_trace_save_load(tmp_path: Path) -> None:
    tr = run(load_scenario("scenario1_f1").replace(duration_s=1.0))
    tr2 = Trace.load(tr.save(tmp_path))
    assert np.array_equal(tr.state, tr2.state) and tr2.events == tr.events and tr2.name == tr.name
    assert (tmp_path / "events.csv").exists()


def test_engine_mul_raises_that_motor_and_shows_in_truth() -> None:
    """ArduPilot's SIM_ENGINE_MUL semantics: PWM scaled before the motor; the controller compensates.

    In hover (PWM 1500) mul 0.8 delivers (1500-1000)·0.8+1000 = 1400 µs worth of ω², so the
    controller must command ~1625 µs on that motor to get the same thrust; the truth must show
    that motor's effectiveness below 1 and the others at 1.
    """
    sim = Simulator(Scenario(vehicle=PROFILE, duration_s=20.0, initial=InitialState(pos_m=(0.0, 0.0, 10.0))))
    sim.set_trajectory(None)
    sim.set_target(Target((0.0, 0.0, 10.0), (0.0, 0.0, 0.0)))
    for _ in range(1000):
        sim.step()
    assert sim.truth().rotor_effectiveness == (1.0,) * 4
    sim.engine_mul[0] = 0.8
    for _ in range(10_000):
        sim.step()
    pwm = sim.rotor_pwm_us
    assert 1600.0 < pwm[0] < 1650.0, pwm
    assert all(abs(p - 1500.0) < 15.0 for p in pwm[1:]), pwm
    eff = sim.truth().rotor_effectiveness
    # at that command the delivered ω² is (1625-1000)·0.8/(1625-1000) = 0.8 of a healthy motor's
    assert abs(eff[0] - 0.8) < 0.01, eff
    assert all(abs(e - 1.0) < 1e-9 for e in eff[1:]), eff
    assert abs(sim.state.pos_m[2] - 10.0) < 0.3


def test_set_noise_and_control_config_at_run_time() -> None:
    import dataclasses

    from sitl.noise import NoiseConfig

    sim = Simulator(Scenario(vehicle=PROFILE, duration_s=5.0, initial=InitialState(pos_m=(0.0, 0.0, 10.0))))
    for _ in range(200):
        sim.step()
    y, s = sim.measurement_vector, sim.state_vector
    assert abs(y[2] - s[2]) < 1e-6  # noise-free: measured = true (sampled at the last control tick)
    sim.set_noise(NoiseConfig(pos_power=(0.0, 0.0, 1e-4)))
    for _ in range(200):
        sim.step()
    y, s = sim.measurement_vector, sim.state_vector
    assert abs(y[2] - s[2]) > 1e-6 and abs(y[0] - s[0]) < 1e-6
    assert sim.scenario.noise.pos_power == (0.0, 0.0, 1e-4)
    cfg = dataclasses.replace(sim.controller.cfg, altitude_wn_rad_s=3.0)
    sim.set_control_config(cfg)
    assert sim.controller.cfg.altitude_wn_rad_s == 3.0 and sim.scenario.control is cfg


def test_truth_changes_only_with_a_step() -> None:
    """truth() is kept per tick (two readers per frame) and the fault-free shortcut is exact."""
    sim = Simulator(load_scenario("rectangle_fault_free"))
    for _ in range(10):
        sim.step()
    tr = sim.truth()
    assert tr.u_offset == (0.0, 0.0, 0.0, 0.0)
    assert tr.rotor_omega_sq_offset == (0.0,) * 4 and tr.rotor_effectiveness == (1.0,) * 4
    sim.add_fault(Fault(target="rotor", kind="loe", rotor=2, amplitude=0.3))
    assert sim.truth() == tr  # not before the next tick
    sim.step()
    a = sim.truth()
    assert a is sim.truth()
    assert a.rotor_effectiveness[1] == pytest.approx(0.7) and a.u_offset[0] < -0.5
    sim.clear_faults()
    sim.engine_mul[0] = 0.8  # engine_mul is a fault too: no shortcut while it is active
    for _ in range(50):
        sim.step()
    b = sim.truth()
    assert b.rotor_effectiveness[1] == 1.0 and b.rotor_effectiveness[0] < 0.9


# -- the compiled ticks (Simulator.advance, sitl.sim_kernel) against the per-tick reference ------
def _flights(sc: Scenario, monkeypatch: pytest.MonkeyPatch, **kw: object) -> tuple[Trace, Trace]:
    """The same offline run through the compiled ticks and through step() (interpreted kernel
    where numba is off: the comparison still bites)."""
    monkeypatch.setattr(Simulator, "use_kernel", True)
    compiled = run(sc, **kw)  # type: ignore[arg-type]
    monkeypatch.setattr(Simulator, "use_kernel", False)
    per_tick = run(sc, **kw)  # type: ignore[arg-type]
    return compiled, per_tick


def _assert_same(a: Trace, b: Trace) -> None:
    assert len(a.time_s) == len(b.time_s)
    # the stated bound: the true state within 1e-9 (in fact the flights agree to the bit)
    assert np.max(np.abs(a.state - b.state), initial=0.0) <= 1e-9
    for k in Trace._ARRAYS:
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    assert a.events == b.events


def _shortened(name: str, duration_s: float = 12.0, fault_at_s: float = 3.0) -> Scenario:
    """A shipped scenario cut to ``duration_s`` with its faults moved to start at ``fault_at_s``
    (keeping their durations), so that they act inside the short run."""
    import dataclasses

    sc = load_scenario(name)
    faults = tuple(dataclasses.replace(f, start_s=fault_at_s,
                                       end_s=None if f.end_s is None else fault_at_s + (f.end_s - f.start_s))
                   for f in sc.faults)
    return sc.replace(duration_s=min(sc.duration_s, duration_s), faults=faults)


@pytest.mark.parametrize("name", sorted(p.stem for p in (Path(__file__).parents[2] / "sitl" / "scenarios")
                                        .glob("*.toml")))
def test_compiled_ticks_fly_the_per_tick_flight(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every shipped scenario (noise, faults of every kind, crash, take-off and landing)."""
    a, b = _flights(_shortened(name), monkeypatch)
    _assert_same(a, b)


def test_compiled_ticks_across_noise_blocks_crash_and_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    """Sensor and actuator noise past their first block of draws (4096 samples at 100 Hz is
    41 s); a crash stopped at the next output sample as the per-tick run stops."""
    from sitl.noise import NoiseConfig

    nz = NoiseConfig(pos_power=(1e-6, 1e-6, 1e-5), rates_power=(1e-7, 1e-7, 1e-7),
                     actuator_power=(1e-4, 1e-6, 1e-6, 1e-7))
    _assert_same(*_flights(load_scenario("rectangle_fault_free").replace(duration_s=45.0, noise=nz),
                           monkeypatch))
    sc = Scenario(vehicle=PROFILE, duration_s=15.0,
                  faults=(Fault(target="rotor", rotor=1, kind="total_loss", start_s=1.0),))
    a, b = _flights(sc, monkeypatch, stop_on_crash=True)
    assert a.crashed and a.time_s[-1] < 14.0
    _assert_same(a, b)


def _commands(sim: Simulator) -> None:
    """Commands at fixed ticks, as an endpoint or a supervisor gives them between looks."""
    from sitl.control import Compensation
    from sitl.noise import NoiseConfig

    t = sim.tick
    if t == 1000:
        sim.add_fault(Fault(target="rotor", rotor=2, kind="loe", amplitude=0.3))
    elif t == 2000:
        sim.set_compensation(Compensation((0.5, 0.0, 0.01, 0.0), (1.0, 0.7, 1.0, 1.0)))
        sim.set_controller("pftc")
    elif t == 3000:
        sim.set_noise(NoiseConfig(pos_power=(0.0, 0.0, 1e-5)))
        sim.clear_faults(2)
        sim.add_fault(Fault(target="rotor", rotor=3, kind="stuck", start_s=3.5, end_s=4.0))
    elif t == 4500:
        sim.set_controller("normal")
        sim.set_compensation(Compensation())
        sim.set_trajectory(None)
        sim.set_target(Target((1.0, 0.0, 1.5), yaw_rad=0.3))
    elif t == 8000:
        sim.set_target(Target((1.0, 0.0, 1.5), (0.0, 0.0, -0.5), 0.3))
    elif t == 12_000:
        sim.disarm()
    elif t == 13_000:
        sim.arm()
        sim.set_target(Target((0.0, 0.0, 2.0)))


def test_compiled_ticks_take_commands_between_calls(monkeypatch: pytest.MonkeyPatch) -> None:
    """Faults added and cleared, compensation, PFTC, noise, a descending target to touchdown,
    disarm and re-arm to lift off again: the same flight both ways."""
    sc = load_scenario("rectangle_fault_free").replace(duration_s=16.0)
    a, b = _flights(sc, monkeypatch, on_output=_commands)
    kinds = [e.kind for e in a.events]
    assert {"touchdown", "liftoff", "fault_start", "fault_end", "armed", "disarmed"} <= set(kinds), kinds
    assert "crash" not in kinds
    _assert_same(a, b)


def test_kernel_row_is_the_trace_row() -> None:
    from sitl.sim_kernel import row_width
    from sitl.trace import row_widths

    for n in (4, 6, 8):
        assert row_width(n) == sum(row_widths(n))


def test_kernel_predicate_sends_unsupported_configurations_tick_by_tick() -> None:
    """engine_mul (and its shadow motors until the next control tick) and any controller but the
    cascade run through step(); advance() works either way."""
    sim = Simulator(load_scenario("rectangle_fault_free"))
    assert sim._kernel_supported()
    sim.engine_mul[0] = 0.8
    assert not sim._kernel_supported()
    assert sim.advance(101) == 101 and sim.tick == 101
    sim.engine_mul[0] = 1.0
    assert not sim._kernel_supported()  # the shadow motors act until the next control tick
    sim.advance(1)  # tick 101: not a control tick
    assert not sim._kernel_supported()
    sim.advance(1)
    assert sim._kernel_supported()
    assert sim.advance(500) == 500 and sim.tick == 603

    class OtherController(type(sim.controller)):  # type: ignore[misc]
        pass

    sim.controller = OtherController(sim.profile, sim.scenario.control, sim.controller.dt_s)
    assert not sim._kernel_supported()


def test_a_copied_simulator_flies_on_its_own_state() -> None:
    """A deep copy taken between compiled calls (its state in the compiled vector) flies the
    original's flight to the bit, and neither moves the other's state arrays."""
    import copy

    sc = load_scenario("rectangle_fault_free").replace(
        faults=(Fault(target="rotor", rotor=2, kind="stuck", start_s=0.3, end_s=0.6),))
    sim = Simulator(sc)
    sim.advance(250)
    twin = copy.deepcopy(sim)
    assert twin._s is not sim._s and not np.shares_memory(twin._kc.kv, sim._kc.kv)
    assert np.shares_memory(twin._s, twin._kc.kv) and np.shares_memory(twin._omega, twin._kc.kv)
    sim.advance(500)
    frozen = twin.state_vector
    twin.advance(250)
    assert twin.state_vector != frozen  # its own views moved with its own ticks
    twin.advance(250)
    assert twin.state_vector == sim.state_vector
    assert twin.truth() == sim.truth() and twin.measurement() == sim.measurement()


def test_advance_then_is_advance_stopped_at_events_across_noise_blocks_and_commands() -> None:
    """The paced endpoint's entry (``advance_then`` with the compiled ticks as its kernel) in
    spans of a frame's ticks: what ``advance(n, stop_on_event=True)`` does, tick for tick, as
    the noise blocks run out, faults start and end, the vehicle lands, is disarmed and lifts off."""
    from companion.model.jit import fast_callable
    from sitl import sim_kernel as K
    from sitl.noise import NoiseConfig

    nz = NoiseConfig(pos_power=(1e-6, 1e-6, 1e-5), rates_power=(1e-7, 1e-7, 1e-7),
                     actuator_power=(1e-4, 1e-6, 1e-6, 1e-7))
    sc = load_scenario("rectangle_fault_free").replace(duration_s=45.0, noise=nz)
    a, b = Simulator(sc), Simulator(sc)
    kernel = fast_callable(K.advance_ticks)
    span = 10
    went_on = 0
    kinds: set[str] = set()
    while a.tick < 45_000:
        for sim in (a, b):
            _commands(sim)
        n = span - a.tick % span
        done_a = a.advance_then(n, kernel, ())
        done_b = b.advance(n, stop_on_event=True)
        assert done_a == done_b and a.tick == b.tick
        went_on += done_a < n
        assert (a.on_ground, a.crashed, a.armed) == (b.on_ground, b.crashed, b.armed)
        assert a.state == b.state
        assert a.measurement() == b.measurement()
        ev_a, ev_b = a.pop_events(), b.pop_events()
        assert ev_a == ev_b
        kinds |= {e.kind for e in ev_a}
    assert {"touchdown", "liftoff", "fault_start", "fault_end"} <= kinds, kinds
    assert went_on > 0  # spans cut short by events
