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
from dataclasses import dataclass
from operator import mul
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.linalg import expm

from companion.config import require
from companion.mixer import MIN_EFFECTIVENESS, Mixer
from companion.samples import Sample, Vec4

if TYPE_CHECKING:
    from companion.vehicle import VehicleProfile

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
    #: Ground contact while landing (``step(..., landing=True)``), detected physically because
    #: a landed flag lags the contact (0.34 s on the SITL's EXTENDED_SYS_STATE, seconds on real
    #: land detectors) and the estimator would take the ground's reaction for a thrust fault
    #: (3.5 N on the fatal run). Contact = the vehicle has descended faster than
    #: ``contact_descent_m_s`` and now its vertical speed is below ``contact_stop_m_s``, or it
    #: is within ``contact_height_m`` of the ground altitude (the last on-ground sample's,
    #: else 0: the autopilots' local origin is where they armed).
    contact_descent_m_s: float = 0.2
    contact_stop_m_s: float = 0.1
    contact_height_m: float = 0.05
    #: On contact (physical or ``on_ground``) f̂ is rolled back to its value this long before,
    #: the last estimate the ground had not touched.
    contact_rollback_s: float = 0.5

    def __post_init__(self) -> None:
        require(self.omega_b_thrust_rad_s > 0.0, "observer.omega_b_thrust_rad_s", "must be > 0")
        require(self.omega_b_torque_rad_s > 0.0, "observer.omega_b_torque_rad_s", "must be > 0")
        require(0.0 <= self.sigma_gamma_per_s, "observer.sigma_gamma_per_s", "must be >= 0")
        require(self.max_gap_s > 0.0, "observer.max_gap_s", "must be > 0")
        require(self.contact_stop_m_s > 0.0, "observer.contact_stop_m_s", "must be > 0")
        require(self.contact_descent_m_s >= self.contact_stop_m_s, "observer.contact_descent_m_s",
                "must be >= contact_stop_m_s")
        require(self.contact_height_m >= 0.0, "observer.contact_height_m", "must be >= 0")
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


def _step3(m: tuple[float, ...], x: list[float], a0: float, a1: float, a2: float,
           b0: float, b1: float, b2: float) -> None:
    """x ← Φ x + G0 w₀ + G1 w₁ for a 3-state channel (``m`` from ``_DiscreteChannel.flat``)."""
    x0, x1, x2 = x
    (p00, p01, p02, q00, q01, q02, r00, r01, r02,
     p10, p11, p12, q10, q11, q12, r10, r11, r12,
     p20, p21, p22, q20, q21, q22, r20, r21, r22) = m
    x[0] = p00 * x0 + p01 * x1 + p02 * x2 + q00 * a0 + q01 * a1 + q02 * a2 + r00 * b0 + r01 * b1 + r02 * b2
    x[1] = p10 * x0 + p11 * x1 + p12 * x2 + q10 * a0 + q11 * a1 + q12 * a2 + r10 * b0 + r11 * b1 + r12 * b2
    x[2] = p20 * x0 + p21 * x1 + p22 * x2 + q20 * a0 + q21 * a1 + q22 * a2 + r20 * b0 + r21 * b1 + r22 * b2


# ----------------------------------------------------------------------------- model inputs
# Not frozen: one is built per sample, and a frozen dataclass's __init__ pays an
# object.__setattr__ call per field (~2 µs for nine here). Nothing mutates it.
@dataclass(slots=True)
class ModelInputs:
    """What both observers need from one sample, computed once.

    ``y`` = (x, y, z, φ, θ, ψ_unwrapped); ``acc`` = known accelerations (3 translational m/s²,
    3 angular rad/s²) without the fault; ``kin`` = Euler-rate minus body-rate terms (rad/s);
    ``b3`` = body z axis in the world; ``u`` = U after the motor lag.
    """

    t_s: float
    y: tuple[float, float, float, float, float, float]
    vel: tuple[float, float, float]
    rates: tuple[float, float, float]
    acc: tuple[float, float, float, float, float, float]
    kin: tuple[float, float, float]
    b3: tuple[float, float, float]
    u: Vec4
    omega_sq_eff: tuple[float, ...]


