"""Closed-loop PD step responses against eq. 33's design (ωn, ξ)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.model.vehicle import load_profile
from sitl.control import CascadeController, ControlConfig, Reference, design_pd
from sitl.offline import run
from sitl.physics import PhysicsParams, make_stepper
from sitl.scenario import InitialState, Scenario
from sitl.trajectory import TrajectoryConfig

PROFILE = load_profile("pelican")


def design_overshoot(xi: float) -> float:
    return math.exp(-math.pi * xi / math.sqrt(1 - xi * xi))


def design_peak_time(wn: float, xi: float) -> float:
    return math.pi / (wn * math.sqrt(1 - xi * xi))


def test_eq34_gains() -> None:
    g = design_pd(10.0, 0.7, 1.0 / 8.1e-3)
    assert math.isclose(g.kp, 100.0 * 8.1e-3) and math.isclose(g.kd, 14.0 * 8.1e-3)


def test_altitude_step_matches_design() -> None:
    """1 m altitude step, integrator off: the full sim (motor lag, mixer) vs eq. 33."""
    wn, xi = 2.0, 0.5
    cfg = ControlConfig(altitude_wn_rad_s=wn, altitude_xi=xi, altitude_ki_1_s3=0.0)
    sc = Scenario(vehicle=PROFILE, duration_s=8.0, control=cfg, initial=InitialState(pos_m=(0.0, 0.0, 10.0)),
                  trajectory=TrajectoryConfig(kind="hover", pos_m=(0.0, 0.0, 11.0)))
    tr = run(sc)
    z = tr.pos_m[:, 2] - 10.0
    k = int(np.argmax(z))
    overshoot = z[k] - 1.0
    assert abs(overshoot - design_overshoot(xi)) < 0.02, overshoot      # design 16.3 %
    assert abs(tr.time_s[k] - design_peak_time(wn, xi)) < 0.1, tr.time_s[k]  # design 1.81 s
    settle = 4.0 / (xi * wn)
    assert np.all(np.abs(z[tr.time_s > settle + 0.5] - 1.0) < 0.02)


def test_roll_step_matches_design() -> None:
    """0.1 rad roll step of the attitude PD on the rigid body (eq. 32's plant K/s²)."""
    wn, xi = 12.0, 0.5
    ctl = CascadeController(PROFILE, ControlConfig(attitude_wn_rad_s=wn, attitude_xi=xi), 0.001)
    pp = PhysicsParams.from_profile(PROFILE)
    step = make_stepper(pp, 0.001, "rk4")
    s = [0.0, 0.0, 10.0] + [0.0] * 9
    phis = []
    for _ in range(1500):
        up, uq, ur = ctl.attitude_only(s, (0.1, 0.0, 0.0))
        s = step(s, PROFILE.weight_n, up, uq, ur, 0.0)
        phis.append(s[6])
    phi = np.array(phis) / 0.1
    k = int(np.argmax(phi))
    assert abs((phi[k] - 1.0) - design_overshoot(xi)) < 0.02
    assert abs((k + 1) * 0.001 - design_peak_time(wn, xi)) < 0.01
    assert abs(phi[-1] - 1.0) < 0.01


def test_attitude_only_is_the_attitude_loop_of_update() -> None:
    """The roll-step test above drives ``attitude_only``; the cascade must use the same PD."""
    ctl = CascadeController(PROFILE, ControlConfig(), 0.002)
    # on the reference in x/y with no velocity error: the desired tilt is zero, yaw 0.4 rad
    y = [1.0, 2.0, 9.5, 0.0, 0.0, 0.1, 0.05, -0.03, 0.2, 0.3, -0.2, 0.1]
    ref = Reference((1.0, 2.0, 10.0), (0.0, 0.0, 0.0), 0.4)
    for pftc in (False, True):
        u = ctl.update(y, ref, False, pftc)
        ctl.reset()
        assert u[1:] == pytest.approx(ctl.attitude_only(y, (0.0, 0.0, 0.4), pftc), rel=1e-12)


def test_pftc_scales_feedback_by_inverse_of_i_minus_f() -> None:
    cfg = ControlConfig(pftc_fault_level=(0.5, 0.2, 0.0, 0.0))
    ctl = CascadeController(PROFILE, cfg, 0.002)
    y = [0.0, 0.0, 10.0, 0, 0, 0, 0.05, 0, 0, 0, 0, 0]
    a = ctl.attitude_only(y, (0.0, 0.0, 0.0))
    b = ctl.attitude_only(y, (0.0, 0.0, 0.0), pftc=True)
    assert math.isclose(b[0], a[0] / 0.8)
    assert math.isclose(b[1], a[1])
