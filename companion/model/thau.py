"""The observers' law (§3): the Thau detection observer and the adaptive Thau observer, once.

Owns: the equations in plain floats (:func:`model_inputs` for eq. 9 and the torque rows of
eq. 1, :func:`thau_rhs` for eq. 12, :func:`ato_rhs` for eqs. 16 and 20, with the corrections of
docs/paper_errata.md; :class:`ThauReference`, one vehicle's per-sample observers written like the
paper), the flat buffer layouts (offsets computed from the channel sizes) and the compiled
kernels that run the same law per sample: :func:`ato_step` (motor lag, model, estimator: what a
simulator's AFTC needs) and :func:`observer_kernel` (the companion's whole per-sample arithmetic:
that, plus detection, residual evaluation and the per-rotor offsets).
Must not touch: which step a sample takes (init / run / freeze: the caller decides), contact,
rollback, isolation, configuration files, I/O. Pure math: importing this module compiles
nothing.

The law per channel (docs/observers.md): with ``h(x, u)`` evaluated at the *measured* attitude,
velocity and rates, each channel (thrust along the body z axis b3, roll, pitch, yaw) is linear
in its own states; its inputs are ``w = (y, a, c)``: the measured output (position or angle),
the model's known acceleration and the Euler-kinematic term (``angle' = rate + c``, 0 for
positions). The detection observer (eq. 12, K = [2θ, θ²] from eqs. 13–14 with θP) has the states
(ŷ, rate); the estimator (eq. 16 with the adaptive law eq. 20) adds f̂. Each channel is
discretized exactly for inputs linear between two samples: ``x₁ = Φ x₀ + G0 w₀ + G1 w₁``
(``companion.observers.foh_matrices``); the kernels read (Φ, G0, G1) row by row from ``co``.

The kernels are numba functions on flat float64 arrays (compiled with
:func:`companion.model.jit.jit` ``exact=True``: no fast-math, so the compiled code rounds as the
interpreter does and :func:`python_version` of a kernel gives the same bits). They call each
other, so a caller's own numba kernel can call :func:`ato_step` per vehicle and tick.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable, Sequence
from typing import Any

from companion.model.jit import jit
from companion.model.mixer import MIN_EFFECTIVENESS


# ============================================================================ buffer layouts
class _Layout:
    """Consecutive named blocks of one flat float buffer; each offset follows from the sizes
    of the blocks before it."""

    def __init__(self) -> None:
        self.size = 0

    def block(self, n: int) -> int:
        off = self.size
        self.size += n
        return off


#: a channel's inputs w = (y, a, c): measured output, known acceleration, kinematic term
N_INPUTS = 3
IN_Y, IN_ACC, IN_KIN = 0, 1, 2
#: states of a detection channel (ŷ, rate) and of an estimator channel (ŷ, rate, f̂)
DET_STATES = 2
ATO_STATES = 3


def row_size(n_states: int) -> int:
    """One discretized row: Φ[i][:] (n_states), then G0[i][:] and G1[i][:] (one per input)."""
    return n_states + 2 * N_INPUTS


def channel_size(n_states: int) -> int:
    return n_states * row_size(n_states)


# ``co``: the discretized channels for the current sample interval, in this order.
_co = _Layout()
#: the estimator's 2-state (k1, k2) observer on the position components perpendicular to b3
C_PERP = _co.block(channel_size(DET_STATES))
#: estimator channels: thrust along b3, then roll, pitch, yaw
C_THRUST = _co.block(channel_size(ATO_STATES))
C_ROT = _co.block(3 * channel_size(ATO_STATES))
#: detection channels thrust, roll, pitch, yaw (x, y, z share the thrust channel's)
C_DET = _co.block(4 * channel_size(DET_STATES))
C_SIZE = _co.size
_R2 = row_size(DET_STATES)
_R3 = row_size(ATO_STATES)
_CH3 = channel_size(ATO_STATES)
_CH2 = channel_size(DET_STATES)

# One sample's channel inputs, six channels x, y, z, φ, θ, ψ (ψ unwrapped): outputs y,
# known accelerations a, and the kinematic terms c of the three angles.
_w = _Layout()
W_Y = _w.block(6)
W_ACC = _w.block(6)
W_KIN = _w.block(3)
W_SIZE = _w.size

# ``st``: one vehicle's observer state.
_st = _Layout()
S_POS = _st.block(3)  # estimator position states (world)
S_VEL = _st.block(3)  # estimator velocity states (world)
#: estimator (angle, body rate, f̂) per torque axis roll, pitch, yaw
S_ROT = _st.block(3 * ATO_STATES)
ROT_ANGLE, ROT_RATE, ROT_F = 0, 1, 2
S_FT = _st.block(1)  # f̂_T [N]
#: f̂ (thrust, roll, pitch, yaw) in the state
F_HAT = (S_FT, S_ROT + ROT_F, S_ROT + ATO_STATES + ROT_F, S_ROT + 2 * ATO_STATES + ROT_F)
S_DET = _st.block(6 * DET_STATES)  # detection observer (ŷ, rate) for x, y, z, φ, θ, ψ
S_PREV = _st.block(W_SIZE)  # the previous sample's channel inputs
S_FILT = _st.block(4)  # filtered residuals
S_RAWP = _st.block(4)  # previous raw residuals
S_HASP = _st.block(1)  # previous raw residuals exist (0/1)
S_DIFF = _st.block(4)  # EWMA of (Δr)²/2
S_ABOVE = _st.block(4)  # over the threshold since [s] (NaN: not)
S_BELOW = _st.block(4)  # under it (while detected) since [s] (NaN: not)
S_DETECTED = _st.block(4)  # detected (0/1)
S_THR = _st.block(4)  # thresholds
S_WARM = _st.block(1)  # no decisions before this time [s]
S_EV_DT = _st.block(1)  # interval the evaluator coefficients are for [s]
S_EV_A = _st.block(1)  # evaluation filter gain per sample
S_EV_AN = _st.block(1)  # noise EWMA gain per sample
S_EV_SHRINK = _st.block(1)  # white-noise variance ratio through the filter, a/(2−a)
S_PSI_PREV = _st.block(1)  # last wrapped ψ
S_PSI_UNW = _st.block(1)  # unwrapped ψ
S_LAG_DT = _st.block(1)  # interval the lag coefficients are for [s]
S_LAG_K = _st.block(1)  # state factor exp(−dt/τ)
S_LAG_R = _st.block(1)  # command-ramp factor
S_NOW = _st.block(W_SIZE)  # this sample's channel inputs
S_RATE = _st.block(6)  # this sample's measured velocity and body rates (the channels' rates)
S_B3 = _st.block(3)  # this sample's body z axis in the world frame
S_U = _st.block(4)  # this sample's U from the lagged rotors (healthy)
#: then per rotor: the lagged motor variable (ω or ω²), the previous command in that variable,
#: the lagged ω²
S_ROTORS = _st.size


def state_size(n_rotors: int) -> int:
    return S_ROTORS + 3 * n_rotors


def new_state(n_rotors: int) -> list[float]:
    """A state for a fresh start (f̂ = 0; the first step must be :data:`A_INIT` with ``fresh``)."""
    st = [0.0] * state_size(n_rotors)
    st[S_EV_DT] = st[S_LAG_DT] = -1.0  # no interval seen yet
    return st


# ``pa``: constant parameters (vehicle, configuration), built by companion.observers.kernel_params.
_pa = _Layout()
P_MASS = _pa.block(1)
P_G = _pa.block(1)
P_J = _pa.block(3)  # J_x, J_y, J_z
P_JR = _pa.block(1)  # rotor inertia (0: no gyroscopic term)
P_KV = _pa.block(3)  # linear drag per world axis
P_KW = _pa.block(3)  # angular drag per body axis
P_TAU = _pa.block(1)  # motor time constant (0: no lag)
P_ON_SPEED = _pa.block(1)  # the lag acts on ω (1) or on ω² (0)
P_FOH = _pa.block(1)  # the command ramps between samples (1) or holds (0)
P_KSIGMA_SQ = _pa.block(1)
P_KSIGMA = _pa.block(1)
P_CONFIRM = _pa.block(1)
P_RELEASE = _pa.block(1)
P_ADAPTIVE = _pa.block(1)
P_WARMUP = _pa.block(1)
P_FILTER_S = _pa.block(1)
P_NOISE_S = _pa.block(1)
P_FLOORS = _pa.block(4)
P_DIST_VAR = _pa.block(4)
P_EFF_MIN_W = _pa.block(1)  # below this lagged ω² a rotor's effectiveness is unknown (1)
#: then per rotor: spin (n), the mixer rows (4 × n, row-major), its inverse (n × 4)
P_ROTORS = _pa.size


def params_size(n_rotors: int) -> int:
    return P_ROTORS + 9 * n_rotors


# ``out``: what one sample of :func:`observer_kernel` yields.
_out = _Layout()
O_F = _out.block(4)  # f̂
O_R = _out.block(4)  # raw residuals (thrust along b3 [m], roll/pitch/yaw [rad])
O_THR = _out.block(4)  # thresholds
O_DET = _out.block(4)  # detected (0/1)
O_NEW = _out.block(4)  # newly detected this sample (0/1)
O_U = _out.block(4)  # U from the lagged rotors
#: then per rotor: ω² offset (mixer inverse of f̂), effectiveness, lagged ω²
O_ROTORS = _out.size


def out_size(n_rotors: int) -> int:
    return O_ROTORS + 3 * n_rotors


#: what the kernels do with a sample after the motor lag and the model (the caller decides):
#: hold every state / initialise from the measurement / restart the detection observer only /
#: integrate
A_FROZEN, A_INIT, A_RESTART, A_RUN = 0, 1, 2, 3


# ============================================================================ §3 in plain floats
# The reference: the same law as the kernels below, written as the paper writes it, one
# function per equation and a per-sample observer on tuples. It is what the kernels are tested
# against (tests/unit/test_thau.py); nothing at run time uses it.
Vec = tuple[float, ...]
#: a discretized channel: (Φ, G0, G1), rows of floats
Matrices = tuple[tuple[Vec, ...], tuple[Vec, ...], tuple[Vec, ...]]


def body_z_axis(phi: float, theta: float, psi: float) -> Vec:
    """b3 = R(φ, θ, ψ)·(0, 0, 1): the vector eq. 9 multiplies the thrust by."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct)


