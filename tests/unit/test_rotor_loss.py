"""The rotor-loss landing: yaw damping physics, the equilibrium, the law, its mode and command."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.mavlink.dialect import mavftc as C
from companion.model.vehicle import load_profile
from sitl.commands import MAV_CMD_ROTOR_LOSS_LAND, CommandDispatcher, CommandIn, Home
from sitl.faults import Fault
from sitl.modes import Mode, ModeMachine
from sitl.offline import run
from sitl.params import autopilot_params
from sitl.physics import PhysicsParams, derivatives
from sitl.rotor_loss import RotorLossError, design, solve_equilibrium
from sitl.scenario import InitialState, load_scenario
from sitl.sim import EventKind, Simulator
from sitl.telemetry import StreamScheduler
from sitl.trajectory import TrajectoryConfig

PELICAN = load_profile("pelican")
COMPANION = (1, C.MAV_COMP_ID_ONBOARD_COMPUTER)
GCS = (255, 190)


def test_compiled_tick_has_the_quadratic_yaw_damping() -> None:
    """One plant tick of a body spinning at 30 rad/s loses what kr r + c r² takes (held torque)."""
    from sitl.physics import plant_tick

    pp = PhysicsParams.from_profile(PELICAN)
    dt = 1e-3
    pc = pp.kernel_constants(dt, 1.0)
    r0 = 30.0
    s = np.array([0.0, 0.0, 10.0] + [0.0] * 8 + [r0])
    om = np.zeros(4)
    plant_tick(s, om, om.copy(), om.copy(), pp.kernel_columns(), pc, True, False, 0.0, 0.0, 0.0, 0.0,
               -math.inf, True)
    c, kr, jz = PELICAN.yaw_drag_quadratic_n_m_s2, PELICAN.angular_drag_n_m_s[2], PELICAN.inertia_kg_m2[2]
    expect = -(c * r0 * r0 + kr * r0) / jz * dt
    assert s[11] - r0 == pytest.approx(expect, rel=1e-3)
    assert abs(s[11] - r0 + kr * r0 / jz * dt) > 0.3 * abs(expect)  # not the linear damping alone


def test_yaw_damping_settles_spin_in_flight() -> None:
    """A held yaw torque spins the body up to where kr r + c r|r| balances it."""
    pp = PhysicsParams.from_profile(PELICAN)
    c, kr = PELICAN.yaw_drag_quadratic_n_m_s2, PELICAN.angular_drag_n_m_s[2]
    tau = 0.06
    r = 0.0
    dt = 1e-3
    w2 = [0.0] * 4
    for _ in range(40_000):
        r += dt * derivatives(0.0, [0.0] * 11 + [r], w2, (0.0, 0.0, 0.0, tau), pp)[11]
    r_settle = (-kr + math.sqrt(kr * kr + 4.0 * c * tau)) / (2.0 * c)
    assert r == pytest.approx(r_settle, rel=1e-3)
    assert r < tau / kr * 0.7  # the quadratic term matters: without it r would settle at τ/kr


def test_equilibrium_is_a_rest_point_of_eq1() -> None:
    """At the equilibrium's rates and rotor speeds, with the spin axis vertical, eq. 1 gives ω̇ = 0
    and no vertical acceleration."""
    eq = solve_equilibrium(PELICAN, 1)
    n = eq.axis_body
    th, ph = math.asin(-n[0]), math.atan2(n[1], n[2])
    state = [0.0, 0.0, 10.0, 0.0, 0.0, 0.0, ph, th, 0.0, *eq.rates_rad_s]
    w2 = [f / PELICAN.thrust_coeff_n_s2 for f in eq.thrust_n]
    d = derivatives(0.0, state, w2, (0.0,) * 4, PhysicsParams.from_profile(PELICAN))
    assert max(abs(v) for v in d[9:12]) < 1e-9
    assert d[5] == pytest.approx(0.0, abs=1e-9)
    assert eq.thrust_n[0] == 0.0 and eq.thrust_n[1] == pytest.approx(eq.thrust_n[3])
    assert 20.0 < abs(eq.yaw_rate_rad_s) < 40.0 and eq.axis_tilt_rad < math.radians(10.0)


def test_spin_direction_follows_the_lost_rotors_turn() -> None:
    # pelican: 1 and 3 turn clockwise; losing one leaves two counter-clockwise: body spins -z
    assert solve_equilibrium(PELICAN, 1).yaw_rate_rad_s < 0.0
    assert solve_equilibrium(PELICAN, 2).yaw_rate_rad_s > 0.0


def test_no_equilibrium_without_yaw_damping() -> None:
    prof = dataclasses.replace(PELICAN, angular_drag_n_m_s=(0.0012, 0.0012, 0.0),
                               yaw_drag_quadratic_n_m_s2=0.0)
    with pytest.raises(RotorLossError):
        solve_equilibrium(prof, 1)


def test_no_design_where_the_rotors_cannot_carry_it() -> None:
    # PX4 SIH's heavy roll/pitch damping tilts the axis ~65°: its rotors would need ~9 N of 5 N
    with pytest.raises(RotorLossError, match="at most"):
        design(load_profile("px4_sih_quadx"), 1, 0.002)


@pytest.mark.parametrize("profile", ["pelican", "ardupilot_quad"])
def test_schedule_gains_stabilise_the_linear_model_at_every_point(profile: str) -> None:
    from sitl.rotor_loss import N_LQR_STATE, S_K, discretise, linearise

    prof = load_profile(profile)
    dt = 0.002
    d = design(prof, 1, dt)
    assert d.schedule.shape[0] == 12 and np.all(np.isfinite(d.schedule))
    assert d.schedule[-1, 0] == pytest.approx(d.equilibrium.yaw_rate_rad_s)
    for row in d.schedule:
        xbar, ubar = np.array(row[1:7]), np.array(row[5:7])
        a, b = linearise(prof, row[0], d.rotor_momentum_n_m_s, d.torque_lag_s, xbar, ubar)
        ad, bd = discretise(a, b, dt)
        k = row[S_K:].reshape(2, N_LQR_STATE)
        assert max(abs(np.linalg.eigvals(ad - bd @ k))) < 1.0


def _equilibrium_start(height_m: float, duration_s: float, seed: int = 1):  # type: ignore[no-untyped-def]
    sc = load_scenario("rotor_loss_hover")
    eq = solve_equilibrium(sc.vehicle, 1)
    n = eq.axis_body
    ini = InitialState(pos_m=(0.0, 0.0, height_m), euler_rad=(math.atan2(n[1], n[2]), math.asin(-n[0]), 0.0),
                       rates_rad_s=eq.rates_rad_s)
    return sc.replace(initial=ini, trajectory=TrajectoryConfig(kind="hover", pos_m=(0.0, 0.0, height_m)),
                      faults=(Fault(target="rotor", kind="total_loss", rotor=1, start_s=0.0),),
                      rotor_loss=dataclasses.replace(sc.rotor_loss, isolation_time_s=0.0),
                      duration_s=duration_s, seed=seed)


def test_law_descends_from_the_spin_and_lands_disarmed() -> None:
    tr = run(_equilibrium_start(2.0, 8.0))
    kinds = [e.kind for e in tr.events]
    assert EventKind.CRASH not in kinds
    assert kinds.count(EventKind.TOUCHDOWN) >= 1 and EventKind.DISARMED in kinds
    td = next(e for e in tr.events if e.kind == EventKind.TOUCHDOWN)
    assert float(td.detail.split()[2]) < 0.7
    xy = tr.state[:, :2]
    assert np.max(np.hypot(xy[:, 0], xy[:, 1])) < 0.5   # position held by tilting the axis


def test_mode_entered_only_by_the_companions_command() -> None:
    sc = load_scenario("rotor_loss_hover").replace(faults=(), duration_s=5.0)
    sim = Simulator(sc)
    params = autopilot_params(4, 500.0, {C.MAVLINK_MSG_ID_ATTITUDE: 100.0})
    modes = ModeMachine(sim, params)
    modes.mode = Mode.HOLD
    d = CommandDispatcher(sim, modes, params, Home())
    streams = StreamScheduler({C.MAVLINK_MSG_ID_ATTITUDE: 100.0}, 2000, one_shot_ok=lambda m: False)

    def cmd(command: int, src: tuple[int, int], *p: float) -> int:
        params7 = tuple(float(x) for x in p) + (math.nan,) * (7 - len(p))
        return d.handle(CommandIn(command, params7, src), 0.0, streams).result  # type: ignore[arg-type]

    custom = float(Mode.ROTOR_LOSS.value)
    flag = C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert cmd(C.MAV_CMD_DO_SET_MODE, COMPANION, flag, custom) == C.MAV_RESULT_DENIED
    assert cmd(MAV_CMD_ROTOR_LOSS_LAND, GCS, 1) == C.MAV_RESULT_DENIED
    assert cmd(MAV_CMD_ROTOR_LOSS_LAND, COMPANION, 5) == C.MAV_RESULT_DENIED
    assert cmd(MAV_CMD_ROTOR_LOSS_LAND, COMPANION, 1, 9.0) == C.MAV_RESULT_DENIED
    assert sim.rotor_loss is None and modes.mode == Mode.HOLD
    assert cmd(MAV_CMD_ROTOR_LOSS_LAND, COMPANION, 1, 0.8) == C.MAV_RESULT_ACCEPTED
    assert modes.mode == Mode.ROTOR_LOSS and sim.rotor_loss is not None
    assert sim.rotor_loss.descent_speed_m_s == 0.8
    # nothing else takes over while it lands; disarming (here: by the law at touchdown) ends it
    assert cmd(C.MAV_CMD_NAV_LOITER_UNLIM, GCS) == C.MAV_RESULT_TEMPORARILY_REJECTED
    assert modes.set_mode(Mode.HOLD, 0.0).result == C.MAV_RESULT_TEMPORARILY_REJECTED
    assert modes.disarm(force=True).ok and modes.mode == Mode.DISARMED and sim.rotor_loss is None


def test_offline_rotor_loss_run_equals_the_per_tick_path(monkeypatch: pytest.MonkeyPatch) -> None:
    # the offline runner advances in compiled calls up to the rotor-loss command, then per tick
    # (the law is not compiled into the multi-tick kernel): the whole flight must be the per-tick one
    sc = load_scenario("rotor_loss_hover")
    compiled = run(sc)
    monkeypatch.setattr(Simulator, "use_kernel", False)
    per_tick = run(sc)
    assert np.array_equal(compiled.state, per_tick.state)
    assert np.array_equal(compiled.rotor_cmd_omega_sq, per_tick.rotor_cmd_omega_sq)
    assert compiled.events == per_tick.events


def test_yaw_damping_acts_at_every_rate_without_a_kink() -> None:
    """-c r|r| at every yaw rate: odd, and its slope goes to 0 continuously at r = 0."""
    from sitl.physics import yaw_aero_torque_n_m

    c = PELICAN.yaw_drag_quadratic_n_m_s2
    for r in (1e-3, 0.5, 0.999, 1.0, 1.001, 30.0):
        assert yaw_aero_torque_n_m(r, c) == -c * r * r
        assert yaw_aero_torque_n_m(-r, c) == c * r * r
    assert yaw_aero_torque_n_m(0.0, c) == 0.0


def test_compiled_law_equals_the_reference_law() -> None:
    """The law the Simulator and the batched simulator run (rotor_loss_kernel, compiled exact)
    gives the plain-Python law's floats, over the whole schedule and its clamps."""
    from sitl import rotor_loss as rl

    d = rl.design(PELICAN, 1, 0.002)
    rng = np.random.default_rng(3)
    for _ in range(50):
        y = tuple(float(v) for v in rng.normal(0.0, 1.0, 12) * [1, 1, 3, 1, 1, 1, 0.3, 0.3, 3, 3, 3, 20])
        outs = []
        for law in (rl.rotor_loss_law, rl.rotor_loss_kernel):
            st, w2, u = np.full(3, 0.01), np.zeros(4), np.zeros(4)
            law(d.constants, d.schedule, d.mix_inverse, d.mix_forward, d.rest, y, 0.5, -0.3, -0.5, st, w2, u)
            outs.append(np.concatenate([st, w2, u]))
        assert np.array_equal(outs[0], outs[1])
