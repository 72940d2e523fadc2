"""Flying on three rotors after one is lost: the relaxed-hover equilibrium and its controller.

Owns: :class:`RotorLossConfig` (the design's free choices and gains), the spinning equilibrium
of a vehicle with one rotor gone (:func:`solve_equilibrium`: yaw rate, spin axis in the body,
the remaining rotors' thrusts), the gain-scheduled linear-quadratic design around it
(:func:`design`, :class:`RotorLossDesign`), the per-control-tick law (:func:`rotor_loss_law`,
scalar code over flat arrays so that it compiles under :mod:`companion.model.jit` unchanged) and
:class:`RotorLossController`, the object the Simulator runs in place of the cascade while the
rotor-loss mode is active. Must not touch: the physics, the cascade, modes, MAVLink, time keeping.

The maths is derived in docs/rotor_loss.md (after Mueller & D'Andrea, ICRA 2014): the vehicle gives
up yaw and spins at a constant rate about an axis ``n̄`` fixed in the body; the controller steers
the world direction of that axis (the "reduced attitude") and the total thrust. Frames are the
model's: world NWU, body FLU; state order x y z vx vy vz phi theta psi p q r.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.model.config import require
from companion.model.jit import jit
from companion.model.vehicle import VehicleProfile
from sitl.physics import yaw_aero_torque_n_m

#: Newton's iteration for the equilibrium stops when every residual is below this (N, N m)
_NEWTON_TOL = 1e-12
_NEWTON_MAX_ITER = 60
#: relative step of the finite differences (equilibrium Jacobian and linearisation)
_FD_REL_STEP = 1e-6
#: the first schedule point is this fraction of the equilibrium yaw rate (not 0: the axis n̄ = ω/|ω|
#: needs a rate, and its limit at 0 is what this gives)
_SCHEDULE_FIRST_FRAC = 1e-3
#: the opposite rotor's torque deviation weight never goes below this fraction of the others'
#: (its room around a feedforward at its limit is 0; a finite weight keeps the Riccati equation
#: well posed)
_MIN_ROOM_FRAC = 1e-3
#: cos(tilt) below this is not used to divide the thrust by (a tumbling vehicle)
_MIN_COS_TILT = 0.3

#: onset → command when the companion rates the loss from the ESCs' speeds: measured 30 ms in
#: process and over MAVLink (docs/rotor_loss.md §9); the batch's default isolation delay
ESC_ISOLATION_S = 0.030

#: spin-stabilised: |r| within this fraction of the equilibrium's and the spin axis within
#: STABLE_TILT_RAD of vertical, for STABLE_HOLD_S without a break (on the output samples)
STABLE_RATE_FRAC = 0.1
STABLE_TILT_RAD = math.radians(10.0)
STABLE_HOLD_S = 1.0

# Layout of the law's constants vector (RotorLossDesign.constants)
(K_M, K_G, K_B, K_RBAR, K_NPTS, K_KPOS, K_KVEL, K_AXY_MAX, K_KVZ, K_KIVZ, K_IVZ_MAX, K_AZ_UP, K_AZ_DOWN,
 K_FT_MAX, K_F_MIN, K_F_MAX, K_ALPHA, K_DT, K_LOST) = range(19)
N_LAW_CONST = 19
# Layout of one schedule row (RotorLossDesign.schedule[j]): r, x̄ (p, q, nx, ny), τ̄ (x, y), K (2x6)
S_R, S_P, S_Q, S_NX, S_NY, S_TX, S_TY, S_K = 0, 1, 2, 3, 4, 5, 6, 7
N_LQR_STATE = 6
N_SCHED_COL = S_K + 2 * N_LQR_STATE
# Layout of the law's state vector: torque model (x, y), vertical-speed integral
(L_TX, L_TY, L_IVZ) = range(3)
N_LAW_STATE = 3


class RotorLossError(ValueError):
    """No spinning equilibrium exists for this vehicle and rotor (or the design failed)."""


@dataclass(frozen=True)
class RotorLossConfig:
    """The design's free choices. Overridable per scenario (``[rotor_loss]``)."""

    #: thrust of the rotor opposite the lost one over the mean of its two neighbours (Mueller's ρ)
    opposite_thrust_ratio: float = 0.5
    #: vertical speed of the descent [m/s] (the command's param2 overrides it)
    descent_speed_m_s: float = 0.5
    #: yaw-rate points of the gain schedule, from (almost) 0 to the equilibrium's rate
    schedule_points: int = 12
    #: LQR weights as the largest acceptable deviations (Bryson): rates, axis direction, torque
    rate_dev_rad_s: float = 4.0
    axis_dev: float = 0.15
    torque_dev_n_m: float = 0.01
    #: position loop: acceleration per metre and per m/s of error [1/s², 1/s]
    position_kp_1_s2: float = 0.6
    position_kd_1_s: float = 1.2
    #: the spin axis is tilted at most this far from vertical for position holding [rad]
    axis_tilt_max_rad: float = 0.25
    #: vertical-speed loop [1/s], its integral [1/s²] and its bound [m/s²]
    vz_kp_1_s: float = 2.5
    vz_ki_1_s2: float = 1.0
    vz_integral_limit_m_s2: float = 3.0
    accel_up_max_m_s2: float = 4.0
    accel_down_max_m_s2: float = 3.0
    #: offline runs only (sitl.offline): the rotor the companion's rotor-loss command names (0: no
    #: command), and the seconds it needs to isolate the loss; the command then arrives this long
    #: after the first fault on that rotor starts (the stand-in for the companion in a run
    #: without one)
    command_rotor: int = 0
    isolation_time_s: float = 0.3

    def __post_init__(self) -> None:
        require(0.0 <= self.opposite_thrust_ratio < 2.0, "opposite_thrust_ratio", "must be in [0, 2)")
        require(self.descent_speed_m_s > 0.0, "descent_speed_m_s", "must be > 0")
        require(self.schedule_points >= 2, "schedule_points", "must be >= 2")
        for name in ("rate_dev_rad_s", "axis_dev", "torque_dev_n_m", "position_kp_1_s2", "position_kd_1_s",
                     "vz_kp_1_s", "accel_up_max_m_s2", "accel_down_max_m_s2"):
            require(getattr(self, name) > 0.0, name, "must be > 0")
        require(0.0 < self.axis_tilt_max_rad < 1.0, "axis_tilt_max_rad", "must be in (0, 1) rad")
        require(self.vz_ki_1_s2 >= 0.0 and self.vz_integral_limit_m_s2 >= 0.0, "vz_ki_1_s2", "must be >= 0")
        require(self.isolation_time_s >= 0.0, "isolation_time_s", "must be >= 0")
        require(self.command_rotor >= 0, "command_rotor", "must be >= 0 (0: no command)")

    def command_time_s(self, fault_starts_s: tuple[float, ...]) -> float | None:
        """When the offline stand-in commands the mode: the earliest onset on ``command_rotor``
        plus the isolation time (``None``: no command, or no fault on that rotor)."""
        if self.command_rotor == 0 or not fault_starts_s:
            return None
        return min(fault_starts_s) + self.isolation_time_s


