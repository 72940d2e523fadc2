"""Fault detection (Thau observer, §3.1) and estimation (adaptive Thau observer, §3.2).

Owns: the observer math per channel (thrust, roll, pitch, yaw), residual evaluation
(threshold + confirmation time), per-rotor fault offsets through the mixer inverse and the
isolation of a faulty rotor (scenario 2), and the null observer :class:`NoFaultObserver`.
Must not touch: I/O, clocks (time comes from ``Sample.t_s``), MAVLink, frames (samples are
already NWU/FLU), severity or actions.

Design (measured facts; see docs/observers.md for the derivation and the numbers)
---------------------------------------------------------------------------------
* The model is eq. 1 with the fault entering where the rotors act: ``m a = R(φ,θ,ψ)·(0,0,U_T+f_T)
  − (0,0,m g) − k∘v`` and ``J ω̇ = U_τ + f_τ − ω×Jω − ω×h_rotor − k_ω∘ω``. ``h(x, u)`` (eq. 9) is
  evaluated with the *measured* attitude, velocity and rates, so the error dynamics are linear
  and time-invariant per channel; the Euler kinematics are split into ``angle' = rate + c(t)``
  with ``c`` from measurements, again exact.
* The commanded ω² reach the body through the motors' first-order lag
  (``profile.motor_time_constant_s``); it is applied here (exact ZOH update) before
  ``Mixer.forward``, else a fast control signal shows up as a phantom fault.
* Eq. 14 as printed (``θ Cᵀ P``) is not dimensionally valid; ``θ P`` is, and for one
  double-integrator axis it gives K = [2θ, θ²] (Thau detection observer).
* Condition (19) ``P B = Cᵀ Gᵀ`` cannot hold here (the fault reaches the measured position only
  through a double integrator), so Theorem 2 is not the design route. Instead each channel's
  estimator is the observer on (position-or-angle, rate, f̂) with
  ``k1 = 2ωb, k2 = 2ωb², ΓG = m·ωb³`` (thrust) or ``J·ωb³`` (torques), ``σΓ = 0``: its error
  dynamics are ``s³ + 2ωb s² + 2ωb² s + ωb³``, a third-order Butterworth of bandwidth ωb, lag
  ≈ 2/ωb. ωb = 10 rad/s noise-free; 3 rad/s with the paper's altitude noise (the f̂ noise
  variance grows as ``m² P ωb⁵ / 3`` for position noise of two-sided PSD P).
* The paper's printed Γ = 1e-8 I, σ = 2e8 (with K, G as printed) stay selectable
  (``form = "paper"``): the leak σΓ = 2 /s against ΓG = 5.4e-8 makes the steady-state gain
  ~8e-8, so the estimate is ~0 — kept so a user can see it fail.
* The detection observer stays low-gain (θ = 0.55 /s, about the printed K): a constant fault f
  leaves a residual ``f/(m θ²)`` ≈ 3.3 m per N, so the residual is sensitive; the estimator's
  high gain would leave 1 cm per N.

Discretization: each linear channel is discretized *exactly* for a first-order hold of its
inputs (measured output, known model acceleration, kinematic term) between two samples
(van Loan's block exponential), cached per sample interval, so 50–500 Hz and jittery intervals
are handled without a fixed step. The per-sample path then is plain-float matrix products
(small numpy arrays cost ~15× more per call).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
from scipy.linalg import expm

from companion.contact import ContactConfig, GroundContactRule
from companion.model.config import require
from companion.model.jit import JIT_ACTIVE, jit, prune_stale_caches
from companion.model.mixer import MIN_EFFECTIVENESS, Mixer
from companion.samples import Sample, Vec4

if TYPE_CHECKING:
    from companion.model.vehicle import VehicleProfile

CHANNELS: tuple[str, str, str, str] = ("thrust", "roll", "pitch", "yaw")

#: The paper's printed observer parameters (§5): K position/velocity gains per axis (the
#: printed K has no rate gain on ψ), G = 5.38 on (z, φ, θ, ψ), Γ = 1e-8 I, σ = 2e8.
PAPER_K1 = 1.1
PAPER_K2 = (0.3205, 0.3205, 0.3205, 0.0)  # thrust(z), roll, pitch, yaw
PAPER_G = 5.38
PAPER_GAMMA = 1e-8
PAPER_SIGMA = 2e8

Mat = tuple[tuple[float, ...], ...]


class SampleOrderError(ValueError):
    """A sample is not newer than the previous one (the link should have dropped it)."""


# ----------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class ObserverConfig:
    """Estimator (adaptive Thau observer) tuning. ``form`` selects the gain design."""

    form: Literal["butterworth", "paper"] = "butterworth"
    omega_b_thrust_rad_s: float = 10.0
    omega_b_torque_rad_s: float = 10.0
    #: Leakage σΓ [1/s]; 0 estimates constant faults without bias. Keep σΓ ≤ 0.1.
    sigma_gamma_per_s: float = 0.0
    #: A gap longer than this re-initialises the states from the measurement (f̂ kept).
    max_gap_s: float = 0.5
    motor_lag: bool = True
    #: What the first-order lag acts on. A motor's dynamics are on its speed ω (so are the
    #: SITL's); around an operating point lagging ω² is the same, but not when spinning up from
    #: rest at takeoff, where an ω² lag leaves a ~0.2 N phantom thrust loss.
    motor_lag_on: Literal["omega", "omega_sq"] = "omega"
    #: How the command is taken to vary between two samples. "foh" (linear) when the autopilot
    #: updates its outputs faster than the telemetry rate (SITL 500 vs 100 Hz, ArduPilot 400 vs
    #: 50 Hz); "zoh" when every command is seen (control rate = telemetry rate).
    command_hold: Literal["foh", "zoh"] = "foh"
    gyroscopic: bool = True
    #: Rotors commanded below this fraction of hover ω² report effectiveness 1 (unknown).
    effectiveness_min_cmd_frac_hover: float = 0.1
    #: Ground contact (:mod:`companion.contact`, the companion's one touchdown / lift-off
    #: rule), detected physically while landing because a landed flag lags the contact (0.34 s
    #: on the SITL's EXTENDED_SYS_STATE, seconds on real land detectors) and the estimator would
    #: take the ground's reaction for a thrust fault (3.5 N on the fatal run). ``[observer.contact]``
    #: in a bounds file; the link and the supervisor use the same thresholds.
    contact: ContactConfig = field(default_factory=ContactConfig)
    #: On contact (physical or ``on_ground``) f̂ is rolled back to its value this long before,
    #: the last estimate the ground had not touched.
    contact_rollback_s: float = 0.5

    def __post_init__(self) -> None:
        require(self.omega_b_thrust_rad_s > 0.0, "observer.omega_b_thrust_rad_s", "must be > 0")
        require(self.omega_b_torque_rad_s > 0.0, "observer.omega_b_torque_rad_s", "must be > 0")
        require(0.0 <= self.sigma_gamma_per_s, "observer.sigma_gamma_per_s", "must be >= 0")
        require(self.max_gap_s > 0.0, "observer.max_gap_s", "must be > 0")
        require(self.contact_rollback_s >= 0.0, "observer.contact_rollback_s", "must be >= 0")


@dataclass(frozen=True)
class DetectionConfig:
    """Thau detection observer and residual evaluation.

    The threshold per channel is ``max(floor, k_sigma · σ_filtered)`` where σ_filtered is the
    residual's noise after the evaluation filter, estimated online from first differences (white
    measurement noise of std σ gives differences of std σ√2; a fault's smooth residual adds
    nothing). Noise-free the floor sets a fast detection; with sensor noise the threshold rises
    by itself, so one configuration gives both fast detection and no false alarms.
    """

    form: Literal["thau", "paper"] = "thau"
    #: Thrust: about the printed K (3.3 m of residual per N). Torques: higher, because at
    #: θ = 0.55 a residual of 400 rad per N m makes any transient model error (commands that
    #: change between samples) linger for seconds; θ = 2 still leaves 30 rad per N m.
    theta_per_s: float = 0.55
    theta_torque_per_s: float = 2.0
    residual_filter_s: float = 0.05
    confirm_s: float = 0.1
    release_s: float = 5.0
    floor_thrust_m: float = 0.01
    floor_torque_rad: float = 0.02
    adaptive: bool = True
    k_sigma: float = 7.0
    noise_time_constant_s: float = 5.0
    #: No decisions this long after a (re-)initialisation: the noise estimate settles.
    warmup_s: float = 2.0
    #: Configured white force disturbance on the actuators, two-sided PSD (the paper's "noise
    #: power" P: variance P/T_s at sample time T_s): N² s on thrust, N² m² s on each torque.
    #: Its residual is smooth (the observer low-passes it at θ), so the first-difference noise
    #: estimate cannot see it; it enters the threshold as the residual's stationary std
    #: ``sqrt(P / (4 θ³)) / J`` (J = m, J_x, J_y, J_z). 0 = noise-free actuators.
    thrust_disturbance_psd_n2_s: float = 0.0
    torque_disturbance_psd_n2m2_s: float = 0.0

    def __post_init__(self) -> None:
        require(self.theta_per_s > 0.0, "detection.theta_per_s", "must be > 0")
        require(self.theta_torque_per_s > 0.0, "detection.theta_torque_per_s", "must be > 0")
        require(self.residual_filter_s > 0.0, "detection.residual_filter_s", "must be > 0")
        require(self.confirm_s >= 0.0, "detection.confirm_s", "must be >= 0")
        require(self.release_s >= 0.0, "detection.release_s", "must be >= 0")
        require(self.floor_thrust_m > 0.0, "detection.floor_thrust_m", "must be > 0")
        require(self.floor_torque_rad > 0.0, "detection.floor_torque_rad", "must be > 0")
        require(self.k_sigma > 0.0, "detection.k_sigma", "must be > 0")
        require(self.noise_time_constant_s > 0.0, "detection.noise_time_constant_s", "must be > 0")
        require(self.warmup_s >= 0.0, "detection.warmup_s", "must be >= 0")
        require(self.thrust_disturbance_psd_n2_s >= 0.0, "detection.thrust_disturbance_psd_n2_s",
                "must be >= 0")
        require(self.torque_disturbance_psd_n2m2_s >= 0.0, "detection.torque_disturbance_psd_n2m2_s",
                "must be >= 0")


@dataclass(frozen=True)
class IsolationConfig:
    """Which rotor: the largest ω² offset envelope, if it dominates the others."""

    window_s: float = 30.0
    dominance_ratio: float = 3.0
    min_magnitude_rad2_s2: float = 300.0
    settle_s: float = 2.0

    def __post_init__(self) -> None:
        require(self.window_s > 0.0, "isolation.window_s", "must be > 0")
        require(self.dominance_ratio >= 1.0, "isolation.dominance_ratio", "must be >= 1")
        require(self.min_magnitude_rad2_s2 >= 0.0, "isolation.min_magnitude_rad2_s2", "must be >= 0")


@dataclass(frozen=True)
class ChannelGains:
    """One channel's estimator: e' = [[-k1,1,0],[-k2,0,1/J],[-ΓG,0,-σΓ]] e."""

    k1_per_s: float
    k2_per_s2: float
    gamma_g: float  # ΓG [N/(m s)] thrust, [N m/(rad s)] torques
    sigma_gamma_per_s: float


def estimator_gains(profile: VehicleProfile, cfg: ObserverConfig) -> tuple[ChannelGains, ...]:
    """Gains for (thrust, roll, pitch, yaw) from the configured design."""
    if cfg.form == "paper":
        return tuple(ChannelGains(PAPER_K1, PAPER_K2[i], PAPER_GAMMA * PAPER_G, PAPER_GAMMA * PAPER_SIGMA)
                     for i in range(4))
    inertia = (profile.mass_kg,) + tuple(profile.inertia_kg_m2)
    out = []
    for i in range(4):
        wb = cfg.omega_b_thrust_rad_s if i == 0 else cfg.omega_b_torque_rad_s
        out.append(ChannelGains(2.0 * wb, 2.0 * wb * wb, inertia[i] * wb ** 3, cfg.sigma_gamma_per_s))
    return tuple(out)


def detection_gains(cfg: DetectionConfig) -> tuple[tuple[float, float], ...]:
    """(k1, k2) per channel: K = [2θ, θ²] from eqs. 13–14 with θP (or the printed K)."""
    if cfg.form == "paper":
        return tuple((PAPER_K1, PAPER_K2[i]) for i in range(4))
    th, tq = cfg.theta_per_s, cfg.theta_torque_per_s
    return ((2.0 * th, th * th),) + ((2.0 * tq, tq * tq),) * 3


# ----------------------------------------------------------------------------- discretization
def foh_matrices(a: np.ndarray, b: np.ndarray, h: float) -> tuple[Mat, Mat, Mat]:
    """Exact discretization of x' = A x + B w for w linear between two samples h apart.

    Returns (Φ, G0, G1) with x₁ = Φ x₀ + G0 w₀ + G1 w₁ (van Loan: one block exponential).
    """
    n, m = b.shape
    blk = np.zeros((n + 2 * m, n + 2 * m))
    blk[:n, :n] = a * h
    blk[:n, n:n + m] = b * h
    blk[n:n + m, n + m:] = np.eye(m)
    e = expm(blk)
    phi = e[:n, :n]
    g_zoh = e[:n, n:n + m]
    g_ramp = e[:n, n + m:]

    def tup(x: np.ndarray) -> Mat:
        return tuple(tuple(float(v) for v in row) for row in x)

    return tup(phi), tup(g_zoh - g_ramp), tup(g_ramp)


class _DiscreteChannel:
    """A linear channel x' = A x + B w with w = (y, a, c), cached per interval (µs).

    ``matrices`` gives (Φ, G0, G1) as nested tuples; ``flat`` the same row by row as one tuple
    of floats (row i: Φ[i][:], G0[i][:], G1[i][:]), which the per-sample code unpacks into
    locals (one tuple index per coefficient is what plain-float Python costs least for).
    """

    __slots__ = ("_a", "_b", "_cache", "_last_dt", "_last", "_flat_dt", "_flat")

    def __init__(self, a: np.ndarray, b: np.ndarray) -> None:
        self._a = a
        self._b = b
        self._cache: dict[int, tuple[Mat, Mat, Mat]] = {}
        self._last_dt = -1.0
        self._last: tuple[Mat, Mat, Mat] = ((), (), ())
        self._flat_dt = -1.0
        self._flat: tuple[float, ...] = ()

    def matrices(self, dt_s: float) -> tuple[Mat, Mat, Mat]:
        if dt_s == self._last_dt:  # regular sampling: the same interval again
            return self._last
        m = self._lookup(dt_s)
        self._last_dt, self._last = dt_s, m
        return m

    def flat(self, dt_s: float) -> tuple[float, ...]:
        if dt_s == self._flat_dt:
            return self._flat
        phi, g0, g1 = self.matrices(dt_s)
        self._flat = tuple(v for i in range(len(phi)) for v in phi[i] + g0[i] + g1[i])
        self._flat_dt = dt_s
        return self._flat

    def _lookup(self, dt_s: float) -> tuple[Mat, Mat, Mat]:
        key = int(round(dt_s * 1e6))
        m = self._cache.get(key)
        if m is None:
            if len(self._cache) > 256:  # jittery clocks: bound the memory, rebuild as needed
                self._cache.clear()
            m = foh_matrices(self._a, self._b, key * 1e-6)
            self._cache[key] = m
        return m


def _estimator_channel(g: ChannelGains, inertia: float) -> _DiscreteChannel:
    a = np.array([[-g.k1_per_s, 1.0, 0.0], [-g.k2_per_s2, 0.0, 1.0 / inertia], [-g.gamma_g, 0.0,
                                                                                   -g.sigma_gamma_per_s]])
    b = np.array([[g.k1_per_s, 0.0, 1.0], [g.k2_per_s2, 1.0, 0.0], [g.gamma_g, 0.0, 0.0]])
    return _DiscreteChannel(a, b)


def _two_state_channel(k1: float, k2: float) -> _DiscreteChannel:
    a = np.array([[-k1, 1.0], [-k2, 0.0]])
    b = np.array([[k1, 0.0, 1.0], [k2, 1.0, 0.0]])
    return _DiscreteChannel(a, b)


def disturbance_residual_var(cfg: DetectionConfig, inertia: Vec4) -> tuple[float, ...]:
    """Stationary variance of each detection residual under the configured actuator disturbance.

    A white force of two-sided PSD S on a channel of inertia J drives the residual through
    ``1 / (J (s² + k1 s + k2))``, whose squared H2 norm is ``1 / (2 k1 k2)``: variance
    ``S / (2 k1 k2 J²)`` (``S / (4 θ³ J²)`` for K = [2θ, θ²]). The 50 ms evaluation filter is
    far faster than θ and is ignored.
    """
    psd = (cfg.thrust_disturbance_psd_n2_s,) + (cfg.torque_disturbance_psd_n2m2_s,) * 3
    out = []
    for (k1, k2), sv, j in zip(detection_gains(cfg), psd, inertia, strict=True):
        if sv <= 0.0:
            out.append(0.0)
        elif k1 * k2 <= 0.0:
            out.append(math.inf)  # no position gain (the printed yaw K): the residual drifts
        else:
            out.append(sv / (2.0 * k1 * k2 * j * j))
    return tuple(out)


# ----------------------------------------------------------------------------- the per-sample kernel
# The observers' per-sample arithmetic (motor lag, h(x, u), estimator, detector, residual
# evaluation, per-rotor offsets) is one function on flat float buffers, compiled by numba when
# it is there: in plain Python floats it cost ~45 µs a sample (some 600 float operations at
# ~30-70 ns each in the interpreter), compiled ~2 µs including the call. Without numba (or with
# NUMBA_DISABLE_JIT=1) the same function runs as plain Python on lists: same operations in the
# same order, so the same results (tests/unit/test_observers.py compares the two). No fastmath:
# the compiled code must round exactly as the interpreter does (the replays are byte-identical).
#
# Buffers: ``st`` the state (layout below), ``pa`` the constant parameters (vehicle, config),
# ``co`` the discretized channels for the current interval, ``cmd`` the commanded ω², ``out``
# what one sample yields. Times that may be "none" are NaN.

# state: estimator
_S_POS = 0  # 3: position states (world)
_S_VEL = 3  # 3: velocity states (world)
_S_ROT = 6  # 9: (angle, rate, f̂) per torque axis
_S_FT = 15  # f̂_T [N]
_S_DET = 16  # 12: detection observer (output, rate) for x, y, z, φ, θ, ψ
_S_PY = 28  # 6: previous sample's y
_S_PACC = 34  # 6: previous sample's known accelerations
_S_PKIN = 40  # 3: previous sample's kinematic terms
_S_FILT = 43  # 4: filtered residuals
_S_RAWP = 47  # 4: previous raw residuals
_S_HASP = 51  # previous raw residuals exist (0/1)
_S_DIFF = 52  # 4: EWMA of (Δr)²/2
_S_ABOVE = 56  # 4: over the threshold since [s] (NaN: not)
_S_BELOW = 60  # 4: under it (while detected) since [s] (NaN: not)
_S_DETECTED = 64  # 4: detected (0/1)
_S_THR = 68  # 4: thresholds
_S_WARM = 72  # no decisions before this time [s]
_S_EV_DT = 73  # interval the evaluator coefficients are for [s]
_S_EV_A = 74  # evaluation filter gain per sample
_S_EV_AN = 75  # noise EWMA gain per sample
_S_EV_SHRINK = 76  # white-noise variance ratio through the filter, a/(2−a)
_S_PSI_PREV = 77  # last wrapped ψ
_S_PSI_UNW = 78  # unwrapped ψ
_S_LAG_DT = 79  # interval the lag coefficients are for [s]
_S_LAG_K = 80
_S_LAG_R = 81
_S_WF = 82  # n: the lagged motor variable (ω or ω²)
# _S_WF + n: n, the previous command in the lagged variable


def _state_size(n: int) -> int:
    return _S_WF + 2 * n


# parameters
_P_MASS, _P_G, _P_J, _P_JR, _P_KV, _P_KW, _P_TAU, _P_ON_SPEED, _P_FOH = 0, 1, 2, 5, 6, 9, 12, 13, 14
_P_K2, _P_KSIGMA, _P_CONFIRM, _P_RELEASE, _P_ADAPTIVE, _P_WARMUP, _P_FILTER_S, _P_NOISE_S = (
    15, 16, 17, 18, 19, 20, 21, 22)
_P_FLOORS = 23  # 4
_P_DIST_VAR = 27  # 4
_P_EFF_MIN_W = 31
_P_SPINS = 32  # n, then the mixer rows (4 × n, row-major), then its inverse (n × 4)

# discretized channels (_DiscreteChannel.flat rows): the estimator's perpendicular 2-state
# channel, thrust, roll, pitch, yaw 3-state channels, then the four detection channels
_C_PERP, _C_THRUST, _C_ROT, _C_DET = 0, 16, 43, 124
_C_SIZE = 188

# out
_O_F, _O_R, _O_THR, _O_DET, _O_NEW, _O_U, _O_OFF = 0, 4, 8, 12, 16, 20, 24  # then off, eff, w_eff (n each)

#: what the kernel does after the model inputs
_A_FROZEN, _A_INIT, _A_RESTART, _A_RUN = 0, 1, 2, 3


def _observer_kernel(st: Any, pa: Any, co: Any, cmd: Any, out: Any, n: int, fresh: int, action: int,
                     keep: int, t_s: float, dt_s: float, at_rest: int,
                     px: float, py: float, pz: float, vx: float, vy: float, vz: float,
                     phi: float, theta: float, psi: float, p: float, q: float, r: float) -> None:
    wf = _S_WF
    wp = _S_WF + n
    on_speed = pa[_P_ON_SPEED] != 0.0
    # -- motor lag (exact first-order update; ZOH or a command ramp) -------------------------
    if fresh:
        # Airborne, the motors are assumed settled on the first command seen (no better
        # knowledge); on the ground or disarmed at rest, so that a takeoff right after
        # start-up does not begin with a phantom thrust loss.
        st[_S_LAG_DT] = -1.0
        for i in range(n):
            w = cmd[i]
            lagged = (math.sqrt(w) if w > 0.0 else 0.0) if on_speed else w
            st[wf + i] = 0.0 if at_rest else lagged
            st[wp + i] = lagged
        st[_S_PSI_PREV] = psi
        st[_S_PSI_UNW] = psi
    elif dt_s > 0.0:
        tau = pa[_P_TAU]
        if dt_s != st[_S_LAG_DT]:
            # k for the state, r for a command ramp (FOH); kept while the interval repeats
            st[_S_LAG_DT] = dt_s
            k = math.exp(-dt_s / tau) if tau > 0.0 else 0.0
            st[_S_LAG_K] = k
            st[_S_LAG_R] = 1.0 - (tau / dt_s) * (1.0 - k) if tau > 0.0 else 1.0
        k = st[_S_LAG_K]
        rr = st[_S_LAG_R]
        foh = pa[_P_FOH] != 0.0
        for i in range(n):
            w = cmd[i]
            cur = (math.sqrt(w) if w > 0.0 else 0.0) if on_speed else w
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
            w = cmd[i]
            st[wp + i] = (math.sqrt(w) if w > 0.0 else 0.0) if on_speed else w
    # -- h(x, u) with the measured attitude --------------------------------------------------
    ow = _O_OFF + 2 * n  # ω² after the lag, into out
    for i in range(n):
        w = st[wf + i]
        out[ow + i] = w * w if on_speed else w
    rows = _P_SPINS + n
    u0 = u1 = u2 = u3 = 0.0
    for j in range(n):  # U = rows · ω² (healthy rotors), summed in rotor order
        w = out[ow + j]
        u0 += pa[rows + j] * w
        u1 += pa[rows + n + j] * w
        u2 += pa[rows + 2 * n + j] * w
        u3 += pa[rows + 3 * n + j] * w
    d = psi - st[_S_PSI_PREV]
    if d > math.pi:
        d -= 2.0 * math.pi
    elif d < -math.pi:
        d += 2.0 * math.pi
    st[_S_PSI_PREV] = psi
    st[_S_PSI_UNW] += d
    cf, sf = math.cos(phi), math.sin(phi)
    ct, s_t = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    b0 = cf * s_t * cp + sf * sp
    b1 = cf * s_t * sp - sf * cp
    b2 = cf * ct
    m = pa[_P_MASS]
    ut = u0 / m
    a0 = b0 * ut - pa[_P_KV] * vx / m
    a1 = b1 * ut - pa[_P_KV + 1] * vy / m
    a2 = b2 * ut - pa[_P_G] - pa[_P_KV + 2] * vz / m
    jx, jy, jz = pa[_P_J], pa[_P_J + 1], pa[_P_J + 2]
    jr = pa[_P_JR]
    hr = 0.0
    if jr != 0.0:
        hs = 0.0
        for j in range(n):  # rotor angular momentum along body +z
            w = st[wf + j] if on_speed else (math.sqrt(out[ow + j]) if out[ow + j] > 0.0 else 0.0)
            hs += pa[_P_SPINS + j] * w
        hr = jr * hs
    # J ω̇ = τ − ω×Jω − ω×(0,0,h_r) − k_ω ω
    a3 = (u1 + (jy - jz) * q * r - q * hr - pa[_P_KW] * p) / jx
    a4 = (u2 + (jz - jx) * r * p + p * hr - pa[_P_KW + 1] * q) / jy
    a5 = (u3 + (jx - jy) * p * q - pa[_P_KW + 2] * r) / jz
    # ZYX Euler kinematics minus the body rate of the same axis (exact split): angle' = rate + kin
    tt = s_t / ct
    k0 = sf * tt * q + cf * tt * r
    k1 = (cf - 1.0) * q - sf * r
    k2 = (sf * q + cf * r) / ct - r
    y5 = st[_S_PSI_UNW]
    out[_O_U] = u0
    out[_O_U + 1] = u1
    out[_O_U + 2] = u2
    out[_O_U + 3] = u3
    for i in range(4):
        out[_O_R + i] = 0.0
        out[_O_NEW + i] = 0.0
    if action == _A_INIT:
        # states from the measurement; f̂ to zero unless kept
        st[_S_POS], st[_S_POS + 1], st[_S_POS + 2] = px, py, pz
        st[_S_VEL], st[_S_VEL + 1], st[_S_VEL + 2] = vx, vy, vz
        st[_S_ROT], st[_S_ROT + 1] = phi, p
        st[_S_ROT + 3], st[_S_ROT + 4] = theta, q
        st[_S_ROT + 6], st[_S_ROT + 7] = y5, r
        if not keep:
            st[_S_ROT + 2] = st[_S_ROT + 5] = st[_S_ROT + 8] = st[_S_FT] = 0.0
    elif action != _A_FROZEN:
        # -- estimator: the b3 component (taken before the step) by the 3-state channel that
        # carries f̂_T; all three axes by the 2-state channel, whose b3 part is then replaced
        pp, pv = _S_POS, _S_VEL
        x0 = b0 * st[pp] + b1 * st[pp + 1] + b2 * st[pp + 2]
        x1 = b0 * st[pv] + b1 * st[pv + 1] + b2 * st[pv + 2]
        x2 = st[_S_FT]
        c = _C_PERP
        for i in range(3):
            e0, e1 = st[pp + i], st[pv + i]
            w0, v0 = st[_S_PY + i], st[_S_PACC + i]
            w1 = px if i == 0 else py if i == 1 else pz
            v1 = a0 if i == 0 else a1 if i == 1 else a2
            st[pp + i] = co[c] * e0 + co[c + 1] * e1 + co[c + 2] * w0 + co[c + 3] * v0 + co[c + 5] * w1 \
                + co[c + 6] * v1
            st[pv + i] = co[c + 8] * e0 + co[c + 9] * e1 + co[c + 10] * w0 + co[c + 11] * v0 \
                + co[c + 13] * w1 + co[c + 14] * v1
        c0 = b0 * st[_S_PY] + b1 * st[_S_PY + 1] + b2 * st[_S_PY + 2]
        c1 = b0 * st[_S_PACC] + b1 * st[_S_PACC + 1] + b2 * st[_S_PACC + 2]
        c3 = b0 * px + b1 * py + b2 * pz
        c4 = b0 * a0 + b1 * a1 + b2 * a2
        c = _C_THRUST
        n0 = co[c] * x0 + co[c + 1] * x1 + co[c + 2] * x2 + co[c + 3] * c0 + co[c + 4] * c1 \
            + co[c + 5] * 0.0 + co[c + 6] * c3 + co[c + 7] * c4 + co[c + 8] * 0.0
        n1 = co[c + 9] * x0 + co[c + 10] * x1 + co[c + 11] * x2 + co[c + 12] * c0 + co[c + 13] * c1 \
            + co[c + 14] * 0.0 + co[c + 15] * c3 + co[c + 16] * c4 + co[c + 17] * 0.0
        n2 = co[c + 18] * x0 + co[c + 19] * x1 + co[c + 20] * x2 + co[c + 21] * c0 + co[c + 22] * c1 \
            + co[c + 23] * 0.0 + co[c + 24] * c3 + co[c + 25] * c4 + co[c + 26] * 0.0
        dp = n0 - (b0 * st[pp] + b1 * st[pp + 1] + b2 * st[pp + 2])
        dv = n1 - (b0 * st[pv] + b1 * st[pv + 1] + b2 * st[pv + 2])
        st[pp] += b0 * dp
        st[pp + 1] += b1 * dp
        st[pp + 2] += b2 * dp
        st[pv] += b0 * dv
        st[pv + 1] += b1 * dv
        st[pv + 2] += b2 * dv
        st[_S_FT] = n2
        for i in range(3):  # torques: (angle, body rate, f̂) per axis
            c = _C_ROT + 27 * i
            s = _S_ROT + 3 * i
            e0, e1, e2 = st[s], st[s + 1], st[s + 2]
            w0, v0, g0 = st[_S_PY + 3 + i], st[_S_PACC + 3 + i], st[_S_PKIN + i]
            w1 = phi if i == 0 else theta if i == 1 else y5
            v1 = a3 if i == 0 else a4 if i == 1 else a5
            g1 = k0 if i == 0 else k1 if i == 1 else k2
            for j in range(3):
                cj = c + 9 * j
                st[s + j] = co[cj] * e0 + co[cj + 1] * e1 + co[cj + 2] * e2 + co[cj + 3] * w0 \
                        + co[cj + 4] * v0 + co[cj + 5] * g0 + co[cj + 6] * w1 + co[cj + 7] * v1 \
                    + co[cj + 8] * g1
    # -- detection observer (Thau, no fault input) -------------------------------------------
    if action == _A_INIT or action == _A_RESTART:
        sd = _S_DET
        st[sd], st[sd + 1], st[sd + 2], st[sd + 3], st[sd + 4], st[sd + 5] = px, vx, py, vy, pz, vz
        st[sd + 6], st[sd + 7], st[sd + 8], st[sd + 9], st[sd + 10], st[sd + 11] = phi, p, theta, q, y5, r
    elif action == _A_RUN:
        for i in range(6):
            s = _S_DET + 2 * i
            e0, e1 = st[s], st[s + 1]
            w0, v0 = st[_S_PY + i], st[_S_PACC + i]
            if i < 3:
                # x, y, z share the thrust channel's gains and have no kinematic input
                c = _C_DET
                w1 = px if i == 0 else py if i == 1 else pz
                v1 = a0 if i == 0 else a1 if i == 1 else a2
                st[s] = co[c] * e0 + co[c + 1] * e1 + co[c + 2] * w0 + co[c + 3] * v0 + co[c + 5] * w1 \
                    + co[c + 6] * v1
                st[s + 1] = co[c + 8] * e0 + co[c + 9] * e1 + co[c + 10] * w0 + co[c + 11] * v0 \
                    + co[c + 13] * w1 + co[c + 14] * v1
            else:
                c = _C_DET + 16 * (i - 2)
                g0 = st[_S_PKIN + i - 3]
                w1 = phi if i == 3 else theta if i == 4 else y5
                v1 = a3 if i == 3 else a4 if i == 4 else a5
                g1 = k0 if i == 3 else k1 if i == 4 else k2
                st[s] = co[c] * e0 + co[c + 1] * e1 + co[c + 2] * w0 + co[c + 3] * v0 + co[c + 4] * g0 \
                    + co[c + 5] * w1 + co[c + 6] * v1 + co[c + 7] * g1
                st[s + 1] = co[c + 8] * e0 + co[c + 9] * e1 + co[c + 10] * w0 + co[c + 11] * v0 \
                    + co[c + 12] * g0 + co[c + 13] * w1 + co[c + 14] * v1 + co[c + 15] * g1
        sd = _S_DET
        out[_O_R] = b0 * (px - st[sd]) + b1 * (py - st[sd + 2]) + b2 * (pz - st[sd + 4])
        out[_O_R + 1] = phi - st[sd + 6]
        out[_O_R + 2] = theta - st[sd + 8]
        out[_O_R + 3] = y5 - st[sd + 10]
    # -- residual evaluation: threshold + confirmation time per channel ----------------------
    if action == _A_INIT:
        for i in range(4):
            st[_S_FILT + i] = 0.0
            st[_S_DIFF + i] = 0.0
            st[_S_ABOVE + i] = math.nan
            st[_S_BELOW + i] = math.nan
            st[_S_DETECTED + i] = 0.0
            fl = pa[_P_FLOORS + i]
            x = pa[_P_KSIGMA] * math.sqrt(pa[_P_DIST_VAR + i])
            st[_S_THR + i] = x if x > fl else fl
        st[_S_HASP] = 0.0
        st[_S_WARM] = t_s + pa[_P_WARMUP]
    elif action == _A_RESTART:
        for i in range(4):
            st[_S_FILT + i] = 0.0
    elif action == _A_RUN:
        if dt_s != st[_S_EV_DT]:
            st[_S_EV_DT] = dt_s
            a = 1.0 - math.exp(-dt_s / pa[_P_FILTER_S])
            st[_S_EV_A] = a
            st[_S_EV_AN] = 1.0 - math.exp(-dt_s / pa[_P_NOISE_S])
            # variance of white noise (std σ per sample) after the first-order filter: σ² a/(2−a)
            st[_S_EV_SHRINK] = a / (2.0 - a)
        a, an, shrink2, ksq = st[_S_EV_A], st[_S_EV_AN], st[_S_EV_SHRINK], pa[_P_K2]
        adaptive = pa[_P_ADAPTIVE] != 0.0
        warm = t_s < st[_S_WARM]
        has_prev = st[_S_HASP] != 0.0
        for i in range(4):
            ri = out[_O_R + i]
            f = st[_S_FILT + i] + a * (ri - st[_S_FILT + i])
            st[_S_FILT + i] = f
            det = st[_S_DETECTED + i] != 0.0
            if adaptive:
                if has_prev and not det:
                    dr = ri - st[_S_RAWP + i]
                    st[_S_DIFF + i] += an * (0.5 * dr * dr - st[_S_DIFF + i])
                thr = math.sqrt(ksq * (st[_S_DIFF + i] * shrink2 + pa[_P_DIST_VAR + i]))
            else:
                thr = math.sqrt(ksq * pa[_P_DIST_VAR + i])
            if thr < pa[_P_FLOORS + i]:
                thr = pa[_P_FLOORS + i]
            st[_S_THR + i] = thr
            if warm:
                continue
            if f > thr or f < -thr:
                st[_S_BELOW + i] = math.nan
                since = st[_S_ABOVE + i]
                if since != since:
                    st[_S_ABOVE + i] = since = t_s
                if not det and t_s - since >= pa[_P_CONFIRM]:
                    st[_S_DETECTED + i] = 1.0
                    out[_O_NEW + i] = 1.0
            else:
                st[_S_ABOVE + i] = math.nan
                if det:
                    since = st[_S_BELOW + i]
                    if since != since:
                        st[_S_BELOW + i] = since = t_s
                    if t_s - since >= pa[_P_RELEASE]:
                        st[_S_DETECTED + i] = 0.0
        for i in range(4):
            st[_S_RAWP + i] = out[_O_R + i]
        st[_S_HASP] = 1.0
    # -- this sample becomes the previous one (not while frozen: the next is an init) --------
    if action != _A_FROZEN:
        st[_S_PY], st[_S_PY + 1], st[_S_PY + 2] = px, py, pz
        st[_S_PY + 3], st[_S_PY + 4], st[_S_PY + 5] = phi, theta, y5
        st[_S_PACC], st[_S_PACC + 1], st[_S_PACC + 2] = a0, a1, a2
        st[_S_PACC + 3], st[_S_PACC + 4], st[_S_PACC + 5] = a3, a4, a5
        st[_S_PKIN], st[_S_PKIN + 1], st[_S_PKIN + 2] = k0, k1, k2
    # -- f̂, per-rotor ω² offsets (mixer inverse) and effectiveness ----------------------------
    f0, f1, f2, f3 = st[_S_FT], st[_S_ROT + 2], st[_S_ROT + 5], st[_S_ROT + 8]
    out[_O_F], out[_O_F + 1], out[_O_F + 2], out[_O_F + 3] = f0, f1, f2, f3
    for i in range(4):
        out[_O_THR + i] = st[_S_THR + i]
        out[_O_DET + i] = st[_S_DETECTED + i]
    inv = _P_SPINS + 5 * n
    lo = pa[_P_EFF_MIN_W]
    for j in range(n):
        ij = inv + 4 * j
        o = pa[ij] * f0 + pa[ij + 1] * f1 + pa[ij + 2] * f2 + pa[ij + 3] * f3
        out[_O_OFF + j] = o
        w = out[ow + j]
        if w > lo:
            ef = (w + o) / w
            out[_O_OFF + n + j] = 1.0 if ef > 1.0 else (MIN_EFFECTIVENESS if ef < MIN_EFFECTIVENESS else ef)
        else:
            out[_O_OFF + n + j] = 1.0


# ----------------------------------------------------------------------------- isolation
class SlidingMax:
    """Maximum of a signal over the last ``window_s`` (monotonic deque, O(1) amortized)."""

    __slots__ = ("window_s", "_q")

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._q: deque[tuple[float, float]] = deque()

    def reset(self) -> None:
        self._q.clear()

    def push(self, t_s: float, value: float) -> float:
        # RotorIsolator.update has this loop inline (per rotor per sample); keep the two alike
        q = self._q
        while q and q[-1][1] <= value:
            q.pop()
        q.append((t_s, value))
        limit = t_s - self.window_s
        while q[0][0] < limit:
            q.popleft()
        return q[0][1]

    @property
    def value(self) -> float:
        return self._q[0][1] if self._q else 0.0


@dataclass(frozen=True, slots=True)
class Isolation:
    """The rotor judged faulty: number (1-based), envelope of its ω² offset [rad²/s²]."""

    rotor: int
    magnitude: float
    unit: str = "rad2/s2"


class RotorIsolator:
    """Per-rotor ω² offsets via ``Mixer.inverse_unclipped(f̂)``; decides which rotor.

    "Changed" (an isolation event is due) when a rotor is first isolated or replaced, and once
    more when its envelope has stopped growing for ``settle_s`` at ≥ 5 % above what was last
    reported: the first report comes as soon as the rotor is known, with the magnitude so far;
    the settled one carries the fault's amplitude.
    """

    def __init__(self, cfg: IsolationConfig, n_rotors: int) -> None:
        self.cfg = cfg
        self.env = [SlidingMax(cfg.window_s) for _ in range(n_rotors)]
        self.reset()

    def reset(self) -> None:
        for e in self.env:
            e.reset()
        self.current: Isolation | None = None
        self._reported = 0.0
        self._peak = 0.0
        self._grow_t = 0.0

    def update(self, t_s: float, offsets: tuple[float, ...], armed: bool) -> tuple[Isolation | None, bool]:
        """Return (isolation, changed). ``armed`` gates a new decision (a fault was detected)."""
        best, top, second = 0, -1.0, 0.0
        limit = t_s - self.cfg.window_s
        for i, (e, o) in enumerate(zip(self.env, offsets, strict=True)):
            # SlidingMax.push inline: a method call per rotor per sample is ~10 % of this
            v = o if o >= 0.0 else -o
            q = e._q
            while q and q[-1][1] <= v:
                q.pop()
            q.append((t_s, v))
            while q[0][0] < limit:
                q.popleft()
            v = q[0][1]
            if v > top:
                best, second, top = i, (top if top > 0.0 else 0.0), v
            elif v > second:
                second = v
        iso: Isolation | None = None
        if top >= self.cfg.min_magnitude_rad2_s2 and top >= self.cfg.dominance_ratio * second:
            iso = Isolation(best + 1, top)
        prev = self.current
        if iso is None:
            self.current = None
            return None, prev is not None
        if prev is None or prev.rotor != iso.rotor:
            if not armed:
                # Never start (or switch) an isolation without a detected fault.
                return prev, False
            self.current = iso
            self._reported = self._peak = top
            self._grow_t = t_s
            return iso, True
        self.current = iso
        if top > 1.01 * self._peak:
            self._peak = top
            self._grow_t = t_s
        elif t_s - self._grow_t >= self.cfg.settle_s and top >= 1.05 * self._reported:
            self._reported = top
            return iso, True
        return iso, False


# ----------------------------------------------------------------------------- the bank
class Estimate(NamedTuple):
    """Everything the observers say about one sample (units: N, N m, rad²/s², m, rad).

    An immutable typed record; a NamedTuple rather than a frozen dataclass because one is built
    per sample (~0.7 µs against ~3.5 µs for thirteen fields set through object.__setattr__).
    """

    t_boot_ms: int
    f_hat: Vec4
    rotor_omega_sq_offset: tuple[float, ...]
    effectiveness: tuple[float, ...]
    residuals: Vec4  # detection residual: thrust m (along body z), roll/pitch/yaw rad
    thresholds: Vec4
    detected: tuple[bool, bool, bool, bool]
    new_detections: tuple[str, ...]
    isolation: Isolation | None
    isolation_changed: bool
    frozen: bool
    u_model: Vec4  # U after the motor lag (what the observers believe the healthy rotors give)
    omega_sq_model: tuple[float, ...]

    @property
    def any_detected(self) -> bool:
        return any(self.detected)


def _compiled_kernel() -> Any:
    """The kernel compiled by numba (cached on disk), or None: then it runs as plain Python."""
    global _KERNEL_JIT
    if _KERNEL_JIT is None:
        if not JIT_ACTIVE:
            _KERNEL_JIT = False
            return None
        import numba

        f8, i8, arr = numba.float64, numba.int64, numba.float64[::1]
        sig = numba.void(arr, arr, arr, arr, arr, i8, i8, i8, i8, f8, f8, i8, *(f8,) * 12)
        # exact: the compiled code must round as the interpreter does.
        _KERNEL_JIT = jit(exact=True, signature=sig)(_observer_kernel)
    return _KERNEL_JIT or None


_KERNEL_JIT: Any = None


def compile_kernel() -> bool:
    """Compile the observer kernel now (or load it from numba's disk cache); False without numba.

    The first ObserverBank does this anyway (~6 s on a fresh checkout, ~0.2 s from the cache);
    a caller that starts companion processes with start-up timeouts (the tests) calls it first.
    """
    prune_stale_caches()
    return _compiled_kernel() is not None


class ObserverBank:
    """Detection + estimation + isolation for one vehicle; the thing the link feeds.

    ``step(sample, freeze=False)`` once per sample in time order. The estimator and detector
    freeze (states held, nothing integrated) on ground contact (``sample.on_ground``: the ground
    reaction is not a fault) or when ``freeze`` is set (link lost); the first sample after a
    freeze or a gap longer than ``max_gap_s`` re-initialises position/rate states from the
    measurement while f̂ is kept. ``reset()`` forgets everything (f̂ = 0).

    The arithmetic is :func:`_observer_kernel` (compiled when numba is there, ``jit=False`` or
    no numba: the same function as plain Python); this class keeps the decisions around it
    (which step a sample takes, contact, rollback, isolation).
    """

    def __init__(
        self,
        profile: VehicleProfile,
        observer: ObserverConfig | None = None,
        detection: DetectionConfig | None = None,
        isolation: IsolationConfig | None = None,
        *,
        jit: bool = True,
    ) -> None:
        self.profile = profile
        self.cfg = cfg = observer or ObserverConfig()
        self.det_cfg = det = detection or DetectionConfig()
        self.iso_cfg = isolation or IsolationConfig()
        self.mixer = Mixer(profile)
        n = self.n_rotors = profile.n_rotors
        self.gains = estimator_gains(profile, cfg)
        inertia = (profile.mass_kg,) + tuple(profile.inertia_kg_m2)
        g0 = self.gains[0]
        #: estimator perpendicular, thrust, roll, pitch, yaw; then the detection channels
        self._channels = ((_two_state_channel(g0.k1_per_s, g0.k2_per_s2),)
                          + tuple(_estimator_channel(g, inertia[i]) for i, g in enumerate(self.gains))
                          + tuple(_two_state_channel(k1, k2) for k1, k2 in detection_gains(det)))
        jx, jy, jz = profile.inertia_kg_m2
        dist_var = disturbance_residual_var(det, (profile.mass_kg, jx, jy, jz))
        rows = [v for row in self.mixer.matrix for v in row]
        inverse = [v for row in self.mixer.inverse for v in row[:4]]
        pa = [
            profile.mass_kg, profile.gravity_m_s2, jx, jy, jz,
            profile.rotor_inertia_kg_m2 if cfg.gyroscopic else 0.0,
            *profile.linear_drag_n_s_m, *profile.angular_drag_n_m_s,
            profile.motor_time_constant_s if cfg.motor_lag else 0.0,
            1.0 if cfg.motor_lag_on == "omega" else 0.0, 1.0 if cfg.command_hold == "foh" else 0.0,
            det.k_sigma * det.k_sigma, det.k_sigma, det.confirm_s, det.release_s,
            1.0 if det.adaptive else 0.0, det.warmup_s, det.residual_filter_s, det.noise_time_constant_s,
            det.floor_thrust_m, det.floor_torque_rad, det.floor_torque_rad, det.floor_torque_rad,
            *dist_var, cfg.effectiveness_min_cmd_frac_hover * profile.hover_omega_sq_rad2_s2,
            *(float(r.spin) for r in profile.rotors_by_number), *rows, *inverse,
        ]
        assert len(pa) == _P_SPINS + 9 * n
        st = [0.0] * _state_size(n)
        st[_S_EV_DT] = st[_S_LAG_DT] = -1.0
        kernel = _compiled_kernel() if jit else None
        self.jit = kernel is not None
        if kernel is not None:
            self._kernel = kernel
            self._st: Any = np.array(st)
            self._pa: Any = np.array(pa)
            self._out: Any = np.zeros(_O_OFF + 3 * n)
            self._cmd: Any = np.zeros(n)
            self._array: Any = np.array
        else:
            self._kernel = _observer_kernel
            self._st, self._pa, self._out, self._cmd = st, pa, [0.0] * (_O_OFF + 3 * n), None
            self._array = list
        self._co_dt = -1.0
        self._co: Any = self._array([0.0] * _C_SIZE)
        self._co_cache: dict[float, Any] = {}
        self.isolator = RotorIsolator(self.iso_cfg, n)
        self.contact = GroundContactRule(cfg.contact)
        #: (t_s, f̂) of recent unfrozen samples, for the rollback on ground contact.
        self._history: deque[tuple[float, Vec4]] = deque(maxlen=1024)
        self.dropped = 0
        self.reset()

    @property
    def f_hat(self) -> Vec4:
        st = self._st
        return (float(st[_S_FT]), float(st[_S_ROT + 2]), float(st[_S_ROT + 5]), float(st[_S_ROT + 8]))

    def _set_f_hat(self, f: Vec4) -> None:
        st = self._st
        st[_S_FT], st[_S_ROT + 2], st[_S_ROT + 5], st[_S_ROT + 8] = f

    def reset(self) -> None:
        """Forget all state; the next sample initialises the observers with f̂ = 0."""
        self._t_prev: float | None = None
        self._fresh = True
        self._det_restart_s: float | None = None
        self._need_init = True
        self._keep = False
        self._set_f_hat((0.0, 0.0, 0.0, 0.0))
        self.isolator.reset()
        self._history.clear()
        self._was_frozen = False
        self._last: Estimate | None = None

    def reinitialise(self) -> None:
        """Re-initialise states from the next sample, keeping f̂ (after a link loss)."""
        self._need_init = True
        self._keep = True

    def _coefficients(self, dt_s: float) -> Any:
        """All channels' discretized rows for this interval (cached per interval)."""
        co = self._co_cache.get(dt_s)
        if co is None:
            if len(self._co_cache) > 256:  # jittery clocks: bound the memory, rebuild as needed
                self._co_cache.clear()
            flat: tuple[float, ...] = ()
            for ch in self._channels:
                flat += ch.flat(dt_s)
            assert len(flat) == _C_SIZE
            co = self._co_cache[dt_s] = self._array(flat)
        self._co_dt, self._co = dt_s, co
        return co

    def step(self, s: Sample, freeze: bool = False, landing: bool = False) -> Estimate:
        """One sample. ``landing``: the vehicle is being landed (fault parking's LAND phase and
        after), which arms the touchdown part of the contact rule (:mod:`companion.contact`)."""
        t = s.t_boot_ms * 1e-3  # Sample.t_s, inline
        t_prev = self._t_prev
        if t_prev is not None and t <= t_prev:
            # The link drops these; if one slips through, count it and change nothing.
            self.dropped += 1
            if self._last is None:
                raise SampleOrderError(f"sample at {t} s not after {t_prev} s")
            return self._last
        contact = self.contact.update(t, s.position_m[2], s.velocity_m_s[2], s.on_ground, landing)
        frozen = freeze or contact
        # The interval in whole µs (the discretizations are cached per µs): the difference of two
        # float times jitters in its last bits, which would miss every per-interval cache.
        dt = 0.0 if t_prev is None else round((t - t_prev) * 1e6) * 1e-6
        self._t_prev = t
        fresh = self._fresh
        self._fresh = False
        # The motor lag keeps running through a freeze or a gap (the kernel always updates it):
        # at liftoff the rotors are still spinning up, and assuming them settled would be a
        # phantom thrust loss.
        if frozen:
            if contact and not self._was_frozen:
                self._roll_back(t - self.cfg.contact_rollback_s)
            self._was_frozen = True
            self._need_init = True
            self._keep = True
            action = _A_FROZEN
        elif self._need_init or dt > self.cfg.max_gap_s:
            action = _A_INIT
        elif self._det_restart_s is not None and t >= self._det_restart_s:
            # End of the warm-up: restart the detection observer from the measurement. The
            # low-gain residual would otherwise carry the (re-)initialisation transient (a
            # liftoff, motors spinning up) for many seconds; the noise estimate is kept.
            self._det_restart_s = None
            action = _A_RESTART
        else:
            action = _A_RUN
        if not frozen:
            self._was_frozen = False
        keep = self._keep
        if action == _A_INIT:
            self._det_restart_s = t + self.det_cfg.warmup_s
            self._need_init = False
            self._keep = False
        # only the steps that integrate need this interval's matrices (a gap's are not built)
        co = self._co if action < _A_RESTART or dt == self._co_dt else self._coefficients(dt)
        cmd = s.omega_sq_cmd_rad2_s2
        if self.jit:
            self._cmd[:] = cmd
            cmd = self._cmd
        (px, py, pz), (vx, vy, vz) = s.position_m, s.velocity_m_s
        (phi, theta, psi), (p, q, r) = s.euler_rad, s.rates_rad_s
        out = self._out
        self._kernel(self._st, self._pa, co, cmd, out, self.n_rotors, fresh, action, keep, t, dt,
                     bool(s.on_ground or s.armed is False), px, py, pz, vx, vy, vz, phi, theta, psi, p, q, r)
        o = out.tolist() if self.jit else out[:]
        n = self.n_rotors
        f = (o[0], o[1], o[2], o[3])
        if action == _A_RUN:
            self._history.append((t, f))
            new = tuple([CHANNELS[i] for i in range(4) if o[_O_NEW + i]]) if (
                o[16] or o[17] or o[18] or o[19]) else ()
            res = (o[4], o[5], o[6], o[7])
        else:
            new = ()
            res = (0.0, 0.0, 0.0, 0.0)
        detected = (o[12] != 0.0, o[13] != 0.0, o[14] != 0.0, o[15] != 0.0)
        off = tuple(o[_O_OFF:_O_OFF + n])
        if frozen:
            iso, changed = self.isolator.current, False
        else:
            iso, changed = self.isolator.update(t, off, True in detected)
        e = Estimate(s.t_boot_ms, f, off, tuple(o[_O_OFF + n:_O_OFF + 2 * n]), res,
                     (o[8], o[9], o[10], o[11]), detected, new, iso, changed, frozen,
                     (o[20], o[21], o[22], o[23]), tuple(o[_O_OFF + 2 * n:_O_OFF + 3 * n]))
        self._last = e
        return e

    def _roll_back(self, t_s: float) -> None:
        """Restore f̂ to its value at ``t_s`` (the oldest kept if earlier): the samples since
        then may carry the ground's reaction, which is not a fault."""
        h = self._history
        if not h:
            return
        f = h[0][1]
        for tk, fk in reversed(h):
            if tk <= t_s:
                f = fk
                break
        self._set_f_hat(f)
        h.clear()


class NoFaultObserver:
    """Null observer: always healthy. A new estimator starts from a working stub."""

    def __init__(self, profile: VehicleProfile) -> None:
        self.n = profile.n_rotors
        self.mixer = Mixer(profile)

    def reset(self) -> None:
        pass

    def reinitialise(self) -> None:
        pass

    def step(self, s: Sample, freeze: bool = False, landing: bool = False) -> Estimate:
        z4 = (0.0, 0.0, 0.0, 0.0)
        return Estimate(s.t_boot_ms, z4, (0.0,) * self.n, (1.0,) * self.n, z4, z4,
                        (False, False, False, False), (), None, False, freeze or bool(s.on_ground),
                        s.u_cmd, s.omega_sq_cmd_rad2_s2)