class _Model:
    """Motor lag, yaw unwrapping and h(x, u) with measured attitude (eq. 9, plus eq. 1's torques)."""

    def __init__(self, profile: VehicleProfile, mixer: Mixer, cfg: ObserverConfig) -> None:
        self.mass = profile.mass_kg
        self.g = profile.gravity_m_s2
        self.j = tuple(profile.inertia_kg_m2)
        self.jr = profile.rotor_inertia_kg_m2 if cfg.gyroscopic else 0.0
        self.kv = tuple(profile.linear_drag_n_s_m)
        self.kw = tuple(profile.angular_drag_n_m_s)
        self.tau = profile.motor_time_constant_s if cfg.motor_lag else 0.0
        self.lag_on_speed = cfg.motor_lag_on == "omega"
        self.foh = cfg.command_hold == "foh"
        self.spins = tuple(float(r.spin) for r in profile.rotors_by_number)
        self.mixer = mixer
        self._rows = tuple(tuple(row) for row in mixer.matrix)  # U = rows · ω² (healthy rotors)
        self._lag_dt = -1.0
        self._lag_k = self._lag_r = 0.0
        self.w_f: list[float] = []
        #: The previous command in the lagged variable (ω or ω²), so it is converted once.
        self._prev_lagged: list[float] = []
        self.psi_prev = 0.0
        self.psi_unwrapped = 0.0

    def reset(self, s: Sample) -> None:
        # Airborne, the motors are assumed settled on the first command seen (no better
        # knowledge); on the ground or disarmed they are assumed at rest, so that a takeoff
        # right after start-up does not begin with a phantom thrust loss.
        cmd = s.omega_sq_cmd_rad2_s2
        self._lag_dt = -1.0
        if s.on_ground or s.armed is False:
            self.w_f = [0.0] * len(cmd)
        elif self.lag_on_speed:
            self.w_f = [math.sqrt(w) if w > 0.0 else 0.0 for w in cmd]
        else:
            self.w_f = list(cmd)
        self._prev_lagged = self._lagged(cmd)
        self.psi_prev = s.euler_rad[2]
        self.psi_unwrapped = s.euler_rad[2]

    def _lagged(self, cmd: tuple[float, ...]) -> list[float]:
        if self.lag_on_speed:
            return [math.sqrt(w) if w > 0.0 else 0.0 for w in cmd]
        return list(cmd)

    def inputs(self, s: Sample, dt_s: float) -> ModelInputs:
        w_f = self.w_f
        cur = self._lagged(s.omega_sq_cmd_rad2_s2)
        if dt_s > 0.0:
            if dt_s != self._lag_dt:
                # Exact update of the first-order motor lag over the interval: k for the state,
                # r for a command ramp (FOH); cached per interval like the observers' matrices.
                self._lag_dt = dt_s
                k = math.exp(-dt_s / self.tau) if self.tau > 0.0 else 0.0
                self._lag_k = k
                self._lag_r = 1.0 - (self.tau / dt_s) * (1.0 - k) if self.tau > 0.0 else 1.0
            k = self._lag_k
            prev = self._prev_lagged
            if self.foh:
                # Command ramping linearly from the previous sample's to this one's (the
                # autopilot updates it several times per telemetry interval): exact response
                # of the lag to a ramp.
                r = self._lag_r
                for i in range(len(w_f)):
                    pi = prev[i]
                    w_f[i] = k * w_f[i] + (1.0 - k) * pi + r * (cur[i] - pi)
            else:
                for i in range(len(w_f)):
                    pi = prev[i]
                    w_f[i] = pi + (w_f[i] - pi) * k
        self._prev_lagged = cur
        if self.lag_on_speed:
            return self._evaluate(s, tuple([w * w for w in w_f]), w_f)
        return self._evaluate(s, tuple(w_f), None)

    def _evaluate(self, s: Sample, w_eff: tuple[float, ...], speeds: list[float] | None) -> ModelInputs:
        r0, r1, r2, r3 = self._rows
        # sum(map(mul, ...)) adds the same products in the same order as summing a list of them,
        # without building the list (this runs per sample); rows and w_eff both have n_rotors.
        u = (sum(map(mul, r0, w_eff)), sum(map(mul, r1, w_eff)), sum(map(mul, r2, w_eff)),
             sum(map(mul, r3, w_eff)))
        phi, theta, psi = s.euler_rad
        d = psi - self.psi_prev
        if d > math.pi:
            d -= 2.0 * math.pi
        elif d < -math.pi:
            d += 2.0 * math.pi
        self.psi_prev = psi
        self.psi_unwrapped += d
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        b3 = (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct)
        m = self.mass
        vx, vy, vz = s.velocity_m_s
        kv = self.kv
        ut = u[0] / m
        ax = b3[0] * ut - kv[0] * vx / m
        ay = b3[1] * ut - kv[1] * vy / m
        az = b3[2] * ut - self.g - kv[2] * vz / m
        p, q, r = s.rates_rad_s
        jx, jy, jz = self.j
        kw = self.kw
        if self.jr != 0.0:
            if speeds is None:
                speeds = [math.sqrt(w) if w > 0.0 else 0.0 for w in w_eff]
            # Rotor angular momentum along body +z.
            hr = self.jr * sum(map(mul, self.spins, speeds))
        else:
            hr = 0.0
        # J ω̇ = τ − ω×Jω − ω×(0,0,h_r) − k_ω ω
        alx = (u[1] + (jy - jz) * q * r - q * hr - kw[0] * p) / jx
        aly = (u[2] + (jz - jx) * r * p + p * hr - kw[1] * q) / jy
        alz = (u[3] + (jx - jy) * p * q - kw[2] * r) / jz
        # ZYX Euler kinematics minus the body rate of the same axis (exact split, no hover
        # approximation): angle' = rate + kin.
        tt = st / ct
        kin = (sf * tt * q + cf * tt * r, (cf - 1.0) * q - sf * r, (sf * q + cf * r) / ct - r)
        y = (s.position_m[0], s.position_m[1], s.position_m[2], phi, theta, self.psi_unwrapped)
        return ModelInputs(s.t_s, y, s.velocity_m_s, s.rates_rad_s, (ax, ay, az, alx, aly, alz),
                           kin, b3, u, w_eff)