@dataclass(frozen=True)
class Equilibrium:
    """A spinning state of a vehicle with ``lost_rotor`` gone (all in the body frame FLU)."""

    lost_rotor: int
    rates_rad_s: tuple[float, float, float]
    axis_body: tuple[float, float, float]
    thrust_n: tuple[float, ...]
    torque_n_m: tuple[float, float, float]
    yaw_accel_rad_s2: float

    @property
    def yaw_rate_rad_s(self) -> float:
        return self.rates_rad_s[2]

    @property
    def axis_tilt_rad(self) -> float:
        """Angle between the spin axis and the body's z axis (the thrust direction)."""
        return math.acos(max(-1.0, min(1.0, self.axis_body[2])))

    @property
    def total_thrust_n(self) -> float:
        return sum(self.thrust_n)


class _Rotors:
    """The remaining rotors' geometry: which is opposite the lost one, which are its neighbours."""

    def __init__(self, prof: VehicleProfile, lost: int) -> None:
        rotors = prof.rotors_by_number
        if not 1 <= lost <= len(rotors):
            raise RotorLossError(f"rotor {lost} does not exist (1..{len(rotors)})")
        if len(rotors) != 4:
            raise RotorLossError(f"the relaxed hover here is for quadrotors, {prof.name} has "
                                 f"{len(rotors)} rotors")
        self.prof = prof
        self.lost = lost - 1
        self.x = [r.x_m for r in rotors]
        self.y = [r.y_m for r in rotors]
        self.spin = [float(r.spin) for r in rotors]
        lx, ly = self.x[self.lost], self.y[self.lost]
        rest = [i for i in range(4) if i != self.lost]
        self.opposite = min(rest, key=lambda i: self.x[i] * lx + self.y[i] * ly)
        self.sides = [i for i in rest if i != self.opposite]
        self.rest = rest
        self.kappa_m = prof.drag_coeff_n_m_s2 / prof.thrust_coeff_n_s2

    def thrusts(self, fa: float, fb: float, fo: float) -> list[float]:
        f = [0.0] * 4
        f[self.sides[0]], f[self.sides[1]], f[self.opposite] = fa, fb, fo
        return f

    def torques(self, f: list[float]) -> tuple[float, float, float]:
        tx = sum(y * fi for y, fi in zip(self.y, f, strict=True))
        ty = -sum(x * fi for x, fi in zip(self.x, f, strict=True))
        tz = -self.kappa_m * sum(s * fi for s, fi in zip(self.spin, f, strict=True))
        return tx, ty, tz

    def momentum_speed(self, f: list[float]) -> float:
        b = self.prof.thrust_coeff_n_s2
        return sum(s * math.sqrt(max(fi, 0.0) / b) for s, fi in zip(self.spin, f, strict=True))

    def mix_inverse(self) -> np.ndarray:
        """(3, 3): (U_T, τx, τy) → the three remaining rotors' thrusts (in ``rest`` order)."""
        m = np.array([[1.0, 1.0, 1.0], [self.y[i] for i in self.rest], [-self.x[i] for i in self.rest]])
        return np.linalg.inv(m)


