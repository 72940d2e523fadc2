"""The batched simulator: many vehicles of one profile stepped together, results as arrays.

Owns: :class:`VehicleSetup` (what differs per vehicle: controller, faults, seed),
:class:`AtoInputs` (the adaptive Thau observer's inputs, handed in by the caller),
:func:`run_batch` and :class:`BatchResult`: the set-up of the per-vehicle arrays and the parallel
loop over vehicles. Must not touch: the single-vehicle modules' state, I/O, wall clocks, MAVLink,
the companion's decision logic, and any law: each one is the kernel the Simulator (or the
companion) runs, called per vehicle and tick — the cascade controller
(:func:`sitl.control.cascade_law`), the reference (:func:`sitl.trajectory.reference_at`), the
mixer's prioritized saturation (:func:`companion.model.mixer.allocate_into`), the faults
(:func:`sitl.faults.apply_faults`), eq. 1's step (:func:`sitl.physics.rk_step`) with the body's
yaw drag (:func:`sitl.physics.yaw_aero_torque_kernel`), the rotor-loss landing's law
(:func:`sitl.rotor_loss.rotor_loss_kernel`) and the adaptive Thau observer
(:func:`companion.model.thau.ato_step`). The tick order is the Simulator's
(:mod:`sitl.sim`: control on control ticks → motor lag → faults after the motors → eq. 1 by
RK4/RK2 → ground contact), and so are the band-limited sensor noise streams, so one scenario and
one seed give the same flight (tests/unit/test_batch.py and test_batch_rotor_loss.py state the
tolerances).

The rotor-loss landing (``VehicleSetup.rotor_loss_rotor``) is what the companion's command does
in the Simulator: from the first tick at or after the onset on that rotor plus
``VehicleSetup.isolation_s`` (default the companion's measured ESC isolation) the law flies in
place of the cascade, the compensation and the mixer, holding the position where the command
found the vehicle; at touchdown the vehicle disarms with its motors off. Per vehicle the result
has the touchdown speed and time, disarmed, onset → spin-stabilised and the peak spin-axis tilt
(:mod:`sitl.rotor_loss`'s definitions, on the scenario's output samples).

Why a JIT (numba) and blocks of vehicles: a vectorized numpy step over a batch pays ~1 µs per
array operation and needs ~300 of them per tick, which gives ~4 flights/s at a batch of 1,000.
The kernel is compiled, and the vehicles are cut into blocks of :data:`LANES`; a block goes
through a whole time chunk tick by tick, each tick's parts over all its lanes: the control law,
the faults and the events per vehicle (scalar: libm calls and branches), the motors and eq. 1 as
loops over the lanes with the state laid out across the vehicles (structure of arrays), which
LLVM turns into SIMD code (four vehicles per instruction with AVX2). Blocks run in parallel
(``prange``). Without numba the same kernel runs as plain Python (correct, ~40 s per 300 s
flight): fine for tests of short flights, not for sweeps.

AFTC here is the normal controller plus ``u_offset = -f̂`` from the adaptive Thau observer
run on the measured outputs and the commanded rotor ω² at the observer rate (the companion's
``ObserverBank`` estimator path, no oracle). The compensation is engaged from the start of the
flight (the severity gate of the supervisor is not modelled): the sweep asks what AFTC can
tolerate once engaged. Not supported (a :class:`BatchError` says so): actuator noise,
``engine_mul``, compensation effectiveness, disarmed starts.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from companion.model import thau
from companion.model.frames import wrap_pi
from companion.model.jit import HAVE_NUMBA, JIT_ACTIVE, jit, prange
from companion.model.mixer import allocate_into
from sitl.control import CascadeController, cascade_law, wrap_pi_kernel
from sitl.faults import F_TARGET, NF, Fault, apply_faults, fault_row
from sitl.noise import DUE_SLACK_S, next_sample_s
from sitl.physics import _SMALL_ANGLE_RAD as SMALL_ANGLE_RAD
from sitl.physics import (
    N_STATE,
    PhysicsParams,
    motor_lag_factor,
    rk_step,
    sincos_shift,
    yaw_aero_torque_kernel,
)
from sitl.rotor_loss import (
    ESC_ISOLATION_S,
    N_LAW_CONST,
    N_LAW_STATE,
    N_SCHED_COL,
    STABLE_HOLD_S,
    STABLE_RATE_FRAC,
    STABLE_TILT_RAD,
    RotorLossConfig,
    RotorLossError,
    axis_up_kernel,
    design,
    rotor_loss_kernel,
)
from sitl.scenario import WHOLE_TICKS_TOL, Scenario
from sitl.trajectory import reference_at

ControllerName = Literal["normal", "pftc", "aftc"]
CONTROLLERS: tuple[str, ...] = ("normal", "pftc", "aftc")


class BatchError(ValueError):
    """A scenario or vehicle setup the batched simulator does not support."""


# -- per-vehicle float state: column indices of the (B, NS) array; the scalars first, then the
# vectors, each offset following from the sizes before it
(S_INT,             # altitude integral [m s]
 S_SAT,             # mixer saturated at the last control tick (0/1)
 S_GND,             # on the ground (0/1)
 S_CRASH,           # crashed (0/1)
 S_NEXT_NOISE,      # next sensor-noise sample instant [s]
 S_ERR_MAX,         # max |p - r|² [m²] on control ticks while flying
 S_ERR_SQ,          # Σ |p - r|² on control ticks
 S_ERR_N,           # number of those ticks
 S_TILT_MAX,        # min cos(φ)cos(θ) (the max tilt) while flying
 S_SAT_N,           # control ticks with the mixer saturated
 S_CRASH_T,         # crash time [s] (NaN: none)
 S_TRAJ_K,          # current trajectory segment (float-coded int)
 S_ERR_T,           # first time |p - r| exceeded the criterion distance [s] (NaN: never)
 S_A_FRESH,         # observer: no sample seen yet (0/1)
 S_A_INIT,          # observer: initialise from the measurement at the next sample (0/1)
 S_A_KEEP,          # observer: keep f̂ when initialising (0/1)
 S_RL_PHASE,        # rotor-loss landing: RL_* (float-coded int)
 S_RL_CMD_TICK,     # the tick from which the rotor-loss law flies
 S_RL_CMD_T,        # onset + isolation delay [s] (the command's time, unrounded)
 S_RL_ONSET,        # the lost rotor's fault onset [s]
 S_RL_TX,           # the horizontal position the law holds (where the command found it) [m]
 S_RL_TY,
 S_RL_NX,           # the equilibrium's spin axis in the body, and its yaw rate [rad/s]
 S_RL_NY,
 S_RL_NZ,
 S_RL_RBAR,
 S_RL_RUN,          # output samples in a row spin-stabilised
 S_RL_STABLE,       # onset → spin-stabilised [s] (NaN: never)
 S_RL_PEAK,         # largest spin-axis tilt from the command to touchdown [rad] (NaN: none)
 S_TD_V,            # vertical speed at the first touchdown [m/s] (NaN: none)
 S_TD_T,            # time of the first touchdown [s] (NaN: none)
 ) = range(N_STATE, N_STATE + 31)
S_RL_ST = S_TD_T + 1            # 3: the rotor-loss law's state (sitl.rotor_loss L_*)
S_UOFF = S_RL_ST + N_LAW_STATE  # 4: AFTC offsets added to U
S_Y = S_UOFF + 4                # 12: the last measurement
S_UCMD = S_Y + N_STATE          # 4: U commanded at the last control tick (after offsets)
S_NOISE = S_UCMD + 4            # 12: the held sensor-noise value (BandLimitedNoise.value)
NS = S_NOISE + N_STATE

# -- the fault table: (B, F, NF), one sitl.faults table per vehicle (its stuck state included)

# -- rotor-loss phases (S_RL_PHASE): none, commanded later, the law flies, disarmed at touchdown
RL_NONE, RL_PENDING, RL_FLYING, RL_DISARMED = range(4)

# -- shared float parameters: indices of the P vector ---------------------------------------------
#: (the controller's gains are a separate vector, sitl.control's G_* indices)
(P_M, P_G, P_KX, P_KY, P_KZ, P_JX, P_JY, P_JZ, P_KP, P_KQ, P_KR, P_JT, P_DT, P_ALPHA, P_HZ,
 P_W2LO, P_W2HI, P_WEIGHT, P_PFTC_T, P_PFTC_P, P_PFTC_Q, P_PFTC_R, P_CRASH_V, P_CRASH_TILT,
 P_NOISE_TS, P_ERR_LIM, P_KR2, P_RL_VZ) = range(28)
NP = 28

# -- integer parameters ---------------------------------------------------------------------------
#: I_RL_EVERY: the rotor-loss outcome's sample period [ticks] (the scenario's output rate, as the
#: trace that tools.rotor_loss measures); I_RL_NEED: samples in a row that make spin-stabilised
I_CTRL_EVERY, I_OBS_EVERY, I_RK4, I_REC_EVERY, I_SENSOR, I_RL_EVERY, I_RL_NEED = range(7)
NI = 7

#: vehicle-ticks beyond which a run without the JIT warns that it will take minutes (~1 s of
#: plain Python per 10,000 vehicle-ticks)
SLOW_WITHOUT_JIT_TICKS = 100_000

#: record columns: true state (12), measured (12), U commanded (4), rotor commands (n), f̂ (4)
R_STATE, R_MEAS, R_UCMD, R_CMD = 0, 12, 24, 28


@dataclass(frozen=True)
class VehicleSetup:
    """What differs per vehicle of a batch; everything else is the base scenario's."""

    controller: ControllerName = "normal"
    faults: tuple[Fault, ...] = ()
    seed: int = 0
    #: the rotor the companion's rotor-loss landing names (0: never commanded); the law flies from
    #: the first tick at or after the earliest onset of a fault on it plus ``isolation_s``
    rotor_loss_rotor: int = 0
    isolation_s: float = ESC_ISOLATION_S

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise BatchError(f"unknown controller {self.controller!r} ({', '.join(CONTROLLERS)})")
        if self.seed < 0:
            raise BatchError("seed must be >= 0")
        if self.rotor_loss_rotor < 0 or self.isolation_s < 0.0:
            raise BatchError("rotor_loss_rotor and isolation_s must be >= 0")
        if self.rotor_loss_rotor and not self.rotor_loss_starts_s:
            raise BatchError(f"rotor-loss landing for rotor {self.rotor_loss_rotor}, which has no fault")

    @property
    def rotor_loss_starts_s(self) -> tuple[float, ...]:
        """The start times of the faults on the rotor the landing names."""
        rotor = self.rotor_loss_rotor
        return tuple(f.start_s for f in self.faults if f.target == "rotor" and f.rotor == rotor)

    @property
    def rotor_loss_command_s(self) -> float | None:
        """Onset on the named rotor + the isolation delay (None: no rotor-loss landing)."""
        return RotorLossConfig(command_rotor=self.rotor_loss_rotor,
                               isolation_time_s=self.isolation_s).command_time_s(self.rotor_loss_starts_s)

    @classmethod
    def from_scenario(cls, sc: Scenario) -> VehicleSetup:
        """The scenario's flight as :func:`sitl.offline.run` flies it (its rotor-loss command
        included: ``[rotor_loss] command_rotor`` and ``isolation_time_s``)."""
        rl = sc.rotor_loss
        return cls(sc.controller, tuple(sc.faults), sc.seed, rl.command_rotor, rl.isolation_time_s)