# ----------------------------------------------------------------------------- estimator
class AdaptiveThauObserver:
    """Estimation (eqs. 16, 20, redesigned gains): f̂ = (f_T N, f_φ N m, f_θ N m, f_ψ N m).

    Thrust: 3-D position/velocity in the world frame with f̂_T along the body z axis; over one
    interval the component along b3 is the 3-state Butterworth channel and the perpendicular
    components the 2-state (k1, k2) observer, both exact. Torques: (angle, body rate, f̂) per
    axis.
    """

    def __init__(self, profile: VehicleProfile, cfg: ObserverConfig) -> None:
        self.gains = estimator_gains(profile, cfg)
        inertia = (profile.mass_kg,) + tuple(profile.inertia_kg_m2)
        self._ch = [_estimator_channel(g, inertia[i]) for i, g in enumerate(self.gains)]
        g0 = self.gains[0]
        self._perp = _two_state_channel(g0.k1_per_s, g0.k2_per_s2)
        # Every channel's matrices for the last interval seen, fetched once when the interval
        # changes instead of once per channel per sample (regular sampling: always the same).
        self._flat_dt = -1.0
        self._flats: tuple[tuple[float, ...], ...] = ()
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.rot = [[0.0, 0.0, 0.0] for _ in range(3)]  # (angle, rate, f̂) per torque axis
        self.f_thrust = 0.0
        self._prev: ModelInputs | None = None

    @property
    def f_hat(self) -> Vec4:
        r = self.rot
        return (self.f_thrust, r[0][2], r[1][2], r[2][2])

    def reset(self, mi: ModelInputs, keep_estimate: bool = False) -> None:
        """States from the measurement; f̂ to zero unless ``keep_estimate``."""
        self.pos = [mi.y[0], mi.y[1], mi.y[2]]
        self.vel = list(mi.vel)
        for i in range(3):
            f = self.rot[i][2] if keep_estimate else 0.0
            self.rot[i] = [mi.y[3 + i], mi.rates[i], f]
        if not keep_estimate:
            self.f_thrust = 0.0
        self._prev = mi

    def update(self, mi: ModelInputs, dt_s: float) -> Vec4:
        prev = self._prev
        if prev is None:
            self.reset(mi)
            return self.f_hat
        if dt_s != self._flat_dt:
            self._flat_dt = dt_s
            self._flats = (self._perp.flat(dt_s),) + tuple(ch.flat(dt_s) for ch in self._ch)
        perp, thrust, roll, pitch, yaw = self._flats
        b0, b1, b2 = mi.b3
        pos, vel = self.pos, self.vel
        py, pa = prev.y, prev.acc
        cy, ca = mi.y, mi.acc
        # The b3 component (taken before the step) is propagated by the 3-state channel that
        # carries f̂_T; all three axes by the 2-state channel, whose b3 part is then replaced.
        x = [b0 * pos[0] + b1 * pos[1] + b2 * pos[2], b0 * vel[0] + b1 * vel[1] + b2 * vel[2], self.f_thrust]
        # 2-state rows (Φ 2, G0 3, G1 3); the kinematic input is 0 for positions.
        (p00, p01, q00, q01, _, r00, r01, _, p10, p11, q10, q11, _, r10, r11, _) = perp
        for i in range(3):
            x0, x1 = pos[i], vel[i]
            w0, v0, w1, v1 = py[i], pa[i], cy[i], ca[i]
            pos[i] = p00 * x0 + p01 * x1 + q00 * w0 + q01 * v0 + r00 * w1 + r01 * v1
            vel[i] = p10 * x0 + p11 * x1 + q10 * w0 + q11 * v0 + r10 * w1 + r11 * v1
        _step3(thrust, x,
               b0 * py[0] + b1 * py[1] + b2 * py[2], b0 * pa[0] + b1 * pa[1] + b2 * pa[2], 0.0,
               b0 * cy[0] + b1 * cy[1] + b2 * cy[2], b0 * ca[0] + b1 * ca[1] + b2 * ca[2], 0.0)
        dp = x[0] - (b0 * pos[0] + b1 * pos[1] + b2 * pos[2])
        dv = x[1] - (b0 * vel[0] + b1 * vel[1] + b2 * vel[2])
        pos[0] += b0 * dp
        pos[1] += b1 * dp
        pos[2] += b2 * dp
        vel[0] += b0 * dv
        vel[1] += b1 * dv
        vel[2] += b2 * dv
        self.f_thrust = x[2]
        pk, ck = prev.kin, mi.kin
        rot = self.rot
        for i, m in enumerate((roll, pitch, yaw)):
            _step3(m, rot[i], py[3 + i], pa[3 + i], pk[i], cy[3 + i], ca[3 + i], ck[i])
        self._prev = mi
        return (x[2], rot[0][2], rot[1][2], rot[2][2])