def _euler_torques(prof: VehicleProfile, p: float, q: float, r: float, tau: tuple[float, float, float],
                   h: float) -> tuple[float, float, float]:
    """J ω̇ of eq. 1 with the aerodynamic yaw damping: torque + Euler + gyroscopic - damping."""
    jx, jy, jz = prof.inertia_kg_m2
    kp, kq, kr = prof.angular_drag_n_m_s
    return (tau[0] + (jy - jz) * q * r - h * q - kp * p,
            tau[1] + (jz - jx) * p * r + h * p - kq * q,
            tau[2] + (jx - jy) * p * q - kr * r + yaw_aero_torque_n_m(r, prof.yaw_drag_quadratic_n_m_s2))


def _newton(fun: Any, z0: list[float]) -> np.ndarray:
    z = np.array(z0, dtype=float)
    for _ in range(_NEWTON_MAX_ITER):
        f0 = np.array(fun(z))
        if np.max(np.abs(f0)) < _NEWTON_TOL:
            return z
        jac = np.empty((len(f0), len(z)))
        for k in range(len(z)):
            dz = _FD_REL_STEP * max(1.0, abs(z[k]))
            zk = z.copy()
            zk[k] += dz
            jac[:, k] = (np.array(fun(zk)) - f0) / dz
        try:
            step = np.linalg.solve(jac, -f0)
        except np.linalg.LinAlgError as exc:
            raise RotorLossError(f"equilibrium: singular Jacobian ({exc})") from exc
        z = z + step
    f0 = np.array(fun(z))
    if np.max(np.abs(f0)) > math.sqrt(_NEWTON_TOL):
        raise RotorLossError(f"equilibrium: no convergence (residual {np.max(np.abs(f0)):.3g})")
    return z


