"""Rigid-body quadrotor dynamics: the paper's eq. 1 in full, in plain floats.

Owns: the state derivative ``derivatives(t, state, omega_sq_eff, fault_u, params)``, the
fixed-step integrators (RK4, RK2) and the exact discretisation of the first-order motor lag.
Must not touch: control, faults, time keeping, ground contact or any I/O (that is
:mod:`sitl.sim`). Frames are the model's (docs/ARCHITECTURE.md): world NWU, body FLU, ZYX
Euler angles; state order ``x y z vx vy vz phi theta psi p q r``.

Corrections to the paper (see docs/sitl.md):

* Gyroscopic torque. The rotors' angular momentum is ``h = J_T Ω e_z`` (body), with
  ``Ω = Σ spin_i ω_i`` (spin = +1 counter-clockwise seen from above). The torque on the body is
  ``-ω × h = (-J_T q Ω, +J_T p Ω, 0)``. Eq. 1 prints ``-J_T p Ω`` on the pitch axis too, and the
  text defines ``Ω = ω4 + ω3 - ω2 - ω1``, which does not match eq. 4's spin pattern (1 and 3
  turn one way, 2 and 4 the other).
* Eq. 7's nonlinearity is ``(I_y - I_z)/I_x · θ̇ψ̇`` (the paper's ``I_y - I_z/I_x`` is a
  bracket slip); here the full Euler equation ``J ω̇ = τ - ω × (J ω) + τ_gyro - k ω`` is used.
* The kinematics are the exact inverse of eq. 2, not the hover approximation ``(φ̇, θ̇, ψ̇) =
  (p, q, r)``.

Beyond eq. 1: the body's aerodynamic yaw damping ``-c_r2·r·|r|`` (the arms' form drag,
docs/rotor_loss.md), which matters only to a vehicle spinning after a lost rotor (at 1 rad/s it
is 2 % of the Pelican's linear damping, at the spin's 29 rad/s more than half), at every yaw rate,
so the model has no kink. In the compiled tick (the Simulator's and the batched simulator's) it
is a torque evaluated at the tick's start and held over the step like U (its time constant at
tens of rad/s is seconds, the step a millisecond).

Two forms of the same maths: the reference (``body_rates``, ``derivatives``, ``rk4_step``) in
plain floats, readable and used by the tests, and the compiled step (``rk_step``,
``plant_tick``; numba via :mod:`companion.model.jit`) that the Simulator and the batched kernel run. Why
compiled: one vehicle's whole 1 kHz tick must cost ≤ 15 µs, RK4 alone is ~6 µs interpreted and
~0.5 µs compiled (call included); small numpy array *operations* would cost ~15× more than
either, so the compiled step works on scalars and only reads and writes arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.model.jit import jit
from companion.model.vehicle import VehicleProfile

N_STATE = 12
#: |cos θ| is kept above this so the Euler kinematics stay finite while a vehicle tumbles
#: through θ = ±90° (gimbal lock of ZYX angles; only a crashing vehicle gets there).
_MIN_COS_THETA = 1e-6


@dataclass(frozen=True, slots=True)
class PhysicsParams:
    """The profile's numbers flattened for the hot path (reciprocals precomputed)."""

    mass_kg: float
    gravity_m_s2: float
    jx_kg_m2: float
    jy_kg_m2: float
    jz_kg_m2: float
    rotor_inertia_kg_m2: float
    kx_over_m_1_s: float
    ky_over_m_1_s: float
    kz_over_m_1_s: float
    kp_n_m_s: float
    kq_n_m_s: float
    kr_n_m_s: float
    motor_time_constant_s: float
    spins: tuple[int, ...]
    # Rows of eq. 5 (with arm lengths), ω² → U = (U_T, U_phi, U_theta, U_psi).
    mix_rows: tuple[tuple[float, ...], ...]
    yaw_drag_quadratic_n_m_s2: float = 0.0

    @classmethod
    def from_profile(cls, profile: VehicleProfile) -> PhysicsParams:
        m = profile.mass_kg
        kx, ky, kz = profile.linear_drag_n_s_m
        kp, kq, kr = profile.angular_drag_n_m_s
        jx, jy, jz = profile.inertia_kg_m2
        rotors = profile.rotors_by_number
        return cls(
            mass_kg=m,
            gravity_m_s2=profile.gravity_m_s2,
            jx_kg_m2=jx,
            jy_kg_m2=jy,
            jz_kg_m2=jz,
            rotor_inertia_kg_m2=profile.rotor_inertia_kg_m2,
            kx_over_m_1_s=kx / m,
            ky_over_m_1_s=ky / m,
            kz_over_m_1_s=kz / m,
            kp_n_m_s=kp,
            kq_n_m_s=kq,
            kr_n_m_s=kr,
            motor_time_constant_s=profile.motor_time_constant_s,
            spins=tuple(r.spin for r in rotors),
            mix_rows=profile.mixer().matrix,
            yaw_drag_quadratic_n_m_s2=profile.yaw_drag_quadratic_n_m_s2,
        )

    def kernel_constants(self, dt_s: float, motor_lag_alpha: float) -> np.ndarray:
        """The constants vector of the compiled step (``C_*`` indices below)."""
        jx, jy, jz = self.jx_kg_m2, self.jy_kg_m2, self.jz_kg_m2
        pc = np.zeros(N_CONST)
        pc[C_KX], pc[C_KY], pc[C_KZ], pc[C_G] = (self.kx_over_m_1_s, self.ky_over_m_1_s,
                                                 self.kz_over_m_1_s, self.gravity_m_s2)
        pc[C_AXC], pc[C_AYC], pc[C_AZC] = (jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz
        pc[C_KP], pc[C_KQ], pc[C_KR] = self.kp_n_m_s / jx, self.kq_n_m_s / jy, self.kr_n_m_s / jz
        pc[C_IJX], pc[C_IJY] = 1.0 / jx, 1.0 / jy
        pc[C_M], pc[C_JX], pc[C_JY], pc[C_JZ] = self.mass_kg, jx, jy, jz
        pc[C_JT], pc[C_ALPHA], pc[C_DT] = self.rotor_inertia_kg_m2, motor_lag_alpha, dt_s
        pc[C_KR2] = self.yaw_drag_quadratic_n_m_s2
        return pc

    def kernel_columns(self) -> np.ndarray:
        """(5, n): the rows of eq. 5 and the spins, as :func:`plant_tick` reads them."""
        return np.array([*self.mix_rows, [float(sp) for sp in self.spins]], dtype=np.float64)


def generalized_input(omega_sq: Sequence[float], params: PhysicsParams) -> tuple[float, float, float, float]:
    """U produced by rotors at the given (effective) ω²: eq. 5 with arm lengths."""
    rows = params.mix_rows
    out = [0.0, 0.0, 0.0, 0.0]
    for k in range(4):
        row = rows[k]
        s = 0.0
        for i, w in enumerate(omega_sq):
            s += row[i] * w
        out[k] = s
    return (out[0], out[1], out[2], out[3])


def rotor_momentum_speed(omega_sq: Sequence[float], params: PhysicsParams) -> float:
    """Ω = Σ spin_i ω_i [rad/s]: the net rotor speed about body +z (for the gyroscopic term)."""
    s = 0.0
    for spin, w2 in zip(params.spins, omega_sq, strict=True):
        s += spin * math.sqrt(w2) if w2 > 0.0 else 0.0
    return s


def body_rates(
    s: Sequence[float], ut: float, up: float, uq: float, ur: float, big_omega: float, pp: PhysicsParams
) -> list[float]:
    """State derivative for a generalized input held over the step.

    The reference form (used by ``rk4_step`` and the tests); the hot path is :func:`make_stepper`.
    """
    _x, _y, _z, vx, vy, vz, phi, th, psi, p, q, r = s
    cph = math.cos(phi)
    sph = math.sin(phi)
    cth = math.cos(th)
    sth = math.sin(th)
    cps = math.cos(psi)
    sps = math.sin(psi)
    a = ut / pp.mass_kg
    ax = a * (cph * sth * cps + sph * sps) - pp.kx_over_m_1_s * vx
    ay = a * (cph * sth * sps - sph * cps) - pp.ky_over_m_1_s * vy
    az = a * cph * cth - pp.gravity_m_s2 - pp.kz_over_m_1_s * vz
    jx = pp.jx_kg_m2
    jy = pp.jy_kg_m2
    jz = pp.jz_kg_m2
    h = pp.rotor_inertia_kg_m2 * big_omega
    pd = (up + (jy - jz) * q * r - h * q - pp.kp_n_m_s * p) / jx
    qd = (uq + (jz - jx) * p * r + h * p - pp.kq_n_m_s * q) / jy
    rd = (ur + (jx - jy) * p * q - pp.kr_n_m_s * r) / jz
    if -_MIN_COS_THETA < cth < _MIN_COS_THETA:
        cth = _MIN_COS_THETA if cth >= 0.0 else -_MIN_COS_THETA
    w = q * sph + r * cph
    return [vx, vy, vz, ax, ay, az, p + w * sth / cth, q * cph - r * sph, w / cth, pd, qd, rd]


def derivatives(
    t: float,
    state: Sequence[float],
    omega_sq_eff: Sequence[float],
    fault_u: Sequence[float],
    params: PhysicsParams,
) -> list[float]:
    """Eq. 1 in full: ẋ for rotors at effective ω² plus channel offsets ``fault_u`` (4, N / N m).

    ``t`` is unused (the model is time-invariant) but kept for the ``f(t, x, u, params)`` seam.
    """
    del t
    u = generalized_input(omega_sq_eff, params)
    big_omega = rotor_momentum_speed(omega_sq_eff, params)
    aero = yaw_aero_torque_n_m(state[11], params.yaw_drag_quadratic_n_m_s2)
    return body_rates(
        state, u[0] + fault_u[0], u[1] + fault_u[1], u[2] + fault_u[2], u[3] + fault_u[3] + aero, big_omega,
        params,
    )


def rk4_step(
    s: list[float], dt: float, ut: float, up: float, uq: float, ur: float, big_omega: float, pp: PhysicsParams
) -> list[float]:
    """Classical RK4 with the input held over the step (zero-order hold, as the motors are)."""
    h2 = 0.5 * dt
    k1 = body_rates(s, ut, up, uq, ur, big_omega, pp)
    k2 = body_rates([a + h2 * b for a, b in zip(s, k1, strict=True)], ut, up, uq, ur, big_omega, pp)
    k3 = body_rates([a + h2 * b for a, b in zip(s, k2, strict=True)], ut, up, uq, ur, big_omega, pp)
    k4 = body_rates([a + dt * b for a, b in zip(s, k3, strict=True)], ut, up, uq, ur, big_omega, pp)
    h6 = dt / 6.0
    return [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)]


