"""Vehicle profile, mixer and the strict config loader (shared by sitl and companion); the frames
have tests/unit/test_frames.py."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model.config import ConfigError, from_mapping, read_toml
from companion.model.mixer import Mixer
from companion.model.vehicle import PROFILE_DIR, PwmMap, VehicleProfile, load_profile, profile_from_mapping

PELICAN = load_profile("pelican")


def test_pelican_hover_equilibrium() -> None:
    p = PELICAN
    assert p.hover_omega_sq_rad2_s2 == pytest.approx(p.mass_kg * p.gravity_m_s2 / (4 * p.thrust_coeff_n_s2))
    u = p.mixer().forward([p.hover_omega_sq_rad2_s2] * 4)
    assert u[0] == pytest.approx(p.weight_n)
    assert u[1:] == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert p.omega_sq_to_pwm(p.hover_omega_sq_rad2_s2) == pytest.approx(1500.0)
    assert p.max_tolerable_thrust_fault_n == pytest.approx(9.81)


def test_mixer_rows_follow_eq4_numbering() -> None:
    """Eq. 4 (with the arm length): U_phi ∝ w4² - w2², U_theta ∝ w3² - w1², U_psi ∝ w1²+w3²-w2²-w4²."""
    m = PELICAN.mixer()
    b, d, l_m = PELICAN.thrust_coeff_n_s2, PELICAN.drag_coeff_n_m_s2, 0.21
    w = [100.0, 200.0, 300.0, 400.0]
    u = m.forward(w)
    assert u[0] == pytest.approx(b * sum(w))
    assert u[1] == pytest.approx(l_m * b * (w[3] - w[1]))
    assert u[2] == pytest.approx(l_m * b * (w[2] - w[0]))
    assert u[3] == pytest.approx(d * (w[0] + w[2] - w[1] - w[3]))


@given(st.tuples(st.floats(5.0, 15.0), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.02, 0.02)))
@settings(max_examples=200, deadline=None)
def test_mixer_inverse_round_trip(u: tuple[float, float, float, float]) -> None:
    m = PELICAN.mixer()
    back = m.forward(m.inverse_unclipped(u))
    assert back == pytest.approx(u, rel=1e-9, abs=1e-12)


def test_mixer_unsaturated_allocation_is_exact() -> None:
    m = PELICAN.mixer()
    r = m.allocate((9.81, 0.05, -0.05, 0.005))
    assert not r.saturated
    assert m.forward(r.omega_sq_cmd) == pytest.approx((9.81, 0.05, -0.05, 0.005))


def test_mixer_saturation_keeps_roll_pitch_then_yaw_and_reports() -> None:
    m = PELICAN.mixer()
    # Near full thrust with a roll demand: thrust must give way, roll/pitch must not.
    r = m.allocate((19.0, 0.5, 0.2, 0.05))
    assert r.saturated
    assert all(m.omega_sq_min - 1e-6 <= w <= m.omega_sq_max + 1e-6 for w in r.omega_sq_cmd)
    u = m.forward(r.omega_sq_cmd)
    assert u[1] == pytest.approx(0.5) and u[2] == pytest.approx(0.2)
    assert r.roll_pitch_scale == 1.0 and r.yaw_scale == 1.0
    assert r.thrust_error_n < 0.0
    assert u[0] == pytest.approx(19.0 + r.thrust_error_n)
    # An impossible roll demand is scaled to the full span of rotors 2/4; yaw still fits
    # (rotors 1/3 sit mid-range) and is kept; collective thrust gives way.
    r2 = m.allocate((9.81, 5.0, 0.0, 0.05))
    assert r2.saturated and r2.roll_pitch_scale < 1.0 and r2.yaw_scale == 1.0
    u2 = m.forward(r2.omega_sq_cmd)
    assert u2[1] == pytest.approx(5.0 * r2.roll_pitch_scale, rel=1e-6)
    assert u2[3] == pytest.approx(0.05, rel=1e-6)
    # With roll using the whole span, a yaw demand that needs more than the span is cut.
    r3 = m.allocate((9.81, 5.0, 0.0, 0.2))
    assert r3.yaw_scale < 1.0
    assert m.forward(r3.omega_sq_cmd)[1] == pytest.approx(5.0 * r3.roll_pitch_scale, rel=1e-6)


def test_mixer_effectiveness_commands_weak_rotor_harder() -> None:
    eff = (1.0, 0.8, 1.0, 1.0)
    m = PELICAN.mixer(eff)
    healthy = PELICAN.mixer()
    u = (9.81, 0.0, 0.0, 0.0)
    w = m.allocate(u).omega_sq_cmd
    delivered = [w[i] * eff[i] for i in range(4)]
    assert healthy.forward(delivered) == pytest.approx(u, abs=1e-9)
    assert w[1] == pytest.approx(delivered[1] / 0.8)
    with pytest.raises(ValueError, match="effectiveness has 3 entries"):
        Mixer(PELICAN, (1.0, 1.0, 1.0))


def test_x_frame_profile_shares_the_mixer() -> None:
    a = 0.2 / math.sqrt(2)
    rotors = [
        {"number": 1, "x_m": a, "y_m": -a, "direction": "ccw"},
        {"number": 2, "x_m": -a, "y_m": a, "direction": "ccw"},
        {"number": 3, "x_m": a, "y_m": a, "direction": "cw"},
        {"number": 4, "x_m": -a, "y_m": -a, "direction": "cw"},
    ]
    data = {k: v for k, v in read_toml(PROFILE_DIR / "pelican.toml").items()}
    data["name"], data["rotors"] = "xquad", rotors
    p = profile_from_mapping(data)
    m = p.mixer()
    u = (9.0, 0.02, -0.03, 0.001)
    assert m.forward(m.inverse_unclipped(u)) == pytest.approx(u)
    assert p.arm_length_m == pytest.approx(0.2)


def test_pwm_map_expo_round_trip() -> None:
    ap = PwmMap(min_us=1000, max_us=2000, spin_min=0.15, spin_max=0.95, thrust_expo=0.65)
    for pwm in (1150.0, 1300.0, 1590.7, 1800.0, 1950.0):
        assert ap.thrust_fraction_to_pwm(ap.pwm_to_thrust_fraction(pwm)) == pytest.approx(pwm)
    c = (1590.7 - 1150) / 800
    assert ap.pwm_to_thrust_fraction(1590.7) == pytest.approx(0.35 * c + 0.65 * c * c)
    assert ap.pwm_to_thrust_fraction(900.0) == 0.0


def test_bad_profile_errors_name_the_field() -> None:
    data = read_toml(PROFILE_DIR / "pelican.toml")
    with pytest.raises(ConfigError, match=r"^mass_kg: must be > 0"):
        profile_from_mapping({**data, "mass_kg": -1.0})
    with pytest.raises(ConfigError, match=r"^masss_kg: unknown key"):
        profile_from_mapping({**data, "masss_kg": 1.0})
    with pytest.raises(ConfigError, match=r"^thrust_coeff_n_s2: must be a number"):
        profile_from_mapping({**data, "thrust_coeff_n_s2": "big"})
    with pytest.raises(ConfigError, match=r"^rotors\[1\]\.direction: must be one of"):
        bad = [dict(r) for r in data["rotors"]]
        bad[1]["direction"] = "sideways"
        profile_from_mapping({**data, "rotors": bad})
    with pytest.raises(ConfigError, match=r"^rotors: rotor numbers must be 1..4"):
        bad = [dict(r) for r in data["rotors"]]
        bad[3]["number"] = 5
        profile_from_mapping({**data, "rotors": bad})
    with pytest.raises(ConfigError, match=r"^vehicle: no profile named 'nope'"):
        load_profile("nope")


@dataclasses.dataclass(frozen=True)
class Inner:
    rate_hz: int


@dataclasses.dataclass(frozen=True)
class Outer:
    inner: Inner
    name: str = "x"


def test_from_mapping_nested_prefix_and_missing() -> None:
    assert from_mapping(Outer, {"inner": {"rate_hz": 5}}).inner.rate_hz == 5
    with pytest.raises(ConfigError, match=r"^cfg\.inner\.rate_hz: must be an integer"):
        from_mapping(Outer, {"inner": {"rate_hz": 5.5}}, "cfg")
    with pytest.raises(ConfigError, match=r"^inner: missing required key"):
        from_mapping(Outer, {})
    assert isinstance(ConfigError("a", "b"), ValueError)


def test_profile_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        PELICAN.mass_kg = 2.0  # type: ignore[misc]
    assert isinstance(PELICAN, VehicleProfile)


@pytest.mark.parametrize(
    ("name", "hover_pwm_us", "roll_rotor", "yaw_positive_frd"),
    [
        # ArduPilot quad: hover 1590.7 µs on all motors (manifest); motor 2 (left) rolls right...
        ("ardupilot_quad", 1590.7, 2, (1, 2)),
        # PX4 SIH: hover command 0.4903 -> 1490.3 µs; CCW motors 1 and 2 yaw +z (FRD).
        ("px4_sih_quadx", 1490.3, 3, (1, 2)),
    ],
)
def test_autopilot_profiles_match_their_simulators(
    name: str, hover_pwm_us: float, roll_rotor: int, yaw_positive_frd: tuple[int, int]
) -> None:
    p = load_profile(name)
    assert p.omega_sq_to_pwm(p.hover_omega_sq_rad2_s2) == pytest.approx(hover_pwm_us, abs=0.5)
    m = p.mixer()
    # More thrust on a left rotor (FLU +y) gives positive roll (FRD roll is the same axis).
    w = [p.hover_omega_sq_rad2_s2] * 4
    w[roll_rotor - 1] *= 1.1
    assert m.forward(w)[1] > 0.0
    # CCW rotors yaw the body clockwise seen from above: FRD yaw = -FLU yaw > 0.
    for k in yaw_positive_frd:
        w = [p.hover_omega_sq_rad2_s2] * 4
        w[k - 1] *= 1.1
        assert -m.forward(w)[3] > 0.0
