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

Why plain floats: one vehicle's step must cost ~10 µs; small numpy arrays cost ~15× more.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from companion.vehicle import VehicleProfile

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
        )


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
    return body_rates(
        state, u[0] + fault_u[0], u[1] + fault_u[1], u[2] + fault_u[2], u[3] + fault_u[3], big_omega, params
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


Stepper = Callable[[list[float], float, float, float, float, float], list[float]]


def make_stepper(pp: PhysicsParams, dt: float, method: str = "rk4") -> Stepper:
    """A fast fixed-step integrator bound to one vehicle and dt (same maths as ``rk4_step``).

    Why a specialised form: the derivative does not depend on the position, so each stage
    only needs 9 scalars, and with the constants bound as locals and the stages written out
    the RK4 step costs about half of the generic list-based one (see tools/bench_sitl.py).
    """
    m = pp.mass_kg
    g = pp.gravity_m_s2
    kx, ky, kz = pp.kx_over_m_1_s, pp.ky_over_m_1_s, pp.kz_over_m_1_s
    jx, jy, jz = pp.jx_kg_m2, pp.jy_kg_m2, pp.jz_kg_m2
    ax_c, ay_c, az_c = (jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz
    kp, kq, kr = pp.kp_n_m_s / jx, pp.kq_n_m_s / jy, pp.kr_n_m_s / jz
    jt = pp.rotor_inertia_kg_m2
    cos = math.cos
    sin = math.sin
    eps = _MIN_COS_THETA

    def f(vx: float, vy: float, vz: float, ph: float, th: float, ps: float, p: float, q: float, r: float,
          a: float, tp: float, tq: float, tr: float, h: float) -> tuple[float, ...]:
        # a = U_T/m; (tp, tq, tr) = torques / J; h = J_T Ω
        cph = cos(ph)
        sph = sin(ph)
        cth = cos(th)
        sth = sin(th)
        cps = cos(ps)
        sps = sin(ps)
        if -eps < cth < eps:
            cth = eps if cth >= 0.0 else -eps
        w = q * sph + r * cph
        return (
            a * (cph * sth * cps + sph * sps) - kx * vx,
            a * (cph * sth * sps - sph * cps) - ky * vy,
            a * cph * cth - g - kz * vz,
            p + w * sth / cth,
            q * cph - r * sph,
            w / cth,
            tp + ax_c * q * r - (h * q) / jx - kp * p,
            tq + ay_c * p * r + (h * p) / jy - kq * q,
            tr + az_c * p * q - kr * r,
        )

    h2 = 0.5 * dt
    h6 = dt / 6.0

    def rk4(s: list[float], ut: float, up: float, uq: float, ur: float, big_omega: float) -> list[float]:
        x, y, z, vx, vy, vz, ph, th, ps, p, q, r = s
        a = ut / m
        tp = up / jx
        tq = uq / jy
        tr = ur / jz
        h = jt * big_omega
        k1 = f(vx, vy, vz, ph, th, ps, p, q, r, a, tp, tq, tr, h)
        v2x, v2y, v2z = vx + h2 * k1[0], vy + h2 * k1[1], vz + h2 * k1[2]
        k2 = f(v2x, v2y, v2z, ph + h2 * k1[3], th + h2 * k1[4], ps + h2 * k1[5],
               p + h2 * k1[6], q + h2 * k1[7], r + h2 * k1[8], a, tp, tq, tr, h)
        v3x, v3y, v3z = vx + h2 * k2[0], vy + h2 * k2[1], vz + h2 * k2[2]
        k3 = f(v3x, v3y, v3z, ph + h2 * k2[3], th + h2 * k2[4], ps + h2 * k2[5],
               p + h2 * k2[6], q + h2 * k2[7], r + h2 * k2[8], a, tp, tq, tr, h)
        v4x, v4y, v4z = vx + dt * k3[0], vy + dt * k3[1], vz + dt * k3[2]
        k4 = f(v4x, v4y, v4z, ph + dt * k3[3], th + dt * k3[4], ps + dt * k3[5],
               p + dt * k3[6], q + dt * k3[7], r + dt * k3[8], a, tp, tq, tr, h)
        return [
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
        ]

    # RK2 (midpoint) repeats RK4's first two stages inline rather than through a shared helper:
    # this is the per-tick hot path, where one more call and tuple costs ~3 % of the step.
    def rk2(s: list[float], ut: float, up: float, uq: float, ur: float, big_omega: float) -> list[float]:
        x, y, z, vx, vy, vz, ph, th, ps, p, q, r = s
        a = ut / m
        tp = up / jx
        tq = uq / jy
        tr = ur / jz
        h = jt * big_omega
        k1 = f(vx, vy, vz, ph, th, ps, p, q, r, a, tp, tq, tr, h)
        v2x, v2y, v2z = vx + h2 * k1[0], vy + h2 * k1[1], vz + h2 * k1[2]
        k2 = f(v2x, v2y, v2z, ph + h2 * k1[3], th + h2 * k1[4], ps + h2 * k1[5],
               p + h2 * k1[6], q + h2 * k1[7], r + h2 * k1[8], a, tp, tq, tr, h)
        return [x + dt * v2x, y + dt * v2y, z + dt * v2z, vx + dt * k2[0], vy + dt * k2[1], vz + dt * k2[2],
                ph + dt * k2[3], th + dt * k2[4], ps + dt * k2[5], p + dt * k2[6], q + dt * k2[7],
                r + dt * k2[8]]

    if method == "rk4":
        return rk4
    if method == "rk2":
        return rk2
    raise ValueError(f"unknown integrator {method!r} (rk4, rk2)")