def motor_lag_factor(dt_s: float, time_constant_s: float) -> float:
    """Exact discretisation of ω̇ = (ω_cmd - ω)/τ for a command held over dt: ω += (ω_cmd - ω)·α."""
    if time_constant_s <= 0.0:
        return 1.0
    return 1.0 - math.exp(-dt_s / time_constant_s)


# ================================================================ the compiled step (companion.model.jit)
# The same maths as body_rates/rk4_step, written for numba: the state as scalars, the stages
# written out, sin/cos of the stage angles from the tick's own sin/cos. Used by the
# single-vehicle Simulator (plant_tick) and the batched kernel (sitl.batch), so there is one
# compiled eq. 1. tests/unit/test_sitl_physics.py pins it to the reference form above.

#: |δ| below which sin/cos(a + δ) come from sin/cos(a) and a Taylor series of δ (error < 1e-16)
_SMALL_ANGLE_RAD = 0.02

# Layout of the constants vector the compiled step reads (PhysicsParams.kernel_constants).
# 0..11 are eq1_stage's ``c``: drag/m, g, Euler coefficients, angular drag/J, 1/jx, 1/jy.
(C_KX, C_KY, C_KZ, C_G, C_AXC, C_AYC, C_AZC, C_KP, C_KQ, C_KR, C_IJX, C_IJY,
 C_M, C_JX, C_JY, C_JZ, C_JT, C_ALPHA, C_DT, C_KR2) = range(20)
