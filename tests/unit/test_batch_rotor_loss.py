"""The batched simulator's rotor-loss landing against the single-vehicle Simulator's.

Stated tolerance: the same scenario and seed (sensor noise on or off) give the Simulator's true
state within 1e-9 (m, m/s, rad, rad/s) at every 10 ms sample, through the cascade's flight on three
rotors, the command, the spin-up, the descent, the touchdown and the disarm; the same touchdown
tick, crash and disarm; tools.rotor_loss's outcome figures from the Simulator's trace. Measured:
~6e-14 (the law is the same compiled kernel in both, exact; the rest differs as in
tests/unit/test_batch.py: fast-math and the carried sin/cos).

Where not: a command late enough (0.3 s) that the cascade, still flying on three rotors, drives
the mixer into its prioritized saturation with two rotors at opposite limits. There the range
of collective shifts left is degenerate (empty or a point, by rounding), and the batch's
allocation (``allocate_into`` inlined into its fast-math kernel) picks a shift ~3e-4 of the
command away from the Simulator's: its flight departs from the Simulator's by up to
:data:`SATURATED_STATE_TOL` (measured 2e-3) from there; the outcome (crash, touchdown tick and
speed) stays the same. Compiling the allocation exact in the batch only moved the departure
18 ms later (the ~1e-15 the fast-math cascade leaves in U is enough), so it is bounded, not
removed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.batch import BatchError, VehicleSetup, run_batch
from sitl.faults import Fault
from sitl.noise import NoiseConfig
from sitl.rotor_loss import ESC_ISOLATION_S
from sitl.scenario import InitialState, Scenario, load_scenario
from sitl.sim import EventKind
from sitl.trajectory import TrajectoryConfig
from tools.rotor_loss import measure

STATE_TOL = 1e-9
#: tools.rotor_loss reads the touchdown speed from the event's text (3 decimals)
TOUCHDOWN_TEXT_TOL_M_S = 5e-4
ONSET_S = 2.0
#: bound of the departure in the saturated case (above) [m, m/s, rad, rad/s]
SATURATED_STATE_TOL = 1e-2
#: its touchdown speed [m/s]
SATURATED_TOUCHDOWN_TOL_M_S = 1e-2


def _scenario(rotor: int, height_m: float, isolation_s: float, noise: bool, duration_s: float) -> Scenario:
    sc = load_scenario("rotor_loss_hover")
    fault = dataclasses.replace(sc.faults[0], rotor=rotor, start_s=ONSET_S)
    return sc.replace(initial=InitialState(pos_m=(0.0, 0.0, height_m)),
                      trajectory=TrajectoryConfig(kind="hover", pos_m=(0.0, 0.0, height_m)), faults=(fault,),
                      noise=sc.noise if noise else NoiseConfig(), duration_s=duration_s,
                      rotor_loss=dataclasses.replace(sc.rotor_loss, command_rotor=rotor,
                                                     isolation_time_s=isolation_s))


def _compare(sc: Scenario, state_tol: float = STATE_TOL,
             touchdown_tol_m_s: float = TOUCHDOWN_TEXT_TOL_M_S) -> tuple[float, object]:
    res = run_batch(sc, [VehicleSetup.from_scenario(sc)], record_hz=sc.rates.output_hz)
    out, tr = measure(sc)
    assert res.record is not None
    # the trace has the initial sample besides, and (tools.rotor_loss) stops at a crash
    n = len(tr.time_s) - 1
    assert n == res.record.shape[1] or out.crashed
    diff = float(np.abs(res.record[0, :n, 0:12] - tr.state[1:]).max())
    assert diff < state_tol, diff
    td = [e for e in tr.events if e.kind == EventKind.TOUCHDOWN]
    assert res.touchdown_time_s[0] == pytest.approx(td[0].time_s, abs=1e-12)
    assert res.touchdown_speed_m_s[0] == pytest.approx(out.touchdown_speed_m_s, abs=touchdown_tol_m_s)
    assert bool(res.crashed[0]) == out.crashed
    assert bool(res.disarmed[0]) == out.disarmed
    for got, want in ((res.spin_stable_after_s[0], out.stabilised_after_s),
                      (math.degrees(res.peak_axis_tilt_rad[0]), out.peak_axis_tilt_deg)):
        # the peak tilt within the state's bound (in degrees), the stabilised time to 1e-9 s
        tol = max(1e-9, math.degrees(state_tol))
        assert (math.isnan(got) and math.isnan(want)) or got == pytest.approx(want, abs=tol)
    return diff, out


@pytest.mark.parametrize("noise", [False, True])
def test_landing_equals_the_simulators(noise: bool) -> None:
    """Rotor 1 lost at 8 m, commanded after the ESC isolation: lands, disarmed, spin-stabilised."""
    _, out = _compare(_scenario(1, 8.0, ESC_ISOLATION_S, noise, 22.0))
    assert out.landed and out.disarmed  # type: ignore[attr-defined]
    assert out.stabilised_after_s > 0.0  # type: ignore[attr-defined]


def test_crash_equals_the_simulators() -> None:
    """Rotor 3 lost at 4 m, commanded 0.3 s late: the same crash at the same tick, the flight
    within the saturated case's bound (module docstring)."""
    diff, out = _compare(_scenario(3, 4.0, 0.3, True, 6.0), SATURATED_STATE_TOL, SATURATED_TOUCHDOWN_TOL_M_S)
    assert out.crashed and diff < SATURATED_STATE_TOL  # type: ignore[attr-defined]


def test_vehicles_without_the_landing_are_not_measured_and_the_delay_is_per_vehicle() -> None:
    sc = _scenario(2, 10.0, 0.0, False, 3.0)
    lost = sc.faults
    res = run_batch(sc, [VehicleSetup(), VehicleSetup(faults=lost, rotor_loss_rotor=2, isolation_s=0.0),
                         VehicleSetup(faults=lost, rotor_loss_rotor=2, isolation_s=0.2)])
    assert math.isnan(res.peak_axis_tilt_rad[0]) and not res.disarmed[0]
    # the later command finds the vehicle more tilted: a larger peak tilt of the spin axis
    assert res.peak_axis_tilt_rad[2] > res.peak_axis_tilt_rad[1] > 0.0
    assert np.all(np.isnan(res.touchdown_speed_m_s))  # nobody landed in 3 s


def test_a_landing_needs_a_fault_on_its_rotor() -> None:
    with pytest.raises(BatchError, match="no fault"):
        VehicleSetup(faults=(Fault(target="rotor", kind="total_loss", rotor=1, start_s=1.0),),
                     rotor_loss_rotor=2)
