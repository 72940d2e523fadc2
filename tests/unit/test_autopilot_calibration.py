"""Thrust-scale calibration from a steady hover."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.calibration import HoverCalibrationConfig, ThrustScaleCalibrator, apply_thrust_scale
from companion.model.vehicle import load_profile
from companion.samples import Sample


def hover_samples(true_scale: float, seconds: float, rate_hz: float = 50.0, tilt_rad: float = 0.05,
                  noise: float = 0.0, vz_m_s: float = 0.0, t0_ms: int = 0, seed: int = 1) -> list[Sample]:
    """The model's U_T is what the profile predicts; the vehicle really makes true_scale × U_T."""
    prof = load_profile("ardupilot_quad")
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(seconds * rate_hz)):
        t_ms = t0_ms + int(k * 1000 / rate_hz)
        phi = tilt_rad * math.sin(0.5 * k / rate_hz)
        u_t = prof.weight_n / (math.cos(phi) * true_scale) * (1.0 + noise * rng.standard_normal())
        out.append(Sample(t_ms, (0.0, 0.0, 10.0), (0.1, 0.0, vz_m_s), (phi, 0.0, 0.0), (0.0, 0.0, 0.0),
                          (u_t / (4 * prof.thrust_coeff_n_s2),) * 4, (u_t, 0.0, 0.0, 0.0),
                          on_ground=False, armed=True))
    return out


def run(cal: ThrustScaleCalibrator, samples: list[Sample]) -> list:
    return [r for s in samples if (r := cal.update(s)) is not None]


def test_scale_from_a_hover() -> None:
    cal = ThrustScaleCalibrator(load_profile("ardupilot_quad"))
    res = run(cal, hover_samples(0.8, 12.0, noise=0.01))
    assert res and res[0].accepted and res[0].segment_s == pytest.approx(10.0, abs=0.05)
    assert res[0].scale == pytest.approx(0.8, rel=0.005)
    assert 0.0 < res[0].residual_std < 0.02
    assert cal.best is not None and cal.best.scale == pytest.approx(0.8, rel=0.005)
    ev = res[0].as_event()
    assert set(ev) >= {"scale", "segment_s", "residual_std", "accepted"}


def test_short_noisy_or_moving_segments_rejected() -> None:
    prof = load_profile("ardupilot_quad")
    cal = ThrustScaleCalibrator(prof)
    assert run(cal, hover_samples(1.0, 2.0)) == []  # too short (closed by EOF: never judged)
    noisy = run(ThrustScaleCalibrator(prof), hover_samples(1.0, 11.0, noise=0.2))
    assert noisy and not noisy[0].accepted and "residual std" in noisy[0].reason
    climbing = run(ThrustScaleCalibrator(prof), hover_samples(1.0, 11.0, vz_m_s=0.5))
    assert climbing == []  # vertical speed: never steady
    odd = run(ThrustScaleCalibrator(prof), hover_samples(0.3, 11.0))
    assert odd and not odd[0].accepted and "check the profile" in odd[0].reason


def test_a_suspected_fault_discards_the_segment() -> None:
    cal = ThrustScaleCalibrator(load_profile("ardupilot_quad"), HoverCalibrationConfig(min_segment_s=3.0))
    samples = hover_samples(1.0, 8.0)
    out = [cal.update(s, fault_suspected=5000 <= s.t_boot_ms < 6000) for s in samples]
    # The 5 s before the detection are discarded too (the fault began before it was detected),
    # and the 2 s after it are too short.
    assert [r for r in out if r is not None] == []
    assert cal.best is None


def test_apply_thrust_scale() -> None:
    prof = load_profile("ardupilot_quad")
    p2 = apply_thrust_scale(prof, 0.8)
    pwm = 1590.7
    t1 = prof.thrust_coeff_n_s2 * prof.pwm_to_omega_sq(pwm)
    t2 = p2.thrust_coeff_n_s2 * p2.pwm_to_omega_sq(pwm)
    assert t2 == pytest.approx(0.8 * t1)
    with pytest.raises(ValueError):
        apply_thrust_scale(prof, 0.0)


def test_asymmetric_hover_is_not_calibrated() -> None:
    """An autopilot holding a hover around a weak rotor commands that rotor harder: the scale it
    would give is the fault's, so such a segment is not steady for the calibrator."""
    prof = load_profile("ardupilot_quad")
    samples = hover_samples(0.9, 12.0)
    w = samples[0].omega_sq_cmd_rad2_s2[0]
    skewed = [Sample(s.t_boot_ms, s.position_m, s.velocity_m_s, s.euler_rad, s.rates_rad_s,
                     (1.4 * w, 0.6 * w, w, w), s.u_cmd, on_ground=False, armed=True) for s in samples]
    cal = ThrustScaleCalibrator(prof)
    assert run(cal, skewed) == [] and cal.best is None
    assert run(ThrustScaleCalibrator(prof), samples)[0].accepted
