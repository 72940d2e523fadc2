"""The simulated autopilot's own control: normal cascade (§4.2.1), PFTC (§4.2.2), AFTC inputs.

Owns: :class:`ControlConfig` (every gain and limit, designed by ωn and ξ), the gain design of
eq. 34, the cascade law (position PD → attitude PD, altitude PID) as one compiled kernel
(:func:`cascade_law`, with :func:`attitude_pd` and :func:`wrap_pi_kernel`) that the Simulator
(through :class:`CascadeController`) and the batched simulator (:mod:`sitl.batch`) both run, and
:class:`Compensation` (the AFTC offsets of eq. 43 and per-rotor effectiveness as the companion
commands them). Must not touch: the dynamics, faults, the mixer's internals, time keeping, I/O.

The kernels are compiled exact (no fast-math) and call the same C library functions as CPython
(cos, sin, atan2; :func:`cpython_hypot` reproduces CPython's own hypot), so the compiled law gives
the Simulator the floats its plain-Python source gives (tests/unit/test_sitl_control.py pins the
two, the source run interpreted being the reference).

Deviations from the paper, on purpose:

* Thrust is ``U_T = m (z̈_d + g) / (cos φ cos θ)``; eq. 38's ``-m ÿ / sin φ`` is singular at hover.
* Desired accelerations are rotated by yaw before eq. 38's angles are taken, so the cascade
  works at any heading (the paper's eq. 38 assumes ψ = 0).
* The derivative acts on the measurement (eq. 32's ``K_p Φ_d - (K_p + s K_d) Φ``), so the closed
  loop is eq. 33 with no zero and G = 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from companion.model.config import require
from companion.model.jit import jit
from companion.model.vehicle import VehicleProfile

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class ControlConfig:
    """Gains as closed-loop designs (ωn [rad/s], ξ) and limits. Overridable per scenario."""

    attitude_wn_rad_s: float = 12.0
    attitude_xi: float = 0.8
    yaw_wn_rad_s: float = 3.0
    yaw_xi: float = 0.9
    position_wn_rad_s: float = 1.0
    position_xi: float = 0.9
    altitude_wn_rad_s: float = 2.0
    altitude_xi: float = 0.8
    #: integral gain of the altitude PID on the acceleration level [1/s³]
    altitude_ki_1_s3: float = 0.5
    #: anti-windup: |ki ∫e| is kept below this [m/s²]
    altitude_integral_limit_m_s2: float = 3.0
    tilt_max_rad: float = 0.6
    accel_xy_max_m_s2: float = 5.0
    accel_up_max_m_s2: float = 6.0
    accel_down_max_m_s2: float = 6.0
    #: predefined fault level F of the PFTC design (eq. 42), diag over (U_T, U_phi, U_theta, U_psi)
    pftc_fault_level: Vec4 = (0.5, 0.0, 0.0, 0.0)
    #: a descending target stops this far below the ground, so a landed vehicle is pressed down
    ground_ref_floor_m: float = -0.2

    def __post_init__(self) -> None:
        for name in ("attitude_wn_rad_s", "yaw_wn_rad_s", "position_wn_rad_s", "altitude_wn_rad_s",
                     "attitude_xi", "yaw_xi", "position_xi", "altitude_xi", "accel_xy_max_m_s2",
                     "accel_up_max_m_s2", "accel_down_max_m_s2"):
            require(getattr(self, name) > 0.0, name, f"must be > 0, got {getattr(self, name)}")
        require(self.altitude_ki_1_s3 >= 0.0, "altitude_ki_1_s3", "must be >= 0")
        require(self.altitude_integral_limit_m_s2 >= 0.0, "altitude_integral_limit_m_s2", "must be >= 0")
        require(0.0 < self.tilt_max_rad < 1.4, "tilt_max_rad", "must be in (0, 1.4) rad")
        for i, f in enumerate(self.pftc_fault_level):
            require(0.0 <= f < 1.0, f"pftc_fault_level[{i}]", f"must be in [0, 1), got {f}")
        require(self.ground_ref_floor_m <= 0.0, "ground_ref_floor_m", "must be <= 0")


@dataclass(frozen=True)
class PdGains:
    kp: float
    kd: float


def design_pd(wn_rad_s: float, xi: float, plant_gain: float) -> PdGains:
    """Eq. 34: K_p = ωn²/K, K_d = 2ξωn/K for the plant K/s² (K = 1/J or 1/m)."""
    return PdGains(kp=wn_rad_s**2 / plant_gain, kd=2.0 * xi * wn_rad_s / plant_gain)


@dataclass(frozen=True)
class Compensation:
    """AFTC input as the companion commands it; held until changed.

    ``u_offset`` is added to U (eq. 43); ``effectiveness[i]`` = 1 - f̂_i for rotor i+1 goes to
    ``Mixer(profile, effectiveness)``. ``None`` = all healthy.
    """

    u_offset: Vec4 = (0.0, 0.0, 0.0, 0.0)
    effectiveness: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for i, v in enumerate(self.u_offset):
            require(math.isfinite(v), f"u_offset[{i}]", "must be finite")
        if self.effectiveness is not None:
            for i, e in enumerate(self.effectiveness):
                require(0.0 < e <= 1.0, f"effectiveness[{i}]", f"must be in (0, 1], got {e}")


class Reference(NamedTuple):
    """What the position controller tracks at one instant (model frame NWU).

    A NamedTuple rather than a frozen dataclass: one is built per control tick, and a frozen
    dataclass costs ~1 µs to construct.
    """

    pos_m: Vec3
    vel_m_s: Vec3
    yaw_rad: float


# -- the law's gain vector (CascadeController.gains): indices ---------------------------------------
(G_MASS_KG, G_GRAVITY_M_S2, G_DT_S, G_ALT_KP_1_S2, G_ALT_KD_1_S, G_ALT_KI_1_S3, G_INTEGRAL_LIMIT_M_S,
 G_UP_MAX_M_S2, G_DOWN_MAX_M_S2, G_POS_KP_1_S2, G_POS_KD_1_S, G_XY_MAX_M_S2, G_TILT_MAX_RAD,
 G_TAN_TILT_MAX, G_COS_TILT_MAX_SQ, G_ROLL_KP, G_ROLL_KD, G_PITCH_KP, G_PITCH_KD, G_YAW_KP,
 G_YAW_KD) = range(21)
N_GAINS = 21

#: 2**27 + 1: Veltkamp's constant, splitting a double into two halves whose products are exact
_VELTKAMP_SPLIT = 134217729.0
#: a squared norm below this fraction of a squared limit is below the limit whatever the rounding
_CLEARLY_BELOW = 1.0 - 1e-9
#: the smallest normal double; below it :func:`cpython_hypot`'s power-of-two scale would overflow
_DBL_MIN = 2.2250738585072014e-308


@jit(exact=True, inline=True)
def _square_error(x: float, z: float) -> float:
    """The exact rounding error x·x - z of z = fl(x·x) (Dekker's product for a square: x split
    once into halves whose products are exact)."""
    c = _VELTKAMP_SPLIT * x
    xh = c - (c - x)
    xl = x - xh
    return ((xh * xh - z) + 2.0 * xh * xl) + xl * xl


@jit(exact=True, inline=True)
def cpython_hypot(a: float, b: float) -> float:
    """``math.hypot(a, b)`` as CPython (≥ 3.10) computes it: scaled, compensated sum of squares
    and one differential correction. Compiled code would otherwise call the C library's hypot,
    which differs from CPython's in the last bit for ~0.3 % of arguments."""
    a = abs(a)
    b = abs(b)
    if math.isinf(a) or math.isinf(b):
        return math.inf
    mx = a if a > b else b
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if mx == 0.0:
        return mx
    post = 1.0
    if mx < _DBL_MIN:  # subnormal: made normal first, as CPython does
        a /= _DBL_MIN
        b /= _DBL_MIN
        mx /= _DBL_MIN
        post = _DBL_MIN
    # 2**-e with mx = m·2**e, 0.5 <= m < 1 (frexp's exponent): found by exact halvings and
    # doublings, a few for the magnitudes of a controller, instead of two C library calls
    scale = 1.0
    while mx * scale >= 1.0:
        scale *= 0.5
    while mx * scale < 0.5:
        scale *= 2.0
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for x in (a * scale, b * scale):
        hi = x * x
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += _square_error(x, hi)
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    # (-h)·h and its error: the negated square's
    sq = h * h
    hi = -sq
    lo = -_square_error(h, sq)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    h += (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return post * (h / scale) if post != 1.0 else h / scale


@jit(exact=True, inline=True)
def wrap_pi_kernel(a: float) -> float:
    """:func:`companion.model.frames.wrap_pi` to the bit, compilable. Inside (-π, π) the C fmod
    of ``a + π`` by 2π is ``a + π`` itself, so the common case needs no fmod."""
    if -math.pi < a < math.pi:
        return (a + math.pi) - math.pi
    a = np.fmod(a + math.pi, 2.0 * math.pi)  # C fmod, as math.fmod (which numba does not compile)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@jit(exact=True, inline=True)
def attitude_pd(gains: np.ndarray, ph_d: float, th_d: float, psi_d: float, phi: float, th: float,
                psi: float, p: float, q: float, r: float, s_p: float, s_q: float,
                s_r: float) -> tuple[float, float, float]:
    """Attitude PD (eq. 31), derivative on the measured body rate, PFTC scales (s_*)."""
    return (s_p * (gains[G_ROLL_KP] * (ph_d - phi) - gains[G_ROLL_KD] * p),
            s_q * (gains[G_PITCH_KP] * (th_d - th) - gains[G_PITCH_KD] * q),
            s_r * (gains[G_YAW_KP] * wrap_pi_kernel(psi_d - psi) - gains[G_YAW_KD] * r))


@jit(exact=True, inline=True,
     aot="UniTuple(f8, 5)(f8[::1], UniTuple(f8, 12), f8, f8, f8, f8, f8, f8, f8, f8, b1, f8, f8, f8, f8)")
def cascade_law(gains: np.ndarray, y: Any, rx: float, ry: float, rz: float, rvx: float, rvy: float,
                rvz: float, ryaw: float, integral_m_s: float, integrate: bool, s_t: float, s_p: float,
                s_q: float, s_r: float) -> tuple[float, float, float, float, float]:
    """U = (U_T, U_phi, U_theta, U_psi) for the measured state ``y`` (12 floats, model order
    x y z vx vy vz phi theta psi p q r) and the reference; returns U and the altitude integral
    after this tick. ``s_*`` are the PFTC scales of (U_T, U_phi, U_theta, U_psi), 1 for normal."""
    # -- altitude PID (eq. 36), acceleration level
    ki = gains[G_ALT_KI_1_S3]
    ilim = gains[G_INTEGRAL_LIMIT_M_S]
    ez = rz - y[2]
    if integrate and ki > 0.0:
        integral_m_s = min(ilim, max(-ilim, integral_m_s + ez * gains[G_DT_S]))
    az_fb = gains[G_ALT_KP_1_S2] * ez + gains[G_ALT_KD_1_S] * (rvz - y[5]) + ki * integral_m_s
    az = min(gains[G_UP_MAX_M_S2], max(-gains[G_DOWN_MAX_M_S2], s_t * az_fb))
    # -- horizontal PD (eq. 35), then rotated into the yaw frame
    kp = gains[G_POS_KP_1_S2]
    kd = gains[G_POS_KD_1_S]
    ax = kp * (rx - y[0]) + kd * (rvx - y[3])
    ay = kp * (ry - y[1]) + kd * (rvy - y[4])
    psi = y[8]
    cps = math.cos(psi)
    sps = math.sin(psi)
    a_fwd = cps * ax + sps * ay
    a_left = -sps * ax + cps * ay
    gz = gains[G_GRAVITY_M_S2] + az
    a_max = min(gains[G_XY_MAX_M_S2], gz * gains[G_TAN_TILT_MAX])
    # |a| > a_max decided on the squares where they are clearly apart (hypot and the squares'
    # sum differ by a few ulp), by hypot itself near the limit
    if a_fwd * a_fwd + a_left * a_left > a_max * a_max * _CLEARLY_BELOW:
        a_h = cpython_hypot(a_fwd, a_left)
        if a_h > a_max:
            a_fwd *= a_max / a_h
            a_left *= a_max / a_h
    # -- eq. 38 (yaw-rotated): θ_d = atan(a_f / (z̈+g)), φ_d = atan(-a_l / sqrt(a_f² + (z̈+g)²))
    tmax = gains[G_TILT_MAX_RAD]
    th_d = min(tmax, max(-tmax, math.atan2(a_fwd, gz)))
    ph_d = min(tmax, max(-tmax, math.atan2(-a_left, cpython_hypot(a_fwd, gz))))
    phi = y[6]
    th = y[7]
    u_phi, u_theta, u_psi = attitude_pd(gains, ph_d, th_d, ryaw, phi, th, psi, y[9], y[10], y[11],
                                        s_p, s_q, s_r)
    # -- thrust: m (z̈_d + g) / (cos φ cos θ), the tilt compensation clipped at the tilt limit
    cc = max(gains[G_COS_TILT_MAX_SQ], math.cos(phi) * math.cos(th))
    return gains[G_MASS_KG] * gz / cc, u_phi, u_theta, u_psi, integral_m_s


class CascadeController:
    """Position PD → attitude PD with an altitude PID; PFTC scales the feedback terms.

    ``update`` takes the measured state as the 12-float model order
    (x y z vx vy vz phi theta psi p q r) and returns U = (U_T, U_phi, U_theta, U_psi); the law
    itself is :func:`cascade_law`, with this object's :attr:`gains` and altitude integral.
    """

    def __init__(self, profile: VehicleProfile, cfg: ControlConfig, dt_s: float) -> None:
        self.cfg = cfg
        self.dt_s = dt_s
        self.mass_kg = profile.mass_kg
        self.g = profile.gravity_m_s2
        jx, jy, jz = profile.inertia_kg_m2
        self.roll = design_pd(cfg.attitude_wn_rad_s, cfg.attitude_xi, 1.0 / jx)
        self.pitch = design_pd(cfg.attitude_wn_rad_s, cfg.attitude_xi, 1.0 / jy)
        self.yaw = design_pd(cfg.yaw_wn_rad_s, cfg.yaw_xi, 1.0 / jz)
        # Position and altitude gains are designed on m but applied as accelerations (÷ m).
        self.pos = design_pd(cfg.position_wn_rad_s, cfg.position_xi, 1.0 / profile.mass_kg)
        self.alt = design_pd(cfg.altitude_wn_rad_s, cfg.altitude_xi, 1.0 / profile.mass_kg)
        self.pftc_scale: Vec4 = tuple(1.0 / (1.0 - f) for f in cfg.pftc_fault_level)  # type: ignore[assignment]
        self.integral_m_s = 0.0
        im = 1.0 / profile.mass_kg
        ki = cfg.altitude_ki_1_s3
        cos_tilt = math.cos(cfg.tilt_max_rad)
        g = np.zeros(N_GAINS)
        g[G_MASS_KG], g[G_GRAVITY_M_S2], g[G_DT_S] = profile.mass_kg, profile.gravity_m_s2, dt_s
        g[G_ALT_KP_1_S2], g[G_ALT_KD_1_S] = self.alt.kp * im, self.alt.kd * im
        g[G_ALT_KI_1_S3] = ki
        # the integral's limit on the velocity level: |ki ∫e| <= the acceleration limit
        g[G_INTEGRAL_LIMIT_M_S] = cfg.altitude_integral_limit_m_s2 / ki if ki > 0.0 else 0.0
        g[G_UP_MAX_M_S2], g[G_DOWN_MAX_M_S2] = cfg.accel_up_max_m_s2, cfg.accel_down_max_m_s2
        g[G_POS_KP_1_S2], g[G_POS_KD_1_S] = self.pos.kp * im, self.pos.kd * im
        g[G_XY_MAX_M_S2], g[G_TILT_MAX_RAD] = cfg.accel_xy_max_m_s2, cfg.tilt_max_rad
        g[G_TAN_TILT_MAX], g[G_COS_TILT_MAX_SQ] = math.tan(cfg.tilt_max_rad), cos_tilt * cos_tilt
        g[G_ROLL_KP], g[G_ROLL_KD] = self.roll.kp, self.roll.kd
        g[G_PITCH_KP], g[G_PITCH_KD] = self.pitch.kp, self.pitch.kd
        g[G_YAW_KP], g[G_YAW_KD] = self.yaw.kp, self.yaw.kd
        #: the law's numbers, G_* indices (read-only by convention: the batch copies them)
        self.gains = g

    def reset(self) -> None:
        self.integral_m_s = 0.0

    def update(self, y: list[float] | tuple[float, ...], ref: Reference, integrate: bool, pftc: bool) -> Vec4:
        s_t, s_p, s_q, s_r = self.pftc_scale if pftc else _UNSCALED
        (rx, ry, rz), (rvx, rvy, rvz), ryaw = ref
        if type(y) is not tuple:  # a list would reach the kernel as a (slow, deprecated) reflected list
            y = tuple(y)
        u_t, u_phi, u_theta, u_psi, self.integral_m_s = cascade_law(
            self.gains, y, rx, ry, rz, rvx, rvy, rvz, ryaw, self.integral_m_s, integrate, s_t, s_p, s_q, s_r)
        return (u_t, u_phi, u_theta, u_psi)

    def attitude_only(
        self, y: list[float] | tuple[float, ...], att_ref_rad: Vec3, pftc: bool = False
    ) -> Vec3:
        """Torques of the attitude loop alone, the same PD as :meth:`update` (tests of eq. 33)."""
        _, s_p, s_q, s_r = self.pftc_scale if pftc else _UNSCALED
        return attitude_pd(self.gains, att_ref_rad[0], att_ref_rad[1], att_ref_rad[2], y[6], y[7], y[8],
                           y[9], y[10], y[11], s_p, s_q, s_r)  # type: ignore[no-any-return]


#: the PFTC scales of the normal controller
_UNSCALED: Vec4 = (1.0, 1.0, 1.0, 1.0)