def solve_equilibrium(prof: VehicleProfile, lost_rotor: int, cfg: RotorLossConfig | None = None,
                      yaw_rate_rad_s: float | None = None,
                      opposite_ratio: float | None = None) -> Equilibrium:
    """The relaxed hover of ``prof`` with ``lost_rotor`` (1-based) gone.

    Unknowns: body rates (p, q, r) and the two neighbours' thrusts f_a, f_b; the opposite rotor
    gives ``ρ (f_a + f_b)/2``. Equations: the three Euler equations at rest in the body (ω̇ = 0),
    the average vertical force ``Σf · n_z = m g`` with ``n = ω/|ω|`` (oriented up, n_z > 0) and the
    symmetric choice f_a = f_b. With ``yaw_rate_rad_s`` given, r is fixed and the yaw equation is
    dropped (a point of the spin-up: its residual is the yaw acceleration).
    """
    cfg = cfg or RotorLossConfig()
    rho = cfg.opposite_thrust_ratio if opposite_ratio is None else opposite_ratio
    g = _Rotors(prof, lost_rotor)
    jt = prof.rotor_inertia_kg_m2
    weight = prof.weight_n

    def parts(p: float, q: float, r: float, fa: float,
              fb: float) -> tuple[list[float], tuple[float, ...], float]:
        f = g.thrusts(fa, fb, rho * 0.5 * (fa + fb))
        tau = g.torques(f)
        res = _euler_torques(prof, p, q, r, tau, jt * g.momentum_speed(f))
        w = math.sqrt(p * p + q * q + r * r)
        nz = abs(r) / w if w > 0.0 else 1.0
        return f, (*res, sum(f) * nz - weight, fa - fb), nz

    f0 = weight / (2.0 + rho)
    if yaw_rate_rad_s is None:
        tz = g.torques(g.thrusts(f0, f0, rho * f0))[2]
        kr, c2 = prof.angular_drag_n_m_s[2], prof.yaw_drag_quadratic_n_m_s2
        if kr <= 0.0 and c2 <= 0.0:
            raise RotorLossError(f"{prof.name}: no yaw damping, the spin never settles")
        # the yaw balance kr r + c2 r|r| = τz for the first guess
        a = abs(tz)
        r_mag = a / kr if c2 <= 0.0 else (-kr + math.sqrt(kr * kr + 4.0 * c2 * a)) / (2.0 * c2)
        r0 = math.copysign(r_mag, tz)
        z = _newton(lambda v: list(parts(v[0], v[1], v[2], v[3], v[4])[1]), [0.0, 0.0, r0, f0, f0])
        p, q, r, fa, fb = (float(v) for v in z)
    else:
        r = yaw_rate_rad_s

        def fun(v: np.ndarray) -> list[float]:
            res = parts(v[0], v[1], r, v[2], v[3])[1]
            return [res[0], res[1], res[3], res[4]]

        z = _newton(fun, [0.0, 0.0, f0, f0])
        p, q, fa, fb = (float(v) for v in z)
    f, res, _ = parts(p, q, r, fa, fb)
    w = math.sqrt(p * p + q * q + r * r)
    sgn = 1.0 if r >= 0.0 else -1.0
    axis = (sgn * p / w, sgn * q / w, sgn * r / w)
    jz = prof.inertia_kg_m2[2]
    return Equilibrium(lost_rotor, (p, q, r), axis, tuple(f), g.torques(f), res[2] / jz)


def _reduced_dynamics(prof: VehicleProfile, r: float, h: float, tau_s: float,
                      xv: np.ndarray, u: np.ndarray) -> np.ndarray:
    """d/dt of the LQR state (p, q, e_x, e_y, τx, τy) at yaw rate r: e is the world's up (or the
    commanded thrust direction) in body coordinates, ė = -ω × e, and τ the rotors' torque
    lagging its command by the motors' time constant."""
    p, q, ex, ey, tx, ty = xv
    ez = math.sqrt(max(0.0, 1.0 - ex * ex - ey * ey))
    jx, jy, _ = prof.inertia_kg_m2
    dp, dq, _ = _euler_torques(prof, p, q, r, (tx, ty, 0.0), h)
    return np.array([dp / jx, dq / jy, r * ey - q * ez, p * ez - r * ex,
                     (u[0] - tx) / tau_s, (u[1] - ty) / tau_s])