N_CONST = 20


def yaw_aero_torque_n_m(r_rad_s: float, c_n_m_s2: float) -> float:
    """The body's aerodynamic yaw damping torque [N m] at yaw rate ``r``: ``-c·r·|r|``."""
    return -c_n_m_s2 * r_rad_s * abs(r_rad_s)


#: the same, compiled into the tick (Python callers use the plain function: calling a dispatcher
#: from Python would compile it there)
yaw_aero_torque_kernel = jit(inline=True)(yaw_aero_torque_n_m)


@jit(inline=True)
def sincos_shift(a: float, sa: float, ca: float, d: float) -> tuple[float, float]:
    """(sin, cos) of a + d from (sin a, cos a). Why: the RK4 stages move each angle by ~1e-4 rad,
    and four sin/cos pairs per angle per tick would be two thirds of the compiled step's time."""
    if -_SMALL_ANGLE_RAD < d < _SMALL_ANGLE_RAD:
        # Horner with reciprocal constants: a division costs ~5 multiplications here.
        d2 = d * d
        sd = d * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))))
        cd = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)
                                                          * (1.0 - d2 * (1.0 / 56.0))))
        return sa * cd + ca * sd, ca * cd - sa * sd
    return math.sin(a + d), math.cos(a + d)


@jit(inline=True)
def eq1_stage(c: Any, vx: float, vy: float, vz: float, cph: float, sph: float, cth: float,
              sth: float, cps: float, sps: float, p: float, q: float, r: float, a: float, tp: float,
              tq: float, tr: float, h: float) -> tuple[float, float, float, float, float, float, float,
                                                       float, float]:
    """Eq. 1 (body_rates without the position rows) on the angles' sines and cosines.

    a = U_T/m, t* = torque/J, h = J_T Ω; ``c[0:12]`` = (kx, ky, kz, g, ax_c, ay_c, az_c, kp, kq,
    kr, 1/jx, 1/jy) with the drag and the Euler coefficients already divided by m or J.
    """
    if -_MIN_COS_THETA < cth < _MIN_COS_THETA:
        cth = _MIN_COS_THETA if cth >= 0.0 else -_MIN_COS_THETA
    az = a * cph * cth - c[3] - c[2] * vz
    w = q * sph + r * cph
    wc = w / cth
    return (
        a * (cph * sth * cps + sph * sps) - c[0] * vx,
        a * (cph * sth * sps - sph * cps) - c[1] * vy,
        az,
        p + wc * sth,
        q * cph - r * sph,
        wc,
        tp + c[4] * q * r - h * q * c[10] - c[7] * p,
        tq + c[5] * p * r + h * p * c[11] - c[8] * q,
        tr + c[6] * p * q - c[9] * r,
    )


