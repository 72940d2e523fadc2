"""Online calibration of the thrust scale from a steady hover segment.

Owns: finding a steady hover segment in the samples (vertical acceleration ≈ 0, body rates
≈ 0, small tilt, slow) and the thrust scale it implies, ``s = m (g + a_z) / (cosφ cosθ · U_T,model)``
(vertical force balance; at a true hover a_z = 0 and this is ``m g / (cosφ cosθ U_T)``), with its
quality (segment length, residual std), as events; applying a scale to a profile. Must not
touch: I/O, clocks (time is ``Sample.t_s``), MAVLink, the observers' math. How much model error a
profile carries (detection floors, isolation window) is not here: it is in the profile's bounds
file (``companion/bounds/<profile>.toml``), measured on the shared real-autopilot logs.

Why a scale: a real vehicle's PWM → thrust map is known only roughly (battery voltage, props,
the profile's T_max), so f̂ in newtons is only as good as that map. One steady hover measures the
product "thrust per command" against the weight; the profile's mass must be right.

How a scale is applied: in :class:`~companion.model.vehicle.VehicleProfile` the thrust at a PWM is
``(omega_sq_max_frac_hover · m g / N) · thrust_fraction(pwm)`` — b cancels — so the scale
multiplies ``omega_sq_max_frac_hover`` (yaw torque follows, as it is ``d·ω²``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from companion.model.config import require
from companion.model.vehicle import VehicleProfile
from companion.samples import Sample


@dataclass(frozen=True)
class HoverCalibrationConfig:
    min_segment_s: float = 3.0
    #: A segment is closed (and judged) at this length; the next one starts fresh.
    max_segment_s: float = 10.0
    #: Horizontal wobble of a position hold is fine (it barely changes the vertical balance);
    #: a climb or descent is not (rotor inflow changes the thrust per command).
    max_speed_m_s: float = 0.8
    max_vertical_speed_m_s: float = 0.2
    max_rate_rad_s: float = 0.25
    max_tilt_rad: float = 0.2
    #: (max − min) / mean of the rotors' commanded ω²: a healthy symmetric hover commands all
    #: rotors alike; an autopilot compensating a weak rotor does not (ArduPilot m1_080: 0.57), and
    #: that segment must not be read as "all rotors weak" (a fault absorbed into the scale).
    max_rotor_spread: float = 0.3
    #: |mean vertical acceleration| over the segment (from the velocity change) must be below this.
    max_vertical_acc_m_s2: float = 0.05
    #: Per-sample vertical acceleration is the velocity's derivative filtered with this constant.
    acc_filter_s: float = 0.2
    #: Accept a result only if the residual std is below this fraction of the scale.
    max_relative_std: float = 0.1
    #: A scale outside [1/x, x] means the profile is wrong, not uncalibrated: reported, not accepted.
    max_scale_ratio: float = 2.0

    def __post_init__(self) -> None:
        require(self.min_segment_s > 0.0, "calibration.min_segment_s", "must be > 0")
        require(self.max_segment_s >= self.min_segment_s, "calibration.max_segment_s",
                "must be >= min_segment_s")
        require(self.acc_filter_s > 0.0, "calibration.acc_filter_s", "must be > 0")
        require(self.max_scale_ratio > 1.0, "calibration.max_scale_ratio", "must be > 1")


@dataclass(frozen=True)
class ThrustCalibration:
    """One hover segment's thrust scale (delivered / modelled) and its quality."""

    scale: float
    segment_s: float
    n_samples: int
    residual_std: float
    mean_vertical_acc_m_s2: float
    t_start_ms: int
    t_end_ms: int
    accepted: bool
    reason: str = ""

    def as_event(self) -> dict[str, object]:
        return {"scale": round(self.scale, 5), "segment_s": round(self.segment_s, 3),
                "n_samples": self.n_samples, "residual_std": round(self.residual_std, 6),
                "mean_vertical_acc_m_s2": round(self.mean_vertical_acc_m_s2, 5),
                "t_start_ms": self.t_start_ms, "t_end_ms": self.t_end_ms, "accepted": self.accepted,
                "reason": self.reason}


