"""The rotor-lost rating: the severity beyond PARKING (:attr:`companion.severity.Severity.ROTOR_LOST`).

Owns: deciding, one sample at a time, that a rotor is lost — it gives so little thrust that fault
parking (which needs the vehicle to hover on its rotors) cannot fly it, and only the autopilot's
rotor-loss landing can (docs/rotor_loss.md) — from what the vehicle measures, never from the
simulator's truth. Two rules, the faster one wins:

* **Measured speed** (the ESCs' RPM telemetry, ``Sample.rotor_speed_rad_s``): a rotor commanded
  at least ``min_command_frac_hover`` of the hover speed whose measured speed stays below
  ``speed_ratio_bound`` of its command for ``confirm_samples`` samples in a row. A healthy first-order
  motor stepped from standstill is below 0.3 of its command for only 0.36 of its time constant
  (7 ms on the Pelican), shorter than the samples, so the bound needs no model of the lag
  (docs/rotor_loss.md §9).
* **Effectiveness** (no RPM telemetry): the observers' effectiveness estimate of the isolated
  rotor below ``effectiveness_bound`` for ``effectiveness_confirm_s``. This waits for the
  observers' detection and isolation and is the slower rule (docs/rotor_loss.md, companion).

Once rated, a rotor stays lost (the landing is not undone). Must not touch: I/O, the observers'
estimation, the other severity levels (``companion.severity``), actions (the supervisor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.model.config import require
from companion.observers import Estimate
from companion.samples import Sample


@dataclass(frozen=True)
class RotorLostBounds:
    """Bounds of the rotor-lost rating (see the module docstring)."""

    #: measured ω / commanded ω below this is "far below its command"
    speed_ratio_bound: float = 0.3
    #: samples in a row (at 100 Hz telemetry, 20 ms after the first low one)
    confirm_samples: int = 3
    #: a rotor commanded slower than this fraction of hover ω is not rated by its speed
    min_command_frac_hover: float = 0.3
    #: the isolated rotor's estimated effectiveness below this is a lost rotor
    effectiveness_bound: float = 0.15
    #: ... for this long [s, the autopilot's clock]
    effectiveness_confirm_s: float = 0.05

    def __post_init__(self) -> None:
        require(0.0 < self.speed_ratio_bound < 1.0, "rotor_loss.speed_ratio_bound", "must be in (0, 1)")
        require(self.confirm_samples >= 1, "rotor_loss.confirm_samples", "must be >= 1")
        require(0.0 <= self.min_command_frac_hover < 1.0, "rotor_loss.min_command_frac_hover",
                "must be in [0, 1)")
        require(0.0 < self.effectiveness_bound < 1.0, "rotor_loss.effectiveness_bound", "must be in (0, 1)")
        require(self.effectiveness_confirm_s >= 0.0, "rotor_loss.effectiveness_confirm_s", "must be >= 0")


class RotorLostRater:
    """Rates each sample; :attr:`lost_rotor` (1-based, 0 = none) and :attr:`source` once rated."""

    def __init__(self, cfg: RotorLostBounds, n_rotors: int, hover_omega_sq_rad2_s2: float) -> None:
        self.cfg = cfg
        self.n_rotors = n_rotors
        #: commanded ω² below this is not rated by the speed rule
        self._min_cmd_sq = (cfg.min_command_frac_hover ** 2) * hover_omega_sq_rad2_s2
        #: (measured / commanded)² bound: compared on squares, no square root per rotor
        self._ratio_sq = cfg.speed_ratio_bound ** 2
        self.reset()

    def reset(self) -> None:
        self.lost_rotor = 0
        self.source = ""
        self._low = [0] * self.n_rotors
        self._eff_since: float | None = None
        self._eff_rotor = 0

    def update(self, s: Sample, est: Estimate, frozen: bool = False) -> bool:
        """One sample; True at the sample that rates a rotor lost (once)."""
        if self.lost_rotor or frozen or s.on_ground:
            return False
        speed = s.rotor_speed_rad_s
        if speed is not None:
            cmd = s.omega_sq_cmd_rad2_s2
            low = self._low
            for i in range(min(self.n_rotors, len(speed), len(cmd))):
                c = cmd[i]
                w = speed[i]
                if c >= self._min_cmd_sq and w * w < self._ratio_sq * c:
                    low[i] += 1
                    if low[i] >= self.cfg.confirm_samples:
                        return self._rate(i + 1, "esc speed")
                else:
                    low[i] = 0
        iso = est.isolation
        if iso is None:
            self._eff_since = None
            return False
        e = est.effectiveness[iso.rotor - 1]
        if not math.isfinite(e) or e >= self.cfg.effectiveness_bound:
            self._eff_since = None
            return False
        t = s.t_s
        if self._eff_since is None or self._eff_rotor != iso.rotor:
            self._eff_since, self._eff_rotor = t, iso.rotor
        if t - self._eff_since >= self.cfg.effectiveness_confirm_s:
            return self._rate(iso.rotor, "effectiveness")
        return False

    def _rate(self, rotor: int, source: str) -> bool:
        self.lost_rotor = rotor
        self.source = source
        return True