@dataclass(frozen=True)
class AtoInputs:
    """The adaptive Thau observer's inputs for one sample period: what
    :func:`companion.model.thau.ato_step` reads besides the samples.

    ``params`` (``thau.params_size(n)``: vehicle, motor lag, configuration) and ``coefficients``
    (``thau.C_SIZE``: the channels discretized for ``dt_s``), from
    :func:`companion.observers.kernel_inputs` by the caller (``tools.sweep.ato_inputs``), so that
    ``sitl`` does not import the companion's estimator configuration.
    """

    dt_s: float
    params: np.ndarray
    coefficients: np.ndarray

    def __post_init__(self) -> None:
        if self.coefficients.shape != (thau.C_SIZE,):
            raise BatchError(f"AtoInputs.coefficients has shape {self.coefficients.shape}, "
                             f"need ({thau.C_SIZE},)")
        if self.dt_s <= 0.0:
            raise BatchError("AtoInputs.dt_s must be > 0")


@dataclass
class BatchResult:
    """Per-vehicle outcomes (first axis = vehicle, in the order given) and optional records."""

    setups: tuple[VehicleSetup, ...]
    duration_s: float
    crashed: np.ndarray  # (B,) bool
    crash_time_s: np.ndarray  # (B,) NaN when no crash
    max_pos_err_m: np.ndarray  # (B,) max |p_true - r| over control ticks while flying
    rms_pos_err_m: np.ndarray  # (B,)
    first_exceed_s: np.ndarray  # (B,) first time |p - r| > err_limit_m (NaN: never)
    max_tilt_rad: np.ndarray  # (B,)
    saturated_frac: np.ndarray  # (B,) fraction of control ticks with the mixer saturating
    final_state: np.ndarray  # (B, 12)
    touchdown_speed_m_s: np.ndarray  # (B,) vertical speed at the first touchdown (NaN: none)
    touchdown_time_s: np.ndarray  # (B,) NaN: none
    #: (B,) the rotor-loss landing: disarmed at touchdown; onset → spin-stabilised (NaN: never, or
    #: no landing commanded; sitl.rotor_loss STABLE_*); largest spin-axis tilt from the command to
    #: touchdown (NaN: none), both on the output samples
    disarmed: np.ndarray
    spin_stable_after_s: np.ndarray
    peak_axis_tilt_rad: np.ndarray
    err_limit_m: float
    record_time_s: np.ndarray | None = None  # (N,)
    #: (B, N, 28 + n): true state, measured, U commanded, rotor commands (R_* offsets)
    record: np.ndarray | None = None
    #: (B, M, 4) f̂ after each observer sample (AFTC vehicles only; zeros otherwise)
    f_hat: np.ndarray | None = None
    f_hat_time_s: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.setups)


# ================================================================== the kernel (numba or Python)
#: the carried sin/cos of the attitude are recomputed exactly this often (rounding stays ~1e-15)
_TRIG_REFRESH_TICKS = 50
#: vehicles per block: the physics of a tick runs as loops over a block's lanes, its state laid out
#: across the vehicles (structure of arrays), which LLVM vectorises; the control law, the faults
#: and the events stay scalar per vehicle
LANES = 8
#: the vectorised step takes sincos_shift's series at every stage without its branch, for the
#: vehicles whose angles cannot move by more than its series range in a step: dt·(|p|+|q|+|r|)/|cos θ|
#: bounds every stage's increment (|φ̇|, |ψ̇| <= (|p|+|q|+|r|)/|cos θ|, |θ̇| <= |q|+|r|), and half the
#: range leaves the rates room to double within the step; any other vehicle steps alone, with it
_SERIES_STEP_RAD = 0.5 * SMALL_ANGLE_RAD

# -- a block's hot state: rows of LANES floats in one array. Why one array with fixed rows: the
# accesses of a lane loop are then at constant distances from each other, which LLVM proves
# independent without run-time alias checks (separate arrays would each need one)
(H_X, H_Y, H_Z, H_VX, H_VY, H_VZ, H_PH, H_TH, H_PS, H_P, H_Q, H_R,  # the true state (model order)
 H_SPH, H_CPH, H_STH, H_CTH, H_SPS, H_CPS,  # the carried sin/cos of the attitude
 H_CRASH,           # crashed (0/1)
 H_GND,             # on the ground (0/1)
 H_AGE,             # steps until the carried sin/cos are recomputed
 H_EVENT,           # the lane needs its scalar look after the vector step (EV_*)
 H_U0, H_U1, H_U2, H_U3,  # U from the rotors this tick (channel faults on U_T..U_theta included)
 H_CH3,             # a channel fault's U_psi offset (added with the yaw drag, as the Simulator does)
 H_BIG,             # Ω = Σ spin_i ω_i
 ) = range(28)
NH = H_BIG + 1
#: H_EVENT: none; flown by the vector step (touchdown or the sin/cos refresh is due); to step alone
EV_NONE, EV_FLOWN, EV_ALONE = 0.0, 1.0, 2.0
# -- a block's rotor rows (``rb``, n rotors): ω, then the targets the motors lag towards