def h_translational(b3: Vec, u_t: float, velocity: Vec, mass: float, g: float, k_v: Vec) -> Vec:
    """Eq. 9 with linear drag: ẍ = b3·U_T/m − (0, 0, g) − k_v∘v/m, the model's known part."""
    return tuple(b3[i] * (u_t / mass) - (g if i == 2 else 0.0) - k_v[i] * velocity[i] / mass
                 for i in range(3))


def h_rotational(rates: Vec, u_tau: Vec, inertia: Vec, h_rotor: float, k_w: Vec) -> Vec:
    """Eq. 1's torque rows (gyroscopic sign corrected, docs/paper_errata.md):
    J ω̇ = U_τ − ω × Jω − ω × (0, 0, h_r) − k_ω∘ω."""
    (p, q, r), (jx, jy, jz) = rates, inertia
    return ((u_tau[0] + (jy - jz) * q * r - q * h_rotor - k_w[0] * p) / jx,
            (u_tau[1] + (jz - jx) * r * p + p * h_rotor - k_w[1] * q) / jy,
            (u_tau[2] + (jx - jy) * p * q - k_w[2] * r) / jz)


def euler_rate_excess(euler: Vec, rates: Vec) -> Vec:
    """c in ``angle' = rate + c``: the ZYX Euler kinematics W(φ, θ)·ω minus ω, exact."""
    (phi, theta, _), (_, q, r) = euler, rates
    cf, sf, tt = math.cos(phi), math.sin(phi), math.tan(theta)
    return (sf * tt * q + cf * tt * r, (cf - 1.0) * q - sf * r, (sf * q + cf * r) / math.cos(theta) - r)


