"""Severity classification: bounds file, caps, envelope, hysteresis, sticky PARKING."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from companion.bounds import load_bounds, torque_authority_n_m
from companion.model.config import ConfigError
from companion.model.vehicle import load_profile
from companion.severity import Channel, FixedSeverity, LevelBounds, Severity, SeverityClassifier

PROFILE = load_profile("pelican")
SETTINGS = load_bounds("pelican", PROFILE)
Z4 = (0.0, 0.0, 0.0, 0.0)


def _feed(clf: SeverityClassifier, f_of_t, t0: float, t1: float, rate_hz: float = 50.0,
          rotor_of_t=None) -> list[tuple[float, Severity]]:
    out = []
    n = int(round((t1 - t0) * rate_hz))
    for k in range(n):
        t = t0 + k / rate_hz
        rot = rotor_of_t(t) if rotor_of_t else (0.0,) * 4
        st = clf.update(t, (f_of_t(t), 0.0, 0.0, 0.0), rot)
        out.append((t, st.level))
    return out


def test_table1_bounds_capped_by_the_airframe() -> None:
    sev = SETTINGS.severity
    assert (sev.thrust_n.na, sev.thrust_n.pfta) == (3.0, 6.0)
    assert sev.thrust_n.afta == pytest.approx(PROFILE.max_tolerable_thrust_fault_n) == pytest.approx(9.81)
    assert any("thrust" in note for note in SETTINGS.caps_applied)
    roll_auth = torque_authority_n_m(PROFILE)[0]
    assert roll_auth == pytest.approx(0.978, abs=0.002)
    assert sev.roll_n_m.afta == pytest.approx(0.9 * roll_auth)
    assert sev.rotor_rad2_s2.pfta == pytest.approx(0.2 * PROFILE.hover_omega_sq_rad2_s2)


def test_shipped_noisy_bounds_differ_from_pelican_only_in_the_noise_tuning() -> None:
    noisy = load_bounds("pelican_noisy", PROFILE)
    assert noisy.observer.omega_b_thrust_rad_s == 3.0
    assert noisy.detection.thrust_disturbance_psd_n2_s == 1e-3
    assert noisy.severity == SETTINGS.severity and noisy.supervisor == SETTINGS.supervisor
    assert noisy.isolation == SETTINGS.isolation
    assert replace(noisy.observer, omega_b_thrust_rad_s=10.0) == SETTINGS.observer
    assert replace(noisy.detection, thrust_disturbance_psd_n2_s=0.0) == SETTINGS.detection


def test_bounds_file_errors_name_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "b.toml"
    bad.write_text('[severity]\nthrust_n = { na = 3.0, pfta = 6.0, afta = 10.0 }\nwindow = 3\n')
    with pytest.raises(ConfigError, match="severity.window"):
        load_bounds(bad, PROFILE)
    bad.write_text('profile = "x500"\n[severity]\nthrust_n = { na = 3.0, pfta = 6.0, afta = 10.0 }\n')
    with pytest.raises(ConfigError, match="profile"):
        load_bounds(bad, PROFILE)
    bad.write_text('[severity]\nthrust_n = { na = 7.0, pfta = 6.0, afta = 10.0 }\n')
    with pytest.raises(ConfigError, match="severity.thrust_n"):
        load_bounds(bad, PROFILE)
    with pytest.raises(ConfigError, match="no bounds file"):
        load_bounds("nonesuch", PROFILE)


def test_level_bounds_classify() -> None:
    b = LevelBounds(3.0, 6.0, 10.0)
    assert [b.classify(x) for x in (0.0, 3.0, 3.1, 6.5, 10.0, 10.5)] == [
        Severity.NA, Severity.NA, Severity.PFTA, Severity.AFTA, Severity.AFTA, Severity.PARKING]


def test_sine_fault_does_not_flip_levels_every_half_cycle() -> None:
    clf = SeverityClassifier(SETTINGS.severity, 4)
    levels = _feed(clf, lambda t: 4.0 * math.sin(2 * math.pi * t / 50.0), 0.0, 150.0)
    first = next(t for t, lv in levels if lv is Severity.PFTA)
    assert first == pytest.approx(math.asin(3.0 / 4.0) * 50 / (2 * math.pi) + 0.3, abs=0.05)
    assert all(lv is Severity.PFTA for t, lv in levels if t > first)


def test_escalate_after_confirmation_and_deescalate_after_dwell() -> None:
    clf = SeverityClassifier(SETTINGS.severity, 4)
    # A 0.08 s spike to 7 N: shorter than the minimum confirmation (0.1 s), stays NA.
    lv = _feed(clf, lambda t: 7.0 if 1.0 <= t < 1.08 else 0.0, 0.0, 5.0)
    assert all(x is Severity.NA for _, x in lv)
    # 6.06 N for 5 s (1 % over the AFTA bound, within the 2 % margin): the full 0.3 s; it stops
    # at 10 s; NA only after window (30 s) + dwell (10 s).
    lv = _feed(clf, lambda t: 6.06 if 5.0 <= t < 10.0 else 0.0, 5.0, 60.0)
    t_afta = next(t for t, x in lv if x is Severity.AFTA)
    assert t_afta == pytest.approx(5.3, abs=0.03)
    t_na = next(t for t, x in lv if t > 10.0 and x is Severity.NA)
    assert t_na == pytest.approx(10.0 + 30.0 + 10.0, abs=0.1)


def test_confirmation_shrinks_with_the_margin_but_not_for_parking() -> None:
    # 0.3 s · 0.02 / x, at least 0.1 s: 6.6 N is 10 % over the 6 N bound -> 0.1 s; 6.2 N
    # (3.3 %) -> 0.18 s. Before this, always 0.3 s (AFTC began ~0.2 s later on the serious fault).
    for f, expect in ((6.6, 0.1), (6.2, 0.18)):
        clf = SeverityClassifier(SETTINGS.severity, 4)
        lv = _feed(clf, lambda t, f=f: f if t >= 1.0 else 0.0, 0.0, 3.0, rate_hz=100.0)
        t_afta = next(t for t, x in lv if x is Severity.AFTA)
        assert t_afta - 1.0 == pytest.approx(expect, abs=0.015)
    # 12 N (beyond the 9.81 N parking bound): PARKING is irreversible and keeps the full 0.3 s.
    clf = SeverityClassifier(SETTINGS.severity, 4)
    lv = _feed(clf, lambda t: 12.0 if t >= 1.0 else 0.0, 0.0, 3.0, rate_hz=100.0)
    t_park = next(t for t, x in lv if x is Severity.PARKING)
    assert t_park - 1.0 == pytest.approx(0.3, abs=0.015)


def test_parking_is_never_left() -> None:
    clf = SeverityClassifier(SETTINGS.severity, 4)
    lv = _feed(clf, lambda t: 12.0 if t < 2.0 else 0.0, 0.0, 100.0)
    assert lv[-1][1] is Severity.PARKING
    clf.update(101.0, Z4, (0.0,) * 4)
    assert clf.level is Severity.PARKING


def test_rotor_bounds_name_the_rotor_and_frozen_holds() -> None:
    clf = SeverityClassifier(SETTINGS.severity, 4)
    off = 0.3 * PROFILE.hover_omega_sq_rad2_s2
    _feed(clf, lambda t: 0.0, 0.0, 2.0, rotor_of_t=lambda t: (0.0, -off, 0.0, 0.0))
    assert (clf.level, clf.channel, clf.rotor) == (Severity.AFTA, Channel.ROTOR, 2)
    st = clf.update(200.0, Z4, (0.0,) * 4, frozen=True)
    assert st.level is Severity.AFTA and not st.changed


def test_channel_follows_the_signal_that_holds_the_level() -> None:
    """AFTA from thrust, then from rotor 2 while the level stays AFTA: the channel must move."""
    clf = SeverityClassifier(SETTINGS.severity, 4)
    off = 0.3 * PROFILE.hover_omega_sq_rad2_s2
    _feed(clf, lambda t: 7.0, 0.0, 2.0)
    assert (clf.level, clf.channel) == (Severity.AFTA, Channel.THRUST)
    _feed(clf, lambda t: 0.0, 2.0, 60.0, rotor_of_t=lambda t: (0.0, -off, 0.0, 0.0))
    assert (clf.level, clf.channel, clf.rotor) == (Severity.AFTA, Channel.ROTOR, 2)


def test_fixed_severity_null() -> None:
    assert FixedSeverity(4).update(0.0, Z4, (0.0,) * 4).level is Severity.NA