@jit(inline=True)
def _lanes_step(h: np.ndarray, c: Any, dt: float, rk4: bool, mass: float, jx: float, jy: float, jz: float,
                jt: float, weight: float, kr2: float) -> float:
    """Eq. 1 for every lane of a block that flies this tick (the Simulator's order: on the ground
    it lifts off once U_T exceeds the weight; crashed, it stays), by :func:`sitl.physics.rk_step`
    on the series-only sin/cos, branch-free so that the loop vectorises. Marks the lanes that
    need a scalar look (H_EVENT) and returns how many do."""
    L = LANES
    n_ev = 0.0
    for j in range(L):
        x, y, z, vx, vy, vz = h[H_X * L + j], h[H_Y * L + j], h[H_Z * L + j], h[H_VX * L + j], \
            h[H_VY * L + j], h[H_VZ * L + j]
        ph, th, ps, p, q, r = h[H_PH * L + j], h[H_TH * L + j], h[H_PS * L + j], h[H_P * L + j], \
            h[H_Q * L + j], h[H_R * L + j]
        sph, cph, sth, cth, sps, cps = h[H_SPH * L + j], h[H_CPH * L + j], h[H_STH * L + j], \
            h[H_CTH * L + j], h[H_SPS * L + j], h[H_CPS * L + j]
        crashed = h[H_CRASH * L + j] != 0.0
        gnd = h[H_GND * L + j] != 0.0
        u0 = h[H_U0 * L + j]
        u3 = h[H_U3 * L + j] + (h[H_CH3 * L + j] + yaw_aero_torque_kernel(r, kr2))
        lift = u0 > weight
        fly = not crashed and (lift or not gnd)
        series = (abs(p) + abs(q) + abs(r)) * dt <= _SERIES_STEP_RAD * abs(cth)
        nx, ny, nz, nvx, nvy, nvz, nph, nth, nps, np_, nq, nr = rk_step(
            c, dt, rk4, x, y, z, vx, vy, vz, ph, th, ps, p, q, r, u0 / mass, h[H_U1 * L + j] / jx,
            h[H_U2 * L + j] / jy, u3 / jz, jt * h[H_BIG * L + j], sph, cph, sth, cth, sps, cps, True)
        nsph, ncph = sincos_shift(ph, sph, cph, nph - ph, True)
        nsth, ncth = sincos_shift(th, sth, cth, nth - th, True)
        nsps, ncps = sincos_shift(ps, sps, cps, nps - ps, True)
        go = fly and series
        age = h[H_AGE * L + j] - 1.0
        h[H_X * L + j] = nx if go else x
        h[H_Y * L + j] = ny if go else y
        h[H_Z * L + j] = nz if go else z
        h[H_VX * L + j] = nvx if go else vx
        h[H_VY * L + j] = nvy if go else vy
        h[H_VZ * L + j] = nvz if go else vz
        h[H_PH * L + j] = nph if go else ph
        h[H_TH * L + j] = nth if go else th
        h[H_PS * L + j] = nps if go else ps
        h[H_P * L + j] = np_ if go else p
        h[H_Q * L + j] = nq if go else q
        h[H_R * L + j] = nr if go else r
        h[H_SPH * L + j] = nsph if go else sph
        h[H_CPH * L + j] = ncph if go else cph
        h[H_STH * L + j] = nsth if go else sth
        h[H_CTH * L + j] = ncth if go else cth
        h[H_SPS * L + j] = nsps if go else sps
        h[H_CPS * L + j] = ncps if go else cps
        h[H_AGE * L + j] = age if go else age + 1.0
        h[H_GND * L + j] = 0.0 if fly else h[H_GND * L + j]
        ev = EV_ALONE if fly and not series else (EV_FLOWN if go and (nz <= 0.0 or age <= 0.0) else EV_NONE)
        h[H_EVENT * L + j] = ev
        n_ev += ev
    return n_ev


@jit(inline=True)
def _motors(h: np.ndarray, rb: np.ndarray, n: int, alpha: float, mix: np.ndarray, spins: np.ndarray) -> None:
    """Every lane's rotors one step along their lag (rows 0..n-1 of ``rb``, towards rows n..2n-1)
    and U and Ω from them, rotor by rotor in the Simulator's order of summation."""
    L = LANES
    for j in range(L):
        h[H_U0 * L + j] = 0.0
        h[H_U1 * L + j] = 0.0
        h[H_U2 * L + j] = 0.0
        h[H_U3 * L + j] = 0.0
        h[H_CH3 * L + j] = 0.0
        h[H_BIG * L + j] = 0.0
    for i in range(n):
        m0, m1, m2, m3, sp = mix[0, i], mix[1, i], mix[2, i], mix[3, i], spins[i]
        for j in range(L):
            om = rb[i * L + j]
            om = om + (rb[(n + i) * L + j] - om) * alpha
            rb[i * L + j] = om
            wi = om * om
            h[H_U0 * L + j] += m0 * wi
            h[H_U1 * L + j] += m1 * wi
            h[H_U2 * L + j] += m2 * wi
            h[H_U3 * L + j] += m3 * wi
            h[H_BIG * L + j] += sp * om


@jit(inline=True)
def _fault_inputs(h: np.ndarray, rb: np.ndarray, j: int, n: int, ft: np.ndarray, nf: int, t: float,
                  rotor_faults: bool, b_coeff: float, mix: np.ndarray, spins: np.ndarray, w2: np.ndarray,
                  chan: np.ndarray, prod: np.ndarray) -> None:
    """Lane ``j``'s U and Ω with its faults acting after the motors (:func:`sitl.faults.apply_faults`).
    Channel-only faults leave every rotor's ω² as the motor made it, and sqrt(fl(ω·ω)) = ω exactly
    in binary floating point, so Ω needs no square roots then (the Simulator takes them)."""
    L = LANES
    for i in range(n):
        om = rb[i * L + j]
        w2[i] = om * om
    apply_faults(ft, nf, t, w2, b_coeff, mix, chan, prod)
    u0 = 0.0
    u1 = 0.0
    u2 = 0.0
    u3 = 0.0
    big = 0.0
    for i in range(n):
        u0 += mix[0, i] * w2[i]
        u1 += mix[1, i] * w2[i]
        u2 += mix[2, i] * w2[i]
        u3 += mix[3, i] * w2[i]
        if not rotor_faults:
            big += spins[i] * rb[i * L + j]
        elif w2[i] > 0.0:
            big += spins[i] * math.sqrt(w2[i])
    h[H_U0 * L + j] = u0 + chan[0]
    h[H_U1 * L + j] = u1 + chan[1]
    h[H_U2 * L + j] = u2 + chan[2]
    h[H_U3 * L + j] = u3
    h[H_CH3 * L + j] = chan[3]
    h[H_BIG * L + j] = big


@jit(inline=True)
def _refresh_trig(h: np.ndarray, j: int) -> None:
    """Lane ``j``'s carried sin/cos recomputed exactly from its angles."""
    L = LANES
    ph, th, ps = h[H_PH * L + j], h[H_TH * L + j], h[H_PS * L + j]
    h[H_SPH * L + j], h[H_CPH * L + j] = math.sin(ph), math.cos(ph)
    h[H_STH * L + j], h[H_CTH * L + j] = math.sin(th), math.cos(th)
    h[H_SPS * L + j], h[H_CPS * L + j] = math.sin(ps), math.cos(ps)
    h[H_AGE * L + j] = _TRIG_REFRESH_TICKS


