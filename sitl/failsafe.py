"""What the SITL autopilot flies with once the companion that compensated a fault is gone.

Owns: :class:`ThrustFaultObserver`, the autopilot's own estimate of a thrust fault from what an
autopilot senses (measured vertical velocity and attitude) and what it commands (the rotor
speeds of its outputs), which the SITL flies with in place of the companion's offsets once they
are stale; and :class:`CompensationHold`, the rule for how long the companion's last offsets are
trusted (the endpoint calls it; it is pure: sim time in, a verdict out). Must not touch: the
simulator's truth (the fault itself), the controller's internals, modes, MAVLink.

Two clocks, two decisions. The companion refreshes FTC_COMPENSATION at every telemetry sample it
receives (companion/adapters/sitl.py, ``stream``), so at the SITL's output rate; its offsets are
trusted for :data:`COMPENSATION_HOLD_SAMPLES` missed samples of that rate and no longer, after
which the SITL flies its own thrust estimate at once (and takes the companion's offsets again as
soon as a fresh one arrives). Whether the companion is gone — LAND — stays the heartbeat rule of
FS_COMP_TMO (sitl/modes.py): a few hundred milliseconds of a stalled companion are no reason to
land, but neither are they a reason to fly an estimate nobody updates while the fault moves on.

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
#: how many of the companion's refresh periods (one per telemetry sample) its offsets are held:
#: at the paper's 100 Hz output a 0.25 s hold. Why this long and no longer: the fastest fault the
#: paper flies is the 8 N, 0.1 Hz sine of rectangle_serious, whose slope is at most
#: 2 pi 0.1 Hz 8 N = 5.0 N/s, so a held offset is at most 1.3 N off when the hold ends — well
#: inside the 3 N the normal controller tolerates (Table 1) — while a live companion that misses
#: a few samples (scheduling, a lost datagram) keeps its own compensation
COMPENSATION_HOLD_SAMPLES = 25


class CompensationHold:
    """Whether the companion's last offsets are still fresh enough to fly with [sim time].

    ``refreshed`` at every compensation applied; ``cleared`` when there is nothing to hold (no
    compensation in force, or the failsafe over). ``expired`` from ``hold_s`` after the last
    refresh on; ``lapses`` counts the times it went stale (each one reported once).
    """

    def __init__(self, hold_s: float) -> None:
        if not hold_s > 0.0:
            raise ValueError(f"hold_s must be > 0, got {hold_s}")
        self.hold_s = hold_s
        self._fresh_until_s: float | None = None
        self._lapsed = False
        self.lapses = 0

    @classmethod
    def for_rate(cls, refresh_hz: float, samples: int = COMPENSATION_HOLD_SAMPLES) -> CompensationHold:
        """The hold for a companion that refreshes at ``refresh_hz``."""
        return cls(samples / refresh_hz)

    def refreshed(self, sim_s: float) -> None:
        self._fresh_until_s = sim_s + self.hold_s
        self._lapsed = False

    def cleared(self) -> None:
        self._fresh_until_s = None
        self._lapsed = False

    def expired(self, sim_s: float) -> bool:
        return self._fresh_until_s is not None and sim_s > self._fresh_until_s

    def lapse(self, sim_s: float) -> bool:
        """``expired``, and True only at the first call past each refresh (to say so once)."""
        if not self.expired(sim_s) or self._lapsed:
            return False
        self._lapsed = True
        self.lapses += 1
        return True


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


__all__ = ["COMPENSATION_HOLD_SAMPLES", "FAILSAFE_OBSERVER_TAU_S", "CompensationHold", "ThrustFaultObserver"]
