"""The simulated autopilot's own control: normal cascade (§4.2.1), PFTC (§4.2.2), AFTC inputs.

Owns: :class:`ControlConfig` (every gain and limit, designed by ωn and ξ), the gain design of
eq. 34, :class:`CascadeController` (position PD → attitude PD, altitude PID) and
:class:`Compensation` (the AFTC offsets of eq. 43 and per-rotor effectiveness as the companion
commands them). Must not touch: the dynamics, faults, the mixer's internals, time keeping, I/O.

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
from typing import NamedTuple

from companion.model.config import require
from companion.model.frames import wrap_pi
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


class CascadeController:
    """Position PD → attitude PD with an altitude PID; PFTC scales the feedback terms.

    ``update`` takes the measured state as the 12-float model order
    (x y z vx vy vz phi theta psi p q r) and returns U = (U_T, U_phi, U_theta, U_psi).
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
        self._tan_tilt = math.tan(cfg.tilt_max_rad)
        self._cos_tilt = math.cos(cfg.tilt_max_rad)
        self.pftc_scale = tuple(1.0 / (1.0 - f) for f in cfg.pftc_fault_level)
        self.integral_m_s = 0.0
        # The per-tick numbers as plain floats, read once per update (attribute chains through
        # cfg and the PdGains cost ~1 µs per update at 500 Hz).
        im = 1.0 / profile.mass_kg
        ki = cfg.altitude_ki_1_s3
        i_lim = cfg.altitude_integral_limit_m_s2 / ki if ki > 0.0 else 0.0
        self._alt = (self.alt.kp * im, self.alt.kd * im, ki, i_lim, cfg.accel_up_max_m_s2,
                     cfg.accel_down_max_m_s2)
        self._xy = (self.pos.kp * im, self.pos.kd * im, cfg.accel_xy_max_m_s2, cfg.tilt_max_rad)
        self._att = (self.roll.kp, self.roll.kd, self.pitch.kp, self.pitch.kd, self.yaw.kp, self.yaw.kd)

    def reset(self) -> None:
        self.integral_m_s = 0.0

    def update(self, y: list[float] | tuple[float, ...], ref: Reference, integrate: bool, pftc: bool) -> Vec4:
        x, yy, z, vx, vy, vz, phi, th, psi, p, q, r = y
        s_t, s_p, s_q, s_r = self.pftc_scale if pftc else (1.0, 1.0, 1.0, 1.0)
        (rx, ry, rz), (rvx, rvy, rvz), ryaw = ref
        # -- altitude PID (eq. 36), acceleration level
        kpz, kdz, ki, ilim, up_max, down_max = self._alt
        ez = rz - z
        if integrate and ki > 0.0:
            self.integral_m_s = min(ilim, max(-ilim, self.integral_m_s + ez * self.dt_s))
        az_fb = kpz * ez + kdz * (rvz - vz) + ki * self.integral_m_s
        az = min(up_max, max(-down_max, s_t * az_fb))
        # -- horizontal PD (eq. 35), then rotated into the yaw frame
        kp, kd, axy_max, tmax = self._xy
        ax = kp * (rx - x) + kd * (rvx - vx)
        ay = kp * (ry - yy) + kd * (rvy - vy)
        cps = math.cos(psi)
        sps = math.sin(psi)
        a_fwd = cps * ax + sps * ay
        a_left = -sps * ax + cps * ay
        gz = self.g + az
        a_max = min(axy_max, gz * self._tan_tilt)
        a_h = math.hypot(a_fwd, a_left)
        if a_h > a_max:
            a_fwd *= a_max / a_h
            a_left *= a_max / a_h
        # -- eq. 38 (yaw-rotated): θ_d = atan(a_f / (z̈+g)), φ_d = atan(-a_l / sqrt(a_f² + (z̈+g)²))
        th_d = min(tmax, max(-tmax, math.atan2(a_fwd, gz)))
        ph_d = min(tmax, max(-tmax, math.atan2(-a_left, math.hypot(a_fwd, gz))))
        u_phi, u_theta, u_psi = self._attitude_pd(ph_d, th_d, ryaw, phi, th, psi, p, q, r, s_p, s_q, s_r)
        # -- thrust: m (z̈_d + g) / (cos φ cos θ), the tilt compensation clipped at the tilt limit
        cc = max(self._cos_tilt * self._cos_tilt, math.cos(phi) * math.cos(th))
        u_t = self.mass_kg * gz / cc
        return (u_t, u_phi, u_theta, u_psi)

    def _attitude_pd(self, ph_d: float, th_d: float, psi_d: float, phi: float, th: float, psi: float,
                     p: float, q: float, r: float, s_p: float, s_q: float, s_r: float) -> Vec3:
        """Attitude PD (eq. 31), derivative on the measured body rate, PFTC scales (s_*)."""
        rkp, rkd, pkp, pkd, ykp, ykd = self._att
        return (s_p * (rkp * (ph_d - phi) - rkd * p),
                s_q * (pkp * (th_d - th) - pkd * q),
                s_r * (ykp * wrap_pi(psi_d - psi) - ykd * r))

    def attitude_only(
        self, y: list[float] | tuple[float, ...], att_ref_rad: Vec3, pftc: bool = False
    ) -> Vec3:
        """Torques of the attitude loop alone, the same PD as :meth:`update` (tests of eq. 33)."""
        _, s_p, s_q, s_r = self.pftc_scale if pftc else (1.0, 1.0, 1.0, 1.0)
        return self._attitude_pd(att_ref_rad[0], att_ref_rad[1], att_ref_rad[2], y[6], y[7], y[8],
                                 y[9], y[10], y[11], s_p, s_q, s_r)