@jit()
def _settle(h: np.ndarray, rb: np.ndarray, j: int, n: int, v: np.ndarray, cmd: np.ndarray, P: np.ndarray,
            c: Any, rk4: bool, tick: int) -> None:
    """The scalar look at lane ``j`` after the vector step (H_EVENT): the step itself for a lane
    that could not take the series (sincos_shift with its branch, as the Simulator's), the sin/cos
    refresh when due, and the touchdown: crash rule, the first touchdown, the rotor-loss
    landing's disarm, the vehicle set down (Simulator.step's ground contact)."""
    L = LANES
    hz = P[P_HZ]
    dt = P[P_DT]
    x, y, z, vx, vy, vz = h[H_X * L + j], h[H_Y * L + j], h[H_Z * L + j], h[H_VX * L + j], \
        h[H_VY * L + j], h[H_VZ * L + j]
    ph, th, ps, p, q, r = h[H_PH * L + j], h[H_TH * L + j], h[H_PS * L + j], h[H_P * L + j], \
        h[H_Q * L + j], h[H_R * L + j]
    if h[H_EVENT * L + j] == EV_ALONE:
        sph, cph, sth, cth, sps, cps = h[H_SPH * L + j], h[H_CPH * L + j], h[H_STH * L + j], \
            h[H_CTH * L + j], h[H_SPS * L + j], h[H_CPS * L + j]
        u3 = h[H_U3 * L + j] + (h[H_CH3 * L + j] + yaw_aero_torque_kernel(r, P[P_KR2]))
        ph0, th0, ps0 = ph, th, ps
        x, y, z, vx, vy, vz, ph, th, ps, p, q, r = rk_step(
            c, dt, rk4, x, y, z, vx, vy, vz, ph, th, ps, p, q, r, h[H_U0 * L + j] / P[P_M],
            h[H_U1 * L + j] / P[P_JX], h[H_U2 * L + j] / P[P_JY], u3 / P[P_JZ], P[P_JT] * h[H_BIG * L + j],
            sph, cph, sth, cth, sps, cps)
        h[H_SPH * L + j], h[H_CPH * L + j] = sincos_shift(ph0, sph, cph, ph - ph0)
        h[H_STH * L + j], h[H_CTH * L + j] = sincos_shift(th0, sth, cth, th - th0)
        h[H_SPS * L + j], h[H_CPS * L + j] = sincos_shift(ps0, sps, cps, ps - ps0)
        h[H_AGE * L + j] -= 1.0
    h[H_EVENT * L + j] = EV_NONE
    if z <= 0.0:
        speed = -vz
        tilt = math.acos(max(-1.0, min(1.0, math.cos(ph) * math.cos(th))))
        crashed = speed > P[P_CRASH_V] or tilt > P[P_CRASH_TILT]
        if crashed:
            h[H_CRASH * L + j] = 1.0
            v[S_CRASH_T] = (tick + 1) / hz
        h[H_GND * L + j] = 1.0
        v[S_INT] = 0.0
        if math.isnan(v[S_TD_T]):
            v[S_TD_T] = tick / hz
            v[S_TD_V] = speed
        if v[S_RL_PHASE] == RL_FLYING:
            # the rotor-loss landing ends at touchdown: disarmed, motors off at once
            v[S_RL_PHASE] = RL_DISARMED
            for i in range(n):
                cmd[i] = 0.0
                rb[(n + i) * L + j] = 0.0
            v[S_UCMD], v[S_UCMD + 1], v[S_UCMD + 2], v[S_UCMD + 3] = 0.0, 0.0, 0.0, 0.0
        z = 0.0
        vx = vy = vz = p = q = r = 0.0
        if not crashed:
            ph = 0.0
            th = 0.0
        h[H_SPH * L + j], h[H_CPH * L + j] = math.sin(ph), math.cos(ph)
        h[H_STH * L + j], h[H_CTH * L + j] = math.sin(th), math.cos(th)
        h[H_AGE * L + j] = _TRIG_REFRESH_TICKS
    h[H_X * L + j], h[H_Y * L + j], h[H_Z * L + j], h[H_VX * L + j], h[H_VY * L + j], h[H_VZ * L + j] = \
        x, y, z, vx, vy, vz
    h[H_PH * L + j], h[H_TH * L + j], h[H_PS * L + j], h[H_P * L + j], h[H_Q * L + j], h[H_R * L + j] = \
        ph, th, ps, p, q, r
    if h[H_AGE * L + j] <= 0.0:
        _refresh_trig(h, j)


@jit(inline=True)
def _control(h: np.ndarray, rb: np.ndarray, j: int, b: int, n: int, S: np.ndarray, CMD: np.ndarray,
             ATO: np.ndarray, mode: int, noise: np.ndarray, kdraw: int, draw: bool, sensor_std: np.ndarray,
             gains: np.ndarray, P: np.ndarray, oe: int, ref: Any, t: float, tick: int, inv: np.ndarray,
             coll: np.ndarray, cmd: np.ndarray, work: np.ndarray, ato_pa: np.ndarray, ato_co: np.ndarray,
             rl: Any, rl_u: np.ndarray, FH: np.ndarray) -> None:
    """Vehicle ``b`` (lane ``j``) at a control tick: its measurement (the held sensor noise,
    resampled when ``draw``), the error and tilt figures, the observer (AFTC, at its rate), then
    the cascade with its offsets and the mixer, or the rotor-loss law, or nothing once disarmed;
    the motors' targets from the rotor commands (Simulator.step's control part). ``ref``: r(t)
    (reference_at's position, velocity and yaw); ``rl``: the rotor-loss designs' arrays. Why
    bundled: a call of more than 30 arguments compiles to a call with ``*args``, which numba
    cannot inline."""
    L = LANES
    hz = P[P_HZ]
    rx, ry, rz, rvx, rvy, rvz, ryaw = ref
    x, y, z, vx, vy, vz = h[H_X * L + j], h[H_Y * L + j], h[H_Z * L + j], h[H_VX * L + j], \
        h[H_VY * L + j], h[H_VZ * L + j]
    ph, th, ps, p, q, r = h[H_PH * L + j], h[H_TH * L + j], h[H_PS * L + j], h[H_P * L + j], \
        h[H_Q * L + j], h[H_R * L + j]
    crashed = h[H_CRASH * L + j] != 0.0
    gnd = h[H_GND * L + j] != 0.0
    if draw:
        for i in range(12):
            S[b, S_NOISE + i] = sensor_std[i] * noise[kdraw, j, i]
    y0, y1, y2 = x + S[b, S_NOISE], y + S[b, S_NOISE + 1], z + S[b, S_NOISE + 2]
    y3, y4, y5 = vx + S[b, S_NOISE + 3], vy + S[b, S_NOISE + 4], vz + S[b, S_NOISE + 5]
    y6, y7, y8 = ph + S[b, S_NOISE + 6], th + S[b, S_NOISE + 7], ps + S[b, S_NOISE + 8]
    y9, y10, y11 = p + S[b, S_NOISE + 9], q + S[b, S_NOISE + 10], r + S[b, S_NOISE + 11]
    S[b, S_Y], S[b, S_Y + 1], S[b, S_Y + 2], S[b, S_Y + 3], S[b, S_Y + 4], S[b, S_Y + 5] = \
        y0, y1, y2, y3, y4, y5
    S[b, S_Y + 6], S[b, S_Y + 7], S[b, S_Y + 8], S[b, S_Y + 9], S[b, S_Y + 10], S[b, S_Y + 11] = \
        y6, y7, y8, y9, y10, y11
    if not crashed and not gnd:
        e2 = (x - rx) ** 2 + (y - ry) ** 2 + (z - rz) ** 2
        S[b, S_ERR_SQ] += e2
        S[b, S_ERR_N] += 1.0
        if e2 > S[b, S_ERR_MAX]:
            S[b, S_ERR_MAX] = e2  # squared until the end of the run
        if e2 > P[P_ERR_LIM] * P[P_ERR_LIM] and math.isnan(S[b, S_ERR_T]):
            S[b, S_ERR_T] = t
        ct = h[H_CPH * L + j] * h[H_CTH * L + j]  # carried cosines of the true attitude
        if ct < S[b, S_TILT_MAX]:
            S[b, S_TILT_MAX] = ct  # min cos(tilt) until the end of the run
    if mode == 2 and tick % oe == 0:
        # ObserverBank.step's estimator path: frozen on the ground (the ground reaction is not a
        # fault), initialised from the measurement at liftoff keeping f̂; the command it sees is
        # the one the last control tick gave
        ato = ATO[b]
        fresh = S[b, S_A_FRESH] != 0.0
        if gnd:
            action = thau.A_FROZEN
        elif S[b, S_A_INIT] != 0.0:
            action = thau.A_INIT
        else:
            action = thau.A_RUN
        thau.ato_step(ato, ato_pa, ato_co, CMD[b], n, 1 if fresh else 0, action,
                      1 if S[b, S_A_KEEP] != 0.0 else 0, 0.0 if fresh else oe / hz, 1 if gnd else 0,
                      y0, y1, y2, y3, y4, y5, y6, y7, wrap_pi_kernel(y8), y9, y10, y11)
        S[b, S_A_FRESH] = 0.0
        S[b, S_A_INIT] = 1.0 if gnd else 0.0
        S[b, S_A_KEEP] = 1.0 if gnd else 0.0
        k = tick // oe
        for i in range(4):
            f_hat = ato[thau.F_HAT[i]]
            S[b, S_UOFF + i] = -f_hat
            if k < FH.shape[1]:
                FH[b, k, i] = f_hat
    rl_phase = S[b, S_RL_PHASE]
    if rl_phase == RL_FLYING and gnd:
        rl_phase = RL_DISARMED  # RotorLossController.update on the ground: landed, disarm
        S[b, S_RL_PHASE] = RL_DISARMED
    if rl_phase == RL_DISARMED:
        for i in range(n):
            cmd[i] = 0.0
        S[b, S_UCMD], S[b, S_UCMD + 1], S[b, S_UCMD + 2], S[b, S_UCMD + 3] = 0.0, 0.0, 0.0, 0.0
    elif rl_phase == RL_FLYING:
        # the rotor-loss law replaces the cascade, the compensation and the mixer
        for i in range(n):
            cmd[i] = CMD[b, i]
        rlc, rls, rlm, rlf, rlr = rl
        rotor_loss_kernel(rlc[b], rls[b], rlm[b], rlf[b], rlr[b], S[b, S_Y:S_Y + 12], S[b, S_RL_TX],
                          S[b, S_RL_TY], -P[P_RL_VZ], S[b, S_RL_ST:S_RL_ST + N_LAW_STATE], cmd, rl_u)
        for i in range(4):
            S[b, S_UCMD + i] = rl_u[i]
        S[b, S_SAT] = 0.0
    else:
        # -- CascadeController.update on the measurement
        st_, sp_, sq_, sr_ = 1.0, 1.0, 1.0, 1.0
        if mode == 1:
            st_, sp_, sq_, sr_ = P[P_PFTC_T], P[P_PFTC_P], P[P_PFTC_Q], P[P_PFTC_R]
        integrate = not gnd and S[b, S_SAT] == 0.0
        u0, u1, u2, u3, S[b, S_INT] = cascade_law(gains, (y0, y1, y2, y3, y4, y5, y6, y7, y8, y9, y10, y11),
                                                  rx, ry, rz, rvx, rvy, rvz, ryaw, S[b, S_INT], integrate,
                                                  st_, sp_, sq_, sr_)
        u0 = u0 + S[b, S_UOFF]
        u1 = u1 + S[b, S_UOFF + 1]
        u2 = u2 + S[b, S_UOFF + 2]
        u3 = u3 + S[b, S_UOFF + 3]
        S[b, S_UCMD], S[b, S_UCMD + 1], S[b, S_UCMD + 2], S[b, S_UCMD + 3] = u0, u1, u2, u3
        sat, _, _ = allocate_into(u0, u1, u2, u3, inv, coll, P[P_W2LO], P[P_W2HI], cmd, work)
        S[b, S_SAT] = 1.0 if sat else 0.0
        if sat:
            S[b, S_SAT_N] += 1.0
    for i in range(n):
        w = cmd[i]
        CMD[b, i] = w
        rb[(n + i) * LANES + j] = math.sqrt(w) if w > 0.0 else 0.0


