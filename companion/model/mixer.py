"""The mixer: rotor squared speeds ↔ generalized inputs U = (U_T, U_phi, U_theta, U_psi).

Owns: the effectiveness matrix of eq. 5 built from the profile's rotor geometry (so plus and
X quads, hexa and octo share one code path), its inverse, per-rotor effectiveness
(1 - f̂_i) for active FTC, and prioritized saturation as one compiled kernel
(:func:`allocate_into`, exact: :meth:`Mixer.allocate` and the batched simulator both run it).
Must not touch: I/O, time, dynamics. It knows a vehicle only through :class:`RotorGeometry`
(what it reads of a profile), so the profile module may build mixers without an import circle.

Eq. 5 in the paper omits the arm length from the torque rows (U_phi = b(w4² - w2²)); a torque
needs it, so here the rows are:

    U_T     =  Σ b ω_i²
    U_phi   =  Σ b y_i ω_i²          (FLU body frame: a rotor on +y rolls the vehicle +x)
    U_theta = -Σ b x_i ω_i²          (a rotor in front pitches the nose down... i.e. -y torque)
    U_psi   = -Σ spin_i d ω_i²       (reaction torque of a rotor is opposite to its spin)

Hot-path methods use plain floats: one vehicle's step must stay in the ~10 µs range, and small
numpy array operations cost ~15× more per call. numpy is used at construction, for the
(pseudo-)inverse, and as the saturation kernel's arguments.
"""

from __future__ import annotations

from collections.abc import Sequence
from operator import mul
from typing import NamedTuple, Protocol

import numpy as np

from companion.model.jit import jit

Vec4 = tuple[float, float, float, float]

#: A rotor with less effectiveness than this is treated as this (the inverse would explode).
MIN_EFFECTIVENESS = 0.05
#: a rotor whose entry in the collective direction is at most this [1] cannot be shifted by a
#: collective change (it does not lift), so it bounds neither the shift nor the scales
COLLECTIVE_MIN = 1e-12
#: a torque scale is limited by a rotor pair only where the pair's room shrinks faster than this
#: per unit of scale [rad²/s²]; flatter pairs are round-off of parallel rows
SLOPE_MIN = 1e-15


class RotorLike(Protocol):
    @property
    def x_m(self) -> float: ...
    @property
    def y_m(self) -> float: ...
    @property
    def spin(self) -> int: ...


class RotorGeometry(Protocol):
    """What the mixer reads of a vehicle profile (:class:`companion.model.vehicle.VehicleProfile`)."""

    @property
    def rotors_by_number(self) -> Sequence[RotorLike]: ...
    @property
    def thrust_coeff_n_s2(self) -> float: ...
    @property
    def drag_coeff_n_m_s2(self) -> float: ...
    @property
    def omega_sq_min_rad2_s2(self) -> float: ...
    @property
    def omega_sq_max_rad2_s2(self) -> float: ...


@jit(exact=True, inline=True)
def max_scale(base: np.ndarray, delta: np.ndarray, d: np.ndarray, lo: float, hi: float) -> float:
    """Largest s in [0, 1] such that ``base + s·delta`` can be shifted along the collective
    direction ``d`` into [lo, hi]."""
    n = base.shape[0]
    s_max = 1.0
    for i in range(n):
        for j in range(n):
            if i == j or d[i] <= COLLECTIVE_MIN or d[j] <= COLLECTIVE_MIN:
                continue
            # need (lo - base_i - s δ_i)/d_i <= (hi - base_j - s δ_j)/d_j
            coef = delta[j] / d[j] - delta[i] / d[i]
            slack = hi / d[j] - lo / d[i] - (base[j] / d[j] - base[i] / d[i])
            if coef > SLOPE_MIN:
                s_max = min(s_max, slack / coef)
    return max(0.0, s_max)


@jit(exact=True, inline=True,
     aot="Tuple((b1, f8, f8))(f8, f8, f8, f8, f8[:, ::1], f8[::1], f8, f8, f8[::1], f8[:, ::1])")
def allocate_into(u0: float, u1: float, u2: float, u3: float, inv: np.ndarray, d: np.ndarray,
                  lo: float, hi: float, out: np.ndarray, work: np.ndarray) -> tuple[bool, float, float]:
    """ω² commands for U within [lo, hi] into ``out``: roll/pitch first, then yaw, then thrust.

    ``inv`` is the (n, 4) inverse of eq. 5, ``d`` the collective direction, ``work`` (4, n)
    scratch. Returns (saturated, roll/pitch scale kept, yaw scale kept)."""
    n = out.shape[0]
    inside = True
    for i in range(n):
        w = inv[i, 0] * u0 + inv[i, 1] * u1 + inv[i, 2] * u2 + inv[i, 3] * u3
        out[i] = w
        if w < lo or w > hi:
            inside = False
    if inside:
        return False, 1.0, 1.0
    rp = work[0]
    yaw = work[1]
    base = work[2]
    zero = work[3]
    for i in range(n):
        rp[i] = inv[i, 1] * u1 + inv[i, 2] * u2
        yaw[i] = inv[i, 3] * u3
        zero[i] = 0.0
    k_rp = max_scale(zero, rp, d, lo, hi)
    for i in range(n):
        base[i] = k_rp * rp[i]
    k_yaw = max_scale(base, yaw, d, lo, hi)
    # the range [c_lo, c_hi] of collective shifts c with lo <= target_i + c·d_i <= hi
    c_lo = -np.inf
    c_hi = np.inf
    for i in range(n):
        base[i] = base[i] + k_yaw * yaw[i]
        base[i] = base[i] + inv[i, 0] * u0  # the target
        if d[i] > COLLECTIVE_MIN:
            c_lo = max(c_lo, (lo - base[i]) / d[i])
            c_hi = min(c_hi, (hi - base[i]) / d[i])
    if c_lo > c_hi:  # only by rounding after the fits above
        c = 0.5 * (c_lo + c_hi)
    else:
        c = 0.0 if c_lo <= 0.0 <= c_hi else (c_lo if c_lo > 0.0 else c_hi)
    for i in range(n):
        out[i] = min(hi, max(lo, base[i] + c * d[i]))
    return True, k_rp, k_yaw


