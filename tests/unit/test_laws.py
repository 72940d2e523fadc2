"""The compiled laws against their plain-Python reference: the same source run interpreted.

Each law of the control tick is one kernel (sitl.control.cascade_law, sitl.trajectory.reference_at,
companion.model.mixer.allocate_into) that the Simulator and the batched simulator both run. They
compile exact (no fast-math), so the compiled law must give the interpreter's floats to the bit:
that is what keeps the Simulator's flights unchanged by compiling them. Without numba (or with
NUMBA_DISABLE_JIT=1) the kernels are the plain functions and these comparisons hold trivially;
the checks against independent maths (math.hypot, frames.wrap_pi, numpy's interp) still bite.
"""

from __future__ import annotations

import math
import types
from typing import Any

import numpy as np

from companion.model.frames import wrap_pi
from companion.model.mixer import allocate_into
from companion.model.vehicle import list_profiles, load_profile
from sitl.control import CascadeController, ControlConfig, cascade_law, cpython_hypot, wrap_pi_kernel
from sitl.trajectory import Trajectory, TrajectoryConfig, Waypoint, reference_at

PELICAN = load_profile("pelican")
N_CASES = 2000


def _ref(kernel: Any) -> Any:
    """The kernel's plain-Python source (the function itself when nothing is compiled)."""
    return getattr(kernel, "py_func", kernel)


