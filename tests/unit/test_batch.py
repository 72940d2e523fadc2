"""The batched simulator against the single-vehicle SITL and the companion's observer.

Stated tolerance: same scenario, same seed → the same true state as ``sitl.sim.Simulator`` within
1e-9 (m, m/s, rad, rad/s) at every 10 ms sample. Measured: ~1e-13 (the kernel uses fast-math
contraction and carries sin/cos across RK4 stages, so it is not bit-identical). The crash
tick must match exactly. The batched adaptive Thau observer (AFTC in the loop) must give the
f̂ of ``companion.observers.ObserverBank`` fed the same samples within 1e-9 N (measured ~5e-13).
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.bounds import load_bounds
from companion.model.frames import wrap_pi
from companion.observers import ObserverBank
from companion.samples import Sample
from sitl.batch import _SERIES_STEP_RAD, LANES, BatchError, VehicleSetup, _noise_drawer, run_batch
from sitl.faults import Fault
from sitl.noise import NoiseConfig
from sitl.scenario import Scenario, load_scenario
from sitl.sim import Simulator
from tools.sweep import ato_inputs

STATE_TOL = 1e-9
F_HAT_TOL_N = 1e-9
REPO = Path(__file__).resolve().parents[2]


def _simulate(sc: Scenario, every: int) -> tuple[np.ndarray, Simulator]:
    sim = Simulator(sc)
    out = []
    for _ in range(sc.n_ticks):
        sim.step()
        if sim.tick % every == 0:
            out.append(sim.state_vector)
    return np.array(out), sim


def _noisy_rectangle(duration_s: float) -> Scenario:
    # 35 s: the 30 s hold and the start of the first leg; position and attitude noise on
    sc = load_scenario("rectangle_fault_free")
    return sc.replace(duration_s=duration_s, seed=7,
                      noise=NoiseConfig(sample_time_s=0.01, pos_power=(1e-6, 1e-6, 1e-6),
                                        euler_power=(1e-9, 1e-9, 1e-9)))


def test_agrees_with_simulator_fault_free_with_noise() -> None:
    sc = _noisy_rectangle(35.0)
    r = run_batch(sc, [VehicleSetup.from_scenario(sc)], record_hz=100)
    ref, _ = _simulate(sc, 10)
    assert r.record is not None
    diff = np.abs(r.record[0, :, 0:12] - ref).max()
    assert diff < STATE_TOL, diff
    assert not r.crashed[0]


def test_agrees_with_simulator_faulty_pftc_and_rotor_fault() -> None:
    faults = (Fault(target="thrust", kind="offset", waveform="sine", amplitude=4.0, frequency_hz=0.2,
                    start_s=2.0),
              Fault(target="rotor", kind="loe", rotor=2, amplitude=0.1, start_s=5.0, end_s=12.0))
    sc = _noisy_rectangle(32.0).replace(faults=faults, controller="pftc")
    r = run_batch(sc, [VehicleSetup.from_scenario(sc)], record_hz=100)
    ref, _ = _simulate(sc, 10)
    assert r.record is not None
    assert np.abs(r.record[0, :, 0:12] - ref).max() < STATE_TOL


def test_agrees_with_simulator_stuck_rotor_and_channel_loss() -> None:
    """The fault table and its compiled application are sitl.faults' (one implementation): a
    rotor stuck for 4 s (its frozen ω² kept in the table) and a thrust-channel loss."""
    faults = (Fault(target="rotor", kind="stuck", rotor=3, start_s=2.0, end_s=6.0),
              Fault(target="thrust", kind="loe", amplitude=0.1, start_s=8.0, end_s=12.0))
    sc = _noisy_rectangle(32.0).replace(faults=faults)
    r = run_batch(sc, [VehicleSetup.from_scenario(sc)], record_hz=100)
    ref, _ = _simulate(sc, 10)
    assert r.record is not None
    assert np.abs(r.record[0, :, 0:12] - ref).max() < STATE_TOL
    assert not r.crashed[0]


def test_crash_agrees() -> None:
    # 12 N thrust loss: more than T_max - m g = 9.81 N, so the vehicle falls and hits the ground
    sc = load_scenario("rectangle_fault_free").replace(
        duration_s=8.0, faults=(Fault(target="thrust", kind="offset", amplitude=-12.0, start_s=1.0),))
    r = run_batch(sc, [VehicleSetup.from_scenario(sc)], record_hz=100)
    ref, sim = _simulate(sc, 10)
    assert sim.crashed and r.crashed[0]
    crash_tick = next(e.tick for e in sim.pop_events() if e.kind == "crash")
    assert r.crash_time_s[0] == pytest.approx((crash_tick + 1) / 1000.0, abs=1e-12)
    assert r.record is not None
    assert np.abs(r.record[0, :, 0:12] - ref).max() < STATE_TOL


def test_agrees_with_simulator_spinning_past_the_series() -> None:
    """A 1 N m yaw torque spins the vehicle up until its angles move further per step than the
    vectorised step's series covers: those ticks step alone (sincos_shift with its branch, as the
    Simulator does), and the flight still agrees."""
    sc = load_scenario("rectangle_fault_free").replace(
        duration_s=4.0, faults=(Fault(target="yaw", kind="offset", amplitude=1.0, start_s=1.0),))
    r = run_batch(sc, [VehicleSetup.from_scenario(sc)], record_hz=100)
    ref, _ = _simulate(sc, 10)
    assert r.record is not None
    rec = r.record[0]
    step_bound_rad = np.abs(rec[:, 9:12]).sum(axis=1) * sc.rates.dt_s / np.abs(np.cos(rec[:, 7]))
    assert step_bound_rad.max() > 2.0 * _SERIES_STEP_RAD
    assert np.abs(rec[:, 0:12] - ref).max() < STATE_TOL


def test_batch_vehicles_are_independent() -> None:
    sc = _noisy_rectangle(3.0)
    one = run_batch(sc, [VehicleSetup(seed=3)])
    many = run_batch(sc, [VehicleSetup(seed=s) for s in (1, 3, 5)])
    assert np.array_equal(many.final_state[1], one.final_state[0])
    assert not np.array_equal(many.final_state[0], many.final_state[1])


def test_a_vehicles_flight_does_not_depend_on_its_batch() -> None:
    """Alone or among others (the noise of all drawn into one buffer by threads, chunks with fewer
    draws than the buffer holds, other vehicles beside it in the parallel loop), a vehicle flies
    bit for bit the same flight."""
    sc = _noisy_rectangle(3.0).replace(
        faults=(Fault(target="thrust", kind="offset", amplitude=-3.0, start_s=1.0),))
    setups = [VehicleSetup(ctl, sc.faults, seed) for ctl in ("normal", "pftc") for seed in (0, 4, 9)]
    chunk_s = 1.3  # chunks of 1.3, 1.3 and 0.4 s: the last one draws less than the buffer holds
    many = run_batch(sc, setups, record_hz=100, chunk_s=chunk_s)
    assert many.record is not None
    for k in (0, 4, 5):
        one = run_batch(sc, [setups[k]], record_hz=100, chunk_s=chunk_s)
        assert one.record is not None
        assert np.array_equal(one.record[0], many.record[k])
        for f in ("final_state", "max_pos_err_m", "rms_pos_err_m", "max_tilt_rad", "saturated_frac"):
            assert np.array_equal(getattr(one, f)[0], getattr(many, f)[k]), f


def test_noise_drawer_gives_each_vehicle_its_own_stream() -> None:
    """In place and in threads, each vehicle's rows of the buffer (its block, its lane) are its
    generator's next normals, in the order ``standard_normal(nd * 12)`` draws them
    (BandLimitedNoise's stream), and no other vehicle's lane is touched."""
    n_vehicles, draws = LANES + 3, (7, 3, 7)  # two blocks, the second one partly padding
    rngs = [np.random.default_rng(s).spawn(2)[0] for s in range(n_vehicles)]
    ref = [np.random.default_rng(s).spawn(2)[0] for s in range(n_vehicles)]
    n_blocks = 2
    for nd in draws:
        buf = np.full((n_blocks, max(draws), LANES, 12), np.nan)
        with _noise_drawer(rngs) as draw:
            draw(buf, nd)
        for b in range(n_vehicles):
            want = ref[b].standard_normal(nd * 12).reshape(nd, 12)
            assert np.array_equal(buf[b // LANES, :nd, b % LANES], want)
        assert np.isnan(buf[:, nd:]).all() and np.isnan(buf[1, :, n_vehicles - LANES:]).all()


def test_progress_reaches_the_whole_flight() -> None:
    """``progress(fraction)`` after each time chunk: never backwards, 1 at the end."""
    sc = _noisy_rectangle(2.0)
    seen: list[float] = []
    run_batch(sc, [VehicleSetup(seed=s) for s in range(5)], chunk_s=0.5, progress=seen.append)
    assert seen and seen[-1] == 1.0
    assert all(a <= b for a, b in itertools.pairwise(seen))


def test_aftc_observer_matches_companion_observer_bank() -> None:
    sc = load_scenario("rectangle_fault_free").replace(
        duration_s=36.0, faults=(Fault(target="thrust", kind="offset", amplitude=-5.0, start_s=31.0),))
    cfg = load_bounds("pelican", sc.vehicle).observer
    ato = ato_inputs(sc.vehicle, cfg, 0.01)
    r = run_batch(sc, [VehicleSetup("aftc", sc.faults, 0)], ato=ato, record_hz=100)
    assert r.record is not None and r.f_hat is not None
    # Noise-free, the sample at observer tick 10(j+1) is the state recorded after tick 10(j+1)-1
    # and the command the mixer issued two ticks before (what the autopilot last sent).
    bank = ObserverBank(sc.vehicle, cfg)
    mixer = sc.vehicle.mixer()
    ini = sc.initial
    ys = [np.array([*ini.pos_m, *ini.vel_m_s, *ini.euler_rad, *ini.rates_rad_s])]
    cmds = [(sc.vehicle.hover_omega_sq_rad2_s2,) * 4]
    for j in range(r.record.shape[1] - 1):
        ys.append(r.record[0, j, 0:12])
        cmds.append(tuple(float(c) for c in r.record[0, j, 28:32]))
    f_ref = []
    for k, (y, c) in enumerate(zip(ys, cmds, strict=True)):
        s = Sample.from_outputs(10 * k, (y[0], y[1], y[2]), (y[3], y[4], y[5]), (y[6], y[7], wrap_pi(y[8])),
                                (y[9], y[10], y[11]), c, mixer, on_ground=False, armed=True)
        f_ref.append(bank.step(s).f_hat)
    f = np.array(f_ref)
    assert np.abs(f - r.f_hat[0, :len(f)]).max() < F_HAT_TOL_N
    # and the compensation works: the estimate has converged on the 5 N loss
    assert f[-1, 0] == pytest.approx(-5.0, abs=0.05)
    assert r.max_pos_err_m[0] < 0.3


def test_unsupported_is_a_batch_error() -> None:
    sc = load_scenario("noise_actuator")
    with pytest.raises(BatchError, match="actuator noise"):
        run_batch(sc, [VehicleSetup()])
    base = load_scenario("rectangle_fault_free").replace(duration_s=0.01)
    with pytest.raises(BatchError, match="rotor 5"):
        run_batch(base, [VehicleSetup(faults=(Fault(target="rotor", kind="loe", rotor=5, amplitude=0.1),))])
    with pytest.raises(BatchError, match="observer.s inputs"):
        run_batch(base, [VehicleSetup("aftc")])
    with pytest.raises(BatchError, match="controller"):
        VehicleSetup("bogus")  # type: ignore[arg-type]


def test_plain_python_fallback_agrees() -> None:
    """NUMBA_DISABLE_JIT=1 runs the same kernel as Python: the fallback without numba."""
    code = (
        "import json, numpy as np\n"
        "from sitl.batch import run_batch, VehicleSetup, JIT_ACTIVE\n"
        "from sitl.scenario import load_scenario\n"
        "from sitl.faults import Fault\n"
        "sc = load_scenario('rectangle_fault_free').replace(duration_s=0.3, faults=(Fault(target='thrust', "
        "kind='offset', amplitude=2.0, start_s=0.1),))\n"
        "r = run_batch(sc, [VehicleSetup('pftc', sc.faults, 1)])\n"
        "print(json.dumps({'jit': JIT_ACTIVE, 's': r.final_state[0].tolist()}))\n"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                         cwd=REPO, timeout=300)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["jit"] is False
    sc = load_scenario("rectangle_fault_free").replace(
        duration_s=0.3, faults=(Fault(target="thrust", kind="offset", amplitude=2.0, start_s=0.1),))
    r = run_batch(sc, [VehicleSetup("pftc", sc.faults, 1)])
    assert np.abs(np.array(got["s"]) - r.final_state[0]).max() < STATE_TOL