def thau_rhs(x_hat: Vec, w: Vec, k1: float, k2: float) -> Vec:
    """Eq. 12 for one channel, K = [k1, k2] = [2θ, θ²] (eqs. 13–14 with θP): with w = (y, a, c),
    ŷ' = rate + c + k1 (y − ŷ), rate' = a + k2 (y − ŷ)."""
    y, a, c = w
    e_y = y - x_hat[0]
    return (x_hat[1] + c + k1 * e_y, a + k2 * e_y)


def ato_rhs(x_hat: Vec, w: Vec, k1: float, k2: float, gamma_g: float, sigma_gamma: float,
            inertia: float) -> Vec:
    """Eq. 16 with the adaptive law eq. 20 for one channel on (ŷ, rate, f̂), F = 1/J:
    f̂' = ΓG (y − ŷ) − σΓ f̂."""
    y, a, c = w
    e_y = y - x_hat[0]
    f_hat = x_hat[2]
    return (x_hat[1] + c + k1 * e_y, a + f_hat / inertia + k2 * e_y, gamma_g * e_y - sigma_gamma * f_hat)


def hold_step(m: Matrices, x: Vec, w0: Vec, w1: Vec) -> Vec:
    """One interval of a channel for inputs linear from w0 to w1: x₁ = Φ x + G0 w₀ + G1 w₁."""
    phi, g0, g1 = m
    return tuple(sum(phi[i][j] * x[j] for j in range(len(x))) + sum(g0[i][k] * w0[k] for k in range(N_INPUTS))
                 + sum(g1[i][k] * w1[k] for k in range(N_INPUTS)) for i in range(len(x)))


#: the channels' order in ``matrices(dt_s)`` (as in ``co``)
_CH_PERP, _CH_THRUST, _CH_ROT, _CH_DET = 0, 1, 2, 5


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