# ----------------------------------------------------------------------------- detection
class ThauObserver:
    """Detection observer (eqs. 12–15) without fault input: residuals (m along b3, rad φ θ ψ)."""

    def __init__(self, cfg: DetectionConfig) -> None:
        gains = detection_gains(cfg)
        self._ch = [_two_state_channel(k1, k2) for k1, k2 in gains]
        # As in AdaptiveThauObserver: all channels' matrices, refreshed when the interval changes.
        self._flat_dt = -1.0
        self._flats: tuple[tuple[float, ...], ...] = ()
        self.x = [[0.0, 0.0] for _ in range(6)]  # (output, rate) for x, y, z, φ, θ, ψ
        self._prev: ModelInputs | None = None

    def reset(self, mi: ModelInputs) -> None:
        rates = mi.vel + mi.rates
        self.x = [[mi.y[i], rates[i]] for i in range(6)]
        self._prev = mi

    def update(self, mi: ModelInputs, dt_s: float) -> Vec4:
        prev = self._prev
        if prev is None:
            self.reset(mi)
            return (0.0, 0.0, 0.0, 0.0)
        if dt_s != self._flat_dt:
            self._flat_dt = dt_s
            self._flats = tuple(ch.flat(dt_s) for ch in self._ch)
        flats = self._flats
        x = self.x
        py, pa, pk = prev.y, prev.acc, prev.kin
        cy, ca, ck = mi.y, mi.acc, mi.kin
        # Rows (Φ 2, G0 3, G1 3) of each axis's channel. x, y, z share the thrust channel's gains
        # and have no kinematic input, so its rows are unpacked once for the three of them.
        (p00, p01, q00, q01, _, r00, r01, _,
         p10, p11, q10, q11, _, r10, r11, _) = flats[0]
        for i in range(3):
            xi = x[i]
            x0, x1 = xi
            w0, v0, w1, v1 = py[i], pa[i], cy[i], ca[i]
            xi[0] = p00 * x0 + p01 * x1 + q00 * w0 + q01 * v0 + r00 * w1 + r01 * v1
            xi[1] = p10 * x0 + p11 * x1 + q10 * w0 + q11 * v0 + r10 * w1 + r11 * v1
        for i in range(3, 6):
            (p00, p01, q00, q01, q02, r00, r01, r02,
             p10, p11, q10, q11, q12, r10, r11, r12) = flats[i - 2]
            xi = x[i]
            x0, x1 = xi
            w0, v0, w1, v1 = py[i], pa[i], cy[i], ca[i]
            c0, c1 = pk[i - 3], ck[i - 3]
            xi[0] = p00 * x0 + p01 * x1 + q00 * w0 + q01 * v0 + q02 * c0 + r00 * w1 + r01 * v1 + r02 * c1
            xi[1] = p10 * x0 + p11 * x1 + q10 * w0 + q11 * v0 + q12 * c0 + r10 * w1 + r11 * v1 + r12 * c1
        self._prev = mi
        b0, b1, b2 = mi.b3
        r_t = b0 * (cy[0] - x[0][0]) + b1 * (cy[1] - x[1][0]) + b2 * (cy[2] - x[2][0])
        return (r_t, cy[3] - x[3][0], cy[4] - x[4][0], cy[5] - x[5][0])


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