class MixResult(NamedTuple):
    """What the mixer commanded and whether it had to clip.

    ``roll_pitch_scale`` and ``yaw_scale`` are the fractions of the demanded torques kept
    (1.0 = all); ``thrust_error_n`` is achieved minus demanded collective thrust. A NamedTuple
    (immutable, typed) rather than a frozen dataclass: one is built per control tick of the
    SITL, and a frozen dataclass costs ~1 µs more to construct.
    """

    omega_sq_cmd: tuple[float, ...]
    saturated: bool
    roll_pitch_scale: float = 1.0
    yaw_scale: float = 1.0
    thrust_error_n: float = 0.0


class Mixer:
    """Allocation between U and rotor ω² commands for one profile and effectiveness vector.

    ``effectiveness[i]`` is rotor ``i+1``'s thrust per command relative to healthy (1 - f̂_i);
    allocation then uses ``M · diag(effectiveness)`` so a weak rotor is commanded harder.
    """

    def __init__(self, profile: RotorGeometry, effectiveness: tuple[float, ...] | None = None) -> None:
        rotors = profile.rotors_by_number
        n = len(rotors)
        b = profile.thrust_coeff_n_s2
        d = profile.drag_coeff_n_m_s2
        self.n_rotors = n
        self.omega_sq_min = profile.omega_sq_min_rad2_s2
        self.omega_sq_max = profile.omega_sq_max_rad2_s2
        m = np.array(
            [
                [b for _ in rotors],
                [b * r.y_m for r in rotors],
                [-b * r.x_m for r in rotors],
                [-r.spin * d for r in rotors],
            ]
        )
        if effectiveness is None:
            effectiveness = (1.0,) * n
        if len(effectiveness) != n:
            raise ValueError(f"effectiveness has {len(effectiveness)} entries for {n} rotors")
        eff = tuple(min(1.0, max(MIN_EFFECTIVENESS, float(e))) for e in effectiveness)
        self.effectiveness = eff
        m_eff = m * np.array(eff)[None, :]
        if np.linalg.matrix_rank(m_eff) < 4:
            raise ValueError("rotor geometry cannot produce all four of thrust, roll, pitch and yaw")
        minv = np.linalg.pinv(m_eff)
        self.matrix: tuple[tuple[float, ...], ...] = tuple(tuple(float(v) for v in row) for row in m)
        self.inverse: tuple[tuple[float, ...], ...] = tuple(tuple(float(v) for v in row) for row in minv)
        # Direction in command space that changes collective thrust only (a column of the inverse),
        # normalised so its largest entry is 1; used to shift commands into range.
        col = [row[0] for row in self.inverse]
        top = max(col)
        self.collective: tuple[float, ...] = tuple(c / top for c in col)
        # allocate_into's arguments and scratch
        self._inv_arr = np.array(self.inverse)
        self._coll_arr = np.array(self.collective)
        self._out = np.empty(n)
        self._work = np.empty((4, n))

    # -- forward ------------------------------------------------------------------------
    def forward(self, omega_sq: tuple[float, ...] | list[float]) -> Vec4:
        """U produced by *healthy* rotors at the given ω² (eq. 5, with arm lengths)."""
        # Runs once per sample in the link. sum(map(mul, ...)) adds the same products in the same
        # order as a loop accumulating into 0.0, without interpreting the loop; each row has
        # n_rotors entries.
        m0, m1, m2, m3 = self.matrix
        return (sum(map(mul, m0, omega_sq)), sum(map(mul, m1, omega_sq)), sum(map(mul, m2, omega_sq)),
                sum(map(mul, m3, omega_sq)))

    def inverse_unclipped(self, u: Vec4 | tuple[float, ...]) -> tuple[float, ...]:
        """ω² commands that produce U exactly, ignoring rotor limits."""
        u0, u1, u2, u3 = u[0], u[1], u[2], u[3]
        # a list comprehension into tuple(): ~2x cheaper than a generator (runs once per control tick)
        return tuple([r0 * u0 + r1 * u1 + r2 * u2 + r3 * u3 for r0, r1, r2, r3 in self.inverse])

    # -- allocation with saturation ------------------------------------------------------
    def allocate(self, u: Vec4 | tuple[float, ...]) -> MixResult:
        """ω² commands for U within rotor limits: roll/pitch first, then yaw, then thrust
        (:func:`allocate_into`; inside the limits, the unclipped inverse without the kernel call)."""
        w = self.inverse_unclipped(u)
        lo, hi = self.omega_sq_min, self.omega_sq_max
        if min(w) >= lo and max(w) <= hi:
            return MixResult(w, False)
        out = self._out
        _, k_rp, k_yaw = allocate_into(u[0], u[1], u[2], u[3], self._inv_arr, self._coll_arr, lo, hi, out,
                                       self._work)
        cmd = tuple(out.tolist())
        n = self.n_rotors
        achieved_t = sum(self.matrix[0][i] * cmd[i] * self.effectiveness[i] for i in range(n))
        return MixResult(
            omega_sq_cmd=cmd,
            saturated=True,
            roll_pitch_scale=k_rp,
            yaw_scale=k_yaw,
            thrust_error_n=achieved_t - u[0],
        )