class ThauReference:
    """One vehicle's observers per sample in plain floats: motor lag, h(x, u), the adaptive
    Thau estimator and the Thau detection observer's raw residuals.

    ``pa`` the kernels' parameters (read into named fields here); ``matrices(dt_s)`` the
    discretized channels in the kernels' ``co`` order (perpendicular, thrust, roll, pitch, yaw,
    then detection thrust, roll, pitch, yaw). :meth:`step` takes the kernels' arguments."""

    def __init__(self, pa: Sequence[float], n_rotors: int,
                 matrices: Callable[[float], Sequence[Matrices]]) -> None:
        n = self.n = n_rotors
        self.mass, self.g = pa[P_MASS], pa[P_G]
        self.inertia = tuple(pa[P_J:P_J + 3])
        self.rotor_inertia, self.tau = pa[P_JR], pa[P_TAU]
        self.k_v, self.k_w = tuple(pa[P_KV:P_KV + 3]), tuple(pa[P_KW:P_KW + 3])
        self.on_speed, self.foh = pa[P_ON_SPEED] != 0.0, pa[P_FOH] != 0.0
        self.spins = tuple(pa[P_ROTORS:P_ROTORS + n])
        self.mix = tuple(tuple(pa[P_ROTORS + n * (1 + i):P_ROTORS + n * (2 + i)]) for i in range(4))
        self.matrices = matrices
        self.lagged = [0.0] * n  # ω or ω² after the lag
        self.cmd_prev = [0.0] * n  # the previous command, same variable
        self.pos, self.vel = [0.0] * 3, [0.0] * 3
        self.f_t = 0.0
        self.rot: list[Vec] = [(0.0, 0.0, 0.0)] * 3  # (angle, rate, f̂) per torque axis
        self.det: list[Vec] = [(0.0, 0.0)] * 6  # (ŷ, rate) for x, y, z, φ, θ, ψ
        self.w_prev: list[Vec] = [(0.0, 0.0, 0.0)] * 6
        self.psi_prev = self.psi = 0.0

    @property
    def f_hat(self) -> Vec:
        return (self.f_t, self.rot[0][2], self.rot[1][2], self.rot[2][2])

    @f_hat.setter
    def f_hat(self, f: Vec) -> None:
        self.f_t = f[0]
        self.rot = [(x[0], x[1], f[1 + i]) for i, x in enumerate(self.rot)]

    def _lag(self, cmd: Sequence[float], fresh: int, dt_s: float, at_rest: int) -> None:
        cur = [(math.sqrt(w) if w > 0.0 else 0.0) if self.on_speed else w for w in cmd]
        if fresh:
            self.lagged = [0.0 if at_rest else c for c in cur]
        elif dt_s > 0.0:
            k = math.exp(-dt_s / self.tau) if self.tau > 0.0 else 0.0
            ramp = 1.0 - (self.tau / dt_s) * (1.0 - k) if self.tau > 0.0 else 1.0
            self.lagged = [k * x + (1.0 - k) * p + ramp * (c - p) if self.foh else p + (x - p) * k
                           for x, p, c in zip(self.lagged, self.cmd_prev, cur, strict=True)]
        self.cmd_prev = cur

    def step(self, cmd: Sequence[float], fresh: int, action: int, keep: int, dt_s: float, at_rest: int,
             position: Vec, velocity: Vec, euler: Vec, rates: Vec) -> tuple[Vec, Vec, Vec, Vec]:
        """One sample; returns (f̂, raw residuals (0 unless integrating), U, lagged ω²)."""
        self._lag(cmd, fresh, dt_s, at_rest)
        w2 = tuple(x * x if self.on_speed else x for x in self.lagged)
        u = tuple(sum(row[j] * w2[j] for j in range(self.n)) for row in self.mix)
        # ψ unwrapped, so that a yaw through ±π is no step for the observers
        if fresh:
            self.psi_prev = self.psi = euler[2]
        d = euler[2] - self.psi_prev
        d = d - 2.0 * math.pi if d > math.pi else d + 2.0 * math.pi if d < -math.pi else d
        self.psi_prev, self.psi = euler[2], self.psi + d
        b3 = body_z_axis(*euler)
        speeds = self.lagged if self.on_speed else tuple(math.sqrt(x) if x > 0.0 else 0.0 for x in w2)
        h_rotor = self.rotor_inertia * sum(s * w for s, w in zip(self.spins, speeds, strict=True))
        acc = h_translational(b3, u[0], velocity, self.mass, self.g, self.k_v) \
            + h_rotational(rates, u[1:], self.inertia, h_rotor, self.k_w)
        kin = (0.0, 0.0, 0.0) + euler_rate_excess(euler, rates)
        y = tuple(position) + (euler[0], euler[1], self.psi)
        rate = tuple(velocity) + tuple(rates)
        w: list[Vec] = [(y[i], acc[i], kin[i]) for i in range(6)]
        ch = self.matrices(dt_s) if action in (A_RESTART, A_RUN) else ()
        residuals: Vec = (0.0, 0.0, 0.0, 0.0)
        if action == A_INIT:
            self.pos, self.vel = list(y[:3]), list(rate[:3])
            f = self.f_hat if keep else (0.0, 0.0, 0.0, 0.0)
            self.rot = [(y[3 + i], rate[3 + i], f[1 + i]) for i in range(3)]
            self.f_t = f[0]
        elif action != A_FROZEN:
            # the thrust acts along b3: that component by the 3-state channel, which carries
            # f̂_T; the perpendicular ones by the 2-state (k1, k2) channel
            along = (_dot(b3, self.pos), _dot(b3, self.vel), self.f_t)
            w0 = tuple(_dot(b3, tuple(wp[k] for wp in self.w_prev[:3])) for k in (IN_Y, IN_ACC)) + (0.0,)
            w1 = tuple(_dot(b3, tuple(wn[k] for wn in w[:3])) for k in (IN_Y, IN_ACC)) + (0.0,)
            for i in range(3):
                across = (self.pos[i], self.vel[i])
                self.pos[i], self.vel[i] = hold_step(ch[_CH_PERP], across, self.w_prev[i], w[i])
            x_along = hold_step(ch[_CH_THRUST], along, w0, w1)
            dp, dv = x_along[0] - _dot(b3, self.pos), x_along[1] - _dot(b3, self.vel)
            self.pos = [self.pos[i] + b3[i] * dp for i in range(3)]
            self.vel = [self.vel[i] + b3[i] * dv for i in range(3)]
            self.f_t = x_along[2]
            self.rot = [hold_step(ch[_CH_ROT + i], self.rot[i], self.w_prev[3 + i], w[3 + i])
                        for i in range(3)]
        if action in (A_INIT, A_RESTART):
            self.det = [(y[i], rate[i]) for i in range(6)]
        elif action == A_RUN:
            # x, y, z share the thrust channel's gains
            self.det = [hold_step(ch[_CH_DET + max(0, i - 2)], self.det[i], self.w_prev[i], w[i])
                        for i in range(6)]
            miss = tuple(y[i] - self.det[i][0] for i in range(6))
            residuals = (_dot(b3, miss[:3]), miss[3], miss[4], miss[5])
        if action != A_FROZEN:
            self.w_prev = w
        return self.f_hat, residuals, u, w2


# ============================================================================ the compiled kernels
@jit(exact=True)
def _row2(co: Any, r: int, x0: float, x1: float, y0: float, a0: float, y1: float, a1: float) -> float:
    """Row ``r`` of a 2-state channel without kinematic input: Φᵢ·x + G0ᵢ·w₀ + G1ᵢ·w₁."""
    g0 = r + DET_STATES
    g1 = g0 + N_INPUTS
    return co[r] * x0 + co[r + 1] * x1 + co[g0 + IN_Y] * y0 + co[g0 + IN_ACC] * a0 \
        + co[g1 + IN_Y] * y1 + co[g1 + IN_ACC] * a1


@jit(exact=True)
def _row2k(co: Any, r: int, x0: float, x1: float, y0: float, a0: float, c0: float,
           y1: float, a1: float, c1: float) -> float:
    """Row ``r`` of a 2-state channel with its kinematic input."""
    g0 = r + DET_STATES
    g1 = g0 + N_INPUTS
    return co[r] * x0 + co[r + 1] * x1 + co[g0 + IN_Y] * y0 + co[g0 + IN_ACC] * a0 + co[g0 + IN_KIN] * c0 \
        + co[g1 + IN_Y] * y1 + co[g1 + IN_ACC] * a1 + co[g1 + IN_KIN] * c1


@jit(exact=True)
def _row3(co: Any, r: int, x0: float, x1: float, x2: float, y0: float, a0: float, y1: float,
          a1: float) -> float:
    """Row ``r`` of a 3-state channel without kinematic input (thrust along b3)."""
    g0 = r + ATO_STATES
    g1 = g0 + N_INPUTS
    return co[r] * x0 + co[r + 1] * x1 + co[r + 2] * x2 + co[g0 + IN_Y] * y0 + co[g0 + IN_ACC] * a0 \
        + co[g1 + IN_Y] * y1 + co[g1 + IN_ACC] * a1


