"""Observers against a small exact plant (tests/unit/_ftc_plant.py), noise-free and noisy."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from _ftc_plant import Plant, PlantRun, rotor_sine, thrust_sine

from companion import observers
from companion.model import thau
from companion.model.jit import JIT_ACTIVE, kernel_of
from companion.model.vehicle import load_profile
from companion.observers import (
    DetectionConfig,
    Estimate,
    NoFaultObserver,
    ObserverBank,
    ObserverConfig,
    compile_kernel,
    detection_gains,
    estimator_gains,
    foh_matrices,
)
from companion.samples import Sample

PROFILE = load_profile("pelican")
T_ON = 75.0

Row = tuple[float, tuple[float, float, float, float], Estimate]


DEFAULT = ObserverConfig()


def _run(fault_key: str, ocfg: ObserverConfig = DEFAULT, **run: float) -> list[Row]:
    return list(_run_cached(fault_key, ocfg, tuple(sorted(run.items()))))


@cache
def _run_cached(fault_key: str, ocfg: ObserverConfig, run: tuple[tuple[str, float], ...]) -> tuple[Row, ...]:
    kind, arg = fault_key.split(":")
    if kind == "thrust":
        fault = thrust_sine(2.0, float(arg))
    elif kind == "rotor":
        fault = rotor_sine(2, 2000.0, 4 * math.pi / 50)
    else:
        fault = thrust_sine(0.0, 1.0)
    bank = ObserverBank(PROFILE, ocfg)
    cfg = PlantRun(**dict(run))  # type: ignore[arg-type]
    return tuple((s.t_s, tf, bank.step(s)) for s, tf in Plant(PROFILE, fault).run(cfg))


def _rmse(rows: list[Row], ch: int = 0, t_from: float = T_ON + 2.0) -> float:
    e = [(est.f_hat[ch] - tf[ch]) ** 2 for t, tf, est in rows if t >= t_from]
    return math.sqrt(sum(e) / len(e))


def _detection_delay(rows: list[Row]) -> float:
    times = [t for t, _, est in rows if est.new_detections]
    assert times, "no detection"
    assert times[0] >= T_ON, f"false detection at {times[0]}"
    return times[0] - T_ON


def _lag_s(rows: list[Row], t_from: float = T_ON + 2.0) -> float:
    t = [r[0] for r in rows if r[0] >= t_from]
    f = np.array([r[1][0] for r in rows if r[0] >= t_from])
    g = np.array([r[2].f_hat[0] for r in rows if r[0] >= t_from])
    dt = t[1] - t[0]
    errs = [float(np.mean((g[k:] - f[: len(f) - k]) ** 2)) for k in range(80)]
    return int(np.argmin(errs)) * dt


# ------------------------------------------------------------------ design facts
def test_foh_discretization_is_exact_for_a_ramp_input() -> None:
    # x'' = w with w a ramp: x(h) = x0 + v0 h + w0 h²/2 + (w1 - w0) h²/6.
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    phi, g0, g1 = foh_matrices(a, b, 0.1)
    x0, v0, w0, w1 = 1.0, 2.0, 3.0, 5.0
    x1 = phi[0][0] * x0 + phi[0][1] * v0 + g0[0][0] * w0 + g1[0][0] * w1
    assert x1 == pytest.approx(x0 + v0 * 0.1 + w0 * 0.005 + (w1 - w0) * 0.01 / 6, rel=1e-12)


def test_detection_gain_is_2theta_theta_squared_and_residual_per_newton() -> None:
    cfg = DetectionConfig(theta_per_s=0.55)
    k1, k2 = detection_gains(cfg)[0]
    assert (k1, k2) == pytest.approx((1.1, 0.3025))
    # Steady residual of the low-gain observer for a constant 1 N fault: f/(m k2) ≈ 3.3 m.
    assert 1.0 / (PROFILE.mass_kg * k2) == pytest.approx(3.3, rel=0.01)


def test_estimator_error_dynamics_are_butterworth() -> None:
    wb = 10.0
    g = estimator_gains(PROFILE, ObserverConfig(omega_b_thrust_rad_s=wb))[0]
    a = np.array([[-g.k1_per_s, 1, 0], [-g.k2_per_s2, 0, 1 / PROFILE.mass_kg], [-g.gamma_g, 0, 0]])
    poles = sorted(np.linalg.eigvals(a), key=lambda z: z.imag)
    expected = sorted(np.roots([1, 2 * wb, 2 * wb**2, wb**3]), key=lambda z: z.imag)
    assert np.allclose(poles, expected)


# ------------------------------------------------------------------ scenario 1, noise-free
def test_scenario1_slow_sine_rmse_and_detection() -> None:
    rows = _run("thrust:50", t_end_s=110.0)
    assert _rmse(rows) <= 0.05
    assert _detection_delay(rows) <= 1.3
    assert max(abs(est.f_hat[0]) for t, _, est in rows if t < T_ON) < 1e-3


def test_scenario1_fast_sine_rmse_lag_and_detection() -> None:
    rows = _run("thrust:5", t_end_s=90.0)
    assert _rmse(rows) <= 0.4
    assert _lag_s(rows) <= 0.25
    assert _detection_delay(rows) <= 0.6


def test_scenario1_while_flying_a_circle() -> None:
    # Attitude excitation: the thrust direction rotates, the torque channels must stay quiet.
    rows = _run("thrust:50", t_start_s=60.0, t_end_s=100.0, circle_radius_m=5.0)
    assert _rmse(rows) <= 0.05
    assert _detection_delay(rows) <= 1.3
    assert max(max(abs(v) for v in est.f_hat[1:]) for _, _, est in rows) < 1e-3


def test_paper_printed_gamma_sigma_make_the_estimate_vanish() -> None:
    rows = _run("thrust:50", ObserverConfig(form="paper"), t_end_s=100.0)
    peak_true = max(abs(tf[0]) for _, tf, _ in rows)
    peak_est = max(abs(est.f_hat[0]) for _, _, est in rows)
    assert peak_true > 1.5
    assert peak_est < 1e-5  # ~8e-8 per N of fault: the printed form estimates nothing


def test_motor_lag_removes_a_phantom_fault() -> None:
    # A brisk 3 s circle, no fault: without the lag model the commands lead the body by 20 ms.
    run = {"t_start_s": 60.0, "t_end_s": 70.0, "circle_radius_m": 2.0, "circle_period_s": 3.0}
    with_lag = _run("none:0", **run)
    without = _run("none:0", ObserverConfig(motor_lag=False), **run)
    peak = [[max(abs(est.f_hat[i]) for t, _, est in r if t > 61.0) for i in range(4)]
            for r in (with_lag, without)]
    assert all(peak[0][i] < 0.25 * peak[1][i] for i in range(4))
    assert peak[0][0] < 0.01
    assert not any(est.any_detected for _, _, est in with_lag)


# ------------------------------------------------------------------ noise (§5.1.3)
def test_altitude_noise_rmse_with_low_bandwidth() -> None:
    rows = _run("thrust:50", ObserverConfig(omega_b_thrust_rad_s=3.0), t_end_s=120.0, z_noise_power=1e-4)
    assert _rmse(rows) <= 0.2


def test_no_false_detection_over_300s_noisy_flight() -> None:
    rows = _run("none:0", ObserverConfig(omega_b_thrust_rad_s=3.0), t_start_s=0.0, t_end_s=300.0,
                z_noise_power=1e-4, physics_hz=125, control_hz=125, sample_hz=125)
    assert not [t for t, _, est in rows if est.new_detections]
    assert not any(est.any_detected for _, _, est in rows)


def test_actuator_disturbance_needs_its_configured_threshold() -> None:
    # Fig. 14's case: thrust disturbance P = 1e-3 (std 0.32 N at 125 Hz). Its residual is a
    # smooth random walk at the detection observer's bandwidth (std sqrt(P/(4θ³))/m = 0.039 m),
    # invisible to the first-difference noise estimate, so the noise-free threshold (1 cm) alarms
    # falsely; the configured disturbance scales the threshold to 7σ = 0.27 m and the real fault
    # is still found within 3 s.
    run = {"t_start_s": 0.0, "t_end_s": 100.0, "actuator_noise_power": 1e-3, "actuator_noise_sample_s": 0.008,
           "physics_hz": 125, "control_hz": 125, "sample_hz": 125}
    noisy = DetectionConfig(thrust_disturbance_psd_n2_s=1e-3)
    obs = ObserverConfig(omega_b_thrust_rad_s=3.0)
    naive = [t for t, _, est in _run_det("thrust:50", obs, DetectionConfig(), run) if est.new_detections]
    assert naive and naive[0] < T_ON, "the noise-free threshold should alarm before the fault"
    rows = _run_det("thrust:50", obs, noisy, run)
    det = [t for t, _, est in rows if est.new_detections]
    assert det and det[0] >= T_ON and det[0] - T_ON <= 3.0
    assert rows[-1][2].thresholds[0] == pytest.approx(7 * math.sqrt(1e-3 / (4 * 0.55 ** 3)), rel=0.02)
    assert _rmse(rows) <= 0.2


def _run_det(fault_key: str, ocfg: ObserverConfig, dcfg: DetectionConfig, run: dict[str, float]) -> list[Row]:
    fault = thrust_sine(2.0, float(fault_key.split(":")[1]))
    bank = ObserverBank(PROFILE, ocfg, dcfg)
    return [(s.t_s, tf, bank.step(s)) for s, tf in Plant(PROFILE, fault).run(PlantRun(**run))]  # type: ignore[arg-type]


# ------------------------------------------------------------------ scenario 2 / isolation
def test_rotor2_offset_isolated_with_amplitude() -> None:
    rows = _run("rotor:2", t_end_s=105.0)
    late = [est for t, _, est in rows if t >= T_ON + 5.0]
    amp = [max(abs(e.rotor_omega_sq_offset[i]) for e in late) for i in range(4)]
    assert amp[1] == pytest.approx(2000.0, rel=0.05)
    for i in (0, 2, 3):
        assert amp[i] < 0.01 * amp[1]
    iso = [e.isolation for e in late if e.isolation is not None]
    assert iso and {i.rotor for i in iso} == {2}
    assert late[-1].isolation is not None and late[-1].isolation.magnitude == pytest.approx(2000.0, rel=0.05)
    reports = [e.isolation for _, _, e in rows if e.isolation_changed]
    assert len(reports) == 2 and all(r is not None and r.rotor == 2 for r in reports)
    assert reports[-1] is not None and reports[-1].magnitude == pytest.approx(2000.0, rel=0.05)


def test_effectiveness_of_a_constant_rotor_loss() -> None:
    bank = ObserverBank(PROFILE)
    h = PROFILE.hover_omega_sq_rad2_s2
    loss = -0.2 * h

    def fault(t: float) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
        return (0.0, 0.0, 0.0, 0.0), ((0.0, loss, 0.0, 0.0) if t >= 71.0 else (0.0, 0.0, 0.0, 0.0))

    est = None
    for s, _ in Plant(PROFILE, fault).run(PlantRun(t_end_s=76.0)):
        est = bank.step(s)
    assert est is not None
    # At the operating point: the controller commands rotor 2 harder, so the effectiveness is
    # (ω²_cmd + Δ)/ω²_cmd with the larger ω²_cmd (true: ω²_eff / ω²_healthy).
    w2 = est.omega_sq_model[1]
    assert est.effectiveness[1] == pytest.approx((w2 + loss) / w2, abs=0.005)
    assert est.effectiveness[1] < 0.85
    assert all(e == pytest.approx(1.0, abs=0.01) for i, e in enumerate(est.effectiveness) if i != 1)


# ------------------------------------------------------------------ timing, freeze, reset
def _hover_sample(t_ms: int, z: float = 10.0, vz: float = 0.0, on_ground: bool | None = None,
                  w_scale: float = 1.0) -> Sample:
    h = PROFILE.hover_omega_sq_rad2_s2 * w_scale
    return Sample.from_outputs(t_ms, (0.0, 0.0, z), (0.0, 0.0, vz), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                               (h, h, h, h), PROFILE.mixer(), on_ground=on_ground)


def test_variable_sample_intervals() -> None:
    # Drop samples pseudo-randomly (intervals 8–40 ms): the estimate stays as good.
    import random

    rng = random.Random(3)
    bank = ObserverBank(PROFILE)
    rows = []
    for s, tf in Plant(PROFILE, thrust_sine(2.0, 50.0)).run(PlantRun(t_end_s=100.0, sample_hz=125)):
        if rng.random() < 0.5 and s.t_boot_ms % 40:
            continue
        rows.append((s.t_s, tf, bank.step(s)))
    assert _rmse(rows) <= 0.05


def test_ground_contact_freezes_the_estimator() -> None:
    bank = ObserverBank(PROFILE)
    for k in range(50):
        bank.step(_hover_sample(k * 10))
    # Idle rotors on the ground: the model expects free fall; the ground holds it. Not a fault.
    est = None
    for k in range(50, 300):
        est = bank.step(_hover_sample(k * 10, z=0.0, on_ground=True, w_scale=0.1))
    assert est is not None and est.frozen and max(abs(v) for v in est.f_hat) < 1e-9
    for k in range(300, 320):  # spin up on the ground, then lift off
        bank.step(_hover_sample(k * 10, z=0.0, on_ground=True))
    for k in range(320, 400):
        est = bank.step(_hover_sample(k * 10))
    assert est is not None and not est.frozen and max(abs(v) for v in est.f_hat) < 1e-4
    assert not est.any_detected


def _landing(bank: ObserverBank, landing: bool, on_ground_lag_s: float) -> list[Estimate]:
    """Descend at 0.5 m/s from 3 m onto z = 0 (touchdown at 6 s), then sit on the ground with
    the rotors still at 80 % of hover thrust while ``on_ground`` stays False for
    ``on_ground_lag_s`` (a lagging land detector): the ground's reaction, 0.2 m g ≈ 2 N, is what
    a naive estimator takes for a thrust fault."""
    m, g = PROFILE.mass_kg, PROFILE.gravity_m_s2
    kv, b = PROFILE.linear_drag_n_s_m[2], PROFILE.thrust_coeff_n_s2
    t_touch_ms = 6000
    out = []
    for k in range(1000):
        t_ms = k * 10
        airborne = t_ms < t_touch_ms
        z = 3.0 - 0.5 * t_ms / 1000.0 if airborne else 0.0
        vz = -0.5 if airborne else 0.0
        u_t = m * g + kv * vz if airborne else 0.8 * m * g  # steady descent: no fault
        w = u_t / (4.0 * b)
        on_ground = None if airborne else t_ms >= t_touch_ms + 1000.0 * on_ground_lag_s
        s = Sample.from_outputs(t_ms, (0.0, 0.0, z), (0.0, 0.0, vz), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                (w, w, w, w), PROFILE.mixer(), on_ground=on_ground, armed=True)
        out.append(bank.step(s, landing=landing))
    return out


def test_touchdown_reaction_is_not_a_fault() -> None:
    # The fatal run: the landed flag comes 0.34 s after the contact; an unguarded estimator takes
    # f̂_T to ~3.5 N in that time and keeps it (it would be streamed as compensation).
    naive = _landing(ObserverBank(PROFILE), landing=False, on_ground_lag_s=10.0)
    assert max(e.f_hat[0] for e in naive) > 1.0  # what an unguarded estimator makes of the ground
    for landing, lag in ((True, 0.34), (True, 10.0), (False, 0.34)):
        # landing=True: the physical detector (descended, then stopped / at ground level);
        # landing=False: only the lagging on_ground flag, then f̂ is rolled back 0.5 s.
        rows = _landing(ObserverBank(PROFILE), landing=landing, on_ground_lag_s=lag)
        after = rows[600:]
        assert abs(rows[-1].f_hat[0]) < 0.05, (landing, lag, rows[-1].f_hat)
        assert all(e.frozen for e in rows[-300:])
        if landing:
            assert max(abs(e.f_hat[0]) for e in after) < 0.05
            assert not any(e.new_detections for e in rows)


def test_contact_rollback_reaches_back_its_whole_time_at_any_sample_rate() -> None:
    # 1 kHz and a 1.5 s rollback: 1500 samples back. A 1 N thrust deficit from 1.0 s, contact at
    # 2.2 s: the rollback restores f̂ from before the fault (1.2 s later it is most of -1 N).
    rate_hz, rollback_s, t_fault_s, t_contact_s = 1000, 1.5, 1.0, 2.2
    bank = ObserverBank(PROFILE, ObserverConfig(contact_rollback_s=rollback_s))
    h = PROFILE.hover_omega_sq_rad2_s2
    f_at: dict[int, float] = {}
    k_contact = int(t_contact_s * rate_hz)
    longest = 0
    for k in range(k_contact + 1):
        t_ms = k * 1000 // rate_hz
        scale = 1.0 + 1.0 / PROFILE.weight_n if t_ms >= t_fault_s * 1e3 else 1.0
        s = Sample.from_outputs(t_ms, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                (h * scale,) * 4, PROFILE.mixer(), on_ground=True if k == k_contact else None)
        est = bank.step(s)
        f_at[k] = est.f_hat[0]
        longest = max(longest, len(bank._history))
    assert est.frozen
    assert f_at[k_contact - 1] < -0.5  # the fault's estimate just before the contact
    k_target = k_contact - int(rollback_s * rate_hz)
    assert abs(f_at[k_target]) < 1e-6
    assert est.f_hat[0] == f_at[k_target]
    # the history is bounded by time, not by a sample count
    assert longest <= 2 * rollback_s * rate_hz + 2


def test_freeze_on_request_and_gap_keep_the_estimate() -> None:
    bank = ObserverBank(PROFILE)
    # Sustained 1 N thrust deficit: commands ask 1 N more than what keeps the hover.
    for k in range(300):
        bank.step(_hover_sample(k * 10, w_scale=1.0 + 1.0 / PROFILE.weight_n))
    f_before = bank.step(_hover_sample(3000, w_scale=1.0 + 1.0 / PROFILE.weight_n)).f_hat[0]
    assert f_before == pytest.approx(-1.0, abs=0.01)
    est = bank.step(_hover_sample(3010, z=50.0), freeze=True)
    assert est.frozen and est.f_hat[0] == f_before
    est = bank.step(_hover_sample(4000, w_scale=1.0 + 1.0 / PROFILE.weight_n))  # 1 s gap: re-init
    assert est.f_hat[0] == f_before
    bank.reset()
    assert bank.step(_hover_sample(5000)).f_hat == (0.0, 0.0, 0.0, 0.0)


def test_out_of_order_sample_is_dropped_and_counted() -> None:
    bank = ObserverBank(PROFILE)
    bank.step(_hover_sample(100))
    e1 = bank.step(_hover_sample(110))
    assert bank.step(_hover_sample(105)) is e1
    assert bank.step(_hover_sample(110)) is e1
    assert bank.dropped == 2


def test_null_observer() -> None:
    est = NoFaultObserver(PROFILE).step(_hover_sample(0))
    assert est.f_hat == (0.0, 0.0, 0.0, 0.0) and est.effectiveness == (1.0,) * 4
    assert not est.any_detected and est.isolation is None


def every_path_run() -> list[tuple[Sample, bool, bool]]:
    """Samples that take every path of ObserverBank.step: warm-up, detection, isolation, a
    freeze, a gap, jittery intervals, ground contact and a landing; (sample, freeze, landing)."""
    import random

    rng = random.Random(7)
    out: list[tuple[Sample, bool, bool]] = []
    for s, _ in Plant(PROFILE, rotor_sine(2, 2000.0, 2 * math.pi / 5.0, t_on_s=72.0)).run(
            PlantRun(t_end_s=82.0, sample_hz=125)):
        if rng.random() < 0.2 and s.t_boot_ms % 40:
            continue  # irregular intervals
        if 78_000 <= s.t_boot_ms < 78_700:
            continue  # a 0.7 s gap: re-initialisation
        out.append((s, 76_000 <= s.t_boot_ms < 76_300, False))
    t0 = out[-1][0].t_boot_ms
    out += [(bank_s, False, True) for bank_s in (
        _hover_sample(t0 + 10 * k, z=max(0.0, 1.0 - 0.005 * k), vz=-0.5 if k < 200 else 0.0,
                      on_ground=True if k > 260 else None) for k in range(1, 300))]
    return out


@pytest.mark.parametrize("cfg", [ObserverConfig(),
                                 ObserverConfig(motor_lag_on="omega_sq", command_hold="zoh")])
def test_compiled_kernel_matches_plain_python(cfg: ObserverConfig) -> None:
    # The observers' arithmetic is one kernel, compiled by numba when it is there; without it
    # the same function runs as plain Python. Both must give the same estimates (the replays
    # of the shared logs are byte-identical); within 1e-12 is the contract, exact is expected.
    jit, plain = ObserverBank(PROFILE, cfg), ObserverBank(PROFILE, cfg, jit=False)
    assert jit.jit and not plain.jit
    worst, paths = 0.0, set()
    for s, freeze, landing in every_path_run():
        a, b = jit.step(s, freeze, landing), plain.step(s, freeze, landing)
        paths.add((a.frozen, bool(a.new_detections), a.isolation is not None))
        assert (a.detected, a.new_detections, a.isolation, a.isolation_changed, a.frozen) == (
            b.detected, b.new_detections, b.isolation, b.isolation_changed, b.frozen)
        for x, y in ((a.f_hat, b.f_hat), (a.residuals, b.residuals), (a.thresholds, b.thresholds),
                     (a.rotor_omega_sq_offset, b.rotor_omega_sq_offset), (a.effectiveness, b.effectiveness),
                     (a.u_model, b.u_model), (a.omega_sq_model, b.omega_sq_model)):
            for u, v in zip(x, y, strict=True):
                assert type(u) is float and type(v) is float
                worst = max(worst, abs(u - v) / max(1.0, abs(v)))
    assert worst <= 1e-12, worst
    # the run did go through the frozen, detecting and isolating paths
    assert {p[0] for p in paths} == {True, False} and any(p[1] for p in paths) and any(p[2] for p in paths)


@pytest.mark.skipif(not JIT_ACTIVE, reason="the compiled kernel needs numba")
def test_the_kernel_is_declared_for_the_types_the_bank_passes() -> None:
    # The declared signature is what the ahead-of-time module exports and what compile_kernel
    # (mavftc-compile, at install) compiles: a call of other types would miss the first and
    # compile a second specialization at the first sample of the first process after install
    # (seconds, in a live loop).
    import numba
    from numba.core import sigutils

    kernel = kernel_of(thau.observer_step)
    assert kernel is not None and kernel.aot is not None
    declared = tuple(sigutils.normalize_signature(kernel.aot)[0])
    assert compile_kernel()
    bank = ObserverBank(PROFILE)
    passed: set[tuple[object, ...]] = set()
    native = bank._kernel

    def recording(*args: object) -> None:
        passed.add(tuple(numba.typeof(a) for a in args))
        native(*args)

    bank._kernel = recording
    for s, freeze, landing in every_path_run():
        bank.step(s, freeze, landing)
    assert passed == {declared}


def _jittery_run(bank: ObserverBank) -> list[Estimate]:
    """A hover whose intervals are 8–12 ms, through ``bank``."""
    out, t_ms = [], 1000
    for k in range(200):
        t_ms += 8 + (k * 7) % 5
        out.append(bank.step(_hover_sample(t_ms, z=1.0 + 0.01 * math.sin(0.1 * k), vz=0.0)))
    return out


def test_discretisation_store_gives_the_computed_bits(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    # The store holds the computed coefficients: a bank reading them estimates bit for bit what
    # a bank computing them does, and once stored nothing is discretised again.
    computed = _jittery_run(ObserverBank(PROFILE, store_root=None))
    assert _jittery_run(ObserverBank(PROFILE, store_root=tmp_path)) == computed
    files = sorted(p.name for p in tmp_path.glob("*/*.f8"))
    assert files == sorted(f"{ms * 1000}.f8" for ms in range(8, 13))

    def no_expm(*args: object) -> None:
        raise AssertionError("discretised although stored")

    monkeypatch.setattr(observers, "foh_matrices", no_expm)
    assert _jittery_run(ObserverBank(PROFILE, store_root=tmp_path)) == computed
    # another configuration is another store
    other = ObserverConfig(omega_b_thrust_rad_s=5.0)
    with pytest.raises(AssertionError, match="discretised"):
        _jittery_run(ObserverBank(PROFILE, other, store_root=tmp_path))


def test_discretisation_store_recomputes_a_cut_file(tmp_path: Path) -> None:
    computed = _jittery_run(ObserverBank(PROFILE, store_root=None))
    _jittery_run(ObserverBank(PROFILE, store_root=tmp_path))
    cut = next(tmp_path.glob("*/10000.f8"))
    cut.write_bytes(cut.read_bytes()[:-1])
    assert _jittery_run(ObserverBank(PROFILE, store_root=tmp_path)) == computed
    assert cut.stat().st_size == thau.C_SIZE * 8  # rewritten whole


def test_discretisation_store_keeps_at_most_its_limit(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    # A jittery clock makes new intervals without end: the store stops growing at its limit,
    # counted with what earlier processes stored, and past it computes the same bits unsaved.
    limit = 3
    monkeypatch.setattr(observers, "MAX_STORED_INTERVALS", limit)
    computed = _jittery_run(ObserverBank(PROFILE, store_root=None))  # 5 intervals: 8..12 ms
    assert _jittery_run(ObserverBank(PROFILE, store_root=tmp_path)) == computed
    stored = sorted(tmp_path.glob("*/*.f8"))
    assert len(stored) == limit
    # a later store counts what is there: nothing more is saved, what is stored is still read
    monkeypatch.setattr(observers, "MAX_STORED_INTERVALS", limit + 1)
    bank = ObserverBank(PROFILE, store_root=tmp_path)
    assert bank._store is not None and bank._store.stored == limit
    assert _jittery_run(bank) == computed
    assert len(list(tmp_path.glob("*/*.f8"))) == limit + 1
    monkeypatch.setattr(observers, "MAX_STORED_INTERVALS", limit)
    for p in stored:
        p.unlink()  # one left: a store opened over fewer fills up to the limit again
    assert _jittery_run(ObserverBank(PROFILE, store_root=tmp_path)) == computed
    assert len(list(tmp_path.glob("*/*.f8"))) == limit


_STORE_PROCESS = """
import json, sys
from pathlib import Path
from companion.model.vehicle import load_profile
from companion.observers import ObserverBank, preload_discretisation
from companion.samples import Sample
profile = load_profile("pelican")
bank = ObserverBank(profile, jit=False, store_root=Path(sys.argv[1]))
if sys.argv[2:] == ["live"]:
    preload_discretisation()
h = profile.hover_omega_sq_rad2_s2
f = None
for k in range(60):
    s = Sample.from_outputs(1000 + 10 * k + k % 2, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                            (0.0, 0.0, 0.0), (h, h, 1.01 * h, h), profile.mixer())
    f = bank.step(s).f_hat
print(json.dumps({"scipy": "scipy" in sys.modules, "f_hat": f}))
"""


def test_a_process_with_the_intervals_stored_does_not_import_scipy(tmp_path: Path) -> None:
    # What the store is for: scipy's import (~0.13 CPU s) only in the process that discretises.
    def run(*how: str) -> dict[str, object]:
        r = subprocess.run([sys.executable, "-c", _STORE_PROCESS, str(tmp_path), *how], capture_output=True,
                           text=True, check=True, timeout=120)
        return dict(json.loads(r.stdout))

    first, second = run(), run()
    assert first["scipy"] is True and second["scipy"] is False
    assert first["f_hat"] == second["f_hat"]
    # a live loop imports it at start whatever the store holds (never in flight)
    assert run("live") == first