class ResidualEvaluator:
    """Threshold + confirmation time per channel, with an online noise-scaled threshold.

    Threshold = ``max(floor, k_sigma · sqrt(σ²_meas · a/(2−a) + σ²_dist))``: σ_meas is the white
    measurement noise estimated online from first differences, seen through the first-order
    evaluation filter (gain a per sample); σ_dist the configured actuator disturbance's
    stationary residual std (:func:`disturbance_residual_var`), which first differences cannot
    see because the observer low-passes it.
    """

    def __init__(self, cfg: DetectionConfig, inertia: Vec4 = (1.0, 1.0, 1.0, 1.0)) -> None:
        self.cfg = cfg
        self.floors = (cfg.floor_thrust_m, cfg.floor_torque_rad, cfg.floor_torque_rad, cfg.floor_torque_rad)
        self.dist_var = disturbance_residual_var(cfg, inertia)
        self._k2 = cfg.k_sigma * cfg.k_sigma
        self._dt = -1.0
        self._a = self._an = self._shrink2 = 0.0
        self.reset(0.0)

    def reset(self, t_s: float) -> None:
        self.filtered = [0.0] * 4
        self.raw_prev: list[float] | None = None
        self.diff_var = [0.0] * 4  # EWMA of (Δr)²/2 ≈ σ² of white noise
        self.above_since: list[float | None] = [None] * 4
        self.below_since: list[float | None] = [None] * 4
        self.detected = [False] * 4
        self.thresholds = [max(f, self.cfg.k_sigma * math.sqrt(v)) for f, v in zip(self.floors, self.dist_var,
                                                                                   strict=True)]
        self.t0 = t_s
        self._warm_until = t_s + self.cfg.warmup_s

    def _coefficients(self, dt_s: float) -> None:
        cfg = self.cfg
        self._dt = dt_s
        self._a = a = 1.0 - math.exp(-dt_s / cfg.residual_filter_s)
        self._an = 1.0 - math.exp(-dt_s / cfg.noise_time_constant_s)
        # Variance of white noise (std σ, per sample) after the first-order filter: σ² a/(2−a).
        self._shrink2 = a / (2.0 - a)

    def update(self, t_s: float, dt_s: float, r: Vec4) -> tuple[str, ...]:
        """Feed residuals; return the channels newly detected at this sample."""
        cfg = self.cfg
        if dt_s != self._dt:
            self._coefficients(dt_s)
        a, an, shrink2, k2 = self._a, self._an, self._shrink2, self._k2
        adaptive = cfg.adaptive
        warm = t_s < self._warm_until
        new: tuple[str, ...] = ()
        rp = self.raw_prev
        filtered, diff_var, floors, dist_var = self.filtered, self.diff_var, self.floors, self.dist_var
        thresholds, detected = self.thresholds, self.detected
        for i in range(4):
            ri = r[i]
            f = filtered[i] + a * (ri - filtered[i])
            filtered[i] = f
            if adaptive:
                if rp is not None and not detected[i]:
                    d = ri - rp[i]
                    diff_var[i] += an * (0.5 * d * d - diff_var[i])
                thr = math.sqrt(k2 * (diff_var[i] * shrink2 + dist_var[i]))
            else:
                thr = math.sqrt(k2 * dist_var[i])
            if thr < floors[i]:
                thr = floors[i]
            thresholds[i] = thr
            if warm:
                continue
            if f > thr or f < -thr:
                self.below_since[i] = None
                since = self.above_since[i]
                if since is None:
                    self.above_since[i] = since = t_s
                if not detected[i] and t_s - since >= cfg.confirm_s:
                    detected[i] = True
                    new = new + (CHANNELS[i],)
            else:
                self.above_since[i] = None
                if detected[i]:
                    since = self.below_since[i]
                    if since is None:
                        self.below_since[i] = since = t_s
                    if t_s - since >= cfg.release_s:
                        detected[i] = False
        if rp is None:
            self.raw_prev = [r[0], r[1], r[2], r[3]]
        else:
            rp[0], rp[1], rp[2], rp[3] = r
        return new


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
        vals = [e.push(t_s, o if o >= 0.0 else -o) for e, o in zip(self.env, offsets, strict=True)]
        best, top, second = 0, -1.0, 0.0
        for i, v in enumerate(vals):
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