@jit(exact=True)
def _row3k(co: Any, r: int, x0: float, x1: float, x2: float, y0: float, a0: float, c0: float,
           y1: float, a1: float, c1: float) -> float:
    """Row ``r`` of a 3-state channel with its kinematic input (torque axes)."""
    g0 = r + ATO_STATES
    g1 = g0 + N_INPUTS
    return co[r] * x0 + co[r + 1] * x1 + co[r + 2] * x2 + co[g0 + IN_Y] * y0 + co[g0 + IN_ACC] * a0 \
        + co[g0 + IN_KIN] * c0 + co[g1 + IN_Y] * y1 + co[g1 + IN_ACC] * a1 + co[g1 + IN_KIN] * c1


@jit(exact=True)
def _lagged(w_sq: float, on_speed: bool) -> float:
    """A command ω² in the lagged motor variable (ω or ω²)."""
    if on_speed:
        return math.sqrt(w_sq) if w_sq > 0.0 else 0.0
    return w_sq


@jit(exact=True)
def _motor_lag(st: Any, pa: Any, cmd: Any, n: int, fresh: int, dt_s: float, at_rest: int) -> None:
    """The commanded ω² through the motors' first-order lag (exact update; ZOH or a ramp)."""
    wf = S_ROTORS
    wp = S_ROTORS + n
    on_speed = pa[P_ON_SPEED] != 0.0
    if fresh:
        # Airborne, the motors are assumed settled on the first command seen (no better
        # knowledge); on the ground or disarmed at rest, so that a takeoff right after
        # start-up does not begin with a phantom thrust loss.
        st[S_LAG_DT] = -1.0
        for i in range(n):
            lagged = _lagged(cmd[i], on_speed)
            st[wf + i] = 0.0 if at_rest else lagged
            st[wp + i] = lagged
    elif dt_s > 0.0:
        tau = pa[P_TAU]
        if dt_s != st[S_LAG_DT]:
            # k for the state, r for a command ramp (FOH); kept while the interval repeats
            st[S_LAG_DT] = dt_s
            k = math.exp(-dt_s / tau) if tau > 0.0 else 0.0
            st[S_LAG_K] = k
            st[S_LAG_R] = 1.0 - (tau / dt_s) * (1.0 - k) if tau > 0.0 else 1.0
        k = st[S_LAG_K]
        rr = st[S_LAG_R]
        foh = pa[P_FOH] != 0.0
        for i in range(n):
            cur = _lagged(cmd[i], on_speed)
            pi = st[wp + i]
            if foh:
                # the command ramping from the previous sample's to this one's (the autopilot
                # updates it several times per telemetry interval): exact response to a ramp
                st[wf + i] = k * st[wf + i] + (1.0 - k) * pi + rr * (cur - pi)
            else:
                st[wf + i] = pi + (st[wf + i] - pi) * k
            st[wp + i] = cur
    else:
        for i in range(n):
            st[wp + i] = _lagged(cmd[i], on_speed)


@jit(exact=True)
def _model(st: Any, pa: Any, n: int, fresh: int, px: float, py: float, pz: float, vx: float,
           vy: float, vz: float, phi: float, theta: float, psi: float, p: float, q: float,
           r: float) -> None:
    """h(x, u) at the measured state (eq. 9 and eq. 1's torque rows): this sample's channel
    inputs, U, b3 and the lagged ω² into the state (S_NOW, S_RATE, S_B3, S_U, rotors)."""
    wf = S_ROTORS
    w2 = S_ROTORS + 2 * n
    on_speed = pa[P_ON_SPEED] != 0.0
    for i in range(n):
        w = st[wf + i]
        st[w2 + i] = w * w if on_speed else w
    rows = P_ROTORS + n
    u0 = u1 = u2 = u3 = 0.0
    for j in range(n):  # U = rows · ω² (healthy rotors), summed in rotor order
        w = st[w2 + j]
        u0 += pa[rows + j] * w
        u1 += pa[rows + n + j] * w
        u2 += pa[rows + 2 * n + j] * w
        u3 += pa[rows + 3 * n + j] * w
    if fresh:
        st[S_PSI_PREV] = psi
        st[S_PSI_UNW] = psi
    d = psi - st[S_PSI_PREV]
    if d > math.pi:
        d -= 2.0 * math.pi
    elif d < -math.pi:
        d += 2.0 * math.pi
    st[S_PSI_PREV] = psi
    st[S_PSI_UNW] += d
    cf, sf = math.cos(phi), math.sin(phi)
    ct, s_t = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    b0 = cf * s_t * cp + sf * sp
    b1 = cf * s_t * sp - sf * cp
    b2 = cf * ct
    m = pa[P_MASS]
    ut = u0 / m
    now = S_NOW
    a = now + W_ACC
    st[a] = b0 * ut - pa[P_KV] * vx / m
    st[a + 1] = b1 * ut - pa[P_KV + 1] * vy / m
    st[a + 2] = b2 * ut - pa[P_G] - pa[P_KV + 2] * vz / m
    jx, jy, jz = pa[P_J], pa[P_J + 1], pa[P_J + 2]
    jr = pa[P_JR]
    hr = 0.0
    if jr != 0.0:
        hs = 0.0
        for j in range(n):  # rotor angular momentum along body +z
            w = st[wf + j] if on_speed else (math.sqrt(st[w2 + j]) if st[w2 + j] > 0.0 else 0.0)
            hs += pa[P_ROTORS + j] * w
        hr = jr * hs
    # J ω̇ = τ − ω×Jω − ω×(0,0,h_r) − k_ω ω
    st[a + 3] = (u1 + (jy - jz) * q * r - q * hr - pa[P_KW] * p) / jx
    st[a + 4] = (u2 + (jz - jx) * r * p + p * hr - pa[P_KW + 1] * q) / jy
    st[a + 5] = (u3 + (jx - jy) * p * q - pa[P_KW + 2] * r) / jz
    # ZYX Euler kinematics minus the body rate of the same axis (exact split): angle' = rate + c
    tt = s_t / ct
    k = now + W_KIN
    st[k] = sf * tt * q + cf * tt * r
    st[k + 1] = (cf - 1.0) * q - sf * r
    st[k + 2] = (sf * q + cf * r) / ct - r
    y = now + W_Y
    st[y], st[y + 1], st[y + 2], st[y + 3], st[y + 4], st[y + 5] = px, py, pz, phi, theta, st[S_PSI_UNW]
    st[S_RATE], st[S_RATE + 1], st[S_RATE + 2], st[S_RATE + 3], st[S_RATE + 4], st[S_RATE + 5] = \
        vx, vy, vz, p, q, r
    st[S_B3], st[S_B3 + 1], st[S_B3 + 2] = b0, b1, b2
    st[S_U], st[S_U + 1], st[S_U + 2], st[S_U + 3] = u0, u1, u2, u3


