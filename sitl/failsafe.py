"""What the SITL autopilot flies with once the companion that compensated a fault is gone.

Owns: :class:`ThrustFaultObserver`, the autopilot's own estimate of a thrust fault from what an
autopilot senses (measured vertical velocity and attitude) and what it commands (the rotor
speeds of its outputs), which the companion-loss failsafe flies with in place of the dead
companion's offsets. Must not touch: the simulator's truth (the fault itself), the controller's
internals, modes, MAVLink.

Why an observer and not the last offsets: the companion's offsets were right for the fault at the
instant of their estimate. A time-varying fault moves on (rectangle_serious swings from +8 N to
-8 N within 5 s) and held offsets turn into a fault of their own; dropping them leaves the passive
controller alone with a fault beyond what it tolerates (PFTC: 6 N, Table 1), and the vehicle falls
(touchdown 3.5 m/s). The vertical force balance needs nothing but the autopilot's own signals::

    m (dv_z/dt + g) = (T_cmd + f_T) cos(roll) cos(pitch)   =>   f_T = m (a_z + g) / (cos cos) - T_cmd

low-passed with ``tau_s``. It sees a thrust fault of any time course (and the thrust share of a
rotor fault); moments are left to the controller, and per-rotor effectiveness to the last value
the companion sent (a partial loss describes the rotor and stays as it is).
"""

from __future__ import annotations

import math
from typing import Any

#: low-pass time constant of the thrust-fault estimate [s]: well below the 10 s period of the
#: paper's faults, well above the control period, so that measurement noise is averaged out
FAILSAFE_OBSERVER_TAU_S = 0.2
#: below this cos(roll) cos(pitch) the vertical balance says nothing about the thrust (near 90° tilt)
MIN_TILT_COS = 0.3


class ThrustFaultObserver:
    """Estimate of the thrust fault f_T [N] (body thrust axis) from measured motion and commands."""

    def __init__(self, profile: Any, tau_s: float = FAILSAFE_OBSERVER_TAU_S) -> None:
        self.mass_kg = float(profile.mass_kg)
        self.gravity_m_s2 = float(profile.gravity_m_s2)
        self._forward = profile.mixer().forward
        self.tau_s = tau_s
        self.estimate_n = 0.0
        self._last: tuple[float, float] | None = None  # (time_s, v_z) of the previous sample

    def update(self, meas: Any, omega_sq_cmd: tuple[float, ...]) -> float:
        """One measurement sample (``sim.measurement()``) and the commanded rotor ω²; the estimate."""
        t_s = float(meas.time_s)
        vz = float(meas.vel_m_s[2])
        last, self._last = self._last, (t_s, vz)
        if last is None or t_s <= last[0]:
            return self.estimate_n
        dt_s = t_s - last[0]
        tilt = math.cos(meas.euler_rad[0]) * math.cos(meas.euler_rad[1])
        if tilt < MIN_TILT_COS:
            return self.estimate_n
        az = (vz - last[1]) / dt_s
        thrust_cmd_n = self._forward(omega_sq_cmd)[0]
        raw = self.mass_kg * (az + self.gravity_m_s2) / tilt - thrust_cmd_n
        self.estimate_n += min(1.0, dt_s / self.tau_s) * (raw - self.estimate_n)
        return self.estimate_n


__all__ = ["FAILSAFE_OBSERVER_TAU_S", "ThrustFaultObserver"]
