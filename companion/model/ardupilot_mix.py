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

import math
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
#: The compensated table follows the estimate for this long after its first table, then holds.
#: Zero (held from the first table): on ArduPilot's SITL each lower table loaded while ArduPilot's
#: rate integrator is already wound up against the loss swings the vehicle the other way (mul
#: 0.7: following for 0.6 s gave RMS tilt 3.6°, holding the pre-load 3.1°; without the pre-load
#: 4.3° against 3.5°; docs/real_autopilots.md); the integrator carries what a held table leaves [s]
HANDOVER_FOLLOW_S = 0.0
#: The yaw-sacrificing table follows the estimate for this long after it is chosen, then holds:
#: the weak motor is past its hover share, the estimate falls on while the vehicle answers, and a
#: table built for a weaker motor only asks more of the healthy ones [s]
YAW_SACRIFICE_FOLLOW_S = 0.6


class TableHandover:
    """The effectiveness the table is built for, from the stream of estimates during one fault.

    The first table is :meth:`start`'s (the pre-load at isolation, :class:`StepFaultPrediction`)
    or, without one, the first estimate as it comes (the estimate converges from above: an early
    one under-compensates, which is safe). The compensated table then follows only
    :data:`HANDOVER_FOLLOW_S` (the integrator argument there). Following means: per motor, only
    down, to the highest estimate of the last :data:`HANDOVER_CONFIRM_S` (a loss does not heal in
    flight, an over-compensated table is what can tip the vehicle, and a transient dip of the
    estimate is not followed). With parking, once that confirmed estimate says the weak motor can
    no longer carry its hover share (:func:`needs_yaw_sacrifice`), the table turns
    yaw-sacrificing, for good, and follows the estimate :data:`YAW_SACRIFICE_FOLLOW_S` from then.
    :meth:`reset` starts over (the supervisor left AFTC, or a disarm)."""

    def __init__(self, profile: VehicleProfile) -> None:
        self._profile = profile
        self.reset()

    def reset(self) -> None:
        self._window: list[tuple[float, tuple[float, ...]]] = []
        self.effectiveness: tuple[float, ...] | None = None
        self.yaw_sacrifice = False
        self._follow_until_s = 0.0

    def start(self, effectiveness: Sequence[float], now_s: float) -> tuple[float, ...]:
        """The first table, chosen before the estimates stream (the pre-load at isolation)."""
        self.reset()
        self.effectiveness = clamp_effectiveness(effectiveness)
        self._follow_until_s = now_s + HANDOVER_FOLLOW_S
        return self.effectiveness

    def update(self, effectiveness: Sequence[float], now_s: float, *, parking: bool) -> tuple[float, ...]:
        """One estimate: the effectiveness the table is to have now (each in [MIN_EFFECTIVENESS, 1])."""
        eff = clamp_effectiveness(effectiveness)
        self._window = [(t, e) for t, e in self._window if now_s - t < HANDOVER_CONFIRM_S]
        self._window.append((now_s, eff))
        if self.effectiveness is None:
            self.effectiveness = eff
            self._follow_until_s = now_s + HANDOVER_FOLLOW_S
            confirmed = eff
        else:
            highest = tuple(max(col) for col in zip(*(e for _, e in self._window), strict=True))
            confirmed = tuple(min(a, b) for a, b in zip(self.effectiveness, highest, strict=True))
        if parking and not self.yaw_sacrifice and needs_yaw_sacrifice(self._profile, confirmed):
            self.yaw_sacrifice = True
            self._follow_until_s = now_s + YAW_SACRIFICE_FOLLOW_S
        if now_s <= self._follow_until_s:
            self.effectiveness = confirmed
        return self.effectiveness


# -- the pre-load at isolation -----------------------------------------------------------------
#: The slope of the estimated loss is fitted over this long a window (five samples at 100 Hz) [s]
PREDICTION_WINDOW_S = 0.04
#: The prediction takes the estimate as at least this fraction of the step it is converging to:
#: it at most multiplies the estimated loss by 1/PREDICTION_MIN_FRACTION, so a noisy slope
#: cannot turn a small estimate into a full compensation. On ArduPilot's SITL (mul 0.7, 0.6) the
#: estimate at isolation is 0.5-0.55 of the predicted step [1]
PREDICTION_MIN_FRACTION = 0.4


def butterworth3_step(t_s: float, bandwidth_rad_s: float) -> tuple[float, float]:
    """The step response of the estimator's error dynamics ``s³ + 2ωb s² + 2ωb² s + ωb³``
    (companion/observers.py: a third-order Butterworth of bandwidth ωb) and its time
    derivative: ``y = 1 − e^(−ωb t) − (2/√3)·e^(−ωb t/2)·sin(√3 ωb t/2)`` [1], [1/s]."""
    w = bandwidth_rad_s
    x = w * max(0.0, t_s)
    root3 = math.sqrt(3.0)
    y = 1.0 - math.exp(-x) - 2.0 / root3 * math.exp(-x / 2.0) * math.sin(root3 * x / 2.0)
    # d/dx of the same: e^(−x) − e^(−x/2)·(cos(√3x/2) − sin(√3x/2)/√3)
    dy = math.exp(-x) - math.exp(-x / 2.0) * (math.cos(root3 * x / 2.0) - math.sin(root3 * x / 2.0) / root3)
    return y, w * dy