@jit(exact=True)
def _estimator(st: Any, co: Any, action: int, keep: int) -> None:
    """The adaptive Thau observer (eqs. 16, 20) over one interval, or its initialisation."""
    y, a, k = S_NOW + W_Y, S_NOW + W_ACC, S_NOW + W_KIN
    y0, a0, k0 = S_PREV + W_Y, S_PREV + W_ACC, S_PREV + W_KIN
    pp, pv = S_POS, S_VEL
    if action == A_INIT:
        # states from the measurement; f̂ to zero unless kept
        for i in range(3):
            st[pp + i] = st[y + i]
            st[pv + i] = st[S_RATE + i]
            s = S_ROT + ATO_STATES * i
            st[s + ROT_ANGLE] = st[y + 3 + i]
            st[s + ROT_RATE] = st[S_RATE + 3 + i]
        if not keep:
            for i in range(4):
                st[F_HAT[i]] = 0.0
        return
    if action == A_FROZEN:
        return
    # thrust: the b3 component (taken before the step) by the 3-state channel that carries f̂_T;
    # all three axes by the 2-state channel, whose b3 part is then replaced
    b0, b1, b2 = st[S_B3], st[S_B3 + 1], st[S_B3 + 2]
    x0 = b0 * st[pp] + b1 * st[pp + 1] + b2 * st[pp + 2]
    x1 = b0 * st[pv] + b1 * st[pv + 1] + b2 * st[pv + 2]
    x2 = st[S_FT]
    for i in range(3):
        e0, e1 = st[pp + i], st[pv + i]
        w0, v0, w1, v1 = st[y0 + i], st[a0 + i], st[y + i], st[a + i]
        st[pp + i] = _row2(co, C_PERP, e0, e1, w0, v0, w1, v1)
        st[pv + i] = _row2(co, C_PERP + _R2, e0, e1, w0, v0, w1, v1)
    c0 = b0 * st[y0] + b1 * st[y0 + 1] + b2 * st[y0 + 2]
    c1 = b0 * st[a0] + b1 * st[a0 + 1] + b2 * st[a0 + 2]
    c3 = b0 * st[y] + b1 * st[y + 1] + b2 * st[y + 2]
    c4 = b0 * st[a] + b1 * st[a + 1] + b2 * st[a + 2]
    n0 = _row3(co, C_THRUST, x0, x1, x2, c0, c1, c3, c4)
    n1 = _row3(co, C_THRUST + _R3, x0, x1, x2, c0, c1, c3, c4)
    n2 = _row3(co, C_THRUST + 2 * _R3, x0, x1, x2, c0, c1, c3, c4)
    dp = n0 - (b0 * st[pp] + b1 * st[pp + 1] + b2 * st[pp + 2])
    dv = n1 - (b0 * st[pv] + b1 * st[pv + 1] + b2 * st[pv + 2])
    st[pp] += b0 * dp
    st[pp + 1] += b1 * dp
    st[pp + 2] += b2 * dp
    st[pv] += b0 * dv
    st[pv + 1] += b1 * dv
    st[pv + 2] += b2 * dv
    st[S_FT] = n2
    for i in range(3):  # torques: (angle, body rate, f̂) per axis
        c = C_ROT + _CH3 * i
        s = S_ROT + ATO_STATES * i
        e0, e1, e2 = st[s], st[s + 1], st[s + 2]
        w0, v0, g0 = st[y0 + 3 + i], st[a0 + 3 + i], st[k0 + i]
        w1, v1, g1 = st[y + 3 + i], st[a + 3 + i], st[k + i]
        for j in range(ATO_STATES):
            st[s + j] = _row3k(co, c + _R3 * j, e0, e1, e2, w0, v0, g0, w1, v1, g1)


@jit(exact=True)
def _commit(st: Any, action: int) -> None:
    """This sample becomes the previous one (not while frozen: the next step is an init)."""
    if action != A_FROZEN:
        for i in range(W_SIZE):
            st[S_PREV + i] = st[S_NOW + i]