def _same(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    """Bitwise equal, element by element (NaN equal to NaN)."""
    return all((x == y and math.copysign(1.0, x) == math.copysign(1.0, y)) or (x != x and y != y)
               for x, y in zip(a, b, strict=True))


def test_cpython_hypot_is_cpythons_hypot() -> None:
    rng = np.random.default_rng(1)
    a = (rng.uniform(-10, 10, N_CASES * 20) * 10 ** rng.uniform(-8, 4, N_CASES * 20)).tolist()
    b = (rng.uniform(-10, 10, N_CASES * 20) * 10 ** rng.uniform(-8, 4, N_CASES * 20)).tolist()
    assert [cpython_hypot(x, y) for x, y in zip(a, b, strict=True)] == [
        math.hypot(x, y) for x, y in zip(a, b, strict=True)]
    for x, y in ((0.0, 0.0), (3e-310, 4e-310), (math.inf, math.nan), (math.nan, 1.0), (-3.0, 4.0)):
        assert _same((cpython_hypot(x, y),), (math.hypot(x, y),)), (x, y)


def test_wrap_pi_kernel_is_frames_wrap_pi() -> None:
    rng = np.random.default_rng(2)
    angles = rng.uniform(-40.0, 40.0, N_CASES * 10).tolist() + [
        math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, -0.0, math.nextafter(math.pi, 0.0)]
    assert [wrap_pi_kernel(a) for a in angles] == [wrap_pi(a) for a in angles]


def test_cascade_law_compiled_is_its_reference() -> None:
    rng = np.random.default_rng(3)
    law = _ref(cascade_law)
    for cfg in (ControlConfig(), ControlConfig(altitude_ki_1_s3=0.0, tilt_max_rad=0.3)):
        gains = CascadeController(PELICAN, cfg, 0.002).gains
        for _ in range(N_CASES):
            # wide enough that the tilt, acceleration and integral limits all act in some cases
            y = tuple((rng.normal(0.0, 1.0, 12) * [20, 20, 20, 5, 5, 5, 0.5, 0.5, 4, 3, 3, 3]).tolist())
            ref = rng.normal(0.0, 1.0, 7) * [20, 20, 20, 3, 3, 3, 4]
            args = (gains, y, *ref.tolist(), float(rng.normal(0.0, 5.0)), bool(rng.integers(2)),
                    *(1.0 / (1.0 - rng.uniform(0.0, 0.6, 4))).tolist())
            assert _same(cascade_law(*args), law(*args)), args


def test_cascade_controller_runs_the_law() -> None:
    """update() is cascade_law with the controller's gains and its integral carried over."""
    ctl = CascadeController(PELICAN, ControlConfig(), 0.002)
    y = (0.0, 0.0, 9.0, 0.1, 0.0, -0.2, 0.05, -0.02, 0.3, 0.1, 0.0, -0.1)
    from sitl.control import Reference

    ref = Reference((1.0, 0.5, 10.0), (0.5, 0.0, 0.0), 0.2)
    u1 = ctl.update(y, ref, True, False)
    integral = ctl.integral_m_s
    assert integral == 1.0 * 0.002  # the altitude error times the control period, from zero
    *u, i2 = _ref(cascade_law)(ctl.gains, y, 1.0, 0.5, 10.0, 0.5, 0.0, 0.0, 0.2, 0.0, True,
                               1.0, 1.0, 1.0, 1.0)
    assert tuple(u) == u1 and i2 == integral
    assert ctl.update(list(y), ref, False, False) == ctl.update(y, ref, False, False)


def test_allocate_into_compiled_is_its_reference() -> None:
    rng = np.random.default_rng(4)
    kernel = _ref(allocate_into)
    saturated = 0
    for name in list_profiles():
        prof = load_profile(name)
        n = prof.n_rotors
        for eff in (None, (0.4,) + (1.0,) * (n - 1)):
            m = prof.mixer(eff)
            inv = np.array(m.inverse)
            d = np.array(m.collective)
            lo, hi = m.omega_sq_min, m.omega_sq_max
            for _ in range(N_CASES // 4):
                w = prof.weight_n
                u = (float(rng.uniform(0.0, 2.5 * w)), *rng.normal(0.0, 0.2 * w, 2).tolist(),
                     float(rng.normal(0.0, 0.02 * w)))
                out_c, out_r = np.empty(n), np.empty(n)
                got = allocate_into(*u, inv, d, lo, hi, out_c, np.empty((4, n)))
                want = kernel(*u, inv, d, lo, hi, out_r, np.empty((4, n)))
                assert _same(got, want) and _same(tuple(out_c.tolist()), tuple(out_r.tolist())), (name, u)
                assert lo <= out_c.min() and out_c.max() <= hi
                saturated += bool(got[0])
    assert saturated > N_CASES // 10  # the saturation branch was exercised, not only the inverse


def test_reference_at_compiled_is_its_reference_and_interpolates() -> None:
    traj = TrajectoryConfig(kind="rectangle", pos_m=(1.0, -2.0, 10.0), side_m=15.0, duration_s=300.0,
                            hold_s=30.0, yaw_rad=0.3).build()
    wps = Trajectory([Waypoint(0.0, (0.0, 0.0, 1.0)), Waypoint(2.0, (4.0, -2.0, 3.0), 1.0),
                      Waypoint(5.0, (4.0, 1.0, 0.0), -1.0)])
    kernel = _ref(reference_at)
    rng = np.random.default_rng(5)
    for tr in (traj, wps):
        end = tr.end_s
        # forward in control ticks, then random jumps (back in time too: the segment hint resets)
        times = np.concatenate([np.arange(-0.5, end + 1.0, 0.002), rng.uniform(-1.0, end + 1.0, N_CASES)])
        k_c = k_r = 0
        for t in times.tolist():
            got = reference_at(t, tr.times_s, tr.pos_m, tr.yaw_rad, k_c)
            want = kernel(t, tr.times_s, tr.pos_m, tr.yaw_rad, k_r)
            assert _same(got[:7], want[:7]) and got[7] == want[7], t
            k_c, k_r = got[7], want[7]
            for axis in range(3):
                assert math.isclose(got[axis], float(np.interp(t, tr.times_s, tr.pos_m[:, axis])),
                                    rel_tol=1e-12, abs_tol=1e-12)
    r = wps.at(3.5)
    assert r.pos_m == (4.0, -0.5, 1.5) and r.vel_m_s == (0.0, 1.0, -1.0) and r.yaw_rad == 0.0
    assert wps.at(9.0).vel_m_s == (0.0, 0.0, 0.0) and wps.at(9.0).pos_m == (4.0, 1.0, 0.0)


def test_acceleration_limit_decided_on_squares_only_where_clearly_apart() -> None:
    """cascade_law skips hypot when |a|² is below the limit's square by the factor
    _CLEARLY_BELOW: then hypot itself is below the limit, whatever the rounding. Pinned at the
    boundary of the shortcut, where it is tightest."""
    from sitl.control import _CLEARLY_BELOW

    rng = np.random.default_rng(6)
    skipped = 0
    for _ in range(N_CASES * 20):
        x, y = rng.normal(0.0, 3.0, 2).tolist()
        # limits within a few ulp of where the shortcut stops applying, either side
        limit = math.sqrt((x * x + y * y) / _CLEARLY_BELOW) * (1.0 + float(rng.uniform(-4e-16, 4e-16)))
        if x * x + y * y <= limit * limit * _CLEARLY_BELOW:
            skipped += 1
            assert math.hypot(x, y) < limit
    assert 0 < skipped < N_CASES * 20


def test_compiled_ticks_are_their_reference(monkeypatch: Any) -> None:
    """sitl.sim_kernel.advance_ticks compiled gives its own source's floats, run interpreted
    (the laws it calls are compiled either way): faults, both noises, a trajectory."""
    import sitl.sim as sim_module
    from sitl import sim_kernel
    from sitl.faults import Fault
    from sitl.noise import NoiseConfig
    from sitl.offline import run
    from sitl.scenario import load_scenario
    from sitl.sim import Simulator

    sc = load_scenario("rectangle_fault_free").replace(
        duration_s=1.5, noise=NoiseConfig(pos_power=(1e-6,) * 3, actuator_power=(1e-4, 0.0, 1e-6, 0.0)),
        faults=(Fault(target="thrust", kind="loe", amplitude=0.1, start_s=0.5),
                Fault(target="rotor", rotor=2, kind="omega_sq_offset", waveform="sine", amplitude=500.0,
                      frequency_hz=3.0, start_s=0.2, end_s=1.0)))
    monkeypatch.setattr(Simulator, "use_kernel", True)
    compiled = run(sc)
    ref = _ref(sim_kernel.advance_ticks)
    assert isinstance(ref, types.FunctionType)  # the source itself, not a compiled callable
    calls: list[int] = []

    def interpreted_ticks(*args: Any) -> Any:
        calls.append(args[0])
        return ref(*args)

    # both names the Simulator may call: the module's and the one it bound at load time
    monkeypatch.setattr(sim_kernel, "advance_ticks", interpreted_ticks)
    monkeypatch.setattr(sim_module, "_advance_ticks", interpreted_ticks)
    interpreted = run(sc)
    assert sum(calls) >= 1500  # every tick of the 1.5 s at 1 kHz went through the source
    for k in compiled._ARRAYS:
        assert np.array_equal(getattr(compiled, k), getattr(interpreted, k)), k
    assert compiled.events == interpreted.events
    assert {e.kind for e in compiled.events} == {"fault_start", "fault_end"}
