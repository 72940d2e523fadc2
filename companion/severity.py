"""Fault severity classification (§4.1): NA / PFTA / AFTA / PARKING per channel and per rotor
(ROTOR_LOST, beyond PARKING, is :mod:`companion.rotor_lost`'s).

Owns: the :class:`Severity` and :class:`Channel` enums (values match the dialect's
MAVFTC_SEVERITY / MAVFTC_CHANNEL), the level bounds, and the classifier's hysteresis: escalate
when |f̂| stays beyond a bound for a confirmation time, de-escalate only when the *envelope*
(peak |f̂| over a window) has stayed below it for a longer dwell, and never leave PARKING.
Must not touch: I/O, estimation, actions (the supervisor maps levels to actions), the bounds
file format (``companion.bounds``).

Why an envelope: a sine fault of amplitude A passes through zero twice per period; rating the
instantaneous |f̂| would flip NA↔AFTA every half cycle. A window longer than half the slowest
expected period (25 s for the paper's 1/50 Hz) holds the level at the sine's amplitude.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

from companion.model.config import require
from companion.observers import SlidingMax


class Severity(IntEnum):
    NA = 0
    PFTA = 1
    AFTA = 2
    PARKING = 3
    #: A rotor lost (beyond what parking can fly): rated by companion.rotor_lost, never by the
    #: bounds of this module (no |f̂| bound says that a rotor gives no thrust at all).
    ROTOR_LOST = 4


class Channel(IntEnum):
    NONE = 0
    THRUST = 1
    ROLL = 2
    PITCH = 3
    YAW = 4
    ROTOR = 5


@dataclass(frozen=True)
class LevelBounds:
    """Upper bounds of |f| for NA, PFTA and AFTA; beyond ``afta`` is PARKING (same unit)."""

    na: float
    pfta: float
    afta: float

    def __post_init__(self) -> None:
        require(0.0 < self.na <= self.pfta <= self.afta, "bounds", f"need 0 < na <= pfta <= afta, got {self}")

    def classify(self, magnitude: float) -> Severity:
        if magnitude <= self.na:
            return Severity.NA
        if magnitude <= self.pfta:
            return Severity.PFTA
        if magnitude <= self.afta:
            return Severity.AFTA
        return Severity.PARKING

    def capped(self, cap: float) -> LevelBounds:
        return LevelBounds(min(self.na, cap), min(self.pfta, cap), min(self.afta, cap))


@dataclass(frozen=True)
class SeverityConfig:
    """Bounds in physical units (N, N m, rad²/s²) and the hysteresis times."""

    thrust_n: LevelBounds
    roll_n_m: LevelBounds
    pitch_n_m: LevelBounds
    yaw_n_m: LevelBounds
    rotor_rad2_s2: LevelBounds
    envelope_window_s: float = 30.0
    escalate_confirm_s: float = 0.3
    deescalate_dwell_s: float = 10.0
    #: Margin-dependent confirmation of PFTA / AFTA: an estimate clearly beyond the bound needs
    #: less time to be believed. With relative excess x over the level's lower bound the
    #: confirmation is ``max(escalate_confirm_min_s, escalate_confirm_s · min(1, margin / x))``:
    #: the full time within ``escalate_margin_frac`` of the bound (noise, transients), shorter
    #: beyond. PARKING (irreversible) always takes the full ``escalate_confirm_s``.
    #: ``escalate_confirm_min_s = escalate_confirm_s`` turns it off.
    escalate_confirm_min_s: float = 0.1
    escalate_margin_frac: float = 0.02

    def __post_init__(self) -> None:
        require(self.envelope_window_s > 0.0, "severity.envelope_window_s", "must be > 0")
        require(self.escalate_confirm_s >= 0.0, "severity.escalate_confirm_s", "must be >= 0")
        require(0.0 <= self.escalate_confirm_min_s <= self.escalate_confirm_s,
                "severity.escalate_confirm_min_s", "must be in [0, escalate_confirm_s]")
        require(self.escalate_margin_frac > 0.0, "severity.escalate_margin_frac", "must be > 0")
        require(self.deescalate_dwell_s >= self.escalate_confirm_s, "severity.deescalate_dwell_s",
                "must be >= escalate_confirm_s (de-escalation is the slower way)")

    @property
    def channel_bounds(self) -> tuple[LevelBounds, LevelBounds, LevelBounds, LevelBounds]:
        return (self.thrust_n, self.roll_n_m, self.pitch_n_m, self.yaw_n_m)


class SeverityState(NamedTuple):
    """The overall level, the signal that sets it and whether it changed at this sample.

    An immutable typed record, one per sample: a NamedTuple (a frozen dataclass costs
    ~1.4 µs more to build).
    """

    level: Severity
    channel: Channel
    rotor: int  # 1-based when channel is ROTOR, else 0
    changed: bool
    levels: tuple[Severity, ...]  # per signal: thrust, roll, pitch, yaw, rotor 1..n


class _Signal:
    __slots__ = ("bounds", "na_bound", "env", "level", "esc_since", "esc_level", "deesc_since")

    def __init__(self, bounds: LevelBounds, window_s: float) -> None:
        self.bounds = bounds
        self.na_bound = bounds.na
        self.env = SlidingMax(window_s)
        self.level = Severity.NA
        self.esc_since: float | None = None
        self.esc_level = Severity.NA
        self.deesc_since: float | None = None

    def update(self, t: float, magnitude: float, confirm_s: float, dwell_s: float,
               confirm_min_s: float | None = None, margin_frac: float = 0.0) -> Severity:
        """One sample. Escalation to PFTA / AFTA is confirmed after
        ``max(confirm_min_s, confirm_s · min(1, margin_frac / x))`` above the level's lower bound,
        x = the current relative excess over it; PARKING, which is never left, always waits the
        full ``confirm_s``."""
        level = self.level
        if level is Severity.NA and magnitude <= self.bounds.na:
            # Fast path (most samples): nothing to escalate, nothing to de-escalate. The envelope
            # only matters once above NA, and it is fed from the first sample beyond the bound.
            self.esc_since = None
            return level
        env = self.env.push(t, magnitude)
        inst = self.bounds.classify(magnitude)
        if inst > level:
            if self.esc_since is None:
                self.esc_since = t
                self.esc_level = inst
            elif inst < self.esc_level:
                # Escalate only as far as the fault has stayed for the whole confirmation time.
                self.esc_level = inst
            need = confirm_s
            if confirm_min_s is not None and self.esc_level is not Severity.PARKING:
                b = self.bounds
                lower = b.na if self.esc_level is Severity.PFTA else b.pfta
                x = (magnitude - lower) / lower
                if x > margin_frac:
                    need = max(confirm_min_s, confirm_s * margin_frac / x)
            if t - self.esc_since >= need:
                self.level = level = self.esc_level
                self.esc_since = None
                self.deesc_since = None
        else:
            self.esc_since = None
        if level is Severity.PARKING:
            return level
        env_level = self.bounds.classify(env)
        if env_level < level:
            if self.deesc_since is None:
                self.deesc_since = t
            elif t - self.deesc_since >= dwell_s:
                self.level = level = env_level
                self.deesc_since = None
        else:
            self.deesc_since = None
        return level


class SeverityClassifier:
    """Rates f̂ (4 channels) and the per-rotor ω² offsets; overall level = the worst signal."""

    def __init__(self, cfg: SeverityConfig, n_rotors: int) -> None:
        self.cfg = cfg
        self.n_rotors = n_rotors
        self.reset()

    def reset(self) -> None:
        cfg = self.cfg
        w = cfg.envelope_window_s
        self._sig = [_Signal(b, w) for b in cfg.channel_bounds] + [
            _Signal(cfg.rotor_rad2_s2, w) for _ in range(self.n_rotors)
        ]
        self.level = Severity.NA
        self.channel = Channel.NONE
        self.rotor = 0
        self._levels: tuple[Severity, ...] = tuple(x.level for x in self._sig)
        self._best = 0
        #: the last unchanged state returned: the next unchanged one with the same fields is it
        #: (an immutable record; the common sample builds none)
        self._steady: SeverityState | None = None

    def seed(self, t_s: float, f_hat: tuple[float, ...], level: Severity) -> tuple[Severity, ...]:
        """Start at ``level`` (the strategy an autopilot already applies when the companion
        starts), each channel at the level its |f̂| has, the strongest one (relative to its
        bounds) raised to ``level`` if the values alone rate lower; de-escalation then follows
        the ordinary dwell. Returns the four channels' levels (thrust, roll, pitch, yaw)."""
        self.reset()
        sig = self._sig
        for sg, v in zip(sig[:4], f_hat[:4], strict=True):
            sg.level = sg.bounds.classify(abs(v))
            sg.env.push(t_s, abs(v))
        def relative(i: int) -> float:
            return abs(f_hat[i]) / sig[i].na_bound if sig[i].na_bound > 0 else 0.0

        strongest = max(range(4), key=relative)
        if sig[strongest].level < level:
            sig[strongest].level = level
        levels = tuple(x.level for x in sig)
        self._levels = levels
        self._best = max(range(len(levels)), key=lambda i: levels[i])
        self.level = levels[self._best]
        self.channel = Channel(self._best + 1) if self.level is not Severity.NA else Channel.NONE
        return levels[:4]

    def update(self, t_s: float, f_hat: tuple[float, ...], rotor_offsets: tuple[float, ...],
               frozen: bool = False) -> SeverityState:
        """Rate one sample. ``frozen`` (on ground, link lost) holds every level as it is."""
        sig = self._sig
        cfg = self.cfg
        # A signal's level only changes in _Signal.update: when no signal needed it (the common
        # sample), the per-signal levels are the previous sample's and need not be gathered again.
        updated = False
        if not frozen:
            c, d = cfg.escalate_confirm_s, cfg.deescalate_dwell_s
            cmin, margin = cfg.escalate_confirm_min_s, cfg.escalate_margin_frac
            na = Severity.NA
            vals = tuple(f_hat[:4]) + tuple(rotor_offsets[:self.n_rotors])
            for sg, v in zip(sig, vals, strict=True):
                if v < 0.0:
                    v = -v
                if sg.level is na and v <= sg.na_bound:
                    sg.esc_since = None  # the common case, without a call (hot path)
                else:
                    sg.update(t_s, v, c, d, cmin, margin)
                    updated = True
        levels = self._levels
        if updated:
            now = tuple([x.level for x in sig])
            if now != levels:
                self._levels = levels = now
                best = 0
                for i in range(1, len(levels)):
                    if levels[i] > levels[best]:
                        best = i
                self._best = best
        best = self._best
        level = levels[best]
        if self.level is Severity.PARKING:
            level = Severity.PARKING  # sticky, whichever signal put it there
        changed = level != self.level
        self.level = level
        if level is Severity.NA:
            self.channel, self.rotor = Channel.NONE, 0
        elif changed or levels[best] == level:
            # Name the signal that holds the level now, also when the level stays and another
            # signal takes over (AFTA from thrust, then from a rotor); a sticky PARKING keeps the
            # signal that put it there once every signal has dropped below it.
            if best < 4:
                self.channel, self.rotor = Channel(best + 1), 0
            else:
                self.channel, self.rotor = Channel.ROTOR, best - 3
        if changed:
            return SeverityState(level, self.channel, self.rotor, True, levels)
        st = self._steady
        if (st is None or st.level is not level or st.channel is not self.channel or st.rotor != self.rotor
                or st.levels is not levels):
            st = self._steady = SeverityState(level, self.channel, self.rotor, False, levels)
        return st


class FixedSeverity:
    """Null classifier: always the given level (NA by default); fits ``FtcCore``'s
    ``SeverityRater`` seam (fly a strategy without rating, or rate nothing at all)."""

    def __init__(self, n_rotors: int, level: Severity = Severity.NA) -> None:
        self.level = level
        self.n_rotors = n_rotors

    def reset(self) -> None:
        pass

    def update(self, t_s: float, f_hat: tuple[float, ...], rotor_offsets: tuple[float, ...],
               frozen: bool = False) -> SeverityState:
        return SeverityState(self.level, Channel.NONE, 0, False, (self.level,) * (4 + self.n_rotors))