@jit(exact=True)
def ato_step(st: Any, pa: Any, co: Any, cmd: Any, n: int, fresh: int, action: int, keep: int,
             dt_s: float, at_rest: int, px: float, py: float, pz: float, vx: float, vy: float,
             vz: float, phi: float, theta: float, psi: float, p: float, q: float, r: float) -> None:
    """The adaptive Thau observer for one sample: motor lag, h(x, u), estimator; f̂ in
    ``st[F_HAT[i]]``.

    ``st`` (:func:`state_size`), ``pa`` (:func:`params_size`), ``co`` (:data:`C_SIZE`, this
    interval's matrices), ``cmd`` the commanded ω² (n); ``fresh``: first sample (the lag starts
    settled, or at rest if ``at_rest``); ``action`` one of ``A_*``; ``keep``: an init keeps f̂;
    ``dt_s`` the interval since the previous sample (0 for the first); then the measurement in
    the model frames (NWU position/velocity, ZYX Euler angles, FLU body rates)."""
    _motor_lag(st, pa, cmd, n, fresh, dt_s, at_rest)
    _model(st, pa, n, fresh, px, py, pz, vx, vy, vz, phi, theta, psi, p, q, r)
    _estimator(st, co, action, keep)
    _commit(st, action)


@jit(exact=True)
def _detector(st: Any, co: Any, out: Any, action: int) -> None:
    """The Thau detection observer (eq. 12) over one interval and its raw residuals."""
    y, a, k = S_NOW + W_Y, S_NOW + W_ACC, S_NOW + W_KIN
    y0, a0, k0 = S_PREV + W_Y, S_PREV + W_ACC, S_PREV + W_KIN
    if action == A_INIT or action == A_RESTART:
        for i in range(6):
            st[S_DET + DET_STATES * i] = st[y + i]
            st[S_DET + DET_STATES * i + 1] = st[S_RATE + i]
        return
    if action != A_RUN:
        return
    for i in range(6):
        s = S_DET + DET_STATES * i
        e0, e1 = st[s], st[s + 1]
        w0, v0, w1, v1 = st[y0 + i], st[a0 + i], st[y + i], st[a + i]
        if i < 3:
            # x, y, z share the thrust channel's gains and have no kinematic input
            st[s] = _row2(co, C_DET, e0, e1, w0, v0, w1, v1)
            st[s + 1] = _row2(co, C_DET + _R2, e0, e1, w0, v0, w1, v1)
        else:
            c = C_DET + _CH2 * (i - 2)
            g0, g1 = st[k0 + i - 3], st[k + i - 3]
            st[s] = _row2k(co, c, e0, e1, w0, v0, g0, w1, v1, g1)
            st[s + 1] = _row2k(co, c + _R2, e0, e1, w0, v0, g0, w1, v1, g1)
    sd = S_DET
    out[O_R] = st[S_B3] * (st[y] - st[sd]) + st[S_B3 + 1] * (st[y + 1] - st[sd + 2]) \
        + st[S_B3 + 2] * (st[y + 2] - st[sd + 4])
    out[O_R + 1] = st[y + 3] - st[sd + 6]
    out[O_R + 2] = st[y + 4] - st[sd + 8]
    out[O_R + 3] = st[y + 5] - st[sd + 10]


@jit(exact=True)
def _evaluate(st: Any, pa: Any, out: Any, action: int, t_s: float, dt_s: float) -> None:
    """Residual evaluation per channel: filter, adaptive threshold, confirmation and release."""
    if action == A_INIT:
        for i in range(4):
            st[S_FILT + i] = 0.0
            st[S_DIFF + i] = 0.0
            st[S_ABOVE + i] = math.nan
            st[S_BELOW + i] = math.nan
            st[S_DETECTED + i] = 0.0
            fl = pa[P_FLOORS + i]
            x = pa[P_KSIGMA] * math.sqrt(pa[P_DIST_VAR + i])
            st[S_THR + i] = x if x > fl else fl
        st[S_HASP] = 0.0
        st[S_WARM] = t_s + pa[P_WARMUP]
        return
    if action == A_RESTART:
        for i in range(4):
            st[S_FILT + i] = 0.0
        return
    if action != A_RUN:
        return
    if dt_s != st[S_EV_DT]:
        st[S_EV_DT] = dt_s
        a = 1.0 - math.exp(-dt_s / pa[P_FILTER_S])
        st[S_EV_A] = a
        st[S_EV_AN] = 1.0 - math.exp(-dt_s / pa[P_NOISE_S])
        # variance of white noise (std σ per sample) after the first-order filter: σ² a/(2−a)
        st[S_EV_SHRINK] = a / (2.0 - a)
    a, an, shrink2, ksq = st[S_EV_A], st[S_EV_AN], st[S_EV_SHRINK], pa[P_KSIGMA_SQ]
    adaptive = pa[P_ADAPTIVE] != 0.0
    warm = t_s < st[S_WARM]
    has_prev = st[S_HASP] != 0.0
    for i in range(4):
        ri = out[O_R + i]
        f = st[S_FILT + i] + a * (ri - st[S_FILT + i])
        st[S_FILT + i] = f
        det = st[S_DETECTED + i] != 0.0
        if adaptive:
            if has_prev and not det:
                dr = ri - st[S_RAWP + i]
                st[S_DIFF + i] += an * (0.5 * dr * dr - st[S_DIFF + i])
            thr = math.sqrt(ksq * (st[S_DIFF + i] * shrink2 + pa[P_DIST_VAR + i]))
        else:
            thr = math.sqrt(ksq * pa[P_DIST_VAR + i])
        if thr < pa[P_FLOORS + i]:
            thr = pa[P_FLOORS + i]
        st[S_THR + i] = thr
        if warm:
            continue
        if f > thr or f < -thr:
            st[S_BELOW + i] = math.nan
            since = st[S_ABOVE + i]
            if since != since:
                st[S_ABOVE + i] = since = t_s
            if not det and t_s - since >= pa[P_CONFIRM]:
                st[S_DETECTED + i] = 1.0
                out[O_NEW + i] = 1.0
        else:
            st[S_ABOVE + i] = math.nan
            if det:
                since = st[S_BELOW + i]
                if since != since:
                    st[S_BELOW + i] = since = t_s
                if t_s - since >= pa[P_RELEASE]:
                    st[S_DETECTED + i] = 0.0
    for i in range(4):
        st[S_RAWP + i] = out[O_R + i]
    st[S_HASP] = 1.0