@jit(refcounts=False)
def _fly_block(P: np.ndarray, IP: np.ndarray, gains: np.ndarray, h: np.ndarray, rb: np.ndarray,
               wk: np.ndarray, b0: int, nv: int, S: np.ndarray, CMD: np.ndarray, ATO: np.ndarray,
               modes: np.ndarray, FT: np.ndarray, NFV: np.ndarray, noise: np.ndarray, sensor_std: np.ndarray,
               mix: np.ndarray, inv: np.ndarray, coll: np.ndarray, spins: np.ndarray, traj_t: np.ndarray,
               traj_p: np.ndarray, traj_yaw: np.ndarray, ato_pa: np.ndarray, ato_co: np.ndarray,
               RLC: np.ndarray, RLS: np.ndarray, RLM: np.ndarray, RLF: np.ndarray, RLR: np.ndarray,
               tick0: int, tick1: int, REC: np.ndarray, FH: np.ndarray) -> None:
    """The ``nv`` vehicles of one block (vehicles b0.., lanes 0..nv-1 of ``h`` and ``rb``; the
    other lanes are padding, crashed) from tick0 to tick1: Simulator.step tick for tick, each
    tick's parts over the whole block — the rotor-loss command, the control tick per vehicle, the
    motors (vectorised), the faults per faulted vehicle, eq. 1 (vectorised), the scalar look at
    the lanes that need one, the rotor-loss outcome samples and the records."""
    L = LANES
    n = CMD.shape[1]
    ce = IP[I_CTRL_EVERY]
    oe = IP[I_OBS_EVERY]
    rk4 = IP[I_RK4] != 0
    re = IP[I_REC_EVERY]
    sensor = IP[I_SENSOR] != 0
    rl_every = IP[I_RL_EVERY]
    need = IP[I_RL_NEED]
    hz = P[P_HZ]
    dt = P[P_DT]
    jx, jy, jz = P[P_JX], P[P_JY], P[P_JZ]
    c = (P[P_KX], P[P_KY], P[P_KZ], P[P_G], (jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz,
         P[P_KP] / jx, P[P_KQ] / jy, P[P_KR] / jz, 1.0 / jx, 1.0 / jy)
    b_coeff = mix[0, 0] if mix[0, 0] > 0.0 else 1.0
    # the block's scratch (a kernel without reference counts does not allocate): the rotor
    # commands and the mixer's work rows (n each), then four of 4 (faults' channels, their
    # products, the rotor-loss law's U), then the lanes with faults
    cmd = wk[0:n]
    work = wk[n:5 * n].reshape((4, n))
    w2 = wk[5 * n:6 * n]
    chan = wk[6 * n:6 * n + 4]
    prod = wk[6 * n + 4:6 * n + 8]
    rl_u = wk[6 * n + 8:6 * n + 12]
    faulted = wk[6 * n + 12:6 * n + 12 + L]
    rotor_faults = wk[6 * n + 12 + L:6 * n + 12 + 2 * L]
    n_faulted = 0
    any_rl = False
    for j in range(nv):
        b = b0 + j
        rotor_faults[j] = 0.0
        if NFV[b] > 0:
            faulted[n_faulted] = j
            n_faulted += 1
            for k in range(NFV[b]):
                if FT[b, k, F_TARGET] == 4.0:
                    rotor_faults[j] = 1.0
        if S[b, S_RL_PHASE] != RL_NONE:
            any_rl = True
    for j in range(L):
        _refresh_trig(h, j)
    next_ctl = ((tick0 + ce - 1) // ce) * ce
    tk = int(S[b0, S_TRAJ_K])
    next_noise = S[b0, S_NEXT_NOISE]
    kdraw = 0
    for tick in range(tick0, tick1):
        t = tick / hz
        if any_rl:
            for j in range(nv):
                b = b0 + j
                if S[b, S_RL_PHASE] == RL_PENDING and tick >= S[b, S_RL_CMD_TICK]:
                    S[b, S_RL_PHASE] = RL_FLYING
                    # the true position, as Simulator.start_rotor_loss holds
                    S[b, S_RL_TX], S[b, S_RL_TY] = h[H_X * L + j], h[H_Y * L + j]
        if tick == next_ctl:
            next_ctl += ce
            draw = sensor and t + DUE_SLACK_S >= next_noise
            rx, ry, rz, rvx, rvy, rvz, ryaw, tk = reference_at(t, traj_t, traj_p, traj_yaw, tk)
            for j in range(nv):
                _control(h, rb, j, b0 + j, n, S, CMD, ATO, modes[b0 + j], noise, kdraw, draw, sensor_std,
                         gains, P, oe, (rx, ry, rz, rvx, rvy, rvz, ryaw), t, tick, inv, coll, cmd, work,
                         ato_pa, ato_co, (RLC, RLS, RLM, RLF, RLR), rl_u, FH)
            if draw:
                kdraw += 1
                next_noise = next_sample_s(t, P[P_NOISE_TS])
        # -- (2) motors, (3) faults after the motors, (4) dynamics and (5) ground contact
        _motors(h, rb, n, P[P_ALPHA], mix, spins)
        for k in range(n_faulted):
            j = int(faulted[k])
            b = b0 + j
            _fault_inputs(h, rb, j, n, FT[b], NFV[b], t, rotor_faults[j] != 0.0, b_coeff, mix, spins, w2,
                          chan, prod)
        if rk4:
            n_ev = _lanes_step(h, c, dt, True, P[P_M], jx, jy, jz, P[P_JT], P[P_WEIGHT], P[P_KR2])
        else:
            n_ev = _lanes_step(h, c, dt, False, P[P_M], jx, jy, jz, P[P_JT], P[P_WEIGHT], P[P_KR2])
        if n_ev > 0.0:
            for j in range(nv):
                if h[H_EVENT * L + j] != EV_NONE:
                    _settle(h, rb, j, n, S[b0 + j], CMD[b0 + j], P, c, rk4, tick)
        if any_rl and (tick + 1) % rl_every == 0:
            for j in range(nv):
                b = b0 + j
                if S[b, S_RL_PHASE] != RL_NONE and math.isnan(S[b, S_TD_T]):
                    _rotor_loss_sample(S[b], (tick + 1) / hz, tick + 1 - (need - 1) * rl_every, hz, need,
                                       h[H_PH * L + j], h[H_TH * L + j], h[H_R * L + j])
        if REC.shape[1] > 0 and (tick + 1) % re == 0:
            k = (tick + 1) // re - 1
            if k < REC.shape[1]:
                for j in range(nv):
                    b = b0 + j
                    for i in range(12):
                        REC[b, k, i] = h[i * L + j]
                        REC[b, k, R_MEAS + i] = S[b, S_Y + i]
                    for i in range(4):
                        REC[b, k, R_UCMD + i] = S[b, S_UCMD + i]
                    for i in range(n):
                        REC[b, k, R_CMD + i] = CMD[b, i]
    for j in range(nv):
        b = b0 + j
        for i in range(12):
            S[b, i] = h[i * L + j]
        S[b, S_CRASH] = h[H_CRASH * L + j]
        S[b, S_GND] = h[H_GND * L + j]
        S[b, S_TRAJ_K] = tk
        S[b, S_NEXT_NOISE] = next_noise


@jit(parallel=True)
def _fly_blocks(P: np.ndarray, IP: np.ndarray, gains: np.ndarray, H: np.ndarray, RB: np.ndarray,
                WK: np.ndarray, NV: np.ndarray, S: np.ndarray, CMD: np.ndarray, ATO: np.ndarray,
                modes: np.ndarray, FT: np.ndarray, NFV: np.ndarray, NOISE: np.ndarray, sensor_std: np.ndarray,
                mix: np.ndarray, inv: np.ndarray, coll: np.ndarray, spins: np.ndarray, traj_t: np.ndarray,
                traj_p: np.ndarray, traj_yaw: np.ndarray, ato_pa: np.ndarray, ato_co: np.ndarray,
                RLC: np.ndarray, RLS: np.ndarray, RLM: np.ndarray, RLF: np.ndarray, RLR: np.ndarray,
                tick0: int, tick1: int, REC: np.ndarray, FH: np.ndarray) -> None:
    for k in prange(H.shape[0]):
        _fly_block(P, IP, gains, H[k], RB[k], WK[k], k * LANES, NV[k], S, CMD, ATO, modes, FT, NFV, NOISE[k],
                   sensor_std, mix, inv, coll, spins, traj_t, traj_p, traj_yaw, ato_pa, ato_co, RLC, RLS,
                   RLM, RLF, RLR, tick0, tick1, REC, FH)


@jit()
def _rotor_loss_sample(v: np.ndarray, ts: float, tick_first: int, hz: int, need: int, ph: float, th: float,
                       r: float) -> None:
    """One output sample (time ``ts``) of a flight that will fly, or flies, the rotor-loss
    landing, before its touchdown: tools.rotor_loss's spin-stabilised run (from the onset) and
    peak spin-axis tilt (from the command). ``tick_first``: the tick of the run's first sample
    if this one completes it."""
    if ts < v[S_RL_ONSET]:
        return
    tilt = math.acos(max(-1.0, min(1.0, axis_up_kernel(ph, th, v[S_RL_NX], v[S_RL_NY], v[S_RL_NZ]))))
    rbar = v[S_RL_RBAR]
    if abs(r - rbar) < STABLE_RATE_FRAC * abs(rbar) and tilt < STABLE_TILT_RAD:
        v[S_RL_RUN] += 1.0
    else:
        v[S_RL_RUN] = 0.0
    if v[S_RL_RUN] >= need and math.isnan(v[S_RL_STABLE]):
        v[S_RL_STABLE] = tick_first / hz - v[S_RL_ONSET]
    if ts >= v[S_RL_CMD_T] and (math.isnan(v[S_RL_PEAK]) or tilt > v[S_RL_PEAK]):
        v[S_RL_PEAK] = tilt


# ================================================================== the Python side
def _fault_row(f: Fault, n_rotors: int) -> np.ndarray:
    """One fault as a row of the kernel's fault table (:func:`sitl.faults.fault_row`)."""
    if f.target == "rotor" and not 1 <= f.rotor <= n_rotors:
        raise BatchError(f"rotor {f.rotor} does not exist (1..{n_rotors})")
    return fault_row(f)


def _check_base(sc: Scenario) -> None:
    if sc.noise.has_actuator_noise:
        raise BatchError("actuator noise is not supported by the batched simulator")
    if sc.engine_mul and any(m != 1.0 for m in sc.engine_mul):
        raise BatchError("engine_mul is not supported by the batched simulator")
    if sc.compensation.effectiveness is not None:
        raise BatchError("compensation.effectiveness is not supported by the batched simulator")
    if not sc.initial.armed:
        raise BatchError("the batched simulator starts armed (initial.armed = true)")


def _params(sc: Scenario, err_limit_m: float) -> np.ndarray:
    prof = sc.vehicle
    pp = PhysicsParams.from_profile(prof)
    ctl = CascadeController(prof, sc.control, 1.0 / sc.rates.control_hz)
    P = np.zeros(NP)
    P[P_M], P[P_G] = pp.mass_kg, pp.gravity_m_s2
    P[P_KX], P[P_KY], P[P_KZ] = pp.kx_over_m_1_s, pp.ky_over_m_1_s, pp.kz_over_m_1_s
    P[P_JX], P[P_JY], P[P_JZ] = pp.jx_kg_m2, pp.jy_kg_m2, pp.jz_kg_m2
    P[P_KP], P[P_KQ], P[P_KR] = pp.kp_n_m_s, pp.kq_n_m_s, pp.kr_n_m_s
    P[P_JT] = pp.rotor_inertia_kg_m2
    P[P_DT] = sc.rates.dt_s
    P[P_ALPHA] = motor_lag_factor(sc.rates.dt_s, prof.motor_time_constant_s)
    P[P_HZ] = sc.rates.physics_hz
    P[P_W2LO], P[P_W2HI] = prof.omega_sq_min_rad2_s2, prof.omega_sq_max_rad2_s2
    P[P_WEIGHT] = prof.weight_n
    P[P_PFTC_T], P[P_PFTC_P], P[P_PFTC_Q], P[P_PFTC_R] = ctl.pftc_scale
    P[P_CRASH_V], P[P_CRASH_TILT] = sc.contact.crash_speed_m_s, sc.contact.crash_tilt_rad
    P[P_NOISE_TS] = sc.noise.sample_time_s
    P[P_ERR_LIM] = err_limit_m
    P[P_KR2] = pp.yaw_drag_quadratic_n_m_s2
    P[P_RL_VZ] = sc.rotor_loss.descent_speed_m_s
    return P


@dataclass
class _RotorLossArrays:
    """Each vehicle's rotor-loss design (sitl.rotor_loss.RotorLossDesign's arrays; zeros for a
    vehicle without the landing)."""

    constants: np.ndarray  # (B, N_LAW_CONST)
    schedule: np.ndarray  # (B, points, N_SCHED_COL)
    mix_inverse: np.ndarray  # (B, 3, 3)
    mix_forward: np.ndarray  # (B, 3, 3)
    rest: np.ndarray  # (B, 3) int64


def _rotor_loss_setup(sc: Scenario, vehicles: Sequence[VehicleSetup], S: np.ndarray) -> _RotorLossArrays:
    """The designs, the command ticks and the outcome fields of the vehicles that fly the
    rotor-loss landing (the design Simulator.start_rotor_loss makes: same profile, control period
    and ``[rotor_loss]`` configuration)."""
    nb = len(vehicles)
    cfg = sc.rotor_loss
    rates = sc.rates
    hz = rates.physics_hz
    control_dt_s = (hz // rates.control_hz) * rates.dt_s
    arrs = _RotorLossArrays(np.zeros((nb, N_LAW_CONST)), np.zeros((nb, cfg.schedule_points, N_SCHED_COL)),
                            np.zeros((nb, 3, 3)), np.zeros((nb, 3, 3)), np.zeros((nb, 3), dtype=np.int64))
    S[:, S_RL_PHASE] = RL_NONE
    S[:, [S_RL_STABLE, S_RL_PEAK, S_TD_V, S_TD_T]] = np.nan
    for b, vs in enumerate(vehicles):
        cmd_s = vs.rotor_loss_command_s
        if cmd_s is None:
            continue
        if not 1 <= vs.rotor_loss_rotor <= sc.vehicle.n_rotors:
            raise BatchError(f"rotor {vs.rotor_loss_rotor} does not exist (1..{sc.vehicle.n_rotors})")
        try:
            d = design(sc.vehicle, vs.rotor_loss_rotor, control_dt_s, cfg)
        except RotorLossError as exc:
            raise BatchError(f"no rotor-loss landing for rotor {vs.rotor_loss_rotor}: {exc}") from exc
        arrs.constants[b], arrs.schedule[b] = d.constants, d.schedule
        arrs.mix_inverse[b], arrs.mix_forward[b], arrs.rest[b] = d.mix_inverse, d.mix_forward, d.rest
        S[b, S_RL_PHASE] = RL_PENDING
        S[b, S_RL_CMD_TICK] = math.ceil(cmd_s * hz - WHOLE_TICKS_TOL)
        S[b, S_RL_CMD_T] = cmd_s
        S[b, S_RL_ONSET] = min(vs.rotor_loss_starts_s)
        S[b, S_RL_NX:S_RL_NZ + 1] = d.equilibrium.axis_body
        S[b, S_RL_RBAR] = d.equilibrium.yaw_rate_rad_s
    return arrs


def _blocks(S: np.ndarray, n_rotors: int, omega0_rad_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vehicles' hot state as blocks of LANES lanes (H_* rows; the kernel writes the state
    back into ``S`` after every chunk), their rotor rows (ω and its target, both ``omega0``), and
    each block's count of real vehicles. The lanes past the last vehicle are padding: crashed,
    so that nothing moves them."""
    nb = S.shape[0]
    nblk = (nb + LANES - 1) // LANES
    H = np.zeros((nblk, NH, LANES))
    pad = np.zeros((nblk * LANES, S.shape[1]))
    pad[:nb] = S
    pad[nb:, S_CRASH] = 1.0
    lanes = pad.reshape(nblk, LANES, -1).transpose(0, 2, 1)
    H[:, H_X:H_R + 1] = lanes[:, 0:12]
    H[:, H_CRASH] = lanes[:, S_CRASH]
    H[:, H_GND] = lanes[:, S_GND]
    RB = np.full((nblk, 2 * n_rotors * LANES), omega0_rad_s)
    NV = np.array([min(LANES, nb - k * LANES) for k in range(nblk)], dtype=np.int64)
    return H.reshape(nblk, NH * LANES), RB, NV


def _draw_counts(sc: Scenario, bounds: Sequence[tuple[int, int]]) -> list[int]:
    """Sensor-noise draws per chunk: BandLimitedNoise.at's schedule on the control ticks."""
    hz = sc.rates.physics_hz
    ce = hz // sc.rates.control_hz
    ts = sc.noise.sample_time_s
    nxt = 0.0
    out = []
    for t0, t1 in bounds:
        k = 0
        for tick in range(((t0 + ce - 1) // ce) * ce, t1, ce):
            t = tick / hz
            if t + DUE_SLACK_S >= nxt:
                k += 1
                nxt = next_sample_s(t, ts)
        out.append(k)
    return out


@jit()
def _draw_normals(gen: np.random.Generator, out: np.ndarray) -> None:
    """``out`` (draws × 12) filled with ``gen``'s next standard normals in row order: the stream
    ``BandLimitedNoise`` draws (numba's Generator runs NumPy's algorithms on the same bit
    generator, so the values are NumPy's, at half the cost of ``standard_normal(out=...)``
    here, measured)."""
    for k in range(out.shape[0]):
        for i in range(out.shape[1]):
            out[k, i] = gen.standard_normal()


@contextlib.contextmanager
def _noise_drawer(rngs: Sequence[np.random.Generator]) -> Iterator[Callable[[np.ndarray, int], None]]:
    """``draw(buf, nd)``: each vehicle's next ``nd`` sensor-noise samples (12 normals each, the
    stream ``BandLimitedNoise`` draws) into its lane of ``buf`` (blocks × draws × LANES × 12:
    a block's draws side by side, in the order the kernel reads them), in place. Why threads:
    the draws release the GIL, so they use every core while the parallel loop waits for them;
    each vehicle has its own generator, so the values do not depend on which thread draws them."""
    n_threads = min(len(rngs), _num_threads())

    def fill(buf: np.ndarray, nd: int, lo: int, hi: int) -> None:
        for b in range(lo, hi):
            _draw_normals(rngs[b], buf[b // LANES, :nd, b % LANES])

    if n_threads <= 1:
        yield lambda buf, nd: fill(buf, nd, 0, len(rngs))
        return
    cuts = [len(rngs) * k // n_threads for k in range(n_threads + 1)]
    with ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="batch-noise") as pool:
        def draw(buf: np.ndarray, nd: int) -> None:
            for f in [pool.submit(fill, buf, nd, lo, hi) for lo, hi in itertools.pairwise(cuts)]:
                f.result()

        yield draw


def _num_threads() -> int:
    """The threads of the parallel loop (numba's setting), 1 without the JIT."""
    if not JIT_ACTIVE:
        return 1
    import numba

    return int(numba.get_num_threads())


def run_batch(
    base: Scenario,
    vehicles: Sequence[VehicleSetup],
    *,
    ato: AtoInputs | None = None,
    duration_s: float | None = None,
    err_limit_m: float = 1.0,
    record_hz: float | None = None,
    chunk_s: float = 10.0,
    progress: Callable[[float], None] | None = None,
) -> BatchResult:
    """Fly every vehicle of ``vehicles`` on the base scenario's vehicle, rates, initial state,
    trajectory, gains, sensor-noise powers and contact limits.

    ``record_hz`` (dividing the physics rate) records true/measured state, U and rotor
    commands, and f̂ at the observer rate; leave it ``None`` for sweeps (memory: B × N × 32).
    ``progress(fraction)`` is called after each time chunk. With ``NUMBA_DISABLE_JIT=1`` (or
    without numba) the same kernel runs as plain Python.
    """
    _check_base(base)
    vehicles = tuple(vehicles)
    if not vehicles:
        raise BatchError("no vehicles")
    prof = base.vehicle
    n = prof.n_rotors
    nb = len(vehicles)
    rates = base.rates
    hz = rates.physics_hz
    ce = hz // rates.control_hz
    if any(v.controller == "aftc" for v in vehicles):
        if ato is None:
            raise BatchError("AFTC vehicles need the observer's inputs (ato=AtoInputs(...))")
    oe = ce
    if ato is not None:
        oe = round(ato.dt_s * hz)
        if abs(oe - ato.dt_s * hz) > WHOLE_TICKS_TOL or oe % ce != 0:
            raise BatchError(f"observer period {ato.dt_s} s must be a whole number of control periods")
    dur = base.duration_s if duration_s is None else duration_s
    n_ticks = round(dur * hz)
    P = _params(base, err_limit_m)
    # the controller's gains from the same design code the Simulator's controller uses (eq. 34)
    gains = CascadeController(prof, base.control, 1.0 / rates.control_hz).gains
    IP = np.zeros(NI, dtype=np.int64)
    IP[I_CTRL_EVERY] = ce
    IP[I_OBS_EVERY] = oe
    IP[I_RK4] = 1 if rates.integrator == "rk4" else 0
    rec_every = 0
    if record_hz is not None:
        rec_every = round(hz / record_hz)
        if rec_every < 1 or abs(rec_every * record_hz - hz) > WHOLE_TICKS_TOL:
            raise BatchError(f"record_hz {record_hz} must divide the physics rate {hz} Hz")
    IP[I_REC_EVERY] = max(1, rec_every)
    nz = base.noise
    IP[I_SENSOR] = 1 if nz.has_sensor_noise else 0
    IP[I_RL_EVERY] = hz // rates.output_hz
    IP[I_RL_NEED] = round(STABLE_HOLD_S * rates.output_hz)
    sensor_std = np.array([math.sqrt(p / nz.sample_time_s) for p in nz.sensor_power])

    mixer = prof.mixer()
    mix = np.array(mixer.matrix)
    inv = np.array(mixer.inverse)
    coll = np.array(mixer.collective)
    spins = np.array(PhysicsParams.from_profile(prof).spins, dtype=np.float64)
    traj = base.trajectory.build()
    traj_t = np.array([w.t_s for w in traj.waypoints])
    traj_p = np.array([w.pos_m for w in traj.waypoints])
    traj_yaw = np.array([w.yaw_rad for w in traj.waypoints])
    ato_pa = ato.params if ato is not None else np.zeros(thau.params_size(n))
    ato_co = ato.coefficients if ato is not None else np.zeros(thau.C_SIZE)
    if ato_pa.shape != (thau.params_size(n),):
        raise BatchError(f"AtoInputs.params has shape {ato_pa.shape}, "
                         f"need ({thau.params_size(n)},) for {n} rotors")
    # Read-only copies: the observer's kernels then compile for the batch as specializations of
    # their own (numba keys them by the arrays' mutability). Sharing the companion's made its
    # replays round differently in the last bits whenever the batch had filled numba's disk
    # cache first (the same signature, compiled in the batch's process, gave other code).
    ato_pa = ato_pa.copy()
    ato_co = ato_co.copy()
    ato_pa.setflags(write=False)
    ato_co.setflags(write=False)

    # -- initial per-vehicle state (Simulator.__init__)
    ini = base.initial
    S = np.zeros((nb, NS))
    S[:, 0:12] = [*ini.pos_m, *ini.vel_m_s, *ini.euler_rad, *ini.rates_rad_s]
    on_ground = ini.pos_m[2] <= 0.0
    if on_ground:
        S[:, [2, 3, 4, 5, 6, 7, 9, 10, 11]] = 0.0
    S[:, S_GND] = 1.0 if on_ground else 0.0
    S[:, S_Y:S_Y + 12] = S[:, 0:12]
    S[:, S_CRASH_T] = np.nan
    S[:, S_ERR_T] = np.nan
    S[:, S_TILT_MAX] = 1.0  # min cos(tilt) while running
    S[:, S_A_INIT] = 1.0
    S[:, S_A_FRESH] = 1.0
    rl = _rotor_loss_setup(base, vehicles, S)
    hover_w2 = prof.hover_omega_sq_rad2_s2
    spin = ini.hover_rotors
    CMD = np.full((nb, n), hover_w2 if spin else 0.0)
    S[:, S_UCMD] = prof.weight_n if spin else 0.0
    ATO = np.array([thau.new_state(n)] * nb)
    modes = np.array([CONTROLLERS.index(v.controller) for v in vehicles], dtype=np.int64)
    nfmax = max(1, max(len(v.faults) for v in vehicles))
    FT = np.zeros((nb, nfmax, NF))
    NFV = np.zeros(nb, dtype=np.int64)
    for b, vs in enumerate(vehicles):
        for k, f in enumerate(vs.faults):
            FT[b, k] = _fault_row(f, n)
        NFV[b] = len(vs.faults)
    sensor_rngs = [np.random.default_rng(v.seed).spawn(2)[0] for v in vehicles] if IP[I_SENSOR] else []

    n_rec = n_ticks // rec_every if rec_every else 0
    REC = np.zeros((nb, n_rec, R_CMD + n))
    n_fh = (n_ticks + oe - 1) // oe if rec_every else 0
    FH = np.zeros((nb, n_fh, 4))

    chunk = max(ce, round(chunk_s * hz) // ce * ce)
    bounds = [(t0, min(n_ticks, t0 + chunk)) for t0 in range(0, n_ticks, chunk)]
    draws = _draw_counts(base, bounds) if IP[I_SENSOR] else [0] * len(bounds)
    if not JIT_ACTIVE and nb * n_ticks > SLOW_WITHOUT_JIT_TICKS:
        warnings.warn(f"no JIT (numba missing or NUMBA_DISABLE_JIT): {nb} flights of {dur:g} s in plain "
                      "Python take ~40 s per 300 s flight", stacklevel=2)
    # One noise buffer for every chunk, each vehicle's draws written in place by its own generator.
    # numba's parallel loop gives each thread a fixed share of the vehicles (with numba's OpenMP
    # layer whatever numba.parallel_chunksize asks, measured); a pool of Python threads calling the
    # kernel on a few vehicles at a time balanced better but cost ~20 % more CPU per vehicle-tick
    # with the observer in the loop (measured), so the parallel loop stays.
    H, RB, NV = _blocks(S, n, math.sqrt(hover_w2) if spin else 0.0)
    WK = np.zeros((H.shape[0], 6 * n + 12 + 2 * LANES))  # each block's scratch (_fly_block)
    NOISE = np.zeros((H.shape[0], max([1, *draws]), LANES, N_STATE))
    with _noise_drawer(sensor_rngs) as draw:
        for (t0, t1), nd in zip(bounds, draws, strict=True):
            draw(NOISE, nd)
            _fly_blocks(P, IP, gains, H, RB, WK, NV, S, CMD, ATO, modes, FT, NFV, NOISE, sensor_std, mix, inv,
                        coll, spins, traj_t, traj_p, traj_yaw, ato_pa, ato_co, rl.constants, rl.schedule,
                        rl.mix_inverse, rl.mix_forward, rl.rest, t0, t1, REC, FH)
            if progress is not None:
                progress(t1 / n_ticks)

    err_n = np.maximum(S[:, S_ERR_N], 1.0)
    res = BatchResult(
        setups=vehicles,
        duration_s=dur,
        crashed=S[:, S_CRASH] != 0.0,
        crash_time_s=S[:, S_CRASH_T].copy(),
        max_pos_err_m=np.sqrt(S[:, S_ERR_MAX]),
        rms_pos_err_m=np.sqrt(S[:, S_ERR_SQ] / err_n),
        first_exceed_s=S[:, S_ERR_T].copy(),
        max_tilt_rad=np.arccos(np.clip(S[:, S_TILT_MAX], -1.0, 1.0)),
        saturated_frac=S[:, S_SAT_N] / np.maximum(1.0, n_ticks / ce),
        final_state=S[:, 0:12].copy(),
        touchdown_speed_m_s=S[:, S_TD_V].copy(),
        touchdown_time_s=S[:, S_TD_T].copy(),
        disarmed=S[:, S_RL_PHASE] == RL_DISARMED,
        spin_stable_after_s=S[:, S_RL_STABLE].copy(),
        peak_axis_tilt_rad=S[:, S_RL_PEAK].copy(),
        err_limit_m=err_limit_m,
    )
    if rec_every:
        res.record_time_s = (np.arange(n_rec) + 1) * rec_every / hz
        res.record = REC
        res.f_hat = FH
        res.f_hat_time_s = np.arange(n_fh) * oe / hz
    res.extra["final_psi_wrapped"] = np.array([wrap_pi(float(x)) for x in S[:, 8]])
    return res


#: warm_up's sensor noise: any power > 0, so that the noise drawer is compiled too
_WARM_UP_NOISE_POWER = 1e-6


def warm_up() -> float:
    """Compile the kernels (or load them from numba's cache); returns the seconds it took."""
    import time

    from sitl.noise import NoiseConfig
    from sitl.scenario import load_scenario

    t = time.monotonic()
    sc = load_scenario("rectangle_fault_free")
    sc = sc.replace(duration_s=0.01, noise=NoiseConfig(sample_time_s=sc.noise.sample_time_s,
                                                       pos_power=(_WARM_UP_NOISE_POWER,) * 3))
    run_batch(sc, [VehicleSetup()])
    return time.monotonic() - t


__all__ = [
    "AtoInputs", "BatchError", "BatchResult", "CONTROLLERS", "HAVE_NUMBA", "JIT_ACTIVE", "VehicleSetup",
    "run_batch", "warm_up",
]