@jit(inline=True)
def rk_step(c: Any, dt: float, rk4: bool, x: float, y: float, z: float, vx: float, vy: float,
            vz: float, ph: float, th: float, ps: float, p: float, q: float, r: float, a: float, tp: float,
            tq: float, tr: float, h: float, sph: float, cph: float, sth: float, cth: float, sps: float,
            cps: float) -> tuple[float, float, float, float, float, float, float, float, float, float,
                                 float, float]:
    """One RK4 (or midpoint, ``rk4=False``) step of eq. 1, input held over the step (zero-order
    hold, as the motors are); the state as 12 scalars, (sph, cph, ...) the sin/cos of its angles.
    """
    h2 = 0.5 * dt
    k1 = eq1_stage(c, vx, vy, vz, cph, sph, cth, sth, cps, sps, p, q, r, a, tp, tq, tr, h)
    v2x, v2y, v2z = vx + h2 * k1[0], vy + h2 * k1[1], vz + h2 * k1[2]
    s1, c1 = sincos_shift(ph, sph, cph, h2 * k1[3])
    s2, c2 = sincos_shift(th, sth, cth, h2 * k1[4])
    s3, c3 = sincos_shift(ps, sps, cps, h2 * k1[5])
    k2 = eq1_stage(c, v2x, v2y, v2z, c1, s1, c2, s2, c3, s3, p + h2 * k1[6], q + h2 * k1[7],
                   r + h2 * k1[8], a, tp, tq, tr, h)
    if not rk4:
        return (x + dt * v2x, y + dt * v2y, z + dt * v2z, vx + dt * k2[0], vy + dt * k2[1],
                vz + dt * k2[2], ph + dt * k2[3], th + dt * k2[4], ps + dt * k2[5], p + dt * k2[6],
                q + dt * k2[7], r + dt * k2[8])
    v3x, v3y, v3z = vx + h2 * k2[0], vy + h2 * k2[1], vz + h2 * k2[2]
    s1, c1 = sincos_shift(ph, sph, cph, h2 * k2[3])
    s2, c2 = sincos_shift(th, sth, cth, h2 * k2[4])
    s3, c3 = sincos_shift(ps, sps, cps, h2 * k2[5])
    k3 = eq1_stage(c, v3x, v3y, v3z, c1, s1, c2, s2, c3, s3, p + h2 * k2[6], q + h2 * k2[7],
                   r + h2 * k2[8], a, tp, tq, tr, h)
    v4x, v4y, v4z = vx + dt * k3[0], vy + dt * k3[1], vz + dt * k3[2]
    s1, c1 = sincos_shift(ph, sph, cph, dt * k3[3])
    s2, c2 = sincos_shift(th, sth, cth, dt * k3[4])
    s3, c3 = sincos_shift(ps, sps, cps, dt * k3[5])
    k4 = eq1_stage(c, v4x, v4y, v4z, c1, s1, c2, s2, c3, s3, p + dt * k3[6], q + dt * k3[7],
                   r + dt * k3[8], a, tp, tq, tr, h)
    h6 = dt / 6.0
    return (
        x + h6 * (vx + 2.0 * (v2x + v3x) + v4x),
        y + h6 * (vy + 2.0 * (v2y + v3y) + v4y),
        z + h6 * (vz + 2.0 * (v2z + v3z) + v4z),
        vx + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
        vy + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
        vz + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
        ph + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
        th + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
        ps + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
        p + h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
        q + h6 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]),
        r + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
    )