def _step_age_s(growth_per_s: float, bandwidth_rad_s: float) -> float:
    """The time since a step at which y'/y equals ``growth_per_s`` (y'/y falls from ∞ at 0 to 0
    at the response's peak, t = 2π/(√3 ωb)): bisection over that range [s]."""
    lo, hi = 0.0, 2.0 * math.pi / (math.sqrt(3.0) * bandwidth_rad_s)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        y, dy = butterworth3_step(mid, bandwidth_rad_s)
        if y > 0.0 and dy / y > growth_per_s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def predict_step_loss(samples: Sequence[tuple[float, float]], bandwidth_rad_s: float) -> float:
    """The loss ``1 − e`` an abrupt fault will settle at, from the estimate's recent (t_s, loss)
    samples while it converges: the estimator answers a step of size F with F·y(t − t₀)
    (:func:`butterworth3_step`), so the estimate's relative growth ``ℓ'/ℓ`` gives the time since
    the step and ``ℓ / y`` its size. Bounded: never below the latest estimate (a loss that is
    not growing is taken as it is) and at most 1/:data:`PREDICTION_MIN_FRACTION` times it."""
    if not samples:
        return 0.0
    t_last, loss = samples[-1]
    loss = max(0.0, loss)
    t_win = [(t, v) for t, v in samples if t_last - t <= PREDICTION_WINDOW_S + 1e-9]
    if loss <= 0.0 or len(t_win) < 3:
        return loss
    t_mean = sum(t for t, _ in t_win) / len(t_win)
    v_mean = sum(v for _, v in t_win) / len(t_win)
    den = sum((t - t_mean) ** 2 for t, _ in t_win)
    slope = sum((t - t_mean) * (v - v_mean) for t, v in t_win) / den if den > 0.0 else 0.0
    if slope <= 0.0 or v_mean <= 0.0:
        return loss
    # slope and mean belong to the window's mean time: the growth ratio is taken there
    age = _step_age_s(slope / v_mean, bandwidth_rad_s)
    fraction, _ = butterworth3_step(age, bandwidth_rad_s)
    step = v_mean / max(PREDICTION_MIN_FRACTION, min(1.0, fraction))
    return min(max(step, loss), loss / PREDICTION_MIN_FRACTION)


class StepFaultPrediction:
    """The rotor's effectiveness a converging estimate is heading for, for the table pre-loaded at
    isolation: the estimate lags an abrupt fault by the estimator's own dynamics (≈ 2/ωb), and
    inverting that known response (:func:`predict_step_loss`) gives the fault's size before the
    estimate has converged. The estimator's bandwidth is the faster of the thrust and torque
    channels': a faster response assumed than the real one predicts a smaller loss (the table
    then under-compensates, which is safe). Fed every sample's effectiveness; keeps only the
    window the fit needs."""

    def __init__(self, bandwidth_rad_s: float) -> None:
        if not bandwidth_rad_s > 0.0:
            raise ValueError(f"estimator bandwidth must be > 0, got {bandwidth_rad_s}")
        self.bandwidth_rad_s = bandwidth_rad_s
        self._history: list[tuple[float, tuple[float, ...]]] = []

    def push(self, effectiveness: Sequence[float], t_s: float) -> None:
        self._history = [(t, e) for t, e in self._history if t_s - t <= PREDICTION_WINDOW_S + 1e-9]
        self._history.append((t_s, tuple(float(e) for e in effectiveness)))

    def effectiveness(self, rotor_index: int) -> float:
        """The predicted effectiveness of one rotor (0-based), in [MIN_EFFECTIVENESS, 1]."""
        samples = [(t, 1.0 - e[rotor_index]) for t, e in self._history]
        loss = predict_step_loss(samples, self.bandwidth_rad_s)
        return min(1.0, max(MIN_EFFECTIVENESS, 1.0 - loss))


__all__ = ["HANDOVER_CONFIRM_S", "HANDOVER_FOLLOW_S", "HOVER_SHARE_MARGIN", "PREDICTION_MIN_FRACTION",
           "PREDICTION_WINDOW_S", "QUAD_ROTORS", "RPY_FACTOR_MAX", "THROTTLE_FACTOR_MAX",
           "YAW_SACRIFICE_FOLLOW_S", "FactorTable", "StepFaultPrediction", "TableHandover",
           "butterworth3_step", "clamp_effectiveness", "compensated_table", "hover_share",
           "needs_yaw_sacrifice", "nominal_table", "predict_step_loss", "yaw_sacrificing_table"]
