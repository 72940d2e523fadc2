"""ArduPilot motor-factor tables for rotor effectiveness: the companion's allocation law written
in ArduPilot's factor convention, for its dynamic scripting matrix (FRAME_CLASS 17).

Owns: the nominal, compensated and yaw-sacrificing factor tables of a quad profile, the rule
that picks between the last two, and the hand-over (:class:`TableHandover`: which effectiveness
the table is built for while the estimate converges). Must not touch: I/O, clocks (times are
passed in), MAVLink, the adapters. The
law is :class:`~companion.model.mixer.Mixer`'s (the one the companion and the SITL allocate
with), so the table ArduPilot mixes with is the same allocation, only re-expressed:

- ArduPilot's factors act on thrust demands, body FRD: ``thrust_i = throttle·T_i + roll·R_i +
  pitch·P_i + yaw·Y_i`` (AP_MotorsMatrix::output_armed_stabilizing). The companion's inverse
  columns are in FLU: roll is the same sign, pitch and yaw are opposite (FLU +y points left,
  +z up).
- Each axis is scaled by the one factor that makes the healthy table ArduPilot's own
  (roll/pitch/yaw largest magnitude 0.5, throttle 1; AP_MotorsMatrix::normalise_rpy_factors),
  and the same scale is kept for every effectiveness: the dynamic matrix's ``load_factors``
  copies the table as given (AP_MotorsMatrix_Scripting_Dynamic.cpp, no normalisation), so a
  weak motor's factors above 1/0.5 reach the mixer as they are: it is commanded harder, the
  healthy motors exactly as before, and ArduPilot's hover-throttle estimate stays valid.
- Compensated table (``pinv(M·diag(e))``, four axes): for a quad this is the nominal table with
  motor i's row divided by e_i.
- Yaw-sacrificing table (thrust, roll and pitch rows only, ``pinv`` of three rows; yaw factors
  zero): for when the weak motor cannot carry its hover share, so that roll, pitch and thrust
  stay and the vehicle lands upright while yawing freely.

The Lua script (companion/adapters/ardupilot_lua/mavftc_mix.lua) computes the same tables from
its nominal table and e; tests/unit/test_ardupilot_lua.py holds them equal.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.model.mixer import MIN_EFFECTIVENESS, Mixer
from companion.model.vehicle import VehicleProfile

#: ArduPilot's largest roll/pitch/yaw factor magnitude in a normalised table [1]
RPY_FACTOR_MAX = 0.5
#: ArduPilot's largest throttle factor in a normalised table [1]
THROTTLE_FACTOR_MAX = 1.0
#: FLU → FRD sign of each axis in (throttle, roll, pitch, yaw) order
_FLU_TO_FRD = (1.0, 1.0, -1.0, -1.0)
#: the yaw-sacrificing table is chosen when the weak motor's remaining full thrust is below its
#: hover share times this margin: at the margin the compensated weak motor hovers at 1/1.05 of
#: its range. Measured on ArduPilot's SITL (docs/real_autopilots.md): with mul 0.7 the estimate
#: settles at 0.46-0.49 and the compensated table holds; with mul 0.6 it cannot carry its share [1]
HOVER_SHARE_MARGIN = 1.05
#: the rotor count the ArduPilot tables are written for (COMMAND_LONG carries four effectivenesses)
QUAD_ROTORS = 4


@dataclass(frozen=True)
class FactorTable:
    """ArduPilot roll/pitch/yaw/throttle factors, one entry per motor in output order (motor 1 first)."""

    roll: tuple[float, ...]
    pitch: tuple[float, ...]
    yaw: tuple[float, ...]
    throttle: tuple[float, ...]

    def rows(self) -> list[tuple[float, float, float, float]]:
        """(roll, pitch, yaw, throttle) per motor."""
        return list(zip(self.roll, self.pitch, self.yaw, self.throttle, strict=True))


def clamp_effectiveness(effectiveness: Sequence[float]) -> tuple[float, ...]:
    """The effectiveness the mixer allocates with: each entry into [MIN_EFFECTIVENESS, 1]."""
    return tuple(min(1.0, max(MIN_EFFECTIVENESS, float(e))) for e in effectiveness)


def _axis_scales(profile: VehicleProfile) -> np.ndarray:
    """Per axis (T, roll, pitch, yaw): the scale that makes the healthy inverse ArduPilot's table."""
    inv = np.array(Mixer(profile).inverse)
    top = np.max(np.abs(inv), axis=0)
    target = np.array([THROTTLE_FACTOR_MAX, RPY_FACTOR_MAX, RPY_FACTOR_MAX, RPY_FACTOR_MAX])
    return target / top * np.array(_FLU_TO_FRD)


def _table(columns: np.ndarray) -> FactorTable:
    """(n, 4) columns T, roll, pitch, yaw in ArduPilot's convention → a FactorTable."""
    def col(k: int) -> tuple[float, ...]:
        return tuple(float(v) for v in columns[:, k])
    return FactorTable(roll=col(1), pitch=col(2), yaw=col(3), throttle=col(0))


