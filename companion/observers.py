"""Fault detection (Thau observer, §3.1) and estimation (adaptive Thau observer, §3.2).

Owns: the observer math per channel (thrust, roll, pitch, yaw), residual evaluation
(threshold + confirmation time), per-rotor fault offsets through the mixer inverse and the
isolation of a faulty rotor (scenario 2), the null observer :class:`NoFaultObserver`, and
the discretisations' store on disk (:class:`DiscretisationStore`, its only file I/O).
Must not touch: other I/O, clocks (time comes from ``Sample.t_s``), MAVLink, frames (samples
are already NWU/FLU), severity or actions.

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
are handled without a fixed step. The per-sample arithmetic is the compiled kernel of
:mod:`companion.model.thau` (the law, its layout and its plain-float reference live there); this
module builds its inputs and keeps the decisions around it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import struct
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np

from companion.contact import ContactConfig, GroundContactRule
from companion.model import thau
from companion.model.config import require
from companion.model.jit import CACHE_DIR, JIT_ACTIVE, fast_callable, prune_stale_caches
from companion.model.mixer import Mixer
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

#: The f̂ history of the contact rollback keeps ceil(contact_rollback_s / shortest interval
#: seen) + 2 samples, which reach back the whole rollback time at that rate, and at most this
#: many (a 0.5 s rollback at 200 kHz), so that a pathological clock cannot grow it without bound.
MAX_HISTORY_SAMPLES = 100_000

#: Discretizations kept per distinct sample interval: jittery clocks make new intervals without
#: end, so the caches are bounded and rebuilt as needed.
MAX_CACHED_INTERVALS = 256
#: The discretisations are keyed by whole µs of sample interval (DiscreteChannel, ObserverBank)
US_PER_S = 1_000_000
S_PER_US = 1e-6

#: The kernel's per-channel outputs: 4-wide blocks in this order from 0 (test_thau checks it),
#: which ObserverBank.step unpacks in one statement; the per-rotor blocks follow.
OUT_CHANNEL_BLOCKS = (thau.O_F, thau.O_R, thau.O_THR, thau.O_DET, thau.O_NEW, thau.O_U)
_O_OFF = thau.O_ROTORS
#: what the kernel does with a sample, as module globals for the per-sample code
_A_FROZEN, _A_INIT, _A_RESTART, _A_RUN = thau.A_FROZEN, thau.A_INIT, thau.A_RESTART, thau.A_RUN
#: An Estimate built from all its fields without its generated ``__new__`` (one Python call less
#: per sample; the same object)
_new_tuple = tuple.__new__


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
def preload_discretisation() -> None:
    """Import what discretising a new sample interval needs (scipy's ``expm``, ~0.13 CPU s) now.
    A live loop calls this at start: an interval the :class:`DiscretisationStore` lacks (a new
    jitter, the first flight after install) must not stall it in flight for the import. A
    replay does not: it only pays where the store lacks an interval."""
    import scipy.linalg  # noqa: F401


def foh_matrices(a: np.ndarray, b: np.ndarray, h: float) -> tuple[Mat, Mat, Mat]:
    """Exact discretization of x' = A x + B w for w linear between two samples h apart.

    Returns (Φ, G0, G1) with x₁ = Φ x₀ + G0 w₀ + G1 w₁ (van Loan: one block exponential).
    """
    from scipy.linalg import expm  # here, not at import: DiscretisationStore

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


class DiscreteChannel:
    """A linear channel x' = A x + B w with w = (y, a, c), cached per interval (µs).

    ``matrices`` gives (Φ, G0, G1) as nested tuples; ``flat`` the same row by row as one tuple
    of floats (row i: Φ[i][:], G0[i][:], G1[i][:]), the layout the kernels of
    :mod:`companion.model.thau` read (``thau.row_size``).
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

    @property
    def a(self) -> np.ndarray:
        return self._a

    @property
    def b(self) -> np.ndarray:
        return self._b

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
        key = int(round(dt_s * US_PER_S))
        m = self._cache.get(key)
        if m is None:
            if len(self._cache) > MAX_CACHED_INTERVALS:  # jittery clocks: rebuild as needed
                self._cache.clear()
            m = foh_matrices(self._a, self._b, key * S_PER_US)
            self._cache[key] = m
        return m


def estimator_channel(g: ChannelGains, inertia: float) -> DiscreteChannel:
    """Eqs. 16 + 20 on (ŷ, rate, f̂) as x' = A x + B (y, a, c) (:func:`thau.ato_rhs`)."""
    a = np.array([[-g.k1_per_s, 1.0, 0.0], [-g.k2_per_s2, 0.0, 1.0 / inertia], [-g.gamma_g, 0.0,
                                                                                   -g.sigma_gamma_per_s]])
    b = np.array([[g.k1_per_s, 0.0, 1.0], [g.k2_per_s2, 1.0, 0.0], [g.gamma_g, 0.0, 0.0]])
    return DiscreteChannel(a, b)


def two_state_channel(k1: float, k2: float) -> DiscreteChannel:
    """Eq. 12 on (ŷ, rate) as x' = A x + B (y, a, c) (:func:`thau.thau_rhs`)."""
    a = np.array([[-k1, 1.0], [-k2, 0.0]])
    b = np.array([[k1, 0.0, 1.0], [k2, 1.0, 0.0]])
    return DiscreteChannel(a, b)


def kernel_channels(profile: VehicleProfile, observer: ObserverConfig | None = None,
                    detection: DetectionConfig | None = None) -> tuple[DiscreteChannel, ...]:
    """The channels in the order of the kernels' ``co`` (``thau.C_PERP`` … ``thau.C_DET``):
    the estimator's perpendicular 2-state channel, its thrust, roll, pitch, yaw channels, then
    the four detection channels."""
    gains = estimator_gains(profile, observer or ObserverConfig())
    inertia = (profile.mass_kg,) + tuple(profile.inertia_kg_m2)
    g0 = gains[0]
    return ((two_state_channel(g0.k1_per_s, g0.k2_per_s2),)
            + tuple(estimator_channel(g, inertia[i]) for i, g in enumerate(gains))
            + tuple(two_state_channel(k1, k2) for k1, k2 in detection_gains(detection or DetectionConfig())))


def kernel_coefficients(channels: Sequence[DiscreteChannel], dt_s: float) -> tuple[float, ...]:
    """The kernels' ``co`` for one sample interval (``thau.C_SIZE`` floats)."""
    flat: tuple[float, ...] = ()
    for ch in channels:
        flat += ch.flat(dt_s)
    if len(flat) != thau.C_SIZE:
        raise ValueError(f"{len(flat)} coefficients for a layout of {thau.C_SIZE}")
    return flat


#: Where the discretisations are kept on disk (:class:`DiscretisationStore`): beside the compiled
#: kernels, so an edit of this module (a kernel source) starts a fresh store and the explicit
#: compile steps prune the old ones; None without numba (no kernel cache there).
STORE_ROOT: Path | None = None if CACHE_DIR is None else CACHE_DIR / "discretisations"
#: the store's directory name: this many hex digits of its key
STORE_KEY_HEX_DIGITS = 16
#: Intervals one store keeps at most (files of ``thau.C_SIZE`` float64 each): a link whose clock
#: jitters makes new whole-µs intervals without end; the ones a vehicle's rate and its usual
#: jitter give are far fewer, and past the limit an interval is computed as without a store.
MAX_STORED_INTERVALS = 512
#: A stored interval's file name ends so
_STORE_SUFFIX = ".f8"
_F8 = np.dtype("<f8")


def _expm_identity() -> bytes:
    """What identifies the code computing a discretisation besides this module: numpy's version
    (its matrix products square the exponential) and scipy's version file, read without importing
    scipy (``expm`` is what the store saves the import of)."""
    spec = importlib.util.find_spec("scipy")
    ident = np.__version__.encode()
    if spec is not None and spec.origin is not None:
        version_file = Path(spec.origin).with_name("version.py")
        if version_file.is_file():
            ident += version_file.read_bytes()
    return ident


class DiscretisationStore:
    """The kernels' ``co`` per sample interval on disk: one file of ``thau.C_SIZE`` float64 per
    interval (whole µs), in a directory named by a hash of the channels' (A, B) and of the code
    that discretises them (:func:`_expm_identity`).

    Why: importing ``scipy.linalg`` for its ``expm`` costs ~0.13 CPU s of a companion's start-up
    here (its array-API layer imports numpy's testing, f2py and ma submodules), as much as the
    rest of the start-up beside numpy. With the store only a process that meets an interval no
    earlier process met imports it. The files hold the computed bits, so every sample's
    arithmetic is the same with or without the store. Written atomically (a temporary file
    renamed), so concurrent companions only ever read whole files; a store that cannot be
    written or read is skipped (computed as without it). It holds at most
    :data:`MAX_STORED_INTERVALS` intervals, counted once when it is opened (with what this
    process adds): past that an interval is computed and not saved. Must not touch: what the
    coefficients are (:func:`kernel_coefficients`)."""

    def __init__(self, channels: Sequence[DiscreteChannel], root: Path) -> None:
        h = hashlib.sha256(_expm_identity())
        for ch in channels:
            for m in (ch.a, ch.b):
                h.update(repr(m.shape).encode())
                h.update(np.ascontiguousarray(m, dtype=_F8).tobytes())
        self.directory = root / h.hexdigest()[:STORE_KEY_HEX_DIGITS]
        try:
            self.stored = sum(1 for p in self.directory.iterdir() if p.name.endswith(_STORE_SUFFIX))
        except OSError:
            self.stored = 0  # none yet (or unreadable: every load fails alike)

    def _path(self, dt_us: int) -> Path:
        return self.directory / f"{dt_us}{_STORE_SUFFIX}"

    def load(self, dt_us: int) -> tuple[float, ...] | None:
        """The stored coefficients for an interval of ``dt_us`` µs, or None."""
        try:
            data = self._path(dt_us).read_bytes()
        except OSError:
            return None
        if len(data) != thau.C_SIZE * _F8.itemsize:
            return None  # not a whole file of this layout: computed again (and rewritten)
        return tuple(np.frombuffer(data, dtype=_F8).tolist())

    def save(self, dt_us: int, co: Sequence[float]) -> None:
        """Keep ``co`` for ``dt_us`` (best effort; not once the store is full)."""
        if self.stored >= MAX_STORED_INTERVALS:
            return
        path = self._path(dt_us)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            existed = path.exists()  # a cut file rewritten is not one more interval
            tmp.write_bytes(np.asarray(co, dtype=_F8).tobytes())
            os.replace(tmp, path)
        except OSError:
            tmp.unlink(missing_ok=True)
            return
        if not existed:
            self.stored += 1


def kernel_params(profile: VehicleProfile, observer: ObserverConfig | None = None,
                  detection: DetectionConfig | None = None) -> list[float]:
    """The kernels' constant ``pa`` (``thau.params_size(n)`` floats): vehicle and configuration."""
    cfg = observer or ObserverConfig()
    det = detection or DetectionConfig()
    jx, jy, jz = profile.inertia_kg_m2
    dist_var = disturbance_residual_var(det, (profile.mass_kg, jx, jy, jz))
    mixer = Mixer(profile)
    rows = [v for row in mixer.matrix for v in row]
    inverse = [v for row in mixer.inverse for v in row[:4]]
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
    if len(pa) != thau.params_size(profile.n_rotors):
        raise ValueError(f"{len(pa)} parameters for a layout of {thau.params_size(profile.n_rotors)}")
    return pa


def kernel_inputs(profile: VehicleProfile, observer: ObserverConfig | None = None,
                  detection: DetectionConfig | None = None, *,
                  dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(``pa``, ``co``) as float64 arrays for the kernels of :mod:`companion.model.thau` at a
    fixed sample interval: what a simulator hands to ``thau.ato_step``."""
    co = kernel_coefficients(kernel_channels(profile, observer, detection), dt_s)
    return np.array(kernel_params(profile, observer, detection)), np.array(co)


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


#: The isolated rotor's envelope is still growing while it exceeds its peak by more than 1 %
#: (noise on a settled envelope stays below that), and a settled envelope is reported again when
#: ≥ 5 % above the last report (the amplitude, not every wobble of it).
ENVELOPE_GROWTH_RATIO = 1.01
SETTLED_REPORT_RATIO = 1.05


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
        #: the envelopes' queues and the config's numbers, read per rotor per sample
        self._queues = [e._q for e in self.env]
        self._window_s, self._min_magnitude = cfg.window_s, cfg.min_magnitude_rad2_s2
        self._dominance = cfg.dominance_ratio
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
        limit = t_s - self._window_s
        i = 0
        for q, o in zip(self._queues, offsets, strict=True):
            # SlidingMax.push inline: a method call per rotor per sample is ~10 % of this
            v = o if o >= 0.0 else -o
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
            i += 1
        prev = self.current
        if not (top >= self._min_magnitude and top >= self._dominance * second):
            self.current = None  # no rotor stands out (the common sample)
            return None, prev is not None
        iso = Isolation(best + 1, top)
        if prev is None or prev.rotor != iso.rotor:
            if not armed:
                # Never start (or switch) an isolation without a detected fault.
                return prev, False
            self.current = iso
            self._reported = self._peak = top
            self._grow_t = t_s
            return iso, True
        self.current = iso
        if top > ENVELOPE_GROWTH_RATIO * self._peak:
            self._peak = top
            self._grow_t = t_s
        elif t_s - self._grow_t >= self.cfg.settle_s and top >= SETTLED_REPORT_RATIO * self._reported:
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
    """The compiled :func:`thau.observer_step` (ahead of time where built, else numba's
    dispatcher compiled for its declared types), or None without numba."""
    global _KERNEL_COMPILED
    if not JIT_ACTIVE:
        return None
    if _KERNEL_COMPILED is None:
        # Bound without the per-call type check: ObserverBank.step passes exactly the declared
        # types (five C-contiguous float64 vectors); any other signature would be one more
        # specialization, compiled at the first call of the first process after install
        # (seconds, in its loop).
        _KERNEL_COMPILED = fast_callable(thau.observer_step)
    return _KERNEL_COMPILED


_KERNEL_COMPILED: Any = None


def _python_kernel() -> Any:
    """:func:`thau.observer_step` as plain Python (``jit=False``: the reference for the
    compiled code, and the path without numba)."""
    global _KERNEL_PYTHON
    if _KERNEL_PYTHON is None:
        _KERNEL_PYTHON = thau.python_version(thau.observer_step)
    return _KERNEL_PYTHON


_KERNEL_PYTHON: Any = None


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

    The arithmetic is :func:`companion.model.thau.observer_kernel` (compiled when numba is
    there; ``jit=False`` or no numba: the same function as plain Python); this class keeps the
    decisions around it (which step a sample takes, contact, rollback, isolation).
    ``store_root``: where the discretisations of the sample intervals are kept across processes
    (:class:`DiscretisationStore`; None: computed in each process).
    """

    def __init__(
        self,
        profile: VehicleProfile,
        observer: ObserverConfig | None = None,
        detection: DetectionConfig | None = None,
        isolation: IsolationConfig | None = None,
        *,
        jit: bool = True,
        store_root: Path | None = STORE_ROOT,
    ) -> None:
        self.profile = profile
        self.cfg = cfg = observer or ObserverConfig()
        self.det_cfg = det = detection or DetectionConfig()
        self.iso_cfg = isolation or IsolationConfig()
        self.mixer = Mixer(profile)
        n = self.n_rotors = profile.n_rotors
        self.gains = estimator_gains(profile, cfg)
        self._channels = kernel_channels(profile, cfg, det)
        self._store = None if store_root is None else DiscretisationStore(self._channels, store_root)
        pa = kernel_params(profile, cfg, det)
        st = thau.new_state(n)
        kernel = _compiled_kernel() if jit else None
        self.jit = kernel is not None
        if kernel is not None:
            self._kernel = kernel
            self._st: Any = np.array(st)
            self._pa: Any = np.array(pa)
            self._out: Any = np.zeros(thau.out_size(n))
            self._inp: Any = np.zeros(thau.inp_size(n))
            self._array: Any = np.array
        else:
            self._kernel = _python_kernel()
            self._st, self._pa, self._out = st, pa, [0.0] * thau.out_size(n)
            self._inp = [0.0] * thau.inp_size(n)
            self._array = list
        #: A sample's inputs written into ``_inp`` in its layout (thau.I_*), one call
        self._pack_inp = struct.Struct(f"={thau.inp_size(n)}d").pack_into if self.jit else self._fill_inp
        self._co_dt = -1.0
        self._co: Any = self._array([0.0] * thau.C_SIZE)
        self._co_cache: dict[float, Any] = {}
        self.isolator = RotorIsolator(self.iso_cfg, n)
        self.contact = GroundContactRule(cfg.contact)
        #: (t_s, f̂) of recent integrated samples, for the rollback on ground contact; sized by
        #: the shortest interval seen (MAX_HISTORY_SAMPLES).
        self._history: deque[tuple[float, Vec4]] = deque(maxlen=2)
        self._history_dt_s = math.inf
        self.dropped = 0
        self.reset()

    @property
    def f_hat(self) -> Vec4:
        st = self._st
        i0, i1, i2, i3 = thau.F_HAT
        return (float(st[i0]), float(st[i1]), float(st[i2]), float(st[i3]))

    def _set_f_hat(self, f: Vec4) -> None:
        st = self._st
        i0, i1, i2, i3 = thau.F_HAT
        st[i0], st[i1], st[i2], st[i3] = f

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

    def seed(self, f_hat: Vec4) -> None:
        """Start from ``f_hat`` (a compensation already in force when the companion starts):
        states re-initialised from the next sample with this f̂, so the compensated plant is
        not read as a new fault."""
        self._set_f_hat(f_hat)
        self.reinitialise()

    def _coefficients(self, dt_s: float) -> Any:
        """All channels' discretized rows for this interval (cached per interval)."""
        co = self._co_cache.get(dt_s)
        if co is None:
            if len(self._co_cache) > MAX_CACHED_INTERVALS:  # jittery clocks: rebuild as needed
                self._co_cache.clear()
            co = self._co_cache[dt_s] = self._array(self._discretised(dt_s))
        self._co_dt, self._co = dt_s, co
        return co

    def _discretised(self, dt_s: float) -> Sequence[float]:
        """:func:`kernel_coefficients` for this interval, from the store when it has them."""
        store = self._store
        if store is None:
            return kernel_coefficients(self._channels, dt_s)
        dt_us = int(round(dt_s * US_PER_S))
        co = store.load(dt_us)
        if co is None:
            co = kernel_coefficients(self._channels, dt_s)
            store.save(dt_us, co)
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
        dt = 0.0 if t_prev is None else round((t - t_prev) * US_PER_S) * S_PER_US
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
        (px, py, pz), (vx, vy, vz) = s.position_m, s.velocity_m_s
        (phi, theta, psi), (p, q, r) = s.euler_rad, s.rates_rad_s
        inp, out = self._inp, self._out
        self._pack_inp(inp, 0, fresh, action, keep, t, dt, bool(s.on_ground or s.armed is False),
                       px, py, pz, vx, vy, vz, phi, theta, psi, p, q, r, *s.omega_sq_cmd_rad2_s2)
        self._kernel(self._st, self._pa, co, inp, out)
        o = out.tolist() if self.jit else out[:]
        n = self.n_rotors
        (f0, f1, f2, f3, r0, r1, r2, r3, th0, th1, th2, th3, d0, d1, d2, d3, n0, n1, n2, n3,
         u0, u1, u2, u3) = o[:_O_OFF]
        f = (f0, f1, f2, f3)
        if action == _A_RUN:
            if dt < self._history_dt_s:
                self._size_history(dt)
            self._history.append((t, f))
            new = tuple([CHANNELS[i] for i, x in enumerate((n0, n1, n2, n3)) if x]) if (
                n0 or n1 or n2 or n3) else ()
            res = (r0, r1, r2, r3)
        else:
            new = ()
            res = (0.0, 0.0, 0.0, 0.0)
        detected = (d0 != 0.0, d1 != 0.0, d2 != 0.0, d3 != 0.0)
        off = tuple(o[_O_OFF:_O_OFF + n])
        if frozen:
            iso, changed = self.isolator.current, False
        else:
            iso, changed = self.isolator.update(t, off, True in detected)
        e = _new_tuple(Estimate, (s.t_boot_ms, f, off, tuple(o[_O_OFF + n:_O_OFF + 2 * n]), res,
                                  (th0, th1, th2, th3), detected, new, iso, changed, frozen, (u0, u1, u2, u3),
                                  tuple(o[_O_OFF + 2 * n:_O_OFF + 3 * n])))
        self._last = e
        return e

    @staticmethod
    def _fill_inp(inp: list[Any], offset: int, *values: Any) -> None:
        """The plain-Python path's ``_pack_inp``: the values themselves (as the compiled path's
        float64 they convert exactly)."""
        inp[offset:offset + len(values)] = values

    def _size_history(self, dt_s: float) -> None:
        """Enough history for the whole rollback time at samples ``dt_s`` apart."""
        self._history_dt_s = dt_s
        rollback_s = self.cfg.contact_rollback_s
        need = MAX_HISTORY_SAMPLES if dt_s <= 0.0 else min(
            MAX_HISTORY_SAMPLES, math.ceil(rollback_s / dt_s) + 2)
        if need > (self._history.maxlen or 0):
            self._history = deque(self._history, maxlen=need)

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
    """Null observer: always healthy; fits ``FtcCore``'s ``FaultObserver`` seam (a monitor-only
    run, or the working stub a new estimator starts from)."""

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