def linearise(prof: VehicleProfile, r: float, h: float, tau_s: float, xbar: np.ndarray,
              ubar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of :func:`_reduced_dynamics` at (x̄, ū) by central differences."""
    a = np.empty((N_LQR_STATE, N_LQR_STATE))
    b = np.empty((N_LQR_STATE, 2))
    for k in range(N_LQR_STATE):
        d = _FD_REL_STEP * max(1.0, abs(xbar[k]))
        xp, xm = xbar.copy(), xbar.copy()
        xp[k] += d
        xm[k] -= d
        a[:, k] = (_reduced_dynamics(prof, r, h, tau_s, xp, ubar)
                   - _reduced_dynamics(prof, r, h, tau_s, xm, ubar)) / (2 * d)
    for k in range(2):
        up, um = ubar.copy(), ubar.copy()
        up[k] += _FD_REL_STEP
        um[k] -= _FD_REL_STEP
        b[:, k] = (_reduced_dynamics(prof, r, h, tau_s, xbar, up)
                   - _reduced_dynamics(prof, r, h, tau_s, xbar, um)) / (2 * _FD_REL_STEP)
    return a, b


def discretise(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (the control period holds the command)."""
    from scipy.linalg import expm

    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    e = expm(big * dt_s)
    return e[:n, :n], e[:n, n:]


def _lqr_gain(a: np.ndarray, b: np.ndarray, qm: np.ndarray, rm: np.ndarray, dt_s: float) -> np.ndarray:
    """Discrete LQR gain at the control period (zero-order hold of the continuous model)."""
    from scipy.linalg import solve_discrete_are

    ad, bd = discretise(a, b, dt_s)
    try:
        pm = solve_discrete_are(ad, bd, qm, rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RotorLossError(f"LQR design failed: {exc}") from exc
    k: np.ndarray = np.linalg.solve(rm + bd.T @ pm @ bd, bd.T @ pm @ ad)
    return k


@dataclass(frozen=True)
class RotorLossDesign:
    """Everything the law reads: constants, the gain schedule over yaw rate, the 3-rotor mix."""

    equilibrium: Equilibrium
    constants: np.ndarray      # (N_LAW_CONST,)
    schedule: np.ndarray       # (schedule_points, N_SCHED_COL)
    mix_inverse: np.ndarray    # (3, 3): (U_T, τx, τy) → thrust of rest[k]
    mix_forward: np.ndarray    # (3, 3): its inverse, thrusts → (U_T, τx, τy)
    rest: np.ndarray           # (3,) 0-based indices of the remaining rotors
    rotor_momentum_n_m_s: float  # J_T Ω at the equilibrium (the linear models' gyroscopic term)
    torque_lag_s: float        # the rotors' torque lag the linear models assume


#: designs kept per (profile, rotor, period, config): the set-up costs 12 Riccati solutions
#: (~50 ms, ten times that on a loaded host), paid once per vehicle and rotor, not per command
DESIGN_CACHE_SIZE = 64


@functools.lru_cache(maxsize=DESIGN_CACHE_SIZE)
def design(prof: VehicleProfile, lost_rotor: int, control_dt_s: float,
           cfg: RotorLossConfig | None = None) -> RotorLossDesign:
    """The equilibrium, the quasi-equilibria of the spin-up and an LQR gain at each.

    The schedule runs over the yaw rate from ~0 to the equilibrium's r̄. At each point the spin
    axis is the equilibrium's n̄ (fixed in the body) and the body rates are r·n̄/n̄_z; the torque
    that holds them (the Euler equations' x and y rows) is the feedforward; the linearisation of
    :func:`_reduced_dynamics` there gives the gain. The rotors' torque states lag their command
    by the motor time constant (at least one control period: a command acts one period late).
    """
    cfg = cfg or RotorLossConfig()
    eq = solve_equilibrium(prof, lost_rotor, cfg)
    f_max = prof.thrust_coeff_n_s2 * prof.omega_sq_max_rad2_s2
    if max(eq.thrust_n) > f_max:
        raise RotorLossError(f"{prof.name} without rotor {lost_rotor}: the relaxed hover needs "
                             f"{max(eq.thrust_n):.2f} N from a rotor that gives at most {f_max:.2f} N")
    g = _Rotors(prof, lost_rotor)
    n = np.array(eq.axis_body)
    tau_s = max(prof.motor_time_constant_s, control_dt_s)
    h_bar = prof.rotor_inertia_kg_m2 * g.momentum_speed(list(eq.thrust_n))
    qm = np.diag([1.0 / cfg.rate_dev_rad_s**2] * 2 + [1.0 / cfg.axis_dev**2] * 2 + [0.0, 0.0])
    # The inputs as the torque directions the rotors give: the neighbours' difference (either sign)
    # and the opposite rotor (one-signed: it can only push). The opposite rotor's weight follows
    # the room its feedforward leaves it; with none (the spin-up) the LQR does without it.
    sa, sb, so = g.sides[0], g.sides[1], g.opposite
    d_s = np.array([g.y[sa] - g.y[sb], -(g.x[sa] - g.x[sb])])
    d_s /= np.linalg.norm(d_s)
    arm_o = math.hypot(g.x[so], g.y[so])
    d_o = np.array([g.y[so], -g.x[so]]) / arm_o
    dirs = np.column_stack([d_s, d_o])
    f_min = prof.thrust_coeff_n_s2 * prof.omega_sq_min_rad2_s2
    rows = []
    r_bar = eq.yaw_rate_rad_s
    for j in range(cfg.schedule_points):
        frac = max(_SCHEDULE_FIRST_FRAC, j / (cfg.schedule_points - 1))
        r = r_bar * frac
        p, q = r * n[0] / n[2], r * n[1] / n[2]
        h = h_bar
        tx, ty, _ = _euler_torques(prof, p, q, r, (0.0, 0.0, 0.0), h)
        xbar = np.array([p, q, n[0], n[1], -tx, -ty])
        ubar = np.array([-tx, -ty])
        a, b = linearise(prof, r, h, tau_s, xbar, ubar)
        f_o = float(np.dot(d_o, -np.array([tx, ty]))) / arm_o
        room_n_m = max(min(f_o - f_min, f_max - f_o), 0.0) * arm_o
        dev_o = max(room_n_m, cfg.torque_dev_n_m * _MIN_ROOM_FRAC)
        rm = np.diag([1.0 / cfg.torque_dev_n_m**2, 1.0 / dev_o**2])
        gain = dirs @ _lqr_gain(a, b @ dirs, qm, rm, control_dt_s)
        rows.append([r, p, q, n[0], n[1], -tx, -ty, *gain.reshape(-1)])
    b_n = prof.thrust_coeff_n_s2
    c = np.zeros(N_LAW_CONST)
    c[K_M], c[K_G], c[K_B], c[K_RBAR] = prof.mass_kg, prof.gravity_m_s2, b_n, r_bar
    c[K_NPTS] = cfg.schedule_points
    c[K_KPOS], c[K_KVEL] = cfg.position_kp_1_s2, cfg.position_kd_1_s
    c[K_AXY_MAX] = prof.gravity_m_s2 * math.tan(cfg.axis_tilt_max_rad)
    c[K_KVZ], c[K_KIVZ], c[K_IVZ_MAX] = cfg.vz_kp_1_s, cfg.vz_ki_1_s2, cfg.vz_integral_limit_m_s2
    c[K_AZ_UP], c[K_AZ_DOWN] = cfg.accel_up_max_m_s2, cfg.accel_down_max_m_s2
    c[K_F_MIN], c[K_F_MAX] = b_n * prof.omega_sq_min_rad2_s2, b_n * prof.omega_sq_max_rad2_s2
    c[K_FT_MAX] = 3.0 * c[K_F_MAX]
    c[K_ALPHA] = 1.0 - math.exp(-control_dt_s / tau_s)
    c[K_DT], c[K_LOST] = control_dt_s, lost_rotor - 1
    minv = g.mix_inverse()
    arrays = (c, np.array(rows), minv, np.linalg.inv(minv), np.array(g.rest, dtype=np.int64))
    for arr in arrays:
        arr.setflags(write=False)  # shared by every controller the cache hands it to
    return RotorLossDesign(eq, *arrays, h_bar, tau_s)


def rotor_loss_law(c: np.ndarray, sched: np.ndarray, minv: np.ndarray, fwd: np.ndarray, rest: np.ndarray,
                   y: tuple[float, ...], tgt_x: float, tgt_y: float, vz_ref: float,
                   st: np.ndarray, out_w2: np.ndarray, out_u: np.ndarray) -> None:
    """One control tick of the rotor-loss law (scalar code, numba-compatible).

    ``y`` the measured state (12), target: horizontal position (NWU) and vertical speed. Writes
    the rotors' commanded ω² into ``out_w2`` (the lost rotor 0) and (U_T, τx, τy, 0) into
    ``out_u``; ``st`` carries the torque model and the vertical-speed integral between ticks.
    """
    dt = c[K_DT]
    g = c[K_G]
    x, yy, vx, vy, vz = y[0], y[1], y[3], y[4], y[5]
    ph, th, ps, p, q, r = y[6], y[7], y[8], y[9], y[10], y[11]
    # outer loop: the thrust direction wanted in the world, and the vertical acceleration
    ax = c[K_KPOS] * (tgt_x - x) - c[K_KVEL] * vx
    ay = c[K_KPOS] * (tgt_y - yy) - c[K_KVEL] * vy
    axy = math.sqrt(ax * ax + ay * ay)
    if axy > c[K_AXY_MAX]:
        ax *= c[K_AXY_MAX] / axy
        ay *= c[K_AXY_MAX] / axy
    evz = vz_ref - vz
    ivz = st[L_IVZ] + c[K_KIVZ] * evz * dt
    ivz = min(c[K_IVZ_MAX], max(-c[K_IVZ_MAX], ivz))
    az = c[K_KVZ] * evz + ivz
    az = min(c[K_AZ_UP], max(-c[K_AZ_DOWN], az))
    wx, wy, wz = ax, ay, g + az
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    wx, wy, wz = wx / wn, wy / wn, wz / wn
    # into the body: e = Rᵀ w with R = Rz(ψ) Ry(θ) Rx(φ)
    cf, sf, ct, stt = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
    cp, sp = math.cos(ps), math.sin(ps)
    ex = ct * cp * wx + ct * sp * wy - stt * wz
    ey = (sf * stt * cp - cf * sp) * wx + (sf * stt * sp + cf * cp) * wy + sf * ct * wz
    # the schedule point at this yaw rate (linear interpolation, clamped at both ends)
    npts = int(c[K_NPTS])
    s = r / c[K_RBAR] * (npts - 1)
    s = min(float(npts - 1), max(0.0, s))
    j = min(npts - 2, int(s))
    a1 = s - j
    a0 = 1.0 - a1
    dxs = (p - (a0 * sched[j, S_P] + a1 * sched[j + 1, S_P]),
           q - (a0 * sched[j, S_Q] + a1 * sched[j + 1, S_Q]),
           ex - (a0 * sched[j, S_NX] + a1 * sched[j + 1, S_NX]),
           ey - (a0 * sched[j, S_NY] + a1 * sched[j + 1, S_NY]),
           st[L_TX] - (a0 * sched[j, S_TX] + a1 * sched[j + 1, S_TX]),
           st[L_TY] - (a0 * sched[j, S_TY] + a1 * sched[j + 1, S_TY]))
    tx = a0 * sched[j, S_TX] + a1 * sched[j + 1, S_TX]
    ty = a0 * sched[j, S_TY] + a1 * sched[j + 1, S_TY]
    for k in range(N_LQR_STATE):
        tx -= (a0 * sched[j, S_K + k] + a1 * sched[j + 1, S_K + k]) * dxs[k]
        ty -= (a0 * sched[j, S_K + N_LQR_STATE + k] + a1 * sched[j + 1, S_K + N_LQR_STATE + k]) * dxs[k]
    # total thrust for the vertical acceleration through the body's actual tilt
    cz = cf * ct
    ut = c[K_M] * (g + az) / max(cz, _MIN_COS_TILT)
    ut = min(ut, c[K_FT_MAX])
    # three rotors for (U_T, τx, τy); a saturating rotor gives up collective thrust first
    f0 = minv[0, 0] * ut + minv[0, 1] * tx + minv[0, 2] * ty
    f1 = minv[1, 0] * ut + minv[1, 1] * tx + minv[1, 2] * ty
    f2 = minv[2, 0] * ut + minv[2, 1] * tx + minv[2, 2] * ty
    fmin, fmax = c[K_F_MIN], c[K_F_MAX]
    cut = 0.0
    for fk, ck in ((f0, minv[0, 0]), (f1, minv[1, 0]), (f2, minv[2, 0])):
        if fk > fmax and ck > 0.0:
            cut = max(cut, (fk - fmax) / ck)
    if cut > 0.0:
        ut -= cut
        f0 -= minv[0, 0] * cut
        f1 -= minv[1, 0] * cut
        f2 -= minv[2, 0] * cut
    f0 = min(fmax, max(fmin, f0))
    f1 = min(fmax, max(fmin, f1))
    f2 = min(fmax, max(fmin, f2))
    # what the rotors will give (the clamped command), through the motors' lag
    i0, i1, i2 = rest[0], rest[1], rest[2]
    inv_b = 1.0 / c[K_B]
    for i in range(out_w2.shape[0]):
        out_w2[i] = 0.0
    out_w2[i0], out_w2[i1], out_w2[i2] = f0 * inv_b, f1 * inv_b, f2 * inv_b
    # the realised (τx, τy) of the clamped thrusts (the forward map's rows)
    tx_real = fwd[1, 0] * f0 + fwd[1, 1] * f1 + fwd[1, 2] * f2
    ty_real = fwd[2, 0] * f0 + fwd[2, 1] * f1 + fwd[2, 2] * f2
    al = c[K_ALPHA]
    st[L_TX] += (tx_real - st[L_TX]) * al
    st[L_TY] += (ty_real - st[L_TY]) * al
    st[L_IVZ] = ivz
    out_u[0], out_u[1], out_u[2], out_u[3] = f0 + f1 + f2, tx_real, ty_real, 0.0


#: the law compiled (exact: no fast-math, so it gives :func:`rotor_loss_law`'s floats; pinned by
#: tests/unit/test_rotor_loss.py): what the Simulator and the batched kernel run; Python callers
#: other than those may use the plain function
rotor_loss_kernel = jit(
    exact=True,
    aot=("void(f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], i8[::1], UniTuple(f8, 12), f8, f8, f8, "
         "f8[::1], f8[::1], f8[::1])"))(rotor_loss_law)


def axis_up(ph: Any, th: Any, nx: float, ny: float, nz: float) -> Any:
    """cos of the tilt from vertical of the body-fixed axis (nx, ny, nz) at roll ``ph`` and pitch
    ``th`` (the z row of R, ZYX Euler, times the axis); scalars or arrays."""
    return -np.sin(th) * nx + np.sin(ph) * np.cos(th) * ny + np.cos(ph) * np.cos(th) * nz


#: the same, compiled into the batched kernel
axis_up_kernel = jit(inline=True)(axis_up)


class RotorLossController:
    """The law with its design and state, for the Simulator: one :meth:`update` per control tick.

    ``target_xy_m`` is the horizontal position held (NWU), ``descent_speed_m_s`` the descent's
    rate. On the ground the rotors are commanded off and :attr:`landed` turns on.
    """

    def __init__(self, prof: VehicleProfile, lost_rotor: int, control_dt_s: float,
                 target_xy_m: tuple[float, float],
                 cfg: RotorLossConfig | None = None, descent_speed_m_s: float | None = None) -> None:
        cfg = cfg or RotorLossConfig()
        self.config = cfg
        self.design = design(prof, lost_rotor, control_dt_s, cfg)
        self.lost_rotor = lost_rotor
        self.target_xy_m = target_xy_m
        self.descent_speed_m_s = cfg.descent_speed_m_s if descent_speed_m_s is None else descent_speed_m_s
        self.n_rotors = prof.n_rotors
        self._st = np.zeros(N_LAW_STATE)
        self._w2 = np.zeros(prof.n_rotors)
        self._u = np.zeros(4)
        self.landed = False

    @property
    def equilibrium(self) -> Equilibrium:
        return self.design.equilibrium

    def update(self, y: tuple[float, ...],
               on_ground: bool) -> tuple[tuple[float, ...], tuple[float, float, float, float]]:
        """Rotor ω² commands and (U_T, τx, τy, 0) for the measurement ``y``."""
        if on_ground or self.landed:
            self.landed = True
            return (0.0,) * self.n_rotors, (0.0, 0.0, 0.0, 0.0)
        d = self.design
        rotor_loss_kernel(d.constants, d.schedule, d.mix_inverse, d.mix_forward, d.rest, y,
                          self.target_xy_m[0], self.target_xy_m[1], -self.descent_speed_m_s, self._st,
                          self._w2, self._u)
        u = self._u
        return tuple(self._w2.tolist()), (float(u[0]), float(u[1]), float(u[2]), float(u[3]))


__all__ = [
    "ESC_ISOLATION_S", "Equilibrium", "RotorLossConfig", "RotorLossController", "RotorLossDesign",
    "RotorLossError", "STABLE_HOLD_S", "STABLE_RATE_FRAC", "STABLE_TILT_RAD", "axis_up", "axis_up_kernel",
    "design", "rotor_loss_kernel", "rotor_loss_law", "solve_equilibrium",
]