@jit(aot="void(f8[::1], f8[::1], b1, f8, f8, f8, f8, f8)")
def integrate(s: np.ndarray, pc: np.ndarray, rk4: bool, ut: float, up: float, uq: float, ur: float,
              big_omega: float) -> None:
    """Advance the 12-float state ``s`` in place by one step of ``pc[C_DT]`` with U and Ω held."""
    x, y, z, vx, vy, vz, ph, th, ps, p, q, r = (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8],
                                                s[9], s[10], s[11])
    out = rk_step(pc, pc[C_DT], rk4, x, y, z, vx, vy, vz, ph, th, ps, p, q, r, ut / pc[C_M],
                  up / pc[C_JX], uq / pc[C_JY], ur / pc[C_JZ], pc[C_JT] * big_omega,
                  math.sin(ph), math.cos(ph), math.sin(th), math.cos(th), math.sin(ps), math.cos(ps))
    for i in range(12):
        s[i] = out[i]


@jit(aot="void(f8[::1], f8[::1], f8)")
def motor_lag(om: np.ndarray, om_target: np.ndarray, alpha: float) -> None:
    """Each rotor speed one step along its exact first-order lag toward its target (in place)."""
    for i in range(om.shape[0]):
        om[i] = om[i] + (om_target[i] - om[i]) * alpha


@jit(aot=("f8(f8[::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[::1], b1, b1, f8, f8, f8, f8, "
          "f8, b1)"))