@jit(exact=True)
def _rotor_outputs(st: Any, pa: Any, out: Any, n: int) -> None:
    """f̂, thresholds, detections, and per rotor the ω² offset (mixer inverse of f̂), its
    effectiveness at the current operating point and the lagged ω², into ``out``."""
    f0, f1, f2, f3 = st[F_HAT[0]], st[F_HAT[1]], st[F_HAT[2]], st[F_HAT[3]]
    out[O_F], out[O_F + 1], out[O_F + 2], out[O_F + 3] = f0, f1, f2, f3
    for i in range(4):
        out[O_THR + i] = st[S_THR + i]
        out[O_DET + i] = st[S_DETECTED + i]
        out[O_U + i] = st[S_U + i]
    inv = P_ROTORS + 5 * n
    lo = pa[P_EFF_MIN_W]
    w2 = S_ROTORS + 2 * n
    for j in range(n):
        ij = inv + 4 * j
        o = pa[ij] * f0 + pa[ij + 1] * f1 + pa[ij + 2] * f2 + pa[ij + 3] * f3
        out[O_ROTORS + j] = o
        w = st[w2 + j]
        out[O_ROTORS + 2 * n + j] = w
        if w > lo:
            ef = (w + o) / w
            out[O_ROTORS + n + j] = 1.0 if ef > 1.0 else (MIN_EFFECTIVENESS if ef < MIN_EFFECTIVENESS else ef)
        else:
            out[O_ROTORS + n + j] = 1.0


@jit(exact=True)
def observer_kernel(st: Any, pa: Any, co: Any, cmd: Any, out: Any, n: int, fresh: int, action: int,
                    keep: int, t_s: float, dt_s: float, at_rest: int,
                    px: float, py: float, pz: float, vx: float, vy: float, vz: float,
                    phi: float, theta: float, psi: float, p: float, q: float, r: float) -> None:
    """One sample of the companion's observers: :func:`ato_step`'s estimator, the detection
    observer with its residual evaluation, and the per-rotor outputs (``out``, :func:`out_size`).
    Arguments as :func:`ato_step`'s, plus ``out`` and the sample time ``t_s``."""
    _motor_lag(st, pa, cmd, n, fresh, dt_s, at_rest)
    _model(st, pa, n, fresh, px, py, pz, vx, vy, vz, phi, theta, psi, p, q, r)
    for i in range(4):
        out[O_R + i] = 0.0
        out[O_NEW + i] = 0.0
    _estimator(st, co, action, keep)
    _detector(st, co, out, action)
    _evaluate(st, pa, out, action, t_s, dt_s)
    _commit(st, action)
    _rotor_outputs(st, pa, out, n)


# ``inp``: one sample's input to :func:`observer_step` (flags and integers as floats).
_inp = _Layout()
I_FRESH = _inp.block(1)  # the first sample after a reset (0/1)
I_ACTION = _inp.block(1)  # one of A_*
I_KEEP = _inp.block(1)  # an init keeps f̂ (0/1)
I_T = _inp.block(1)  # the sample time [s]
I_DT = _inp.block(1)  # the interval since the last sample [s]
I_AT_REST = _inp.block(1)  # on the ground or disarmed (0/1)
I_POS = _inp.block(3)  # position [m], NWU
I_VEL = _inp.block(3)  # velocity [m/s], NWU
I_EULER = _inp.block(3)  # (phi, theta, psi) [rad]
I_RATES = _inp.block(3)  # (p, q, r) [rad/s], FLU
#: then the commanded ω² per rotor [rad²/s²]
I_CMD = _inp.size


def inp_size(n_rotors: int) -> int:
    return I_CMD + n_rotors


@jit(exact=True, aot="void(f8[::1], f8[::1], f8[::1], f8[::1], f8[::1])")
def observer_step(st: Any, pa: Any, co: Any, inp: Any, out: Any) -> None:
    """:func:`observer_kernel` of one sample whose inputs are one vector (``inp``,
    :func:`inp_size`): a call from Python hands over five arrays, not 24 arguments."""
    observer_kernel(st, pa, co, inp[I_CMD:], out, len(inp) - I_CMD, int(inp[I_FRESH]),
                    int(inp[I_ACTION]), int(inp[I_KEEP]), inp[I_T], inp[I_DT], int(inp[I_AT_REST]),
                    inp[I_POS], inp[I_POS + 1], inp[I_POS + 2], inp[I_VEL], inp[I_VEL + 1], inp[I_VEL + 2],
                    inp[I_EULER], inp[I_EULER + 1], inp[I_EULER + 2],
                    inp[I_RATES], inp[I_RATES + 1], inp[I_RATES + 2])


def python_version(kernel: Callable[..., Any]) -> Callable[..., Any]:
    """``kernel`` as the plain Python it is written in, with every compiled kernel it calls
    (transitively) plain as well: the interpreted twin the compiled code is tested against."""
    fn = getattr(kernel, "py_func", kernel)
    glb = dict(fn.__globals__)
    for name in fn.__code__.co_names:
        g = glb.get(name)
        if g is not None and hasattr(g, "py_func"):
            glb[name] = python_version(g)
    return types.FunctionType(fn.__code__, glb, fn.__name__, fn.__defaults__, fn.__closure__)


__all__ = [
    "A_FROZEN", "A_INIT", "A_RESTART", "A_RUN", "C_SIZE", "F_HAT", "ThauReference", "ato_rhs", "ato_step",
    "I_CMD", "inp_size", "new_state", "observer_kernel", "observer_step", "out_size", "params_size",
    "python_version", "state_size", "thau_rhs",
]