# ----------------------------------------------------------------------------- ground contact
class LandingContact:
    """Physical touchdown detector (a landed flag lags the contact).

    While ``landing``: contact once the vehicle has been seen descending faster than
    ``contact_descent_m_s`` and its vertical speed has then dropped below ``contact_stop_m_s``
    (the ground stopped it), or when it is within ``contact_height_m`` of the ground altitude
    (the last ``on_ground`` sample's, else 0: the autopilots' local origin is where they armed);
    latched until ``landing`` ends. Otherwise only the height test, and only once a ground
    altitude has been seen (a stop in mid-air is not a contact).
    """

    __slots__ = ("descent", "stop", "height", "ground_z_m", "_ground_known", "_descended", "contact")

    def __init__(self, cfg: ObserverConfig) -> None:
        self.descent = cfg.contact_descent_m_s
        self.stop = cfg.contact_stop_m_s
        self.height = cfg.contact_height_m
        self.ground_z_m = 0.0
        self._ground_known = False
        self._descended = False
        self.contact = False

    def update(self, s: Sample, landing: bool) -> bool:
        z = s.position_m[2]
        if s.on_ground:
            self.ground_z_m = z
            self._ground_known = True
        near = z - self.ground_z_m <= self.height
        if not landing:
            self._descended = self.contact = False
            return near and self._ground_known
        if not self.contact:
            vz = s.velocity_m_s[2]
            if vz < -self.descent:
                self._descended = True
            elif self._descended and vz > -self.stop:
                self.contact = True
            if near:
                self.contact = True
        return self.contact