def plant_tick(s: np.ndarray, om: np.ndarray, om_target: np.ndarray, w2_eff: np.ndarray,
               cols: np.ndarray, pc: np.ndarray, lag: bool, faulted: bool, e0: float, e1: float,
               e2: float, e3: float, min_thrust_n: float, rk4: bool) -> float:
    """One physics tick of the plant: motor lag (if ``lag``), U and Ω from the rotors, eq. 1.

    The rotors act with ω² = ``w2_eff`` when ``faulted`` (the caller applied the faults to the
    lagged speeds), else with ω² = ω·ω (and Ω needs no square roots). ``cols`` is (5, n): the
    rows of eq. 5 and the spins. (e0..e3) are channel offsets added to U (faults, disturbance);
    the body's yaw damping (``pc[C_KR2]``) is added to U_psi at the tick's yaw rate.
    The state is integrated only if U_T > ``min_thrust_n`` (the weight while resting on the
    ground, -inf in flight, +inf once crashed). Returns U_T [N].
    """
    if lag:
        motor_lag(om, om_target, pc[C_ALPHA])
    n = om.shape[0]
    u0 = 0.0
    u1 = 0.0
    u2 = 0.0
    u3 = 0.0
    big = 0.0
    if faulted:
        for i in range(n):
            wi = w2_eff[i]
            u0 += cols[0, i] * wi
            u1 += cols[1, i] * wi
            u2 += cols[2, i] * wi
            u3 += cols[3, i] * wi
            if wi > 0.0:
                big += cols[4, i] * math.sqrt(wi)
    else:
        for i in range(n):
            wi = om[i] * om[i]
            u0 += cols[0, i] * wi
            u1 += cols[1, i] * wi
            u2 += cols[2, i] * wi
            u3 += cols[3, i] * wi
            big += cols[4, i] * om[i]
    u0 += e0
    u1 += e1
    u2 += e2
    u3 += e3 + yaw_aero_torque_kernel(s[11], pc[C_KR2])
    if u0 > min_thrust_n:
        integrate(s, pc, rk4, u0, u1, u2, u3, big)
    return u0


_kernels_ready = False


def load_kernels() -> None:
    """Compile the plant step's kernels (or load them from numba's disk cache) now, once per
    process. The Simulator calls this on construction so that the first tick of a paced endpoint
    does not stall for the ~0.5 s a cache load takes (~4 s compiling on a fresh checkout)."""
    global _kernels_ready
    if _kernels_ready:
        return
    n = 4
    s = np.zeros(12)
    om = np.ones(n)
    cols = np.zeros((5, n))
    pc = np.ones(N_CONST)
    for rk4 in (True, False):
        for faulted in (False, True):
            plant_tick(s, om, om.copy(), om.copy(), cols, pc, not faulted, faulted, 0.0, 0.0, 0.0, 0.0,
                       -math.inf, rk4)
    motor_lag(om, om.copy(), 0.5)
    integrate(s, pc, True, 0.0, 0.0, 0.0, 0.0, 0.0)
    _kernels_ready = True


class Stepper:
    """The compiled step for list-based callers (tests, scripts): ``stepper(s, U_T, U_phi,
    U_theta, U_psi, Ω) -> new state list``. The Simulator calls :func:`plant_tick` directly."""

    def __init__(self, pp: PhysicsParams, dt: float, method: str = "rk4") -> None:
        if method not in ("rk4", "rk2"):
            raise ValueError(f"unknown integrator {method!r} (rk4, rk2)")
        self._pc = pp.kernel_constants(dt, 0.0)
        self._rk4 = method == "rk4"

    def __call__(self, s: Sequence[float], ut: float, up: float, uq: float, ur: float,
                 big_omega: float) -> list[float]:
        a = np.array(s, dtype=np.float64)
        integrate(a, self._pc, self._rk4, ut, up, uq, ur, big_omega)
        out: list[float] = a.tolist()
        return out


def make_stepper(pp: PhysicsParams, dt: float, method: str = "rk4") -> Stepper:
    """A fixed-step integrator bound to one vehicle and dt (same maths as ``rk4_step``)."""
    return Stepper(pp, dt, method)