def nominal_table(profile: VehicleProfile) -> FactorTable:
    """ArduPilot's healthy table for the profile's geometry (the table the script loads at start)."""
    return compensated_table(profile, (1.0,) * profile.n_rotors)


def compensated_table(profile: VehicleProfile, effectiveness: Sequence[float]) -> FactorTable:
    """The four-axis table for effectiveness e: the mixer's ``pinv(M·diag(e))`` in ArduPilot's units."""
    eff = clamp_effectiveness(effectiveness)
    inv = np.array(Mixer(profile, eff).inverse)
    return _table(inv * _axis_scales(profile)[None, :])


def yaw_sacrificing_table(profile: VehicleProfile, effectiveness: Sequence[float]) -> FactorTable:
    """Thrust, roll and pitch kept, yaw given up: ``pinv`` of the thrust/roll/pitch rows of
    ``M·diag(e)``, yaw factors zero."""
    eff = np.array(clamp_effectiveness(effectiveness))
    if len(eff) != profile.n_rotors:
        raise ValueError(f"effectiveness has {len(eff)} entries for {profile.n_rotors} rotors")
    m3 = np.array(Mixer(profile).matrix)[:3] * eff[None, :]
    inv3 = np.linalg.pinv(m3)
    cols = np.zeros((profile.n_rotors, 4))
    cols[:, :3] = inv3 * _axis_scales(profile)[None, :3]
    return _table(cols)


def hover_share(profile: VehicleProfile) -> float:
    """A healthy motor's hover thrust as a fraction of its full thrust [1]."""
    return profile.hover_omega_sq_rad2_s2 / profile.omega_sq_max_rad2_s2


def needs_yaw_sacrifice(profile: VehicleProfile, effectiveness: Sequence[float]) -> bool:
    """True when the weakest motor at full output no longer carries its hover share with room for
    roll and pitch (its compensated throttle factor would saturate it at hover)."""
    weakest = min(clamp_effectiveness(effectiveness))
    return weakest < hover_share(profile) * HOVER_SHARE_MARGIN


#: A lower effectiveness is taken into the table only once every estimate of this long window is
#: below the table's: the table follows the estimate's convergence, not its transients (the
#: estimate swings while the vehicle answers a new table) [s]
HANDOVER_CONFIRM_S = 0.05
#: The table follows the estimate for this long after its first table, then holds: on ArduPilot's
#: SITL the estimate converges within ~0.5 s of isolation and afterwards undershoots while the
#: vehicle answers the new table (each lower table makes the next estimate lower) [s]
HANDOVER_FOLLOW_S = 0.6


class TableHandover:
    """The effectiveness the table is built for, from the stream of estimates during one fault.

    The first estimate is taken as it comes (the estimate converges from above: an early one
    under-compensates, which is safe). After that the table's effectiveness only goes down, per
    motor, to the highest estimate of the last :data:`HANDOVER_CONFIRM_S`: a loss does not heal
    in flight, an over-compensated table (effectiveness below the truth) is what can tip the
    vehicle, and a transient dip of the estimate is not followed. :data:`HANDOVER_FOLLOW_S` after
    the first table it holds. The yaw-sacrificing choice is kept once made. :meth:`reset` starts
    over (the supervisor left AFTC, or a disarm)."""

    def __init__(self, profile: VehicleProfile) -> None:
        self._profile = profile
        self.reset()

    def reset(self) -> None:
        self._window: list[tuple[float, tuple[float, ...]]] = []
        self.effectiveness: tuple[float, ...] | None = None
        self.yaw_sacrifice = False
        self._first_s = 0.0

    def update(self, effectiveness: Sequence[float], now_s: float, *, parking: bool) -> tuple[float, ...]:
        """One estimate: the effectiveness the table is to have now (each in [MIN_EFFECTIVENESS, 1])."""
        eff = clamp_effectiveness(effectiveness)
        self._window = [(t, e) for t, e in self._window if now_s - t < HANDOVER_CONFIRM_S]
        self._window.append((now_s, eff))
        if self.effectiveness is None:
            self.effectiveness = eff
            self._first_s = now_s
        elif now_s - self._first_s <= HANDOVER_FOLLOW_S:
            highest = tuple(max(col) for col in zip(*(e for _, e in self._window), strict=True))
            self.effectiveness = tuple(min(a, b) for a, b in zip(self.effectiveness, highest, strict=True))
        if parking and needs_yaw_sacrifice(self._profile, self.effectiveness):
            self.yaw_sacrifice = True
        return self.effectiveness


__all__ = ["HANDOVER_CONFIRM_S", "HANDOVER_FOLLOW_S", "HOVER_SHARE_MARGIN", "QUAD_ROTORS", "RPY_FACTOR_MAX",
           "THROTTLE_FACTOR_MAX", "FactorTable", "TableHandover", "clamp_effectiveness", "compensated_table",
           "hover_share", "needs_yaw_sacrifice", "nominal_table", "yaw_sacrificing_table"]