class ThrustScaleCalibrator:
    """Feed samples in time order; :meth:`update` returns a result when a segment closes.

    The modelled thrust is ``Sample.u_cmd[0]`` (healthy rotors at the commanded outputs): in a
    steady hover the commands are steady, so the motors' lag does not matter.
    """

    def __init__(self, profile: VehicleProfile, cfg: HoverCalibrationConfig | None = None) -> None:
        self.cfg = cfg or HoverCalibrationConfig()
        self.mass_kg = profile.mass_kg
        self.g = profile.gravity_m_s2
        self.best: ThrustCalibration | None = None
        self._reset_segment()
        self._prev: Sample | None = None
        self._acc_f = 0.0

    def _reset_segment(self) -> None:
        self._t0: Sample | None = None
        self._n = 0
        self._sum = 0.0
        self._sum_sq = 0.0
        self._sum_force = 0.0  # Σ cosφ cosθ U_T

    def update(self, s: Sample, fault_suspected: bool = False) -> ThrustCalibration | None:
        """One sample; ``fault_suspected`` (any detection active) ends and discards the segment:
        a faulty rotor's missing thrust must not be calibrated away."""
        cfg = self.cfg
        if fault_suspected:
            self._prev = None
            self._reset_segment()
            return None
        prev, self._prev = self._prev, s
        if prev is None or s.t_s <= prev.t_s:
            return None
        dt = s.t_s - prev.t_s
        a = 1.0 - math.exp(-dt / cfg.acc_filter_s)
        self._acc_f += a * ((s.velocity_m_s[2] - prev.velocity_m_s[2]) / dt - self._acc_f)
        phi, theta, _ = s.euler_rad
        vertical = math.cos(phi) * math.cos(theta) * s.u_cmd[0]
        steady = (not s.on_ground and s.armed is not False and vertical > 0.0
                  and math.sqrt(sum(v * v for v in s.velocity_m_s)) < cfg.max_speed_m_s
                  and abs(s.velocity_m_s[2]) < cfg.max_vertical_speed_m_s
                  and max(abs(w) for w in s.rates_rad_s) < cfg.max_rate_rad_s
                  and max(abs(phi), abs(theta)) < cfg.max_tilt_rad
                  and _rotor_spread(s.omega_sq_cmd_rad2_s2) < cfg.max_rotor_spread)
        if not steady:
            return self._close(prev)
        if self._t0 is None:
            self._t0 = s
        k = self.mass_kg * (self.g + self._acc_f) / vertical
        self._n += 1
        self._sum += k
        self._sum_sq += k * k
        self._sum_force += vertical
        if s.t_s - self._t0.t_s >= cfg.max_segment_s:
            return self._close(s)
        return None

    def _close(self, last: Sample) -> ThrustCalibration | None:
        t0, n = self._t0, self._n
        sum_, sum_sq, force = self._sum, self._sum_sq, self._sum_force
        self._reset_segment()
        if t0 is None or n < 2:
            return None
        span = last.t_s - t0.t_s
        if span < self.cfg.min_segment_s:
            return None
        cfg = self.cfg
        mean_acc = (last.velocity_m_s[2] - t0.velocity_m_s[2]) / span
        # The scale from the segment's force balance (robust to per-sample acceleration noise);
        # the per-sample spread is the quality.
        scale = self.mass_kg * (self.g + mean_acc) / (force / n)
        mean_k = sum_ / n
        std = math.sqrt(max(0.0, sum_sq / n - mean_k * mean_k))
        reason = ""
        if abs(mean_acc) > cfg.max_vertical_acc_m_s2:
            reason = f"mean vertical acceleration {mean_acc:.3f} m/s² too large"
        elif std > cfg.max_relative_std * scale:
            reason = f"residual std {std:.4f} above {cfg.max_relative_std:g} of the scale"
        elif not 1.0 / cfg.max_scale_ratio <= scale <= cfg.max_scale_ratio:
            reason = (f"scale {scale:.3f} outside [1/{cfg.max_scale_ratio:g}, {cfg.max_scale_ratio:g}]: "
                      "check the profile")
        res = ThrustCalibration(scale, span, n, std, mean_acc, t0.t_boot_ms, last.t_boot_ms,
                                not reason, reason)
        best = self.best
        # The longest accepted segment wins (its mean is the best averaged); ties: the quieter one.
        if res.accepted and (best is None or (res.n_samples, -res.residual_std)
                             > (best.n_samples, -best.residual_std)):
            self.best = res
        return res


def _rotor_spread(omega_sq: tuple[float, ...]) -> float:
    mean = sum(omega_sq) / len(omega_sq) if omega_sq else 0.0
    return (max(omega_sq) - min(omega_sq)) / mean if mean > 0.0 else math.inf


def apply_thrust_scale(profile: VehicleProfile, scale: float) -> VehicleProfile:
    """The profile with its thrust per command multiplied by ``scale`` (see the module docstring)."""
    require(scale > 0.0 and math.isfinite(scale), "calibration.scale", f"must be > 0, got {scale}")
    return dataclasses.replace(profile, omega_sq_max_frac_hover=profile.omega_sq_max_frac_hover * scale)