# ----------------------------------------------------------------------------- the bank
@dataclass(frozen=True, slots=True)
class Estimate:
    """Everything the observers say about one sample (units: N, N m, rad²/s², m, rad)."""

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


class ObserverBank:
    """Detection + estimation + isolation for one vehicle; the thing the link feeds.

    ``step(sample, freeze=False)`` once per sample in time order. The estimator and detector
    freeze (states held, nothing integrated) on ground contact (``sample.on_ground``: the ground
    reaction is not a fault) or when ``freeze`` is set (link lost); the first sample after a
    freeze or a gap longer than ``max_gap_s`` re-initialises position/rate states from the
    measurement while f̂ is kept. ``reset()`` forgets everything (f̂ = 0).
    """

    def __init__(
        self,
        profile: VehicleProfile,
        observer: ObserverConfig | None = None,
        detection: DetectionConfig | None = None,
        isolation: IsolationConfig | None = None,
    ) -> None:
        self.profile = profile
        self.cfg = observer or ObserverConfig()
        self.det_cfg = detection or DetectionConfig()
        self.iso_cfg = isolation or IsolationConfig()
        self.mixer = Mixer(profile)
        self._model = _Model(profile, self.mixer, self.cfg)
        self.estimator = AdaptiveThauObserver(profile, self.cfg)
        self.detector = ThauObserver(self.det_cfg)
        jx, jy, jz = profile.inertia_kg_m2
        self.evaluator = ResidualEvaluator(self.det_cfg, (profile.mass_kg, jx, jy, jz))
        self.isolator = RotorIsolator(self.iso_cfg, profile.n_rotors)
        self._eff_min_w = self.cfg.effectiveness_min_cmd_frac_hover * profile.hover_omega_sq_rad2_s2
        self.contact = LandingContact(self.cfg)
        #: Mixer.inverse_unclipped as plain rows (ω² offset per rotor = row · f̂).
        self._inverse = tuple((r[0], r[1], r[2], r[3]) for r in self.mixer.inverse)
        #: (t_s, f̂) of recent unfrozen samples, for the rollback on ground contact.
        self._history: deque[tuple[float, Vec4]] = deque(maxlen=1024)
        self.dropped = 0
        self.reset()

    def reset(self) -> None:
        """Forget all state; the next sample initialises the observers with f̂ = 0."""
        self._t_prev: float | None = None
        self._fresh = True
        self._det_restart_s: float | None = None
        self._need_init = True
        self._keep = False
        self.estimator.f_thrust = 0.0
        for r in self.estimator.rot:
            r[2] = 0.0
        self.isolator.reset()
        self._history.clear()
        self._was_frozen = False
        self._last: Estimate | None = None

    def reinitialise(self) -> None:
        """Re-initialise states from the next sample, keeping f̂ (after a link loss)."""
        self._need_init = True
        self._keep = True

    def step(self, s: Sample, freeze: bool = False, landing: bool = False) -> Estimate:
        """One sample. ``landing``: the vehicle is being landed (fault parking's LAND phase and
        after), which arms the physical touchdown detector (:class:`LandingContact`)."""
        t = s.t_s
        if self._t_prev is not None and t <= self._t_prev:
            # The link drops these; if one slips through, count it and change nothing.
            self.dropped += 1
            if self._last is None:
                raise SampleOrderError(f"sample at {t} s not after {self._t_prev} s")
            return self._last
        contact = self.contact.update(s, landing) or bool(s.on_ground)
        frozen = freeze or contact
        # The interval in whole µs (the discretizations are cached per µs): the difference of two
        # float times jitters in its last bits, which would miss every per-interval cache.
        dt = 0.0 if self._t_prev is None else round((t - self._t_prev) * 1e6) * 1e-6
        self._t_prev = t
        if self._fresh:
            self._model.reset(s)
            self._fresh = False
            mi = self._model.inputs(s, 0.0)
        else:
            # The motor lag keeps running through a freeze or a gap: at liftoff the rotors are
            # still spinning up, and assuming them settled would be a phantom thrust loss.
            mi = self._model.inputs(s, dt)
        if frozen:
            if contact and not self._was_frozen:
                self._roll_back(t - self.cfg.contact_rollback_s)
            self._was_frozen = True
            self._need_init = True
            self._keep = True
            return self._emit(s, mi, (0.0,) * 4, (), True)
        self._was_frozen = False
        if self._need_init or dt > self.cfg.max_gap_s:
            self.estimator.reset(mi, keep_estimate=self._keep)
            self.detector.reset(mi)
            self.evaluator.reset(t)
            self._det_restart_s = t + self.det_cfg.warmup_s
            self._need_init = False
            self._keep = False
            return self._emit(s, mi, (0.0,) * 4, (), False)
        if self._det_restart_s is not None and t >= self._det_restart_s:
            # End of the warm-up: restart the detection observer from the measurement. The
            # low-gain residual would otherwise carry the (re-)initialisation transient (a
            # liftoff, motors spinning up) for many seconds; the noise estimate is kept.
            self._det_restart_s = None
            self.estimator.update(mi, dt)
            self.detector.reset(mi)
            self.evaluator.filtered = [0.0] * 4
            return self._emit(s, mi, (0.0,) * 4, (), False)
        f = self.estimator.update(mi, dt)
        self._history.append((t, f))
        r = self.detector.update(mi, dt)
        new = self.evaluator.update(t, dt, r)
        return self._emit(s, mi, r, new, False, f)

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
        est = self.estimator
        est.f_thrust = f[0]
        for i in range(3):
            est.rot[i][2] = f[i + 1]
        h.clear()

    def _emit(self, s: Sample, mi: ModelInputs, r: Vec4, new: tuple[str, ...], frozen: bool,
              f: Vec4 | None = None) -> Estimate:
        """The estimate of this sample; ``f`` is ``estimator.f_hat`` when the caller has it already."""
        if f is None:
            f = self.estimator.f_hat
        f0, f1, f2, f3 = f
        off = tuple([a * f0 + b * f1 + c * f2 + d * f3 for a, b, c, d in self._inverse])
        w = mi.omega_sq_eff
        lo = self._eff_min_w
        eff_l = []
        for wi, oi in zip(w, off, strict=True):
            if wi > lo:
                ef = (wi + oi) / wi
                eff_l.append(1.0 if ef > 1.0 else (MIN_EFFECTIVENESS if ef < MIN_EFFECTIVENESS else ef))
            else:
                eff_l.append(1.0)
        eff = tuple(eff_l)
        det = self.evaluator.detected
        detected = (det[0], det[1], det[2], det[3])
        if frozen:
            iso, changed = self.isolator.current, False
        else:
            iso, changed = self.isolator.update(mi.t_s, off, any(detected))
        th = self.evaluator.thresholds
        e = Estimate(s.t_boot_ms, f, off, eff, r, (th[0], th[1], th[2], th[3]), detected, new, iso,
                     changed, frozen, mi.u, w)
        self._last = e
        return e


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
