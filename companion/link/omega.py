"""PWM → ω² reconstruction: the commanded rotor speeds behind an autopilot's motor outputs.

Owns: the PWM map in use (the profile's, or the autopilot's own motor model) and the thrust
scale (a hover calibration, :mod:`companion.calibration`), and converting one actuator message's
outputs to ω² [rad²/s²] with them. Must not touch: messages, samples, clocks.

:meth:`PwmToOmegaSq.convert` is :meth:`companion.model.vehicle.VehicleProfile.pwm_to_omega_sq`
per rotor with its constants hoisted into attributes (it runs for every rotor of every sample);
tests/unit/test_link_frames.py checks the two agree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from companion.model.vehicle import PwmMap, VehicleProfile

#: A motor output above this multiple of the PWM map's high end is no command (a uint16 of
#: garbage): dropped by frame assembly, not clamped to full thrust (which would read as a fault).
MAX_PWM_OVER_HIGH = 1.5

class PwmToOmegaSq:
    """The commanded ω² of every sample: the PWM map in use and the thrust scale."""

    def __init__(self, profile: VehicleProfile) -> None:
        self.profile = profile
        self.pwm_map: PwmMap = profile.pwm
        self.thrust_scale = 1.0
        #: Counts the changes of :attr:`constants` (a cache of them compares this)
        self.version = 0
        self._lo = 0.0
        self._inv_span = 1.0
        self._expo = 0.0
        self._w2_max = 0.0
        self.set_pwm_map(profile.pwm)

    def set_pwm_map(self, pwm: PwmMap) -> None:
        self.pwm_map = pwm
        self._lo = pwm.pwm_low_us
        self._inv_span = 1.0 / (pwm.pwm_high_us - pwm.pwm_low_us)
        #: A motor output above this is no command (frame assembly drops it)
        self.max_pwm_us = pwm.pwm_high_us * MAX_PWM_OVER_HIGH
        self._expo = pwm.thrust_expo
        self.set_thrust_scale(self.thrust_scale)

    def set_thrust_scale(self, scale: float) -> None:
        """Same effect as :func:`companion.calibration.apply_thrust_scale` on the profile: ω²_max
        (and so U_T and the yaw torque d·ω²) scales; the mixer's b and d stay."""
        if not (scale > 0.0 and math.isfinite(scale)):
            raise ValueError(f"thrust scale must be finite and > 0, got {scale}")
        self.thrust_scale = float(scale)
        self._w2_max = self.profile.omega_sq_max_rad2_s2 * self.thrust_scale
        self.version += 1

    @property
    def constants(self) -> tuple[float, float, float, float, float]:
        """What :meth:`convert` computes with: the map's low end [µs], 1 / its span [1/µs],
        ω²_max [rad²/s²], the thrust expo, the highest output that is a command [µs]."""
        return self._lo, self._inv_span, self._w2_max, self._expo, self.max_pwm_us

    def convert(self, pwm_us: Sequence[float]) -> tuple[float, ...] | None:
        """ω² per motor; None when an output is negative or above :attr:`max_pwm_us` (no command)."""
        lo, inv_span, w2_max, expo, top = self._lo, self._inv_span, self._w2_max, self._expo, self.max_pwm_us
        out = []
        for v in pwm_us:
            if not 0.0 <= v <= top:
                return None
            c = (v - lo) * inv_span
            c = 0.0 if c < 0.0 else 1.0 if c > 1.0 else c
            out.append(w2_max * ((1.0 - expo) * c + expo * c * c))
        return tuple(out)


__all__ = ["MAX_PWM_OVER_HIGH", "PwmToOmegaSq"]
