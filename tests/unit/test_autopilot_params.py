"""Autopilot motor-model parameters → PwmMap, and the shipped ArduPilot/PX4 profiles vs the manifests."""

from __future__ import annotations

import struct

import pytest

from companion.adapters.ardupilot import ARDUPILOT_MOTOR_PARAMS, ardupilot_motor_model
from companion.adapters.px4 import PX4_MOTOR_PARAMS, px4_motor_model
from companion.autopilot_params import (
    ParamCollector,
    ParamMismatch,
    decode_param_value,
    profile_motor_model,
    profile_with_motor_model,
)
from companion.model.vehicle import load_profile

AP_PARAMS = {"MOT_PWM_MIN": 1000.0, "MOT_PWM_MAX": 2000.0, "MOT_SPIN_MIN": 0.15, "MOT_SPIN_MAX": 0.95,
             "MOT_THST_EXPO": 0.65, "FRAME_CLASS": 1.0, "FRAME_TYPE": 0.0}


def test_collector_keeps_motor_params_only() -> None:
    c = ParamCollector(ARDUPILOT_MOTOR_PARAMS)
    assert c.feed(b"MOT_SPIN_MIN\0\0\0\0", 0.12)
    assert not c.feed("SIM_ENGINE_MUL", 0.8)  # simulator truth is never collected
    assert not c.feed("WPNAV_SPEED", 500.0)
    assert c.feed("MOT_SPIN_MIN", 0.15)  # newest wins
    assert c.values == {"MOT_SPIN_MIN": 0.15}
    assert "MOT_THST_EXPO" in c.missing()


def test_bytewise_integers_px4() -> None:
    as_float = struct.unpack("<f", struct.pack("<i", 4))[0]  # how PX4 sends CA_ROTOR_COUNT = 4
    assert decode_param_value(as_float, 6, bytewise=True) == 4.0
    assert decode_param_value(4.0, 6, bytewise=False) == 4.0  # ArduPilot casts
    c = ParamCollector(PX4_MOTOR_PARAMS, bytewise=True)
    c.feed("CA_ROTOR_COUNT", as_float, 6)
    c.feed("THR_MDL_FAC", 0.3, 9)
    assert c.values == {"CA_ROTOR_COUNT": 4.0, "THR_MDL_FAC": pytest.approx(0.3)}


def test_ardupilot_params_give_the_manifest_thrust_curve() -> None:
    prof = load_profile("ardupilot_quad")
    m = ardupilot_motor_model({**AP_PARAMS, "MOT_SPIN_MIN": 0.1, "MOT_THST_EXPO": 0.5}, prof)
    assert set(m.sources.values()) == {"param"} and m.frame == "class 1, plus" and not m.warnings
    assert m.pwm.pwm_low_us == pytest.approx(1100.0) and m.pwm.thrust_expo == 0.5
    p2 = profile_with_motor_model(prof, m)
    assert p2.pwm == m.pwm and p2.mass_kg == prof.mass_kg
    # the shipped profile with the SITL's own parameters: hover 1590.7 µs -> 7.36 N per motor
    m = ardupilot_motor_model(AP_PARAMS, prof)
    p3 = profile_with_motor_model(prof, m)
    assert p3.thrust_coeff_n_s2 * p3.pwm_to_omega_sq(1590.7) == pytest.approx(7.36, abs=0.01)
    assert p3.thrust_coeff_n_s2 * p3.pwm_to_omega_sq(1950.0) == pytest.approx(18.86, abs=0.01)


def test_ardupilot_fallbacks_and_mismatches() -> None:
    prof = load_profile("ardupilot_quad")
    m = ardupilot_motor_model({"MOT_PWM_MIN": 0.0, "MOT_PWM_MAX": 0.0, "MOT_THST_EXPO": 0.65}, prof)
    assert m.sources["min_us"] == "profile" and m.sources["thrust_expo"] == "param"
    assert any("RC3" in w for w in m.warnings)
    with pytest.raises(ParamMismatch, match="6 motors"):
        ardupilot_motor_model({"FRAME_CLASS": 2.0, "FRAME_TYPE": 1.0}, prof)
    with pytest.raises(ParamMismatch, match="FRAME_TYPE 1"):
        ardupilot_motor_model({"FRAME_CLASS": 1.0, "FRAME_TYPE": 1.0}, prof)  # X params, plus profile
    with pytest.raises(ParamMismatch, match="FRAME_TYPE 0"):
        ardupilot_motor_model({"FRAME_CLASS": 1.0, "FRAME_TYPE": 0.0}, load_profile("px4_sih_quadx"))


def test_px4_model_and_profile() -> None:
    prof = load_profile("px4_sih_quadx")
    m = px4_motor_model({"THR_MDL_FAC": 0.3, "CA_ROTOR_COUNT": 4.0}, prof)
    assert m.pwm.thrust_expo == 0.3 and m.sources["thrust_expo"] == "param"
    with pytest.raises(ParamMismatch):
        px4_motor_model({"CA_ROTOR_COUNT": 6.0}, prof)
    # SIH: T = 5 N · (PWM − 1000)/1000, hover command 0.4903 -> m g
    assert prof.thrust_coeff_n_s2 * prof.pwm_to_omega_sq(1490.3) == pytest.approx(9.80665 / 4, rel=1e-3)
    assert prof.thrust_coeff_n_s2 * prof.pwm_to_omega_sq(900.0) == 0.0  # stopped motor
    assert profile_motor_model(prof).pwm == prof.pwm
    assert set(profile_motor_model(prof).sources.values()) == {"profile"}


def test_profiles_geometry_matches_manifests() -> None:
    ap = {r.number: r for r in load_profile("ardupilot_quad").rotors}
    # ArduPilot plus: 1 right CCW, 2 left CCW, 3 front CW, 4 back CW (FLU: right is -y)
    assert (ap[1].y_m, ap[1].direction) == (-0.35, "ccw") and (ap[2].y_m, ap[2].direction) == (0.35, "ccw")
    assert (ap[3].x_m, ap[3].direction) == (0.35, "cw") and (ap[4].x_m, ap[4].direction) == (-0.35, "cw")
    px = {r.number: r for r in load_profile("px4_sih_quadx").rotors}
    # PX4 CA_ROTOR*: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW
    assert (px[1].x_m, px[1].y_m, px[1].direction) == (0.2, -0.2, "ccw")
    assert (px[2].x_m, px[2].y_m, px[2].direction) == (-0.2, 0.2, "ccw")
    assert (px[3].x_m, px[3].y_m, px[3].direction) == (0.2, 0.2, "cw")
    assert (px[4].x_m, px[4].y_m, px[4].direction) == (-0.2, -0.2, "cw")
